"""Measure the navigation filter against the SITL sensor models (docs/navigation.md numbers).

A kinematic truth (hover, manoeuvre, hover then a 200 deg/s yaw spin; attitude from the thrust
direction) drives `sitl.sensors.SensorSuite`; the filter is fed exactly as the companion feeds it
(IMU specific force, R_IB from the AHRS Euler angles, the barometer's pressure altitude, GPS
through the WGS-84 wrapper); "no baro" leaves the barometer out (the filter before it).

    .venv/bin/python tools/nav_tuning.py
"""

from __future__ import annotations

import math
import timeit
from types import SimpleNamespace

import numpy as np

from hexftc.control.navigation import NavConfig, NavFilter
from hexftc.model.rotation import euler_to_quat, quat_to_rot, rot_apply
from hexftc.model.vehicle import G_M_S2
from sitl.sensors import SensorSuite

DT_S, DT_US = 0.003, 3000
HOME = (47.397742, 8.545594, 488.0)


def _rot_to_quat(R) -> tuple:
    m = np.array(R).reshape(3, 3)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = math.copysign(
        math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2]
    )
    y = math.copysign(
        math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0]
    )
    z = math.copysign(
        math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1]
    )
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _attitude(a_ned, yaw):
    """R_IB with body z along the thrust (-(a - g)) and heading yaw."""
    f = np.asarray(a_ned) - (0.0, 0.0, G_M_S2)
    zb = -f / np.linalg.norm(f)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    return np.column_stack([xb, yb, zb])


SCENARIOS = {
    "hover": (lambda t: (0.0, 0.0, 0.0), lambda t: 0.3),
    "manoeuvre": (
        lambda t: (2.0 * math.sin(0.6 * t), 1.5 * math.sin(0.4 * t + 1.0), 0.5 * math.sin(0.5 * t)),
        lambda t: 0.3,
    ),
    "spin": (lambda t: (0.0, 0.0, 0.0), lambda t: 0.3 + math.radians(200.0) * max(0.0, t - 30.0)),
}


def run(scenario: str, cfg: NavConfig, T_s: float = 60.0, seed: int = 1, baro=True) -> dict:
    acc_fn, yaw_fn = SCENARIOS[scenario]
    suite = SensorSuite(home_lla=HOME, seed=seed)
    nav = NavFilter(cfg, home_lla=HOME)
    p, v = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    st = SimpleNamespace(
        position_ned_m=(0.0, 0.0, -10.0),
        velocity_ned_m_s=(0.0, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
        omega_body_rad_s=(0.0, 0.0, 0.0),
    )
    plant = SimpleNamespace(t_s=0.0, state=st, specific_force_frd_m_s2=(0.0, 0.0, -G_M_S2))
    rows = []
    n = int(round(T_s / DT_S))
    for k in range(1, n + 1):
        t = k * DT_S
        a = np.asarray(acc_fn(t - 0.5 * DT_S))
        p = p + v * DT_S + 0.5 * a * DT_S**2
        v = v + a * DT_S
        R = _attitude(a, yaw_fn(t))
        st.position_ned_m, st.velocity_ned_m_s = tuple(p), tuple(v)
        st.quaternion_wxyz = _rot_to_quat(R)
        plant.t_s = t
        plant.specific_force_frd_m_s2 = tuple(R.T @ (a - (0.0, 0.0, G_M_S2)))
        imu, att, gps = suite.sample(plant, k * DT_US)
        R_ahrs = quat_to_rot(euler_to_quat(att.roll_rad, att.pitch_rad, att.yaw_rad))
        nav.predict(imu.accel_frd_m_s2, R_ahrs, DT_S)
        if baro and imu.baro is not None:
            nav.update_baro(imu.baro.pressure_alt_m, k * DT_US, k * DT_US)
        if gps is not None:
            nav.update_gps(gps, k * DT_US)
        b_ned = rot_apply(quat_to_rot(st.quaternion_wxyz), suite.accel_bias_frd_m_s2)
        rows.append((t, *p, *v, *nav.position_ned_m, *nav.velocity_ned_m_s,
                     *nav.accel_bias_ned_m_s2, *b_ned, *suite.gps_markov_error_ned_m))  # fmt: skip
    d = np.array(rows)
    w = d[:, 0] > 10.0
    if scenario == "spin":
        w = d[:, 0] > 30.0
    tp, tv, ep, ev = d[w, 1:4], d[w, 4:7], d[w, 7:10], d[w, 10:13]
    eb, tb, gm = d[w, 13:16], d[w, 16:19], d[w, 19:22]
    rms = lambda x: np.sqrt((x**2).mean(axis=0))  # noqa: E731
    return {
        "pos_rms_vs_truth": rms(ep - tp),
        "pos_std_vs_gps_frame": (ep - tp - gm).std(axis=0),
        "vel_rms": rms(ev - tv),
        "vel_max": np.abs(ev - tv).max(axis=0),
        "bias_err_end": eb[-1] - tb[-1],
        "stats": nav.stats,
    }


def main() -> None:
    configs = {
        "default": NavConfig(),
        "vertical-only bias": NavConfig(
            accel_bias_rw_h_m_s3_rtHz=0.0, init_accel_bias_sigma_h_m_s2=0.0
        ),
        "density 0.005": NavConfig(accel_noise_density_m_s2_rtHz=0.005),
        "density 0.05": NavConfig(accel_noise_density_m_s2_rtHz=0.05),
        "no latency comp.": NavConfig(latency_compensation=False),
        "no baro": None,
    }
    np.set_printoptions(precision=3, suppress=True)
    for scen in SCENARIOS:
        for name, cfg in configs.items():
            r = run(scen, cfg or NavConfig(), baro=cfg is not None)
            print(f"{scen:10s} {name:20s} pos rms {r['pos_rms_vs_truth']} std-vs-gps-frame "
                  f"{r['pos_std_vs_gps_frame']} vel rms {r['vel_rms']} vel max {r['vel_max']} "
                  f"bias err {r['bias_err_end']} rej {r['stats'].rejected}")  # fmt: skip
    nav = NavFilter()
    R = quat_to_rot(euler_to_quat(0.1, 0.05, 1.0))
    f = (0.1, 0.2, -9.8)
    nav.predict(f, R, DT_S)
    nav.update_gps_ned((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 100_000)
    n = 100_000
    t = min(timeit.repeat(lambda: nav.predict(f, R, DT_S), number=n, repeat=5)) / n
    print(f"predict: {t * 1e6:.2f} us/call")

    def one_update():
        for _ in range(33):
            nav.predict(f, R, DT_S)
        x = nav.position_ned_m
        now = int(round(nav.time_s * 1e6))
        nav.update_gps_ned(x, nav.velocity_ned_m_s, now - 99_000, now)

    t = min(timeit.repeat(one_update, number=500, repeat=3)) / 500 - 33 * t
    print(f"update_gps_ned (100 ms latency): {t * 1e6:.1f} us/call")


if __name__ == "__main__":
    main()
