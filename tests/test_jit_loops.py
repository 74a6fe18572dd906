"""The attitude and position kernels compiled (numba) against the same source run by CPython.

Each test builds the same loop twice, once with `model.jit.ENABLED` False (the kernel as plain
Python on a list buffer) and once True (compiled, numpy buffer), feeds both the same realistic
input sequence (thousands of steps) and compares every output and state after every step, bit
for bit (the tilt limit of the position loop uses sqrt(a0^2 + a1^2), not math.hypot, whose
CPython and numba versions differ in the last bit).
"""

from __future__ import annotations

import math

import helpers
import numpy as np
import pytest

pytest.importorskip("numba")

from attitude_harness import fly_attitude  # noqa: E402

from hexftc.control.attitude import AttitudeConfig, AttitudeLoop  # noqa: E402
from hexftc.control.position import PositionConfig, PositionLoop  # noqa: E402
from hexftc.model import jit  # noqa: E402
from hexftc.model.rotation import (  # noqa: E402
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_rot,
)
from hexftc.model.vehicle import Vehicle  # noqa: E402

if not jit.AVAILABLE:  # HEXFTC_JIT=0: nothing compiled to compare
    pytest.skip("compiled path disabled (HEXFTC_JIT=0)", allow_module_level=True)

ATT_STATE = ("q_r", "omega_r", "tau_d", "tau_dot_d", "tau_u", "z_d", "e_a", "omega_d",
             "omega_dot_d", "M_d")  # fmt: skip
POS_STATE = ("x_d", "v_d", "vdot_d", "e_xi", "limited")

ATT_CONFIGS = {
    "default": AttitudeConfig(),
    "literal_ref_sign": AttitudeConfig(literal_ref_sign=True),
    "literal_td_in_u2": AttitudeConfig(literal_td_in_u2=True),
    "literal_newton_units": AttitudeConfig(literal_newton_units=True),
    "no_spin_lag": AttitudeConfig(spin_lag_T_s=0.0),
    "tight_limits": AttitudeConfig(max_rate_cmd_rad_s=1.0, tau_max_m_s2=11.0, tau_min_m_s2=5.0),
}


def _build(monkeypatch, enabled: bool, factory):
    monkeypatch.setattr(jit, "ENABLED", enabled)
    obj = factory()
    assert (obj._kernel is not None) is enabled  # really two different paths
    return obj


def _same(a, b) -> bool:
    """Bit-identical value and the same container / element types (tuples of floats, ...)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _attitude_inputs(n: int, seed: int):
    """A rotating rigid body with commands that sweep small, hover, large (saturating) and
    zero thrust vectors, fast yaw rates (spin-lag compensation) and a varying dt."""
    rng = np.random.default_rng(seed)
    q = quat_from_rotvec(tuple(rng.normal(0.0, 0.4, 3)))
    w = rng.normal(0.0, 0.5, 3)
    out = []
    for k in range(n):
        phase = (k // 400) % 5
        if phase == 0:  # near hover
            a_c = (0.5 * math.sin(0.01 * k), -0.3, -9.80665 + 0.5 * math.cos(0.02 * k))
        elif phase == 1:  # large tilted command: rate and thrust limits
            a_c = tuple(float(c) for c in rng.normal(0.0, 15.0, 3))
        elif phase == 2:  # |a_c| ~ 0: z_c held at the last z_d
            a_c = (0.0, 0.0, 0.0) if k % 2 else (1e-8, 0.0, -1e-8)
        elif phase == 3:  # upside-down command
            a_c = (0.2, 0.1, 9.0)
        else:
            a_c = (3.0, -2.0, -12.0)
        wz = (0.0, 4.0, -6.0, 0.5)[k % 4] if phase != 0 else 0.0
        dt = 0.003 if k % 7 else 0.0025
        R = quat_to_rot(tuple(float(c) for c in q))  # Python floats, as in the controller
        out.append((a_c, R, tuple(float(x) for x in w), wz, dt))
        # a body that turns on its own (not closed loop): bounded random rate, with spin
        w = 0.98 * w + rng.normal(0.0, 0.3, 3) + (0.0, 0.0, 0.1 * (phase - 2))
        q = quat_normalize(quat_multiply(q, quat_from_rotvec(tuple(w * dt))))
    return out


@pytest.mark.parametrize("name", list(ATT_CONFIGS))
def test_attitude_kernel_equals_pure_step_by_step(monkeypatch, name):
    cfg = ATT_CONFIGS[name]
    v = Vehicle()
    make = lambda: AttitudeLoop(v.J, cfg, mass_kg=v.mass_kg)
    pure, comp = _build(monkeypatch, False, make), _build(monkeypatch, True, make)
    for k, (a_c, R, w, wz, dt) in enumerate(_attitude_inputs(3000, seed=len(name))):
        out_p = pure.step(a_c, R, w, wz, dt)
        out_c = comp.step(a_c, R, w, wz, dt)
        assert _same(out_p, out_c), (k, out_p, out_c)
        for attr in ATT_STATE:
            assert _same(getattr(pure, attr), getattr(comp, attr)), (k, attr)


def test_attitude_inputs_cover_the_branches(monkeypatch):
    """The sequence above reaches the rate limit, both thrust bounds and |a_c| ~ 0."""
    cfg = AttitudeConfig()
    v = Vehicle()
    loop = _build(monkeypatch, True, lambda: AttitudeLoop(v.J, cfg, mass_kg=v.mass_kg))
    hit = {"rate": False, "tau_min": False, "tau_max": False, "zero": False, "spin": False}
    for a_c, R, w, wz, dt in _attitude_inputs(3000, seed=7):
        loop.step(a_c, R, w, wz, dt)
        hit["rate"] |= abs(loop.omega_d[0]) == cfg.max_rate_cmd_rad_s
        hit["tau_min"] |= loop.tau_u == cfg.tau_min_m_s2
        hit["tau_max"] |= loop.tau_u == cfg.tau_max_m_s2
        hit["zero"] |= a_c == (0.0, 0.0, 0.0)
        hit["spin"] |= abs(w[2]) > 2.0
    assert all(hit.values()), hit


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, kwargs",
    [
        ("default", {"tilt0_deg": 20.0, "T_s": 5.0}),
        ("literal_ref_sign", {"tilt0_deg": 5.0, "T_s": 5.0}),
        ("literal_td_in_u2", {"T_s": 5.0}),
        ("literal_newton_units", {"T_s": 6.0}),
        ("no_spin_lag", {"tilt0_deg": 5.0, "T_s": 8.0, "yaw_rate_rad_s": 4.0}),
        ("default", {"tilt0_deg": 5.0, "T_s": 8.0, "yaw_rate_rad_s": 4.0}),
    ],
)
def test_attitude_closed_loop_trajectories_identical(monkeypatch, name, kwargs):
    # The errata and spin-lag flights of tests/test_attitude.py, closed loop with motor lag.
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = fly_attitude(ATT_CONFIGS[name], **kwargs)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = fly_attitude(ATT_CONFIGS[name], **kwargs)
    assert pure.shape == comp.shape and pure.shape[1] > 1000
    assert np.array_equal(pure, comp)


def _position_run(monkeypatch, cfg, commands, closed_loop: bool):
    make = lambda: PositionLoop(cfg)
    pure, comp = _build(monkeypatch, False, make), _build(monkeypatch, True, make)
    x, v = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    pure.reset((0.0, 0.0, -10.0))
    comp.reset((0.0, 0.0, -10.0))
    rng = np.random.default_rng(3)
    n_limited = n_tilt = 0
    for k, x_c in enumerate(commands):
        dt = 0.003 if k % 5 else 0.0031
        xt, vt = tuple(float(c) for c in x), tuple(float(c) for c in v)
        a_p = pure.step(x_c, xt, vt, dt)
        a_c = comp.step(x_c, xt, vt, dt)
        assert type(a_c) is tuple and all(type(c) is float for c in a_c)
        assert _same(a_p, a_c), (k, a_p, a_c)
        for attr in POS_STATE:
            assert _same(getattr(pure, attr), getattr(comp, attr)), (k, attr)
        n_limited += pure.limited
        n_tilt += math.hypot(a_p[0], a_p[1]) > 0.99 * math.tan(math.radians(35.0)) * -a_p[2]
        if closed_loop:  # perfect thrust vector plus a disturbance: x'' = a_c + g + d
            acc = np.array(a_p) + (0.0, 0.0, 9.80665) + rng.normal(0.0, 0.3, 3)
            v = v + acc * dt
            x = x + v * dt
        else:
            x = x + rng.normal(0.0, 0.05, 3)
            v = 0.9 * v + rng.normal(0.0, 0.2, 3)
    # the state attributes are fresh lists of floats (views of the kernel's buffer)
    for a in ("x_d", "v_d", "vdot_d", "e_xi"):
        got = getattr(comp, a)
        assert type(got) is list and all(type(c) is float for c in got)
        assert got is not getattr(comp, a)
    return n_limited, n_tilt


def _commands(n):
    out = []
    for k in range(n):
        seg = (k // 500) % 6
        out.append(
            [
                (0.0, 0.0, -10.0),
                (2.0, -1.0, -12.0),
                (200.0, 50.0, -10.0),  # far away: tilt limit and held integrator
                (0.0, 0.0, 100.0),  # far below: minimum thrust
                (0.0, 0.0, -300.0),  # far above: maximum thrust
                (-30.0, 80.0, -60.0),
            ][seg]
        )
    return out


@pytest.mark.parametrize("closed_loop", [True, False])
def test_position_kernel_equals_pure(monkeypatch, closed_loop):
    n_limited, n_tilt = _position_run(
        monkeypatch, PositionConfig(max_specific_thrust_m_s2=20.0), _commands(4000), closed_loop
    )
    assert n_limited > 500 and n_tilt > 100  # saturation really exercised


def test_position_kernel_other_gains(monkeypatch):
    cfg = PositionConfig(
        K_x=(1.0, 0.7, 2.0), K_v=(2.0, 1.0, 3.0), K_i=(0.0, 0.2, 0.5), ref_zeta=(0.7, 1.2, 1.0),
        integral_limit_m_s2=(0.5, 1.0, 0.2), max_tilt_deg=20.0, max_specific_thrust_m_s2=14.0,
    )  # fmt: skip
    _position_run(monkeypatch, cfg, _commands(3000), closed_loop=True)


def test_position_reset_with_int_start(monkeypatch):
    # reset() keeps the caller's numbers (ints here): the kernel must give the same values.
    make = lambda: PositionLoop(PositionConfig())
    pure, comp = _build(monkeypatch, False, make), _build(monkeypatch, True, make)
    for loop in (pure, comp):
        loop.reset((0, 0, -10))
    for _ in range(200):
        args = ((1, 2, -11), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.003)
        assert _same(pure.step(*args), comp.step(*args))
    assert _same(pure.x_d, comp.x_d) and _same(pure.e_xi, comp.e_xi)


@pytest.mark.pair
def test_warm_up_leaves_the_state_and_loads_what_the_controller_calls(tmp_path):
    # In a fresh process: each component's warm_up() loads (or compiles) its kernel with the
    # argument types of the real calls, so flying the controller afterwards adds no signature
    # (a missing one would compile, seconds, inside the first 3 ms step); the state is unchanged.
    code = """
import json, sys
from hexftc import sim
from hexftc.control import attitude, position
from hexftc.control.allocation import wls
from hexftc.control.controller import build_controller
from hexftc.scenario import load_scenario
scn = load_scenario("sitl/scenarios/paper.toml")
ctrl = build_controller(scn)
parts = (ctrl.position, ctrl.attitude, ctrl.allocator)
state = [list(p._b) for p in parts]
for p in parts:
    p.warm_up()
assert [list(p._b) for p in parts] == state
kernels = (position._STEP_COMPILED, attitude._STEP_COMPILED, wls._ALLOCATE_COMPILED)
"""
    before, after = helpers.kernel_signatures_around_a_flight(code)
    assert all(len(b) == 1 for b in before), before
    assert after == before
