"""AVCS eq. (14) slices against an independent LP support function over the input box."""

import numpy as np
import pytest

from hexftc.analysis import avcs
from hexftc.model.vehicle import G_M_S2, Vehicle

V = Vehicle()
MG = V.mass_kg * G_M_S2
LAMS = {
    "nominal": np.ones(6),
    "rotor3_failed": np.array([1, 1, 0, 1, 1, 1.0]),
    "mixed": np.array([0.9, 0.4, 0.7, 1.0, 0.55, 0.8]),
    "two_failed": np.array([1, 0, 0, 1, 1, 1.0]),
}
SLICES = {"T_mg": {"T": MG}, "LM0": {"L": 0.0, "M": 0.0}}


@pytest.mark.parametrize("lam_name", list(LAMS))
@pytest.mark.parametrize("slice_name", list(SLICES))
def test_slice_support_matches_lp(lam_name, slice_name):
    lam, fixed = LAMS[lam_name], SLICES[slice_name]
    try:
        P = avcs.avcs_slice(V, lam, fixed)
    except avcs.AvcsError:  # the LP must agree that the slice is empty
        with pytest.raises(avcs.AvcsError, match="infeasible"):
            avcs.support_lp(V, lam, fixed, np.ones(4 - len(fixed)))
        return
    rng = np.random.default_rng(1)
    scale = np.max(np.abs(P), axis=0)  # compare in per-axis relative units
    for _ in range(60):
        d = rng.normal(size=P.shape[1]) / scale
        h_poly = float(np.max(P @ d))
        h_lp = avcs.support_lp(V, lam, fixed, d)
        assert h_poly == pytest.approx(h_lp, abs=1e-7 * np.sum(np.abs(d) * scale))


@pytest.mark.parametrize("lam_name", ["nominal", "rotor3_failed", "mixed"])
def test_slice_vertices_on_lp_boundary(lam_name):
    """Every vertex attains the LP maximum in the normal of each slice facet it lies on."""
    lam = LAMS[lam_name]
    A, b = avcs.avcs_halfspaces(V, lam)
    for fixed in SLICES.values():
        A_s, b_s, _ = avcs.slice_halfspaces(A, b, fixed)
        P = avcs.avcs_slice(V, lam, fixed)
        for v in P:
            slack = b_s - A_s @ v
            assert np.all(slack > -1e-8)
            active = np.nonzero(np.abs(slack) < 1e-7)[0]
            assert len(active) >= P.shape[1]  # a vertex: at least dim active facets
            for k in active[:4]:
                a = A_s[k] / np.linalg.norm(A_s[k])
                assert float(a @ v) == pytest.approx(avcs.support_lp(V, lam, fixed, a), abs=1e-7)


def test_nominal_thrust_range_analytic():
    """At L = M = N = 0 the nominal thrust spans 6 k_T (u_min .. u_max)."""
    P = avcs.avcs_slice(V, np.ones(6), {"L": 0.0, "M": 0.0})
    n0 = P[np.abs(P[:, 1]) < 1e-9]
    assert n0[:, 0].min() == pytest.approx(6 * V.k_T_N_s2 * V.u_min[0], rel=1e-9)
    assert n0[:, 0].max() == pytest.approx(6 * V.k_T_N_s2 * V.u_max[0], rel=1e-9)


def test_rotor3_failure_allows_only_positive_yaw_at_hover():
    """Paper section 5: with rotor 3 dead only positive yaw moments at L = M = 0, T = m g."""
    lam = LAMS["rotor3_failed"]
    fx = {"T": MG, "L": 0.0, "M": 0.0}
    n_min = -avcs.support_lp(V, lam, fx, [-1.0])
    assert n_min > 0.0
    P = avcs.avcs_slice(V, lam, {"T": MG})
    A, b = avcs.avcs_halfspaces(V, lam)
    assert not np.all(A @ np.array([MG, 0, 0, 0]) <= b + 1e-12)  # hover point outside V
    assert np.all(np.abs(P).max(axis=0) > 0)


def test_vertices_are_corner_images():
    Vx = avcs.avcs_vertices(V, LAMS["mixed"])
    assert Vx.shape == (64, 4)
    u = np.array(V.u_max)
    expect = (np.array(V.B_nu_omega) * LAMS["mixed"]) @ u
    np.testing.assert_allclose(Vx[-1], expect, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Vx[0], expect * V.u_min[0] / V.u_max[0], rtol=1e-12, atol=1e-12)


def test_bad_input():
    with pytest.raises(ValueError, match=r"lam\[2\]"):
        avcs.avcs_vertices(V, [1, 1, float("nan"), 1, 1, 1])
    with pytest.raises(ValueError, match=r"lam\[0\]"):
        avcs.avcs_vertices(V, [1.5, 1, 1, 1, 1, 1])
    with pytest.raises(avcs.AvcsError, match="rank"):
        avcs.avcs_halfspaces(V, [0, 0, 0, 1, 1, 1])
    with pytest.raises(avcs.AvcsError):
        avcs.avcs_slice(V, np.ones(6), {"T": 100.0})  # beyond the maximum thrust
    with pytest.raises(ValueError, match="slice"):
        avcs.avcs_slice(V, np.ones(6), {"X": 0.0})
