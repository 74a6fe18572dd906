"""Plant physics (sitl/plant.py) and wind (sitl/wind.py): analytic, reference-solver and
statistical checks."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest
import rigid_body_reference as reference
from scipy.integrate import solve_ivp
from scipy.optimize import linprog

from hexftc.model.rotation import quat_to_rot
from hexftc.model.vehicle import G_M_S2, Vehicle
from sitl import plant as plant_mod
from sitl.plant import Plant
from sitl.wind import Wind

NO_AERO = {"body_drag_coeff_N_s2_m2": 0.0, "rotor_drag_k_D_N_s_m": 0.0}


def _R(q) -> np.ndarray:
    return np.array(quat_to_rot(q)).reshape(3, 3)


# -- rigid body ---------------------------------------------------------------------------------
def test_free_fall_accelerates_at_g():
    veh = Vehicle.from_overrides({"omega_min_rad_s": 0.0, **NO_AERO})
    p = Plant(veh, initial_position_ned_m=(1.0, 2.0, -500.0), initial_rotor_speed_rad_s=0.0)
    for k in range(1, 301):
        p.step([0.0] * 6, 0.01)
        t = 0.01 * k
        st = p.state
        assert st.position_ned_m[2] == pytest.approx(-500.0 + 0.5 * G_M_S2 * t * t, abs=1e-9)
        assert st.velocity_ned_m_s[2] == pytest.approx(G_M_S2 * t, abs=1e-10)
    assert p.t_s == pytest.approx(3.0, abs=1e-12)
    np.testing.assert_allclose(p.state.position_ned_m[:2], (1.0, 2.0), atol=1e-12)
    np.testing.assert_allclose(p.specific_force_frd_m_s2, 0.0, atol=1e-12)  # free fall reads 0


def test_hover_at_analytic_speed_stays_put():
    veh = Vehicle()
    p = Plant(veh, initial_position_ned_m=(0.0, 0.0, -10.0))  # airborne: hover rotor speed
    np.testing.assert_allclose(p.state.rotor_speed_rad_s, veh.omega_hover_rad_s, rtol=1e-15)
    for _ in range(333):
        p.step([veh.u_bar_hover] * 6, 0.003)
    assert np.linalg.norm(p.state.position_ned_m - (0.0, 0.0, -10.0)) < 1e-3
    assert np.linalg.norm(p.state.position_ned_m - (0.0, 0.0, -10.0)) < 1e-9  # in fact exact
    np.testing.assert_allclose(p.specific_force_frd_m_s2, (0.0, 0.0, -G_M_S2), atol=1e-9)
    np.testing.assert_allclose(p.nu_true, (veh.hover_thrust_N, 0, 0, 0), atol=1e-12)


@pytest.mark.parametrize("airframe", ["quad_x", "octo_x", "hexa_tilted", "octo_coax_x8"])
def test_every_airframe_hovers_at_its_analytic_speed(airframe):
    """N rotors, tilted axes, coaxial hubs: at the common hover speed the propulsion wrench is
    (0, 0, -m g, 0, 0, 0) (B_wrench_omega), so the plant stays put; the trace row is sized N."""
    veh = Vehicle(airframe=airframe)
    n = veh.n_rotors
    wrench = veh.B_wrench_omega @ np.full(n, veh.omega_hover_rad_s**2)
    np.testing.assert_allclose(wrench, (0, 0, -veh.hover_thrust_N, 0, 0, 0), atol=1e-7)
    p = Plant(veh, initial_position_ned_m=(0.0, 0.0, -10.0))
    for _ in range(333):
        p.step(veh.u_bar_hover_rotors, 0.003)
    assert np.linalg.norm(p.state.position_ned_m - (0.0, 0.0, -10.0)) < 1e-6
    np.testing.assert_allclose(p.specific_force_frd_m_s2, (0.0, 0.0, -G_M_S2), atol=1e-8)
    L = p.trace_layout
    assert len(p.trace_tuple()) == L.size == 13 + 2 * n + 7
    assert p.trace_tuple()[L.lam : L.lam + n] == (1.0,) * n
    with pytest.raises(ValueError, match=f"expected {n}"):
        p.step([0.5] * (n + 1), 0.003)
    with pytest.raises(ValueError, match=f"1..{n}"):
        p.set_effectiveness(n + 1, 0.0)


def test_a_tilted_rotor_failure_gives_the_lateral_force_and_moments_the_wrench_predicts():
    """hexa_tilted: rotor 2's axis leans along -x; off, the other five push the body along
    +x (specific force) and the moments change by its column of B_wrench_omega."""
    veh = Vehicle(airframe="hexa_tilted")
    p = Plant(veh, initial_position_ned_m=(0, 0, -50))
    p.step(veh.u_bar_hover_rotors, 0.01)
    np.testing.assert_allclose(p.specific_force_frd_m_s2, (0, 0, -G_M_S2), atol=1e-7)
    p.set_effectiveness(2, 0.0)
    lost = -veh.B_wrench_omega[:, 1] * veh.omega_hover_rad_s**2
    np.testing.assert_allclose(  # atol: the file's 9-digit axes leave ~5e-9 N at hover
        p.specific_force_frd_m_s2, np.r_[0, 0, -G_M_S2] + lost[:3] / veh.mass_kg, atol=1e-7
    )
    assert p.specific_force_frd_m_s2[0] > 0.1  # a lateral push the upright model has not
    np.testing.assert_allclose(
        p.omega_dot_body_rad_s2, veh.J_inv @ lost[3:], rtol=1e-12, atol=1e-12
    )


def test_each_rotor_follows_its_own_motor_time_constant():
    """Rotors with their own T_act_s (three motor groups): each reaches 63 % of a step at its
    own time constant, exactly (the lag is exponential per group)."""
    taus = (0.05, 0.08, 0.12, 0.08, 0.05, 0.08)
    rotors = [
        dataclasses.replace(r, T_act_s=t) for r, t in zip(Vehicle().rotors, taus, strict=True)
    ]
    veh = Vehicle.from_overrides({"rotors": rotors})
    assert veh.rotor_T_act_s.tolist() == list(taus)
    p = Plant(veh, initial_position_ned_m=(0, 0, -100))
    u0 = p.u_true.copy()
    ub = np.full(6, 0.9)
    u1 = veh.u_bar_to_u(ub)
    t = 0.0
    while t < 0.3:
        p.step(ub, 1e-3)
        t += 1e-3
    expect = u1 + (u0 - u1) * np.exp(-p.t_s / np.array(taus))
    np.testing.assert_allclose(p.u_true, expect, rtol=1e-12)
    with pytest.raises(ValueError):  # a shared T_act_s given to the plant overrides them
        Plant(veh, T_act_s=-1.0)
    shared = Plant(veh, initial_position_ned_m=(0, 0, -100), T_act_s=0.03)
    assert shared.rotor_T_act_s == (0.03,) * 6


def _torque_free(h: float, T: float = 2.0):
    veh = Vehicle.from_overrides(
        {"omega_min_rad_s": 0.0, "rot_damping_N_m_s": 0.0, "inertia_kg_m2": (0.03, 0.05, 0.1)}
        | NO_AERO
    )
    w0 = (1.0, -2.0, 3.0)
    q0 = (0.9, 0.1, -0.3, 0.2)
    p = Plant(
        veh,
        integration_step_s=h,
        initial_position_ned_m=(0, 0, -1e4),
        initial_rotor_speed_rad_s=0.0,
        initial_quaternion_wxyz=q0,
        initial_omega_body_rad_s=w0,
    )
    J = veh.J
    H0 = _R(p.state.quaternion_wxyz) @ J @ np.array(w0)
    for _ in range(int(round(T / 0.01))):
        p.step([0.0] * 6, 0.01)
    st = p.state
    H1 = _R(st.quaternion_wxyz) @ J @ st.omega_body_rad_s
    return p, veh, np.linalg.norm(H1 - H0) / np.linalg.norm(H0), w0


def test_torque_free_rotation_conserves_momentum_rk4_order():
    T = 2.0
    p, veh, err_h, w0 = _torque_free(0.01, T)
    _, _, err_h2, _ = _torque_free(0.005, T)
    # RK4 on x' = lambda x has local error (h lambda)^5 / 120; over T / h steps with
    # lambda ~ |omega|, the global relative error is bounded by T |w| (h |w|)^4 / 120.
    w = np.linalg.norm(w0)
    bound = T * w * (0.01 * w) ** 4 / 120.0
    assert 1e-12 < err_h < bound
    assert 12.0 < err_h / err_h2 < 20.0  # ~16: fourth order
    assert abs(np.linalg.norm(p.state.quaternion_wxyz) - 1.0) < 1e-14
    # and the body rates follow a tight reference solution of Euler's equation (3)
    J, Ji = veh.J, veh.J_inv
    ref = solve_ivp(lambda t, x: Ji @ (-np.cross(x, J @ x)), (0, T), w0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.state.omega_body_rad_s, ref.y[:, -1], atol=1e-6)


FULL_J_DRAG = {
    "inertia_kg_m2": [[0.03, 0.001, -0.002], [0.001, 0.05, 0.0005], [-0.002, 0.0005, 0.1]],
    "rotor_drag_k_D_N_s_m": 8e-5,
}
# _deriv_core vs the numpy reference (tests/rigid_body_reference.py): per 3-block (v', q', w'),
# |error| <= DERIV_RTOL * (1 + |reference block|_inf). Different summation orders (per-rotor
# sums, Euler-Rodrigues R, np.linalg.solve for J^-1) leave ~1e-15 relative; 1e-12 has margin.
DERIV_RTOL = 1e-12


def odd_vehicle() -> Vehicle:
    """Every per-rotor feature the plant's general path has: canted axes (hexa_tilted), a rotor
    with its own k_T and k_M, a hub below the body plane; full inertia and drag."""
    rotors = list(Vehicle(airframe="hexa_tilted").rotors)
    rotors[1] = dataclasses.replace(rotors[1], k_T_N_s2=9.5e-6, k_M_m=0.02)
    rotors[4] = dataclasses.replace(rotors[4], z_m=0.05)
    return Vehicle.from_overrides({"airframe": "hexa_tilted", "rotors": rotors, **FULL_J_DRAG})


def deriv_terms(veh: Vehicle, lam, u):
    """(nu, drag, G, og) of _deriv_core at effectiveness lam and squared speeds u, from the
    plant's own parameter buffer and sums (the pure cores on lists)."""
    p = Plant(veh, initial_position_ned_m=(0.0, 0.0, -50.0))
    for i, x in enumerate(lam):
        p.set_effectiveness(i + 1, float(x))
    P = p._P if isinstance(p._P, list) else p._P.tolist()
    W, Wl = [0.0] * plant_mod._W.size, plant_mod._W
    W[Wl.u : Wl.u + len(u)] = [float(x) for x in u]
    nu = plant_mod._sums_core(P, W, Wl.u, -1)
    if P[plant_mod._P.general]:
        plant_mod._gdrag_core(P, W, Wl.u, Wl.zero, Wl.zero, Wl.gd_out)
        return nu, (0.0, 0.0, 0.0, 0.0), W, Wl.gd_out
    return nu, plant_mod._drag_core(P, W, Wl.u, Wl.zero, Wl.zero), W, -1


def _deriv_cases(n=200, seed=21):
    """Random (vehicle, y, nu, drag, G, og, wind, contact, reference) for _deriv_core: full
    inertia, rotor and fuselage drag, wind, faults, in the air and resting (with a net downward
    force); the Firefly (upright path) and `odd_vehicle` (the general path), alternately."""
    rng = np.random.default_rng(seed)
    vehicles = (Vehicle.from_overrides(FULL_J_DRAG | {"body_drag_coeff_N_s2_m2": 0.02}),
                odd_vehicle())  # fmt: skip
    for k in range(n):
        veh = vehicles[(k // 2) % 2]
        K = plant_mod._rigid_constants(veh)
        nr = veh.n_rotors
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v, w, wind = rng.normal(size=3) * 4, rng.normal(size=3) * 3, rng.normal(size=3) * 3
        u = rng.uniform(100.0, 800.0, size=nr) ** 2 * (0.3 if k % 4 == 3 else 1.0)
        lam = np.where(rng.random(nr) < 0.3, rng.uniform(0.0, 1.0, nr), 1.0)
        contact = k % 2 == 1
        nu, drag, G, og = deriv_terms(veh, lam, u)
        y = (*v.tolist(), *q.tolist(), *w.tolist())
        ref = reference.derivative(veh, v, q, w, u, lam, wind, contact)
        yield y, nu, drag, G, og, tuple(wind.tolist()), contact, K, ref


def _deriv_error(deriv) -> float:
    """max over the cases and the blocks (v', q', w') of |deriv - reference| / (1 + |ref|_inf)."""
    worst = 0.0
    for y, nu, drag, G, og, wind, contact, K, ref in _deriv_cases():
        d = np.array(deriv(y, nu, drag, G, og, wind, contact, K))
        for got, want in ((d[0:3], ref.v_dot_ned_m_s2), (d[3:7], ref.q_dot),
                          (d[7:10], ref.w_dot_body_rad_s2)):  # fmt: skip
            worst = max(worst, float(np.max(np.abs(got - want)) / (1.0 + np.max(np.abs(want)))))
    return worst


def test_deriv_core_matches_the_numpy_reference_of_eqs_1_to_3():
    cases = list(_deriv_cases())
    assert any(c[6] and c[8].v_dot_ned_m_s2[2] == 0.0 for c in cases)  # the reaction is exercised
    assert {c[4] >= 0 for c in cases} == {False, True}  # both paths
    assert _deriv_error(plant_mod._deriv_core) <= DERIV_RTOL


@pytest.mark.parametrize(
    "old, new",
    [
        ("r01 * fy", "r10 * fy"),  # R and R^T mixed up in eq. (1)
        ("- wz * Crr", ""),  # rotor-drag yaw damping dropped
        ("- (wy * hz - wz * hy)", "+ (wy * hz - wz * hy)"),  # gyroscopic sign in eq. (3)
        ("f = -c_fus *", "f = c_fus *"),  # fuselage drag pushes
        ("0.5 * (qw * wy - qx * wz + qz * wx)", "0.5 * (qw * wy + qx * wz - qz * wx)"),  # q'
        ("az > 0.0", "az < 0.0"),  # the ground holds the vehicle up instead of down
        ("fx += nu[4] -", "fx += -nu[4] -"),  # tilted rotors' lateral thrust reversed
        ("        mx += gx", "        mx -= gx"),  # general rotor drag's roll moment reversed
    ],
)
def test_the_reference_comparison_fails_on_a_deliberately_broken_derivative(old, new):
    src = inspect.getsource(plant_mod._deriv_core)
    assert src.count(old) == 1
    ns = dict(vars(plant_mod))
    exec(src.replace(old, new), ns)  # noqa: S102
    assert _deriv_error(ns["_deriv_core"]) > 1e6 * DERIV_RTOL


def test_forces_and_moments_match_per_rotor_reference():
    """The plant's outputs (specific force, w', nu_true) against the reference."""
    rng = np.random.default_rng(3)
    veh = Vehicle.from_overrides(FULL_J_DRAG)
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v, w, wind = rng.normal(size=3) * 4, rng.normal(size=3) * 3, rng.normal(size=3) * 3
        omega = rng.uniform(150.0, 800.0, size=6)
        lam = rng.uniform(0.0, 1.0, size=6)
        p = Plant(
            veh,
            wind=Wind(mean_ned_m_s=wind),
            initial_position_ned_m=(0, 0, -50),
            initial_quaternion_wxyz=q,
            initial_velocity_ned_m_s=v,
            initial_omega_body_rad_s=w,
            initial_rotor_speed_rad_s=omega,
        )
        for i in range(6):
            p.set_effectiveness(i + 1, lam[i])
        ref = reference.derivative(veh, v, q, w, omega**2, lam, wind)
        np.testing.assert_allclose(
            p.specific_force_frd_m_s2, ref.specific_force_frd_m_s2, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(p.omega_dot_body_rad_s2, ref.w_dot_body_rad_s2, rtol=1e-12,
                                   atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(p.nu_true, veh.B_nu_omega @ (lam * omega**2), rtol=1e-14)


# -- motors -------------------------------------------------------------------------------------
@pytest.mark.parametrize("T_act_s", [None, 0.03])
def test_motor_step_reaches_63_percent_at_T_act(T_act_s):
    veh = Vehicle()
    T = veh.T_act_s if T_act_s is None else T_act_s
    p = Plant(veh, initial_position_ned_m=(0, 0, -100), T_act_s=T_act_s)
    u0 = veh.omega_hover_rad_s**2
    ub = [veh.u_bar_hover] * 6
    ub[0] = 0.9
    u1 = veh.u_bar_to_u(ub)[0]
    dt = 1e-4
    ts, us = [0.0], [p.u_true[0]]
    while p.t_s < 2 * T:
        p.step(ub, dt)
        ts.append(p.t_s)
        us.append(p.u_true[0])
    frac = (np.array(us) - u0) / (u1 - u0)
    t63 = np.interp(1.0 - math.exp(-1.0), frac, ts)
    assert abs(t63 - T) < 0.05 * T
    assert abs(t63 - T) < 1e-3 * T  # in fact exact (exponential discretisation)
    np.testing.assert_allclose(us[-1], u1 + (u0 - u1) * math.exp(-ts[-1] / T), rtol=1e-12)
    # the rotor speed seen in `state` is sqrt(u)
    assert p.state.rotor_speed_rad_s[0] == pytest.approx(math.sqrt(us[-1]), rel=1e-15)


def test_command_clipped_to_unit_interval():
    veh = Vehicle()
    a = Plant(veh, initial_position_ned_m=(0, 0, -100))
    b = Plant(veh, initial_position_ned_m=(0, 0, -100))
    a.step([1.7, -3.0, 0.5, 0.5, 0.5, 0.5], 0.1)
    b.step([1.0, 0.0, 0.5, 0.5, 0.5, 0.5], 0.1)
    np.testing.assert_array_equal(a.state.position_ned_m, b.state.position_ned_m)
    np.testing.assert_array_equal(a.u_true, b.u_true)


# -- effectiveness ------------------------------------------------------------------------------
@pytest.mark.parametrize("rotor", [1, 2, 3, 4, 5, 6])
def test_killing_a_rotor_in_hover_gives_the_moment_B_predicts(rotor):
    veh = Vehicle()
    p = Plant(veh, initial_position_ned_m=(0, 0, -50))
    p.step([veh.u_bar_hover] * 6, 0.01)
    np.testing.assert_allclose(p.omega_dot_body_rad_s2, 0.0, atol=1e-10)
    p.set_effectiveness(rotor, 0.0)
    lost = -veh.B_nu_omega[1:, rotor - 1] * veh.omega_hover_rad_s**2  # moment change eq. (14)
    wdot = np.array(p.omega_dot_body_rad_s2)
    np.testing.assert_allclose(wdot, veh.J_inv @ lost, rtol=1e-12, atol=1e-12)
    for axis in range(3):
        if abs(lost[axis]) > 1e-12:
            assert np.sign(wdot[axis]) == np.sign(lost[axis])
        else:
            assert abs(wdot[axis]) < 1e-10
    if rotor == 3:  # rear right: the vehicle rolls right and pitches up, yaws positive
        assert wdot[0] > 0 and wdot[1] > 0 and wdot[2] > 0
    p.step([veh.u_bar_hover] * 6, 0.02)
    w = p.state.omega_body_rad_s
    for axis in range(3):
        if abs(lost[axis]) > 1e-12:
            assert np.sign(w[axis]) == np.sign(lost[axis])
    assert p.effectiveness[rotor - 1] == 0.0 and p.effectiveness.sum() == 5.0


def _min_yaw_hover(veh, dead: int) -> np.ndarray:
    """Squared speeds for T = mg, L = M = 0 with rotor `dead` (1..6) out, minimising |N| (LP)."""
    B = veh.B_nu_omega
    live = [i for i in range(6) if i != dead - 1]
    A = B[:, live]
    res = linprog(
        np.r_[np.zeros(5), 1.0],
        A_ub=np.array([np.r_[A[3], -1.0], np.r_[-A[3], -1.0]]),
        b_ub=[0.0, 0.0],
        A_eq=np.c_[A[:3], np.zeros(3)],
        b_eq=[veh.hover_thrust_N, 0.0, 0.0],
        bounds=[(veh.u_min[0], veh.u_max[0])] * 5 + [(0.0, None)],
        method="highs",
    )
    assert res.success
    u = np.full(6, veh.u_min[0])
    u[live] = res.x[:5]
    return u


def test_one_rotor_dead_settles_into_steady_spin():
    veh = Vehicle()
    u = _min_yaw_hover(veh, 3)
    lam = np.ones(6)
    lam[2] = 0.0
    nu = veh.B_nu_omega @ (lam * u)
    np.testing.assert_allclose(nu[:3], (veh.hover_thrust_N, 0, 0), atol=1e-9)
    # yaw damping: rotor drag sum_i k_D lam_i omega_i l^2 plus fuselage d_rot
    D_yaw = veh.rotor_drag_k_D_N_s_m * veh.arm_length_m**2 * np.sum(lam * np.sqrt(u))
    D_yaw += veh.rot_damping_N_m_s
    r_ss = nu[3] / D_yaw
    assert 2.0 < r_ss < 3.5  # ~148 deg/s with the default vehicle
    p = Plant(
        veh,
        integration_step_s=0.01,
        initial_position_ned_m=(0, 0, -100),
        initial_rotor_speed_rad_s=np.sqrt(u),
    )
    p.set_effectiveness(3, 0.0)
    ub = veh.u_to_u_bar(u)
    wdot0 = p.omega_dot_body_rad_s2[2]
    assert wdot0 == pytest.approx(nu[3] / veh.J[2, 2], rel=1e-12)
    for _ in range(400):
        p.step(ub, 1.0)
    r = p.state.omega_body_rad_s
    assert r[2] == pytest.approx(r_ss, rel=2e-3)
    assert abs(p.omega_dot_body_rad_s2[2]) < 1e-3 * abs(wdot0)
    assert np.linalg.norm(r[:2]) < 1e-6
    # the analytic transient r(t) = r_ss (1 - exp(-D t / J_zz))
    assert r[2] == pytest.approx(r_ss * (1 - math.exp(-D_yaw * 400 / veh.J[2, 2])), rel=1e-5)


def test_effectiveness_validation():
    p = Plant()
    for rotor in (0, 7, 2.0, True, "3"):
        with pytest.raises(ValueError, match="rotor"):
            p.set_effectiveness(rotor, 0.5)
    for value in (-0.1, 1.5, float("nan"), None):
        with pytest.raises(ValueError, match="value"):
            p.set_effectiveness(2, value)
    p.set_effectiveness(6, 0.25)
    e = p.effectiveness
    e[0] = 0.0  # a copy
    np.testing.assert_array_equal(p.effectiveness, [1, 1, 1, 1, 1, 0.25])


def test_step_validation():
    p = Plant()
    with pytest.raises(ValueError, match=r"u_bar\[2\]"):
        p.step([0, 0, float("nan"), 0, 0, 0], 0.003)
    with pytest.raises(ValueError, match="6"):
        p.step([0.5] * 5, 0.003)
    for dt in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="dt_s"):
            p.step([0.5] * 6, dt)
    with pytest.raises(ValueError, match="initial_position_ned_m"):
        Plant(initial_position_ned_m=(0, 0, 0.5))
    with pytest.raises(ValueError, match="integration_step_s"):
        Plant(integration_step_s=0.0)
    with pytest.raises(ValueError, match="turbulence_sigma_m_s"):
        Wind(turbulence_sigma_m_s=-1.0)


# -- aerodynamics -------------------------------------------------------------------------------
def test_rotor_and_fuselage_drag_in_a_headwind():
    veh = Vehicle()
    wind = (-6.0, 0.0, 0.0)  # air moves south: relative air velocity of the vehicle is +6 north
    p = Plant(veh, wind=Wind(mean_ned_m_s=wind), initial_position_ned_m=(0, 0, -20))
    C = veh.rotor_drag_k_D_N_s_m * 6 * veh.omega_hover_rad_s
    expected = -(C + veh.body_drag_coeff_N_s2_m2 * 6.0) * 6.0 / veh.mass_kg
    f = p.specific_force_frd_m_s2
    assert f[0] == pytest.approx(expected, rel=1e-12)
    assert f[1] == pytest.approx(0.0, abs=1e-12)
    # yaw damping from rotor drag in a pure spin, no translation: M_z = -k_D l^2 sum(omega) r
    p = Plant(veh, initial_position_ned_m=(0, 0, -20), initial_omega_body_rad_s=(0, 0, 2.0))
    D = veh.rotor_drag_k_D_N_s_m * veh.arm_length_m**2 * 6 * veh.omega_hover_rad_s
    D += veh.rot_damping_N_m_s
    assert p.omega_dot_body_rad_s2[2] == pytest.approx(-D * 2.0 / veh.J[2, 2], rel=1e-12)


# -- ground -------------------------------------------------------------------------------------
def _drop(height_m: float, overrides: dict, v0=(0.0, 0.0, 0.0)):
    veh = Vehicle.from_overrides(overrides)
    p = Plant(
        veh,
        initial_position_ned_m=(0.0, 0.0, -height_m),
        initial_rotor_speed_rad_s=veh.omega_min_rad_s,
        initial_velocity_ned_m_s=v0,
    )
    zs = []
    for _ in range(1000):
        p.step([0.0] * 6, 0.003)
        zs.append(p.state.position_ned_m[2])
    return p, veh, np.array(zs)


@pytest.mark.parametrize("drag", [False, True])
def test_drop_from_2m_touchdown_crash_and_rest(drag):
    p, veh, zs = _drop(2.0, {} if drag else NO_AERO)
    a = G_M_S2 - 6 * veh.k_T_N_s2 * veh.omega_min_rad_s**2 / veh.mass_kg  # idle thrust
    c = veh.body_drag_coeff_N_s2_m2
    if drag:  # vertical fall: only fuselage drag; m v' = m a - c v^2
        v_exp = math.sqrt(a * veh.mass_kg / c * (1 - math.exp(-2 * c * 2.0 / veh.mass_kg)))
        assert v_exp < math.sqrt(2 * a * 2.0) - 0.05
    else:
        v_exp = math.sqrt(2 * a * 2.0)
    ev = p.events
    assert [e["kind"] for e in ev] == ["touchdown", "crash"]
    assert ev[0]["impact_speed_m_s"] == pytest.approx(v_exp, abs=0.01)
    assert ev[0]["t_s"] == pytest.approx(math.sqrt(2 * 2.0 / a), abs=0.02)
    assert ev[0]["tilt_deg"] == pytest.approx(0.0, abs=1e-9)
    assert p.crashed
    assert np.all(zs <= 0.0)  # never sinks
    i = int(np.argmax(zs == 0.0))
    assert np.all(zs[i:] == 0.0)  # rests exactly on the ground after touchdown
    st = p.state
    np.testing.assert_array_equal(st.velocity_ned_m_s, 0.0)
    assert p.on_ground
    np.testing.assert_allclose(p.specific_force_frd_m_s2, (0, 0, -G_M_S2), atol=1e-12)


def test_soft_landing_is_a_touchdown_only_and_friction_stops_sliding():
    p, veh, zs = _drop(0.2, {}, v0=(2.0, 1.0, 0.0))
    ev = p.events
    assert [e["kind"] for e in ev] == ["touchdown"]
    assert 1.5 < ev[0]["impact_speed_m_s"] < 3.0
    assert not p.crashed
    st = p.state
    np.testing.assert_array_equal(st.velocity_ned_m_s, 0.0)
    x_rest = st.position_ned_m.copy()
    p.step([0.0] * 6, 0.5)
    np.testing.assert_array_equal(p.state.position_ned_m, x_rest)
    assert np.linalg.norm(p.state.omega_body_rad_s) < 1e-6


def test_start_on_ground_take_off_and_land():
    veh = Vehicle()
    p = Plant(veh)  # z = 0: on the ground, idle rotors
    assert p.on_ground
    np.testing.assert_allclose(p.state.rotor_speed_rad_s, veh.omega_min_rad_s)
    p.step([0.0] * 6, 1.0)
    np.testing.assert_array_equal(p.state.position_ned_m, 0.0)
    np.testing.assert_allclose(p.specific_force_frd_m_s2, (0, 0, -G_M_S2), atol=1e-12)
    p.step([0.7] * 6, 1.0)  # thrust > weight: lifts off
    assert not p.on_ground and p.state.position_ned_m[2] < -0.5
    p.step([veh.u_bar_hover - 0.05] * 6, 10.0)  # gentle descent
    kinds = [e["kind"] for e in p.events]
    assert kinds[0] == "touchdown" and p.on_ground


def test_flip_past_90_deg_is_a_crash():
    p = Plant(initial_position_ned_m=(0, 0, -100))
    for _ in range(300):
        p.step([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], 0.003)  # left rotors full: rolls right
    ev = p.events
    assert p.crashed
    assert ev[0]["kind"] == "crash" and ev[0]["impact_speed_m_s"] is None
    assert 90.0 < ev[0]["tilt_deg"] < 95.0
    assert ev[0]["t_s"] < 0.9
    assert p.state.position_ned_m[2] < -50  # in the air


# -- wind ---------------------------------------------------------------------------------------
def _turbulent_run(seed: int, plant_seed: int = 0):
    p = Plant(
        seed=plant_seed,
        wind=Wind(mean_ned_m_s=(3.0, 1.0, 0.0), turbulence_sigma_m_s=1.5, seed=seed),
        initial_position_ned_m=(0, 0, -30),
    )
    ub = [p.vehicle.u_bar_hover] * 6
    for _ in range(300):
        p.step(ub, 0.003)
    return p.state


def test_turbulent_flight_is_reproducible_by_seed():
    a, b, c = _turbulent_run(1), _turbulent_run(1), _turbulent_run(2)
    for f in ("position_ned_m", "velocity_ned_m_s", "quaternion_wxyz", "omega_body_rad_s"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.velocity_ned_m_s, c.velocity_ned_m_s)
    # a dict wind takes the plant's seed
    kw = {"mean_ned_m_s": (3.0, 1.0, 0.0), "turbulence_sigma_m_s": 1.5}
    p1, p2 = Plant(seed=5, wind=kw), Plant(seed=5, wind=kw)
    p3 = Plant(seed=6, wind=kw)
    for p in (p1, p2, p3):
        p.step([0.3] * 6, 0.3)
    np.testing.assert_array_equal(p1.wind_ned_m_s, p2.wind_ned_m_s)
    assert not np.array_equal(p1.wind_ned_m_s, p3.wind_ned_m_s)


def _wind_series(w: Wind, n: int, dt: float, V: float, h: float) -> np.ndarray:
    return np.array([w.step(dt, V, h) for _ in range(n)])


def _autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_dryden_isotropic_std_and_correlation():
    sigma, L, V, dt = 1.2, 5.0, 10.0, 0.05  # tau = L / V = 0.5 s
    w = Wind(mean_ned_m_s=(0, 0, 0), turbulence_sigma_m_s=sigma, length_scale_m=L, seed=11)
    x = _wind_series(w, 100_000, dt, V, 50.0)
    std = x.std(axis=0)
    np.testing.assert_allclose(std, sigma, rtol=0.15)
    np.testing.assert_allclose(std, sigma, rtol=0.05)  # in fact much closer
    lag = int(round(L / V / dt))  # xi = L
    assert _autocorr(x[:, 0], lag) == pytest.approx(math.exp(-1), abs=0.04)  # e^-xi/L
    for k in (1, 2):  # Dryden lateral / vertical: e^-xi/L (1 - xi / 2L)
        assert _autocorr(x[:, k], lag) == pytest.approx(0.5 * math.exp(-1), abs=0.04)


def test_dryden_low_altitude_form():
    sigma_w, h_m = 0.8, 50.0
    w = Wind(mean_ned_m_s=(0.0, 4.0, 0.0), turbulence_sigma_m_s=sigma_w, seed=4)
    x = _wind_series(w, 100_000, 0.1, 100.0, h_m) - (0.0, 4.0, 0.0)
    h_ft = h_m / 0.3048
    sigma_uv = sigma_w / (0.177 + 0.000823 * h_ft) ** 0.4
    np.testing.assert_allclose(x.std(axis=0), (sigma_uv, sigma_uv, sigma_w), rtol=0.15)
    assert abs(x.mean(axis=0)).max() < 0.2 * sigma_uv


def test_wind_noise_is_the_generator_stream_across_blocks():
    """The noise buffer the kernel reads is the seed's stream of normals in order, whatever the
    top-ups (one block, several blocks, an unread tail carried over)."""
    w = Wind(mean_ned_m_s=(2.0, 0.0, 0.0), turbulence_sigma_m_s=1.0, seed=5)
    stream = np.random.default_rng(5).standard_normal(5 + 5 * 4096 * 4)[5:]  # after x_0
    np.testing.assert_array_equal(w.reserve(12), stream[: 5 * 4096])
    for _ in range(4000):
        w.step(0.001, 3.0, 20.0)
    N = w.reserve(5 * 5000)  # the 480 unread normals, then two new blocks
    assert len(N) == 480 + 2 * 5 * 4096
    np.testing.assert_array_equal(N, stream[20000 : 20000 + len(N)])
    assert w.reserve(5) is N


def test_zero_turbulence_is_the_mean_wind():
    w = Wind(mean_ned_m_s=(1.0, -2.0, 0.5))
    assert w.step(0.01, 3.0, 10.0) == (1.0, -2.0, 0.5)
    p = Plant(wind=w, initial_position_ned_m=(0, 0, -5))
    p.step([0.5] * 6, 0.01)
    np.testing.assert_array_equal(p.wind_ned_m_s, (1.0, -2.0, 0.5))


# -- fast paths: same numbers as before the performance work ------------------------------------
def _reference_rk4(deriv, s, h, p0, pm, p1, d0, dm, d1, wind, contact):
    """RK4 of the pre-optimisation plant: four `deriv` calls, as list arithmetic."""
    x, v = s[0:3], s[3:6]
    k1 = deriv(s[3:], p0, d0, wind, contact)
    y2 = [a + 0.5 * h * b for a, b in zip(s[3:], k1, strict=True)]
    k2 = deriv(y2, pm, dm, wind, contact)
    y3 = [a + 0.5 * h * b for a, b in zip(s[3:], k2, strict=True)]
    k3 = deriv(y3, pm, dm, wind, contact)
    y4 = [a + h * b for a, b in zip(s[3:], k3, strict=True)]
    k4 = deriv(y4, p1, d1, wind, contact)
    h6 = h / 6.0
    vels = [v, y2[0:3], y3[0:3], y4[0:3]]
    pos = [
        x[i] + h6 * (vels[0][i] + 2.0 * (vels[1][i] + vels[2][i]) + vels[3][i]) for i in range(3)
    ]
    rates = [s[3 + i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) for i in range(10)]
    return pos + rates


@pytest.mark.parametrize("full_inertia", [False, True])
def test_rk4_core_equals_the_list_rk4_of_four_derivative_calls(full_inertia):
    from sitl.plant import _deriv_core, _rigid_constants, _rk4_core

    veh = Vehicle()
    if full_inertia:
        J = [[0.035, 0.001, -0.002], [0.001, 0.046, 0.003], [-0.002, 0.003, 0.098]]
        veh = Vehicle.from_overrides({"inertia_kg_m2": J})
    K = _rigid_constants(veh)

    def deriv(y, nu, drag, wind, contact):
        return _deriv_core(tuple(y), nu, drag, [], -1, wind, contact, K)

    rng = np.random.default_rng(5)
    for _ in range(300):
        s = rng.uniform(-5.0, 5.0, 13)
        s[6:10] /= np.linalg.norm(s[6:10])
        s = tuple(s.tolist())
        p = [tuple(rng.uniform(-20.0, 20.0, 4).tolist()) for _ in range(3)]
        d = [tuple(rng.uniform(0.0, 0.1, 4).tolist()) for _ in range(3)]
        wind = tuple(rng.uniform(-3.0, 3.0, 3).tolist())
        contact = bool(rng.random() < 0.3)
        args = (s, 1e-3, *p, *d, wind, contact)
        # exact: same operations in the same order
        got = _rk4_core(s, 1e-3, *p, *d, [], -1, -1, -1, wind, contact, K)
        assert list(got) == _reference_rk4(deriv, *args)


def test_trajectories_equal_the_stored_pre_optimisation_ones():
    """tests/data/plant_reference_d15c4ec.npz was written by tests/data/make_plant_reference.py
    with the plant of commit d15c4ec (before the speed-up): wind + turbulence, a full inertia
    matrix, ground contact, faults, repeated commands, list and array commands, uneven dt."""
    import importlib.util
    from pathlib import Path

    here = Path(__file__).parent / "data"
    spec = importlib.util.spec_from_file_location("make_ref", here / "make_plant_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ref = np.load(here / "plant_reference_d15c4ec.npz")
    new = mod.runs()
    assert sorted(new) == sorted(ref.files)
    for key in ref.files:
        np.testing.assert_array_equal(new[key], ref[key], err_msg=key)  # bit-identical


def test_state_tuple_and_trace_tuple_match_the_array_properties():
    p = Plant(wind={"mean_ned_m_s": (2.0, 1.0, 0.0), "turbulence_sigma_m_s": 0.5},
              initial_position_ned_m=(0.0, 0.0, -5.0))  # fmt: skip
    p.set_effectiveness(4, 0.4)
    p.step(np.full(6, 0.6), 0.003)
    st = p.state
    expected = np.concatenate(
        [st.position_ned_m, st.velocity_ned_m_s, st.quaternion_wxyz, st.omega_body_rad_s]
    )
    assert p.state_tuple() == tuple(expected.tolist())
    full = np.concatenate(
        [expected, p.effectiveness, st.rotor_speed_rad_s, p.nu_true, p.wind_ned_m_s]
    )
    assert p.trace_tuple() == tuple(full.tolist())
    assert all(type(x) is float for x in p.trace_tuple())
