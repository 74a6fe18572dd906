"""The position and attitude kernels against the numpy references of tests/loop_reference.py,
one test per equation, on both paths (compiled and plain Python).

Each step starts the reference from the loop's own state before the step (public attributes),
so errors do not accumulate: kernel and reference differ by rounding only (other summation
orders, matrix products, exp(phi^x) instead of the quaternion product). Tolerance: 1e-9
relative plus 1e-9 absolute (quantities of order 1e-3..1e3 in SI units); a wrong sign, gain or
term shows up at 1e-4 or more. The trajectories reach the position loop's tilt, thrust and
integrator limits, the attitude loop's rate and thrust limits, |a_c| ~ 0 and a fast spin.
"""

from __future__ import annotations

import math

import loop_reference as ref
import numpy as np
import pytest

from hexftc.control.attitude import AttitudeConfig, AttitudeLoop
from hexftc.control.position import PositionConfig, PositionLoop
from hexftc.model import jit
from hexftc.model.rotation import quat_from_rotvec, quat_multiply, quat_normalize, quat_to_rot
from hexftc.model.vehicle import Vehicle

TOL = {"rtol": 1e-9, "atol": 1e-9}
PATHS = ["pure"] + (["compiled"] if jit.AVAILABLE else [])
V = Vehicle()


def _set_path(monkeypatch, path: str) -> None:
    monkeypatch.setattr(jit, "ENABLED", path == "compiled")


# -- position --------------------------------------------------------------------------------
POS_CFG = PositionConfig(max_specific_thrust_m_s2=20.0, K_i=(0.05, 0.2, 0.1))
POS_COMMANDS = [(0.0, 0.0, -10.0), (2.0, -1.0, -12.0), (200.0, 50.0, -10.0), (0.0, 0.0, 100.0),
                (0.0, 0.0, -300.0), (-30.0, 80.0, -60.0)]  # fmt: skip


def _position_records(path: str, n: int = 3000) -> list:
    """(state before, inputs, a_c, state after) per step of a closed loop with disturbances."""
    loop = PositionLoop(POS_CFG)
    assert (loop._kernel is not None) is (path == "compiled")
    x, v = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    loop.reset(tuple(x))
    rng = np.random.default_rng(2)
    out = []
    for k in range(n):
        x_c = POS_COMMANDS[(k // 400) % len(POS_COMMANDS)]
        dt = 0.003 if k % 5 else 0.0031
        before = {"x_d": loop.x_d, "v_d": loop.v_d, "e_xi": loop.e_xi}
        xt, vt = tuple(float(c) for c in x), tuple(float(c) for c in v)
        a_c = loop.step(x_c, xt, vt, dt)
        after = {"x_d": loop.x_d, "v_d": loop.v_d, "vdot_d": loop.vdot_d, "e_xi": loop.e_xi,
                 "limited": loop.limited}  # fmt: skip
        out.append((before, (x_c, xt, vt, dt), a_c, after))
        v = v + (np.array(a_c) + ref.G_NED + rng.normal(0.0, 0.3, 3)) * dt
        x = x + v * dt
    return out


@pytest.fixture(scope="module", params=PATHS)
def pos_run(request):
    mp = pytest.MonkeyPatch()
    _set_path(mp, request.param)
    try:
        recs = _position_records(request.param)
    finally:
        mp.undo()
    refs = [ref.position_step(b, *inp, POS_CFG) for b, inp, _, _ in recs]
    return recs, refs


def test_position_run_reaches_the_limits(pos_run):
    recs, _ = pos_run
    lim = [after["limited"] for *_, after in recs]
    tilt = [math.hypot(a[0], a[1]) > 0.99 * math.tan(math.radians(35.0)) * -a[2]
            for _, _, a, _ in recs]  # fmt: skip
    bound = [abs(after["e_xi"][1]) >= 1.5 / 0.2 - 1e-12 for *_, after in recs]
    assert sum(lim) > 500 and sum(tilt) > 100 and sum(bound) > 10
    assert len(lim) - sum(lim) > 500


def _pos_check(pos_run, key) -> None:
    recs, refs = pos_run
    if key == "a_c":
        got, want = [r[2] for r in recs], [w[0] for w in refs]
    else:
        got, want = [r[3][key] for r in recs], [w[1][key] for w in refs]
    np.testing.assert_allclose(np.array(got, float), np.array(want, float), **TOL, err_msg=key)


def test_eq6_reference_model(pos_run):
    for key in ("vdot_d", "v_d", "x_d"):
        _pos_check(pos_run, key)


def test_eq7_control_law_and_limits(pos_run):
    _pos_check(pos_run, "a_c")
    _pos_check(pos_run, "limited")


def test_eq7_conditional_integration(pos_run):
    _pos_check(pos_run, "e_xi")


# -- attitude --------------------------------------------------------------------------------
ATT_CFGS = {
    "default": AttitudeConfig(),
    "literal": AttitudeConfig(
        literal_ref_sign=True, literal_td_in_u2=True, literal_newton_units=True, spin_lag_T_s=0.0
    ),  # fmt: skip
    "tight": AttitudeConfig(max_rate_cmd_rad_s=1.0, tau_max_m_s2=11.0, tau_min_m_s2=5.0),
}
ATT_STATE = ("omega_r", "tau_d", "tau_u", "z_d")


def _attitude_inputs(n: int, seed: int):
    """A body turning on its own (not closed loop) under commands that sweep hover, large
    tilted and zero thrust vectors, upside down, fast yaw rates and a varying dt."""
    rng = np.random.default_rng(seed)
    q = quat_from_rotvec(tuple(rng.normal(0.0, 0.4, 3)))
    w = rng.normal(0.0, 0.5, 3)
    for k in range(n):
        phase = (k // 300) % 5
        a_c = [
            (0.5 * math.sin(0.01 * k), -0.3, -9.80665 + 0.5 * math.cos(0.02 * k)),
            tuple(float(c) for c in rng.normal(0.0, 15.0, 3)),
            (0.0, 0.0, 0.0) if k % 2 else (1e-8, 0.0, -1e-8),
            (0.2, 0.1, 9.0),
            (3.0, -2.0, -12.0),
        ][phase]
        wz = (0.0, 4.0, -6.0, 0.5)[k % 4] if phase else 0.0
        dt = 0.003 if k % 7 else 0.0025
        yield a_c, quat_to_rot(tuple(float(c) for c in q)), tuple(float(c) for c in w), wz, dt
        w = 0.98 * w + rng.normal(0.0, 0.3, 3) + (0.0, 0.0, 0.1 * (phase - 2))
        q = quat_normalize(quat_multiply(q, quat_from_rotvec(tuple(w * dt))))


def _attitude_records(path: str, cfg, n: int = 1500) -> list:
    loop = AttitudeLoop(V.J, cfg, mass_kg=V.mass_kg)
    assert (loop._kernel is not None) is (path == "compiled")
    out = []
    for k, inp in enumerate(_attitude_inputs(n, seed=5)):
        if k == 0:
            loop.reset(inp[1], 9.80665)
        before = {"R_IR": ref.rot_of_quat(loop.q_r), **{a: getattr(loop, a) for a in ATT_STATE}}
        tau, M_d = loop.step(*inp)
        got = {"tau": tau, "M_d": M_d, "z_d": loop.z_d, "e_a": loop.e_a, "omega_d": loop.omega_d,
               "omega_dot_d": loop.omega_dot_d, "tau_dot_d": loop.tau_dot_d}  # fmt: skip
        after = {"R_IR": ref.rot_of_quat(loop.q_r), **{a: getattr(loop, a) for a in ATT_STATE}}
        want, want_after = ref.attitude_step(before, *inp, cfg, V.J, V.mass_kg)
        out.append((got, after, want, want_after))
    return out


@pytest.fixture(scope="module", params=[(p, c) for p in PATHS for c in ATT_CFGS], ids=str)
def att_run(request):
    path, name = request.param
    mp = pytest.MonkeyPatch()
    _set_path(mp, path)
    try:
        return name, _attitude_records(path, ATT_CFGS[name])
    finally:
        mp.undo()


def _check(recs, keys, state: bool = False) -> None:
    i, j = (1, 3) if state else (0, 2)
    for key in keys:
        got = np.array([r[i][key] for r in recs], float)
        want = np.array([r[j][key] for r in recs], float)
        np.testing.assert_allclose(got, want, **TOL, err_msg=key)


def test_attitude_run_reaches_the_limits(att_run):
    name, recs = att_run
    cfg = ATT_CFGS[name]
    rate = sum(abs(got["omega_d"][0]) == cfg.max_rate_cmd_rad_s for got, *_ in recs)
    t_min = sum(after["tau_u"] == cfg.tau_min_m_s2 for _, after, *_ in recs)
    t_max = sum(after["tau_u"] == cfg.tau_max_m_s2 for _, after, *_ in recs)
    assert rate > 20 and t_min > 5, (rate, t_min)
    assert t_max > 5 or name == "literal", t_max  # the literal loop never saturates upwards


def test_eq9_thrust_filter(att_run):
    _check(att_run[1], ["tau_dot_d"])
    _check(att_run[1], ["tau_d"], state=True)


def test_eq10_reference_model(att_run):
    _check(att_run[1], ["z_d"])
    _check(att_run[1], ["R_IR", "omega_r"], state=True)


def test_eq11_12_thrust_vector_error_and_rate_command(att_run):
    _check(att_run[1], ["e_a", "omega_d"])


def test_eq12_rate_command_derivative(att_run):
    _check(att_run[1], ["omega_dot_d"])


def test_eq12_moment_and_thrust(att_run):
    _check(att_run[1], ["M_d", "tau"])
    _check(att_run[1], ["tau_u"], state=True)


def test_reference_T_u_is_the_thrust_vector_derivative():
    # The oracle of the reference itself: a = -tau R e3 differentiated numerically along
    # R_dot = R omega^x, tau_dot, equals R T_u(tau) (omega_x, omega_y, tau_dot).
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = ref.expm_so3(rng.normal(0.0, 1.0, 3))
        omega, tau, tau_dot = rng.normal(0.0, 1.0, 3), rng.uniform(2.0, 20.0), rng.normal()
        h = 1e-6

        def a(t, R=R, omega=omega, tau=tau, tau_dot=tau_dot):
            return -(tau + tau_dot * t) * (R @ ref.expm_so3(omega * t) @ ref.E3)

        fd = (a(h) - a(-h)) / (2 * h)
        np.testing.assert_allclose(R @ ref.T_u(tau) @ [omega[0], omega[1], tau_dot], fd,
                                   rtol=1e-7, atol=1e-7)  # fmt: skip
