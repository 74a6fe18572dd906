"""Attitude loop eqs. (9)-(12) and the errata items 1-3: each literal version fails, ours flies."""

from __future__ import annotations

import math

import numpy as np
import pytest
from attitude_harness import fly_attitude

from hexftc.control.attitude import AttitudeConfig, AttitudeLoop
from hexftc.control.position import PositionConfig, PositionLoop
from hexftc.model.rotation import quat_from_rotvec, quat_multiply, quat_normalize, quat_to_rot
from hexftc.model.vehicle import Vehicle


def _late(t, x, last_s=2.0):
    return x[t > t[-1] - last_s]


def test_ours_levels_from_20deg_with_motor_lag():
    t, tilt, tau, wn = fly_attitude(AttitudeConfig(), tilt0_deg=20.0, T_s=5.0)
    assert np.max(_late(t, tilt)) < 0.05
    assert np.max(_late(t, wn)) < 0.01
    assert abs(tau[-1] - 9.80665) < 0.01


def test_errata1_literal_reference_sign_is_unstable():
    # With K_p R_RI (z_c x z_d) the reference z_d runs away from z_c: the vehicle turns over.
    t, tilt, _, _ = fly_attitude(AttitudeConfig(literal_ref_sign=True), tilt0_deg=5.0, T_s=5.0)
    assert np.max(_late(t, tilt)) > 90.0
    t, tilt, _, _ = fly_attitude(AttitudeConfig(), tilt0_deg=5.0, T_s=5.0)
    assert np.max(_late(t, tilt)) < 0.05


def test_errata2_td_instead_of_its_derivative_gives_wrong_thrust():
    # u_2z integrates to the allocated thrust; with t_d in place of t_d_dot it settles away
    # from the demanded hover thrust.
    t, _, tau, _ = fly_attitude(AttitudeConfig(literal_td_in_u2=True), T_s=5.0)
    assert abs(tau[-1] - 9.80665) > 1.0
    t, _, tau, _ = fly_attitude(AttitudeConfig(), T_s=5.0)
    assert abs(tau[-1] - 9.80665) < 0.01


def test_errata3_newton_units_lose_damping_with_motor_lag():
    # In newtons the coupling stiffness is T^2 ~ 216 1/s^2: with the 0.08 s motor lag the loop
    # oscillates instead of levelling; in specific thrust it levels.
    t, tilt, _, wn = fly_attitude(AttitudeConfig(literal_newton_units=True), T_s=6.0)
    assert np.max(_late(t, tilt)) > 1.0
    t, tilt, _, _ = fly_attitude(AttitudeConfig(), T_s=6.0)
    assert np.max(_late(t, tilt)) < 0.05


def test_reference_model_converges_to_command_almost_globally():
    loop = AttitudeLoop(Vehicle().J, AttitudeConfig())
    R = quat_to_rot(quat_from_rotvec((math.radians(150.0), 0.2, 0.0)))
    a_c = (0.0, 0.0, -9.80665)
    loop.reset(R, 9.80665)
    for _ in range(2000):
        loop.step(a_c, R, (0.0, 0.0, 0.0), 0.0, 0.003)
    assert np.allclose(loop.z_d, (0.0, 0.0, 1.0), atol=1e-3)


def test_omega_dot_d_matches_finite_difference_of_omega_d():
    # The analytic derivative of omega_d in eq. (12) against a numerical one along a transient in
    # which the body really rotates with omega (rigid body, no motor lag, small step).
    v = Vehicle()
    loop = AttitudeLoop(v.J, AttitudeConfig(), mass_kg=v.mass_kg)
    q = quat_from_rotvec((0.3, -0.2, 0.1))
    w = np.array([0.2, -0.1, 0.05])
    a_c = (1.0, -0.5, -9.5)
    dt = 2e-4
    wd, wdd = [], []
    for _ in range(2000):
        R = quat_to_rot(q)
        _, M_d = loop.step(a_c, R, tuple(w), 0.0, dt)
        wd.append(loop.omega_d[:2])
        wdd.append(loop.omega_dot_d[:2])
        w = w + v.J_inv @ (np.asarray(M_d) - np.cross(w, v.J @ w)) * dt
        q = quat_normalize(quat_multiply(q, quat_from_rotvec(tuple(w * dt))))
    wd, wdd = np.array(wd), np.array(wdd)
    fd = np.gradient(wd, dt, axis=0)
    sl = slice(20, -20)
    assert np.max(np.abs(wdd[sl])) > 0.5  # a real transient
    assert np.max(np.abs(fd[sl] - wdd[sl])) < 0.02 * np.max(np.abs(wdd[sl]))


def test_position_loop_hover_output_and_limits():
    pl = PositionLoop(PositionConfig(max_specific_thrust_m_s2=20.0))
    pl.reset((0.0, 0.0, -10.0))
    a = pl.step((0.0, 0.0, -10.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.003)
    assert np.allclose(a, (0.0, 0.0, -9.80665))
    # Far away horizontally: the tilt of a_c stays within max_tilt and the integrator is held.
    pl.reset((0.0, 0.0, -10.0))
    for _ in range(1000):
        a = pl.step((100.0, 0.0, -10.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), 0.003)
    tilt = math.degrees(math.atan2(math.hypot(a[0], a[1]), -a[2]))
    assert tilt <= 35.0 + 1e-9
    assert a[0] > 0  # towards the command (north)


def test_position_error_dynamics_are_those_of_8():
    # Closed loop with a perfect thrust vector: x'' = a_c + g; tracking error decays like eq. (8).
    pl = PositionLoop(PositionConfig())
    x, v = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    pl.reset(tuple(x))
    dt = 0.003
    for _ in range(int(30 / dt)):
        a = np.array(pl.step((2.0, -1.0, -12.0), tuple(x), tuple(v), dt))
        v = v + (a + np.array([0.0, 0.0, 9.80665])) * dt
        x = x + v * dt
    assert np.allclose(x, (2.0, -1.0, -12.0), atol=0.02)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_controller_refuses_nonfinite_position_command(bad):
    from hexftc.control.controller import Controller

    c = Controller()
    with pytest.raises(ValueError):
        c.set_position_command((0.0, bad, -10.0), 0.0)


@pytest.mark.slow
def test_spin_lag_compensation_keeps_level_in_a_fast_spin():
    # At ~230 deg/s (the spin after a rotor failure) the 0.08 s motor lag turns the produced
    # roll/pitch moments by atan(r T_act) ~ 18 deg in the body frame: uncompensated the loop
    # limit-cycles (and in the full closed loop with the paper allocator it flipped at 107 s);
    # rotating the demand ahead removes it.
    t, tilt, _, _ = fly_attitude(
        AttitudeConfig(spin_lag_T_s=0.0), tilt0_deg=5.0, T_s=8.0, yaw_rate_rad_s=4.0
    )
    assert np.max(_late(t, tilt)) > 1.0
    t, tilt, _, _ = fly_attitude(AttitudeConfig(), tilt0_deg=5.0, T_s=8.0, yaw_rate_rad_s=4.0)
    assert np.max(_late(t, tilt)) < 0.05
