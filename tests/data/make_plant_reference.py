"""Reference trajectories of the pre-optimisation plant (commit d15c4ec) for tests/test_plant.py.

Run: python tests/data/make_plant_reference.py tests/data/plant_reference_d15c4ec.npz
"""

import numpy as np

from hexftc.model.vehicle import Vehicle
from sitl.plant import Plant


def runs():
    rng = np.random.default_rng(42)
    full_J = Vehicle.from_overrides(
        {"inertia_kg_m2": [[0.035, 0.001, -0.002], [0.001, 0.046, 0.003], [-0.002, 0.003, 0.098]]}
    )
    cases = {
        "hover_wind": dict(
            wind={"mean_ned_m_s": (3.0, -1.0, 0.2), "turbulence_sigma_m_s": 1.0},
            initial_position_ned_m=(0, 0, -10),
        ),
        "full_inertia": dict(
            vehicle=full_J,
            initial_position_ned_m=(0, 0, -10),
            initial_omega_body_rad_s=(0.5, -0.3, 1.0),
        ),
        "ground": dict(initial_position_ned_m=(0, 0, 0)),
    }
    out = {}
    for name, kw in cases.items():
        p = Plant(seed=3, **kw)
        rows = []
        u0 = p.vehicle.u_bar_hover
        for k in range(400):
            if k == 100:
                p.set_effectiveness(2, 0.3)
            if k == 200:
                p.set_effectiveness(5, 0.0)
            if name == "ground":
                ub = np.clip(
                    u0 * (1.3 if k < 150 else 0.6) + 0.05 * rng.standard_normal(6), -0.1, 1.1
                )
            else:
                ub = np.clip(u0 + 0.08 * rng.standard_normal(6), -0.1, 1.1)
            if k % 50 == 7:
                ub = np.full(6, u0)  # repeated command
            dt = 0.003 if k % 37 else 0.0025
            p.step(ub if k % 2 else ub.tolist(), dt)
            if k % 50 == 8:
                p.step(np.full(6, u0), 0.003)  # the same command twice: motors settle
            st = p.state
            rows.append(
                np.concatenate(
                    [
                        [p.t_s],
                        st.position_ned_m,
                        st.velocity_ned_m_s,
                        st.quaternion_wxyz,
                        st.omega_body_rad_s,
                        st.rotor_speed_rad_s,
                        p.specific_force_frd_m_s2,
                        p.omega_dot_body_rad_s2,
                        p.nu_true,
                        p.u_true,
                        p.wind_ned_m_s,
                        [p.on_ground, p.crashed],
                    ]
                )
            )
        out[name] = np.array(rows)[4::5]  # every 5th step keeps the file small
        out[name + "_events"] = np.array(
            [
                [
                    e["t_s"],
                    0 if e["kind"] == "touchdown" else 1,
                    e["impact_speed_m_s"] or np.nan,
                    e["tilt_deg"],
                ]
                for e in p.events
            ]
        ).reshape(-1, 4)
    return out


if __name__ == "__main__":
    import sys

    out = runs()
    np.savez_compressed(sys.argv[1], **out)
    for k, v in out.items():
        print(k, v.shape)
