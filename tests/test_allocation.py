"""Allocators (section 4.1): cost eq. (17), gradient eq. (18), each method against reference
solvers."""

from __future__ import annotations

import json

import allocation_reference
import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize

from hexftc.control.allocation import ALLOCATORS, Problem, attainable_range, common, make_allocator
from hexftc.model.vehicle import G_M_S2, Vehicle

V = Vehicle()
MG = V.mass_kg * G_M_S2
P = Problem(V)


def lam_with(i: int | None = None, e: float = 1.0) -> np.ndarray:
    lam = np.ones(6)
    if i is not None:
        lam[i] = e
    return lam


def lsq_opt(nu_d, lam, problem: Problem = P) -> tuple[np.ndarray, float]:
    """Box-constrained optimum of r'W r (row-scaled) by scipy's bvls, and its r'W r."""
    sw = np.sqrt(problem.W)
    res = lsq_linear(
        sw[:, None] * problem.A * lam,
        sw * problem.nu_s(nu_d, lam),
        bounds=(0.0, 1.0),
        method="bvls",
        tol=1e-14,
    )
    x = np.clip(res.x, 0.0, 1.0)
    return x, problem.weighted_residual(x, nu_d, lam)


def demands(rng, n):
    return [
        np.array(
            [
                rng.uniform(0.6, 1.4) * MG,
                rng.uniform(-1.5, 1.5),
                rng.uniform(-1.5, 1.5),
                rng.uniform(-0.3, 0.3),
            ]
        )
        for _ in range(n)
    ]


def converge(alloc, nu_d, lam, calls):
    alloc.reset()
    u = None
    for _ in range(calls):
        u = alloc.allocate(nu_d, lam)
    return u


# -- the problem: eqs. (15)-(18) -------------------------------------------------------------------


def test_attainable_range_matches_errata():
    np.testing.assert_allclose(attainable_range(V), [35.3, 2.53, 2.19, 0.282], rtol=2e-3)


def test_gradient_and_hessian_match_finite_differences():
    rng = np.random.default_rng(3)
    for row_scaling in (True, False):
        prob = Problem(V, row_scaling=row_scaling)
        for _ in range(5):
            u = rng.uniform(0.05, 0.95, 6)
            lam = rng.uniform(0.0, 1.0, 6)
            nu = demands(rng, 1)[0]
            g = prob.gradient(u, nu, lam)
            H = prob.hessian(u, lam)
            h = 1e-6
            g_fd = np.array(
                [
                    (prob.cost(u + h * e, nu, lam) - prob.cost(u - h * e, nu, lam)) / (2 * h)
                    for e in np.eye(6)
                ]
            )
            H_fd = np.array(
                [
                    (prob.gradient(u + h * e, nu, lam) - prob.gradient(u - h * e, nu, lam))
                    / (2 * h)
                    for e in np.eye(6)
                ]
            )
            np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-6 * np.abs(g).max())
            np.testing.assert_allclose(H, H_fd, rtol=1e-5, atol=1e-6 * np.abs(H).max())


def test_hot_path_quadratic_equals_cost():
    rng = np.random.default_rng(4)
    for _ in range(5):
        u = rng.uniform(0.05, 0.95, 6)
        lam = rng.uniform(-0.1, 1.1, 6)  # also checks the clip to [0, 1]
        nu = demands(rng, 1)[0]
        nu_s, lam_c = P.check(nu, lam)
        np.testing.assert_allclose(nu_s, P.nu_s(nu, lam), rtol=1e-12, atol=1e-14)
        Q, q, c0 = (np.array(x) for x in P.quadratic(nu_s, lam_c))
        barrier = 0.5e-4 * np.sum(1 / (1 - u) ** 2 + 1 / u**2)
        J_fast = 0.5 * u @ Q @ u - q @ u + c0 + barrier
        assert J_fast == pytest.approx(P.cost(u, nu, lam), rel=1e-10)


def test_nu_achieved_is_B_lambda_u():
    alloc = make_allocator("wls")
    u_bar = np.linspace(0.1, 0.9, 6)
    lam = lam_with(2, 0.3)
    u = V.u_min + (V.u_max - V.u_min) * u_bar  # eq. (15)
    np.testing.assert_allclose(alloc.nu_achieved(u_bar, lam), V.B_nu_omega @ (lam * u))


# -- newton is the true minimum of eq. (17) --------------------------------------------------------


@pytest.mark.parametrize("lam", [lam_with(), lam_with(2, 0.3), lam_with(2, 0.0)])
def test_newton_matches_scipy_minimize(lam):
    nu = np.array([MG, 0.3, -0.2, -0.1])
    u = converge(make_allocator("newton", max_iter=100, tol=1e-22), nu, lam, 1)
    J = lambda x: P.cost(x, nu, lam)
    res = minimize(
        J,
        np.full(6, 0.4),
        jac=lambda x: P.gradient(x, nu, lam),
        hess=lambda x: P.hessian(x, lam),
        method="trust-constr",
        bounds=[(1e-9, 1 - 1e-9)] * 6,
        options={"gtol": 1e-13, "xtol": 1e-14, "maxiter": 5000},
    )
    assert J(u) <= J(res.x) * (1 + 1e-9)
    np.testing.assert_allclose(u, res.x, atol=1e-5)
    np.testing.assert_allclose(P.gradient(u, nu, lam), 0.0, atol=1e-9)


# -- paper -------------------------------------------------------------------------------------


@pytest.mark.parametrize("lam", [lam_with(), lam_with(2, 0.3)])
def test_paper_warm_started_reaches_nu_d(lam):
    nu = np.array([MG, 0.3, -0.25, 0.03])
    alloc = make_allocator("paper")
    u = converge(alloc, nu, lam, 300)
    err = np.linalg.norm(alloc.nu_achieved(u, lam) - nu) / np.linalg.norm(nu)
    assert err < 1e-3
    # and it is eq. (17)'s minimiser, not just any command that matches nu_d
    u_ref = converge(make_allocator("newton", max_iter=100, tol=1e-22), nu, lam, 1)
    assert P.cost(u, nu, lam) <= P.cost(u_ref, nu, lam) * (1 + 1e-2)


def test_errata4_literal_si_version_never_accepts_a_step():
    nu = np.array([MG, 0.05, -0.05, 0.01])  # hover plus a small moment
    lam = lam_with()
    hover = np.full(6, V.u_bar_hover)
    lit = make_allocator("paper", row_scaling=False, i_max=10)  # Table 1 in SI
    scaled = make_allocator("paper")
    for _ in range(20):
        u_lit = lit.allocate(nu, lam, u_prev=hover)
        u_sc = scaled.allocate(nu, lam, u_prev=hover)
    assert lit.stats["calls_with_an_accepted_step"] == 0
    assert lit.stats["accepted_steps"] == 0
    np.testing.assert_array_equal(u_lit, hover)  # frozen
    assert scaled.stats["calls_with_an_accepted_step"] == 20
    assert P.weighted_residual(u_sc, nu, lam) < 0.1 * P.weighted_residual(hover, nu, lam)


# -- everyone against lsq_linear ---------------------------------------------------------------

# Bounds measured on this case set (seed 7): wls reaches the bvls optimum (ratio 1.000); the
# barrier of eq. (17) (mu = 1e-4) keeps u_bar off the bounds (errata 9): r'W r up to 3.9x the
# optimum's on unattainable demands and up to 0.005 on attainable ones (optimum 0); pinv has no
# prioritisation and misses by a factor > 10 at the median under a failure.
BARRIER_RATIO, BARRIER_ABS = 5.0, 0.01


def case_set():
    rng = np.random.default_rng(7)
    cases = [(lam_with(), nu) for nu in demands(rng, 6)]
    for i in range(6):
        cases += [(lam_with(i, 0.0), nu) for nu in demands(rng, 4)]
    return cases


CASES = case_set()


def test_case_set_has_attainable_and_unattainable_demands():
    r = np.array([lsq_opt(nu, lam)[1] for lam, nu in CASES])
    assert 3 <= np.sum(r < 1e-12) <= len(CASES) - 10


def test_wls_reaches_the_box_constrained_optimum():
    alloc = make_allocator("wls")
    for lam, nu in CASES:
        u = alloc.allocate(nu, lam)  # warm-started from the previous, different case
        r_opt = lsq_opt(nu, lam)[1]
        assert P.weighted_residual(u, nu, lam) <= 1.01 * r_opt + 1e-9
        assert alloc.stats["max_iter_hits"] == 0


@pytest.mark.parametrize("name", ["newton", "paper"])
@pytest.mark.slow
def test_barrier_allocators_within_the_barrier_price(name):
    opts = {"i_max": 30} if name == "paper" else {}
    alloc = make_allocator(name, **opts)
    r, r_opt = [], []
    for lam, nu in CASES:
        u = converge(alloc, nu, lam, 200 if name == "paper" else 3)
        r_opt.append(lsq_opt(nu, lam)[1])
        r.append(P.weighted_residual(u, nu, lam))
    r, r_opt = np.array(r), np.array(r_opt)
    assert np.all(r >= r_opt - 1e-9)  # nobody beats the optimum
    assert np.all(r <= BARRIER_RATIO * r_opt + BARRIER_ABS)
    assert np.max(r - r_opt) > 0.1  # the price is real: the barrier keeps u_bar off the bound


def test_pinv_is_worse_by_far_under_a_failure():
    alloc = make_allocator("pinv")
    ratios = []
    for lam, nu in CASES:
        if lam.min() < 1.0:
            r_opt = lsq_opt(nu, lam)[1]
            if r_opt > 1e-6:
                ratios.append(P.weighted_residual(alloc.allocate(nu, lam), nu, lam) / r_opt)
    assert np.median(ratios) > 10.0
    # nominal attainable demands: pinv is exact (no saturation)
    nu = np.array([MG, 0.2, -0.2, 0.05])
    u = alloc.allocate(nu, lam_with())
    np.testing.assert_allclose(alloc.nu_achieved(u, lam_with()), nu, rtol=1e-9, atol=1e-12)


def test_fig10_total_failure_prioritises_thrust_roll_pitch_over_yaw():
    lam = lam_with(2, 0.0)  # rotor 3 failed
    nu = np.array([MG, 0.0, 0.0, -0.2])  # hover, negative yaw demand (not attainable)
    u_p = make_allocator("pinv").allocate(nu, lam)
    err_p = np.abs(V.B_nu_omega @ (lam * V.u_bar_to_u(u_p)) - nu)
    for name, calls in (("wls", 1), ("newton", 3), ("paper", 300)):
        alloc = make_allocator(name)
        u = converge(alloc, nu, lam, calls)
        err = np.abs(alloc.nu_achieved(u, lam) - nu)
        assert np.all(err[:3] < err_p[:3]), (name, err, err_p)
        assert err[0] < 0.01 * MG and max(err[1], err[2]) < 0.1  # optimum: 0.012, 0.076 N m
    assert err_p[0] > 0.1 * MG  # pinv loses thrust


# -- robustness --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ALLOCATORS))
def test_outputs_in_box_and_finite_for_any_input(name):
    rng = np.random.default_rng(11)
    alloc = make_allocator(name)
    absurd = [
        np.array([1e6, 0.0, 0.0, 0.0]),
        np.array([-1e6, 1e6, -1e6, 1e6]),
        np.array([1e300, -1e300, 1e300, -1e300]),
        np.zeros(4),
    ]
    lams = [lam_with(), np.zeros(6), rng.uniform(-0.2, 1.2, 6), np.full(6, 1e-12)]
    for nu in absurd + demands(rng, 10):
        for lam in lams:
            u = alloc.allocate(nu, lam)
            assert u.shape == (6,) and np.all(np.isfinite(u))
            assert np.all(u >= 0.0) and np.all(u <= 1.0)
    assert alloc.stats["nonfinite_fallbacks"] == 0
    with pytest.raises(ValueError, match="nu_d"):
        alloc.allocate([MG, np.nan, 0.0, 0.0], lam_with())
    with pytest.raises(ValueError, match="lam_hat"):
        alloc.allocate([MG, 0.0, 0.0, 0.0], [1, 1, np.inf, 1, 1, 1])
    with pytest.raises(ValueError, match="u_prev"):
        alloc.allocate([MG, 0.0, 0.0, 0.0], lam_with(), u_prev=[0.5] * 5)
    with pytest.raises(ValueError, match="nu_d"):
        alloc.allocate([MG, 0.0, 0.0], lam_with())


def test_lam_all_zero_gives_neutral_commands():
    # nothing can be achieved: wls returns its preferred (hover) command, the barrier the centre
    nu = np.array([MG, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(make_allocator("wls").allocate(nu, np.zeros(6)), V.u_bar_hover)
    np.testing.assert_allclose(
        converge(make_allocator("newton"), nu, np.zeros(6), 3), 0.5, atol=1e-9
    )


def test_make_allocator_rejects_unknown_names_and_options():
    with pytest.raises(ValueError, match="nope"):
        make_allocator("nope")
    with pytest.raises(ValueError, match="bogus = 1: unknown key"):
        make_allocator("paper", bogus=1)
    with pytest.raises(ValueError, match="alpha"):
        make_allocator("paper", alpha=1.5)
    with pytest.raises(ValueError, match="W"):
        make_allocator("wls", W=(1.0, 1.0, -1.0, 1.0))


# -- recorded outputs (issue 6: the speed work must not change behaviour) ----------------------

REFERENCE = json.loads(allocation_reference.PATH.read_text())


@pytest.mark.parametrize(
    "run", REFERENCE["runs"], ids=lambda r: f"{r['name']}-{json.dumps(r['options'])}"
)
@pytest.mark.parametrize("fast", [False, True], ids=["allocate", "allocate_fast"])
def test_outputs_equal_the_recorded_reference(run, fast):
    outs, stats = allocation_reference.replay(
        run["name"], run["options"], REFERENCE["calls"], fast=fast
    )
    got, want = np.array(outs), np.array(run["outputs"])
    # rounding only: 1e-12 relative to the unit box of u_bar
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert {k: stats.get(k) for k in run["stats"]} == run["stats"]  # new counters may be added


def test_unrolled_cholesky_equals_the_loops_and_solves():
    rng = np.random.default_rng(5)
    for n_sub in range(7):
        for _ in range(5):
            M = rng.standard_normal((6, 6))
            H = (M @ M.T + 0.1 * np.eye(6)).tolist()
            b = rng.standard_normal(6).tolist()
            idx = sorted(rng.choice(6, size=n_sub, replace=False).tolist())
            x = common.chol_solve(H, b, idx)
            assert x == common.chol_solve_loops(H, b, idx)  # same operations, same numbers
            if idx:
                Hs = np.array(H)[np.ix_(idx, idx)]
                np.testing.assert_allclose(Hs @ x, np.array(b)[idx], rtol=1e-9, atol=1e-9)
    # a singular matrix stays finite (the guard), as in the loop version
    H = [[0.0] * 6 for _ in range(6)]
    x = common.chol_solve(H, [1.0] * 6, list(range(6)))
    assert x == common.chol_solve_loops(H, [1.0] * 6, list(range(6)))
    assert np.all(np.isfinite(x))


def test_pinv_closed_form_equals_numpy_pinv():
    alloc = make_allocator("pinv")
    rng = np.random.default_rng(9)
    lams = [rng.uniform(0.0, 1.0, 6) for _ in range(200)]
    lams += [lam_with(i, e) for i in range(6) for e in (0.0, 1e-3, 0.3)]
    lams += [np.where(rng.uniform(size=6) < 0.3, 0.0, 1.0) for _ in range(50)]
    lams += [np.full(6, 1e-12), np.zeros(6), np.array([0, 1, 1, 0, 1, 1.0])]
    n_svd = 0
    for lam in lams:
        nu = demands(rng, 1)[0] * rng.choice([0.1, 1.0, 3.0])
        nu_s, lam_c = P.check(nu, lam)
        before = alloc.stats["svd_calls"]
        u = alloc._solve(nu_s, lam_c, None)
        n_svd += alloc.stats["svd_calls"] - before
        np.testing.assert_allclose(u, alloc._solve_svd(nu_s, lam_c), rtol=0.0, atol=1e-12)
    # the SVD runs only for the rank-deficient or badly conditioned cases, not for one failure
    assert 2 <= n_svd < 0.2 * len(lams)
    alloc = make_allocator("pinv")
    for i in range(6):
        for e in (0.0, 0.3):
            alloc.allocate([MG, 0.1, 0.1, 0.1], lam_with(i, e))
    assert alloc.stats["svd_calls"] == 0  # no SVD for a single failure


def test_paper_gradient_stop_is_off_by_default_and_stops_when_on():
    nu = np.array([MG, 0.1, -0.1, -0.1])
    lam = lam_with(2, 0.0)
    off, on = make_allocator("paper"), make_allocator("paper", g_tol=1e-3)
    u_off, u_on = converge(off, nu, lam, 300), converge(on, nu, lam, 300)
    g_off = np.linalg.norm(P.gradient(u_off, nu, lam))
    g_on = np.linalg.norm(P.gradient(u_on, nu, lam))
    assert g_on <= 1e-3 < 1e-2
    assert g_off < g_on  # off: Fig. 5 keeps trying (and stalls below 1e-3 here)
    before = on.stats["line_search_trials"]
    on.allocate(nu, lam)
    assert on.stats["line_search_trials"] == before  # stopped before any trial
    assert P.cost(u_on, nu, lam) <= P.cost(u_off, nu, lam) * (1 + 1e-2)
    with pytest.raises(ValueError, match="g_tol"):
        make_allocator("paper", g_tol=-1.0)
