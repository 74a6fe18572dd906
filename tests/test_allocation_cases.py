"""Hand-worked allocation cases, one per saturation situation (in the style of PX4's
ControlAllocationSequentialDesaturationTest): the expected commands are worked out on paper for
a quadrotor X whose numbers make the algebra short, not computed by the code under test.

The vehicle: `quad_x` with idle speed 0 (u_min = 0, so u = u_max u_bar and no offset in eq. (16))
and its mass chosen so that hover needs u_bar = 0.5 on every rotor. With c = k_T omega_max^2 (N per
unit u_bar), d = arm sin 45 deg and k = k_M_m, the rotors at 45, 135, 225, 315 deg (FR, RR, RL,
FL), 1 and 3 counter-clockwise:

    T = c (u1 + u2 + u3 + u4)            L = -d c (u1 + u2 - u3 - u4)
    M =  d c (u1 - u2 - u3 + u4)         N =  k c (u1 - u2 + u3 - u4)

(roll: thrust on the right, y > 0, rolls left; pitch: thrust at the front pitches up; a
counter-clockwise rotor's drag turns the body clockwise seen from above, +N in FRD). Unsaturated,
the quad is square and u_i = T/4c + s_L,i L/4dc + s_M,i M/4dc + s_N,i N/4kc with
s_L = (-1, -1, 1, 1), s_M = (1, -1, -1, 1), s_N = (1, -1, 1, -1).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.control.allocation import make_allocator
from hexftc.model.vehicle import G_M_S2, Vehicle

OMEGA_MAX = 838.0
K_T = 8.54858e-06
C_N = K_T * OMEGA_MAX**2  # thrust of one rotor at u_bar = 1, N
MASS = 2.0 * C_N / G_M_S2  # hover: T = m g = 4 c 0.5
ARM = 0.215
D_M = ARM * math.sin(math.radians(45.0))
K_M = 0.016
HOVER = MASS * G_M_S2


@pytest.fixture(scope="module")
def quad():
    v = Vehicle(airframe="quad_x", omega_min_rad_s=0.0, mass_kg=MASS)
    assert v.u_min.tolist() == [0.0] * 4 and v.n_rotors == 4
    return v


def wls(v):
    return make_allocator("wls", v)


def test_the_hand_model_is_the_vehicles(quad):
    """The four rows above are the vehicle's B_bar (the cases below rest on them)."""
    s = [(1, 1, 1, 1), (-D_M, -D_M, D_M, D_M), (D_M, -D_M, -D_M, D_M), (K_M, -K_M, K_M, -K_M)]
    np.testing.assert_allclose(quad.B_bar, C_N * np.array(s), rtol=1e-12, atol=1e-12)


def test_unsaturated_demand_is_met_exactly(quad):
    """Inside the attainable set: the unique solution of the square system."""
    nu = (HOVER, 0.2 * D_M * C_N, 0.1 * D_M * C_N, 0.04 * K_M * C_N)
    # 0.5 + (-0.05 + 0.025 + 0.01, -0.05 - 0.025 - 0.01, 0.05 - 0.025 + 0.01, 0.05 + 0.025 - 0.01)
    expected = [0.485, 0.415, 0.535, 0.565]
    np.testing.assert_allclose(wls(quad).allocate(nu, [1.0] * 4), expected, atol=1e-6)
    np.testing.assert_allclose(make_allocator("pinv", quad).allocate(nu, [1.0] * 4), expected,
                               atol=1e-9)  # fmt: skip
    # Newton on eq. (17) with a vanishing barrier converges to it; with Table 1's mu the barrier
    # moves it by ~1e-4 (traded mostly against the lightly weighed yaw row, W_N = 1)
    u = make_allocator("newton", quad, mu=1e-12, max_iter=50).allocate(nu, [1.0] * 4)
    np.testing.assert_allclose(u, expected, atol=1e-6)
    u = make_allocator("newton", quad).allocate(nu, [1.0] * 4)
    np.testing.assert_allclose(u, expected, atol=3e-4)
    # the paper's gradient steps (Fig. 5, k_max = 5 from a cold start) settle the rows by their
    # weights: thrust (W 100) to 1e-6, roll and pitch (100, 20) to a few %, yaw (1) barely begun
    a = make_allocator("paper", quad)
    got = a.nu_achieved(a.allocate(nu, [1.0] * 4), [1.0] * 4)
    assert got[0] == pytest.approx(nu[0], rel=1e-6)
    assert got[1:3] == pytest.approx(nu[1:3], rel=0.03)
    assert 0.0 < got[3] < 0.5 * nu[3]


def test_hover_is_half_command(quad):
    for name in ("wls", "pinv", "newton", "paper"):
        u = make_allocator(name, quad).allocate((HOVER, 0.0, 0.0, 0.0), [1.0] * 4)
        np.testing.assert_allclose(u, [0.5] * 4, atol=1e-6), name


@pytest.mark.parametrize(
    "row, sign, expected",
    [
        # yaw beyond reach: the counter-clockwise pair to full, the clockwise to zero; thrust,
        # roll and pitch untouched (any move off this vertex lowers the yaw)
        (3, +1, [1.0, 0.0, 1.0, 0.0]),
        (3, -1, [0.0, 1.0, 0.0, 1.0]),
        # roll beyond reach: the left pair (3, 4) to full (one of each spin: no yaw), thrust held
        (1, +1, [0.0, 0.0, 1.0, 1.0]),
        (1, -1, [1.0, 1.0, 0.0, 0.0]),
        # pitch beyond reach: the front pair (1, 4) to full
        (2, +1, [1.0, 0.0, 0.0, 1.0]),
        (2, -1, [0.0, 1.0, 1.0, 0.0]),
    ],
)
def test_one_moment_saturated_keeps_the_others(quad, row, sign, expected):
    reach = [None, 2 * D_M * C_N, 2 * D_M * C_N, 2 * K_M * C_N][row]  # at hover thrust
    nu = [HOVER, 0.0, 0.0, 0.0]
    nu[row] = sign * 1.5 * reach
    a = wls(quad)
    u = a.allocate(nu, [1.0] * 4)
    np.testing.assert_allclose(u, expected, atol=1e-9)
    got = a.nu_achieved(u, [1.0] * 4)
    assert got[0] == pytest.approx(HOVER, rel=1e-12)  # thrust exact
    assert got[row] == pytest.approx(sign * reach, rel=1e-12)  # the moment at its reach
    others = [r for r in (1, 2, 3) if r != row]
    assert np.abs(got[others]).max() < 1e-12


@pytest.mark.parametrize(
    "thrust_N, expected, atol",
    [
        (10.0 * HOVER, 1.0, 1e-12),  # more than four rotors give: all at full, no moment
        (-3.0, 0.0, 1e-12),  # less than nothing: all idle
        # zero thrust is attainable at u = 0, but the secondary term's pull towards u_pref = 0.5
        # (weight 1 against gamma W_T = 1e8, residual slope 1/4 per rotor) keeps u at
        # 0.5 / (1 + 1e8 / 4) = 2.0e-8
        (0.0, 2.0e-8, 1e-10),
    ],
)
def test_thrust_saturated_both_ways(quad, thrust_N, expected, atol):
    u = wls(quad).allocate((thrust_N, 0.0, 0.0, 0.0), [1.0] * 4)
    np.testing.assert_allclose(u, [expected] * 4, atol=atol)


def test_thrust_and_roll_at_the_edge(quad):
    """T = 3.5 c with a roll of 0.5 d c: exactly attainable with the left pair at its bound,
    u = 0.875 + (-1, -1, 1, 1) 0.125."""
    nu = (3.5 * C_N, 0.5 * D_M * C_N, 0.0, 0.0)
    u = wls(quad).allocate(nu, [1.0] * 4)
    np.testing.assert_allclose(u, [0.75, 0.75, 1.0, 1.0], atol=1e-6)


def test_thrust_and_roll_saturated_share_the_shortfall(quad):
    """T = 3.5 c with a roll of 1.0 d c: the left pair at 1, the right pair at x. Thrust and roll
    both fall short, traded by their weights (100, 100) on the row-scaled residuals (ranges 4 c
    and 2 d c): r_T = (1.5 - 2x)/4, r_L = (2x - 1)/2; d/dx (r_T^2 + r_L^2) = 0 gives x = 0.55,
    T = 3.1 c, L = 0.9 d c."""
    nu = (3.5 * C_N, 1.0 * D_M * C_N, 0.0, 0.0)
    a = wls(quad)
    u = a.allocate(nu, [1.0] * 4)
    np.testing.assert_allclose(u, [0.55, 0.55, 1.0, 1.0], atol=1e-5)
    got = a.nu_achieved(u, [1.0] * 4)
    np.testing.assert_allclose(got, [3.1 * C_N, 0.9 * D_M * C_N, 0.0, 0.0], atol=1e-4)


def test_half_effective_rotor_goes_to_its_bound(quad):
    """lambda_1 = 0.5 in hover: rotor 1 must give c/2 with half its thrust: u_1 = 1, the others
    0.5 (exactly attainable, square system)."""
    u = wls(quad).allocate((HOVER, 0.0, 0.0, 0.0), [0.5, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(u, [1.0, 0.5, 0.5, 0.5], atol=1e-6)


def test_all_half_effective_needs_full_command(quad):
    u = wls(quad).allocate((HOVER, 0.0, 0.0, 0.0), [0.5] * 4)
    np.testing.assert_allclose(u, [1.0] * 4, atol=1e-6)


def test_dead_rotor_keeps_its_preferred_command(quad):
    """lambda_1 = 0: rotor 1's column is zero, only the secondary term ||u - u_pref||^2 sees it,
    so it sits at the hover command (0.5); the three others are left alone with four rows."""
    u = wls(quad).allocate((HOVER, 0.0, 0.0, 0.0), [0.0, 1.0, 1.0, 1.0])
    assert u[0] == pytest.approx(0.5, abs=1e-9)
    assert np.all((u >= 0.0) & (u <= 1.0))
