"""Quality and speed of the allocators on a fixed seeded case set (prints the docs table).

Cases: nominal and each rotor at 0, 0.3, 0.7 effectiveness (19 configurations); demands around
hover, T in [0.6, 1.4] mg, L, M in +-1.5 N m, N in +-0.3 N m (attainable and unattainable).
Cold: each demand alone after reset(). Warm: sequences of slowly varying demands (linear ramps
between two random demands over 100 calls), warm-started over consecutive calls.

(a) J eq. (17) over the true minimum of eq. (17) (newton, converged tight);
(b) weighted residual r'W r (row-scaled) over the box-constrained optimum (lsq_linear, bvls);
(c) per-call time (median, p99);  (d) for paper: fraction of calls accepting a step;
(e) `compatibility`: can any allocator meet (a) J <= 1.05 J_min in >= 99 % of cases and (b)
r'Wr <= 1.25 r'Wr_opt (p99) together? Per case the least r'Wr with J <= 1.05 J_min.

Usage: .venv/bin/python tools/alloc_quality.py [--seed 1] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import lsq_linear

from hexftc.control.allocation import Problem, make_allocator
from hexftc.control.allocation.common import DEFAULT_MU
from hexftc.model.vehicle import G_M_S2, Vehicle

RES_TOL_ABS = 1e-6  # absolute tolerance of the (b) pass test, r'W r (dimensionless)
REPEATS = 3  # timing: min over this many identical calls
ATTAINABLE = 1e-12  # r'W r of the optimum below which a demand counts as attainable


def lam_configs() -> list[np.ndarray]:
    out = [np.ones(6)]
    for i in range(6):
        for e in (0.0, 0.3, 0.7):
            lam = np.ones(6)
            lam[i] = e
            out.append(lam)
    return out


def random_demand(rng: np.random.Generator, v: Vehicle) -> np.ndarray:
    mg = v.mass_kg * G_M_S2
    return np.array(
        [
            rng.uniform(0.6, 1.4) * mg,
            rng.uniform(-1.5, 1.5),
            rng.uniform(-1.5, 1.5),
            rng.uniform(-0.3, 0.3),
        ]
    )


def case_set(seed: int, n_cold: int, n_seq: int, seq_len: int, v: Vehicle):
    """(cold, warm): cold a list of (lam, nu_d); warm a list of (lam, [nu_d, ...])."""
    rng = np.random.default_rng(seed)
    cold, warm = [], []
    for lam in lam_configs():
        cold += [(lam, random_demand(rng, v)) for _ in range(n_cold)]
        for _ in range(n_seq):
            a, b = random_demand(rng, v), random_demand(rng, v)
            seq = [a + (b - a) * k / (seq_len - 1) for k in range(seq_len)]
            warm.append((lam, seq))
    return cold, warm


def optimum_lsq(P: Problem, nu_d, lam) -> float:
    """r'W r at the box-constrained weighted least-squares optimum (lsq_linear, bvls)."""
    sw = np.sqrt(P.W)
    res = lsq_linear(
        sw[:, None] * P.A * lam,
        sw * P.nu_s(nu_d, lam),
        bounds=(0.0, 1.0),
        method="bvls",
        tol=1e-14,
    )
    return P.weighted_residual(np.clip(res.x, 0.0, 1.0), nu_d, lam)


def pct(x, q) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, q)) if x.size else math.nan


# (label, allocator name, options): the variants in the table.
VARIANTS = [
    ("paper", "paper", {}),
    ("paper(i_max=10)", "paper", {"i_max": 10}),  # Table 1
    ("paper(i_max=10,SI)", "paper", {"i_max": 10, "row_scaling": False}),  # errata 4
    ("newton", "newton", {}),
    ("wls", "wls", {}),
    ("pinv", "pinv", {}),
]


def reference_allocator(v: Vehicle):
    """The converged minimiser of eq. (17) used as J_min (newton, 200 iterations, tol 1e-22)."""
    return make_allocator("newton", v, max_iter=200, tol=1e-22)


def references(P: Problem, ref, cases) -> tuple[np.ndarray, np.ndarray]:
    """(J_min, r_opt) per case (lam, nu_d): min of eq. (17) from hover, and the lsq_linear r'Wr."""
    J_min, r_opt = [], []
    for lam, nu in cases:
        ref.reset()
        J_min.append(P.cost(ref.allocate(nu, lam), nu, lam))
        r_opt.append(optimum_lsq(P, nu, lam))
    return np.array(J_min), np.array(r_opt)


def evaluate(alloc, mode: str, cold, warm, repeats: int = REPEATS) -> dict:
    """Run `alloc` over the cold set (each after reset()) or the warm ramps (mode "warm").

    Returns {"u": list of (6,) outputs in case order (cold, or warm flattened), "t_ns": per-call
    time (min of `repeats` identical calls), "accepted": calls that accepted a step (paper)}.
    """
    if mode == "cold":
        runs = [(lam, [nu], 0) for lam, nu in cold]
    elif mode == "warm":
        runs = [(lam, seq, 20) for lam, seq in warm]
    else:
        raise ValueError(f"mode = {mode!r} must be 'cold' or 'warm'")
    us, times, acc = [], [], 0
    for lam, seq, settle in runs:
        alloc.reset()
        prev = None
        for _ in range(settle):  # warm: settle on the first demand of the ramp
            prev = alloc.allocate(seq[0], lam, prev)
        for nu in seq:
            best, accepted = math.inf, 0
            for _ in range(repeats):  # same inputs each time: min removes OS jitter
                if settle == 0:
                    alloc.reset()  # cold: every repeat from the neutral start
                before = alloc.stats.get("calls_with_an_accepted_step", 0)
                t0 = time.perf_counter_ns()
                u = alloc.allocate(nu, lam, prev)
                best = min(best, time.perf_counter_ns() - t0)
                accepted = alloc.stats.get("calls_with_an_accepted_step", 0) > before
            acc += accepted
            times.append(best)
            us.append(u)
            prev = u
    return {"u": us, "t_ns": np.array(times, dtype=float), "accepted": acc}


def metrics(P: Problem, us, cases, J_min, r_opt) -> dict:
    """Per-case arrays: J eq. (17), r'Wr, and the masks used by the table (see the module doc)."""
    J = np.array([P.cost(u, nu, lam) for u, (lam, nu) in zip(us, cases, strict=True)])
    r = np.array([P.weighted_residual(u, nu, lam) for u, (lam, nu) in zip(us, cases, strict=True)])
    return {
        "J": J,
        "r": r,
        "J_ratio": J / J_min,  # +inf where the output is on the box boundary
        "unattainable": r_opt >= ATTAINABLE,
        "res_pass": r <= 1.25 * r_opt + RES_TOL_ABS,
    }


# ------------------------------------------------------------------ can (a) and (b) hold together?
# Per case (lam, nu_d): the smallest r'Wr any allocator can have while meeting (a) there,
#     r_both = min r'Wr(u)  s.t.  J(u) <= (1 + COST_SLACK) J_min,  u in (0, 1)^6,
# a convex problem (J of eq. (17) is a quadratic plus a convex barrier). With multiplier lambda its
# KKT conditions say: the solution minimises 1/2 r'Wr + t B(u), t = lambda / (2 + lambda) in
# [0, 1) (B the barrier of eq. (17)), a point of the barrier's central path from the minimiser
# (t = 1) to the lsq_linear optimum (t -> 0), along which J rises monotonically as t falls (the
# dual function is concave). So r_both comes from a 1-D search in t with an exact inner Newton
# solve, and every case carries a Lagrange-dual lower bound: for the minimiser u_t at t < 1,
# lambda = 2t / (1 - t), d = r'Wr(u_t) + lambda (J(u_t) - c) <= r_both (c = 1.05 J_min).

COST_SLACK = 0.05  # target (a): J <= 1.05 J_min
RES_FACTOR = 1.25  # target (b): r'Wr <= 1.25 r'Wr_opt (p99 over unattainable demands)
COST_PASS = 0.99  # target (a): in >= 99 % of cases


def config_kind(lam) -> str:
    """'nominal' or 'rotor_at_<e>' (e the degraded rotor's effectiveness) for lam_configs."""
    e = float(np.min(lam))
    return "nominal" if e >= 1.0 else f"rotor_at_{e:g}"


def _path_newton(U, t, Q, q, c0, mu, max_iter=200, tau=0.99):
    """Minimise phi = 1/2 u'Qu - q'u + c0 + t B(u) = 1/2 r'Wr + t B(u) row by row.

    U (n, 6) starts in the open box; t (n,); Q (n, 6, 6) = Lambda A'WA Lambda, q (n, 6) =
    Lambda A'W nu_s, c0 (n,) = 1/2 nu_s'W nu_s. Damped Newton, fraction-to-boundary `tau`,
    Armijo backtracking on the barrier difference (as hexftc/allocation/newton.py), vectorised
    over rows. Near the minimum (decrement <= 1e-12 of the size of phi's terms, where the Armijo
    test is rounding noise) full steps, at most 3, until the decrement stops falling (rounding
    floor). Returns (U, decrement (n,)).
    """
    U = U.copy()
    tmu = t * mu
    dec = np.full(len(U), np.inf)
    n_near = np.zeros(len(U), dtype=int)
    act = np.arange(len(U))
    d6 = np.arange(6)
    for _ in range(max_iter):
        if act.size == 0:
            break
        u, Qa, tm = U[act], Q[act], tmu[act][:, None]
        ia, ib = 1.0 / (1.0 - u), 1.0 / u
        g_ls = np.einsum("nij,nj->ni", Qa, u) - q[act]
        g = g_ls + tm * (ia**3 - ib**3)  # eq. (18), barrier times t
        H = Qa.copy()
        H[:, d6, d6] += 3.0 * tm * (ia**4 + ib**4)  # Hessian of eq. (17), barrier times t
        p = np.linalg.solve(H, -g[..., None])[..., 0]
        gp = np.sum(g * p, axis=1)
        Jb0 = 0.5 * tm[:, 0] * np.sum(ia**2 + ib**2, axis=1)
        qu = np.sum(q[act] * u, axis=1)
        # size of the terms of phi: its rounding level, the scale of "near the minimum"
        size = 0.5 * np.einsum("ni,nij,nj->n", u, Qa, u) + np.abs(qu) + c0[act] + Jb0
        prev, d = dec[act], -0.5 * gp
        dec[act] = d
        near = d <= 1e-12 * size
        n_near[act] += near
        # exact, or at the rounding floor (no more fall, or 3 full steps from 1e-12: quadratic)
        stop = (d <= 1e-300) | (near & ((d > 0.1 * prev) | (n_near[act] > 3)))
        with np.errstate(divide="ignore"):
            lim = np.where(p < 0.0, -u / p, np.where(p > 0.0, (1.0 - u) / p, np.inf))
        s = np.minimum(1.0, tau * lim.min(axis=1))
        pQp = np.einsum("ni,nij,nj->n", p, Qa, p)
        gls_p = np.sum(g_ls * p, axis=1)
        ok = stop | near
        trial = u + s[:, None] * p
        for _ in range(60):
            todo = np.flatnonzero(~ok)
            if todo.size == 0:
                break
            x = u[todo] + s[todo, None] * p[todo]
            Jb1 = 0.5 * tm[todo, 0] * np.sum(1.0 / (1.0 - x) ** 2 + 1.0 / x**2, axis=1)
            st = s[todo]
            dJ = st * gls_p[todo] + 0.5 * st * st * pQp[todo] + (Jb1 - Jb0[todo])
            good = dJ <= 1e-4 * st * gp[todo]
            trial[todo[good]] = x[good]
            ok[todo[good]] = True
            s[todo[~good]] *= 0.5
        moved = ok & ~stop
        U[act[moved]] = trial[moved]
        act = act[moved]  # rows that stopped, or cannot decrease phi any more, are done
    return U, dec


def min_residual_meeting_cost(P: Problem, cases, J_min, mu: float = DEFAULT_MU) -> dict:
    """Per case (lam, nu_d): r_both (module comment above) and its dual lower bound.

    J_min: (n,) the minimum of eq. (17) per case (`references`). Returns per-case arrays: "r_both"
    (r'Wr at a point with J <= 1.05 J_min: achievable), "r_lower" (the dual bound, <= r_both
    up to the inner solves' rounding; 0 where the constraint is inactive), "t"
    (path parameter at that point; 0 where the cost constraint is inactive down to t = 1e-12),
    "u" (n, 6), "feasible" (J <= 1.05 J_min re-checked with Problem.cost).
    """
    n = len(cases)
    lam = np.clip(np.array([la for la, _ in cases], dtype=float), 0.0, 1.0)
    nus = np.array([P.nu_s(nu, la) for la, nu in cases])
    Q = lam[:, :, None] * P.G * lam[:, None, :]
    q = lam * ((P.W * nus) @ P.A)
    c0 = 0.5 * np.sum(P.W * nus * nus, axis=1)
    c = (1.0 + COST_SLACK) * np.asarray(J_min, dtype=float)
    c_in = c * (1.0 - 1e-12)  # aim just inside: the rounding of J cannot leave the set

    def rho_J(U, i):  # r'Wr and J eq. (17) of rows i
        r = nus[i] - (lam[i] * U) @ P.A.T
        rho = np.sum(P.W * r * r, axis=1)
        return rho, 0.5 * rho + 0.5 * mu * np.sum(1.0 / (1.0 - U) ** 2 + 1.0 / U**2, axis=1)

    def step(i, t):  # solve at t for rows i from U_hi, move t_hi or t_lo there
        U, _ = _path_newton(U_hi[i], t, Q[i], q[i], c0[i], mu)
        over = rho_J(U, i)[1] > c_in[i]
        t_lo[i[over]], U_lo[i[over]] = t[over], U[over]
        t_hi[i[~over]], U_hi[i[~over]] = t[~over], U[~over]
        return over

    every = np.arange(n)
    U_hi, _ = _path_newton(np.full((n, 6), P.vehicle.u_bar_hover), np.ones(n), Q, q, c0, mu)
    t_hi, t_lo, U_lo = np.ones(n), np.zeros(n), U_hi.copy()  # t = 1: the eq. (17) minimiser
    open_ = every
    for k in range(1, 13):  # bracket by decades, following the path from t = 1
        if open_.size:
            open_ = open_[~step(open_, np.full(open_.size, 10.0**-k))]
    active = t_lo > 0.0
    br = every[active]
    for _ in range(46):  # bisection in log t: t_hi / t_lo - 1 < 1e-13 at the end
        if br.size:
            step(br, np.sqrt(t_lo[br] * t_hi[br]))
    rho_hi, J_hi = rho_J(U_hi, every)
    rho_lo, J_lo = rho_J(U_lo, every)
    # dual bounds d(lambda) = r'Wr(u_t) + lambda (J(u_t) - c), lambda = 2t / (1 - t), at both
    # ends of the bracket (t = 1 is lambda = inf: no bound from that end)
    t1 = t_hi < 1.0
    d_hi = np.where(t1, rho_hi + 2.0 * t_hi / np.where(t1, 1.0 - t_hi, 1.0) * (J_hi - c), -np.inf)
    d_lo = rho_lo + 2.0 * t_lo / (1.0 - t_lo) * (J_lo - c)  # t_lo <= 0.1
    lower = np.maximum(d_hi, d_lo)
    lower = np.where(active, np.maximum(lower, 0.0), 0.0)  # inactive: only r'Wr >= 0 is sure
    r_both = np.array(
        [P.weighted_residual(u, nu, la) for u, (la, nu) in zip(U_hi, cases, strict=True)]
    )
    J_chk = np.array([P.cost(u, nu, la) for u, (la, nu) in zip(U_hi, cases, strict=True)])
    return {
        "r_both": r_both,
        "r_lower": np.minimum(lower, r_both),
        "t": np.where(active, t_hi, 0.0),
        "u": U_hi,
        "feasible": J_chk <= c,
    }


def can_meet_both(r_both, r_opt, r_pinv) -> dict:
    """Could any allocator meet (a) and (b) on these cases? The counting argument, exactly.

    An allocator meeting (a) misses J <= 1.05 J_min on at most m = floor(1 % of n) cases; on
    every other case its r'Wr >= r_both. Where it misses it can do no better than the lsq_linear
    optimum (ratio 1, never worse than pinv). So the smallest p99 of r'Wr / r_opt (unattainable
    cases) it can have is that of r_both / r_opt with the m largest ratios set to 1:
    `best_residual_ratio_p99`, a lower bound for every allocator meeting (a). "Never worse than
    pinv" needs the cases with r_both > r_pinv + 1e-6 among the m misses. Both targets together:
    the pinv-forced cases fit in m and the p99 with the rest of the misses is <= 1.25.
    """
    n = len(r_opt)
    una = r_opt >= ATTAINABLE
    n_una = int(una.sum())
    incompatible = r_both > RES_FACTOR * r_opt + RES_TOL_ABS  # same test as res_pass
    pinv_forced = r_both > r_pinv + RES_TOL_ABS
    m = math.floor((1.0 - COST_PASS) * n + 1e-9)
    n_inc_una = int(np.sum(incompatible & una))
    n_pinv = int(pinv_forced.sum())

    def best_p99(spent, budget):  # p99 ratio after `budget` more misses on the largest ratios
        x = np.where(spent, 1.0, r_both / np.where(una, r_opt, 1.0))[una]
        if budget > 0:
            x[np.argsort(x)[::-1][:budget]] = 1.0
        return pct(x, 99) if x.size else None

    ratio_only = best_p99(np.zeros(n, bool), m)
    ratio_p50 = pct(r_both[una] / r_opt[una], 50) if n_una else None
    both = best_p99(pinv_forced, m - n_pinv) if n_pinv <= m else None
    return {
        "cases": n,
        "unattainable": n_una,
        "incompatible_fraction": float(incompatible.mean()) if n else None,
        "incompatible_unattainable_fraction": n_inc_una / n_una if n_una else None,
        "cost_misses_allowed": m,
        # any allocator meeting (a) has r'Wr > 1.25 r_opt + 1e-6 on at least this fraction of
        # the unattainable cases, where (b) allows 1 %
        "implied_min_residual_fail_fraction": max(0, n_inc_una - m) / n_una if n_una else None,
        "best_residual_ratio_p99": ratio_only,
        "r_both_ratio_p50": ratio_p50,  # median r_both / r_opt, unattainable cases
        "pinv_forced_fraction": n_pinv / n if n else None,
        "can_meet_residual_ratio": ratio_only is None or ratio_only <= RES_FACTOR,
        "can_meet_not_worse_than_pinv": n_pinv <= m,
        "can_meet_both": n_pinv <= m and (both is None or both <= RES_FACTOR),
    }


def compatibility(P: Problem, cases, J_min, r_opt, ref, stride: int = 1, n_check: int = 24):
    """The compatibility check of targets (a) and (b) on `cases` (the warm demands): per case
    r_both by the central path, every `stride`-th case; `can_meet_both` over all and per
    configuration kind; solver checks (duality gap, SLSQP on `n_check` cases). JSON-ready."""
    t0 = time.perf_counter()
    idx = np.arange(0, len(cases), stride)
    sub = [cases[i] for i in idx]
    Jm, ro = np.asarray(J_min)[idx], np.asarray(r_opt)[idx]
    sol = min_residual_meeting_cost(P, sub, Jm)
    rb, rl = sol["r_both"], sol["r_lower"]
    pinv = make_allocator("pinv", P.vehicle)  # memoryless: depends on (lam, nu_d) only
    r_pinv = np.array([P.weighted_residual(pinv.allocate(nu, lam), nu, lam) for lam, nu in sub])
    out = {
        "cases_from": "warm",
        "stride": stride,
        "of_cases": len(cases),
        **can_meet_both(rb, ro, r_pinv),
    }
    kinds = np.array([config_kind(lam) for lam, _ in sub])
    out["by_kind"] = {
        k: can_meet_both(rb[kinds == k], ro[kinds == k], r_pinv[kinds == k])
        for k in sorted(set(kinds), key=lambda k: (k != "nominal", k))
    }
    thr = RES_FACTOR * ro + RES_TOL_ABS
    inc = rb > thr
    big = rb > RES_TOL_ABS
    # SLSQP on n_check cases, half incompatible, half compatible, evenly spread
    pick = [
        g[np.linspace(0, g.size - 1, min(g.size, n_check // 2)).astype(int)]
        for g in (np.flatnonzero(inc), np.flatnonzero(~inc))
        if g.size
    ]
    pick = np.concatenate(pick) if pick else np.array([], dtype=int)
    out["solver"] = {
        "method": "central path of eq. (17)'s barrier, bisection in t, batched Newton; dual bound",
        "max_relative_duality_gap": float(np.max(((rb - rl) / rb)[big], initial=0.0)),
        "undecided_cases": int(np.sum(inc & (rl <= thr))),  # the gap straddles the threshold
        "infeasible_outputs": int(np.sum(~sol["feasible"])),
        "cost_constraint_inactive": int(np.sum(sol["t"] == 0.0)),
        "slsqp": slsqp_check(P, [sub[i] for i in pick], Jm[pick], rb[pick], rl[pick], ref),
    }
    out["seconds"] = time.perf_counter() - t0
    return out


def _slsqp(P: Problem, lam, nu, c: float, x0) -> np.ndarray:
    """scipy SLSQP on min r'Wr s.t. J eq. (17) <= c inside the box, from x0; analytic gradients."""
    from scipy.optimize import minimize

    la = np.clip(np.asarray(lam, dtype=float), 0.0, 1.0)
    s0 = max(P.weighted_residual(x0, nu, lam), 1e-300)  # objective scaled to 1 at the start

    def f(u):
        return P.weighted_residual(u, nu, lam) / s0

    def df(u):  # d(r'Wr)/du = -2 Lambda A'W r
        return -2.0 * la * (P.A.T @ (P.W * P.residual(u, nu, lam))) / s0

    def g(u):
        return (c - P.cost(u, nu, lam)) / c

    def dg(u):  # eq. (18)
        return -P.gradient(u, nu, lam) / c

    # each barrier term of eq. (17) is >= mu/2 / d^2 at distance d from a bound: J <= c keeps every
    # u_i at least sqrt(mu / 2c) inside; bounds at half that do not cut the feasible set
    eps = 0.5 * math.sqrt(0.5 * DEFAULT_MU / c)
    res = minimize(
        f,
        x0,
        jac=df,
        method="SLSQP",
        bounds=[(eps, 1.0 - eps)] * 6,
        constraints=[{"type": "ineq", "fun": g, "jac": dg}],
        options={"ftol": 1e-15, "maxiter": 2000},
    )
    return res.x


def slsqp_check(P: Problem, cases, J_min, r_both, r_lower, ref) -> dict:
    """The central-path answer against a second method on a few cases: SLSQP (`_slsqp`) from
    the eq. (17) minimiser (`ref`, the reference allocator). Relative to max(r_both, 1e-6): the
    worst disagreement, the most SLSQP beat r_both by (>> 1e-9: r_both is not the minimum),
    how far it fell below the dual bound (> ~1e-12, SLSQP's constraint violation: a bug), and
    SLSQP's largest relative violation of J <= 1.05 J_min."""
    worst, beat, below, viol = 0.0, 0.0, 0.0, 0.0
    for (lam, nu), Jm, rb, rl in zip(cases, J_min, r_both, r_lower, strict=True):
        c = (1.0 + COST_SLACK) * Jm
        ref.reset()
        u = _slsqp(P, lam, nu, c, ref.allocate(nu, lam))
        r = P.weighted_residual(u, nu, lam)
        viol = max(viol, P.cost(u, nu, lam) / c - 1.0)
        scale = max(rb, RES_TOL_ABS)
        worst = max(worst, abs(r - rb) / scale)
        beat = max(beat, (rb - r) / scale)
        below = max(below, (rl - r) / scale)
    return {
        "cases": len(cases),
        "max_relative_disagreement": float(worst),
        "max_relative_improvement_by_slsqp": float(beat),
        "max_below_dual_bound": float(below),
        "max_cost_constraint_violation": float(viol),
    }


def run(seed: int, quick: bool) -> None:
    v = Vehicle()
    P = Problem(v)
    n_cold, n_seq, seq_len = (10, 1, 100) if quick else (40, 4, 100)
    cold, warm = case_set(seed, n_cold, n_seq, seq_len, v)
    ref = reference_allocator(v)
    flat_warm = [(lam, nu) for lam, seq in warm for nu in seq]
    print(f"cases: cold {len(cold)}, warm {len(flat_warm)} ({len(warm)} sequences)")

    ref_cold = references(P, ref, cold)
    ref_warm = references(P, ref, flat_warm)
    n_att = int(np.sum(ref_cold[1] < ATTAINABLE))
    print(f"attainable (cold set): {n_att}/{len(cold)}")
    k = compatibility(P, flat_warm, *ref_warm, ref)
    print(
        f"(a) and (b) together possible: {k['can_meet_both']}; any allocator meeting (a) has "
        f"r'Wr > 1.25 r_opt on >= {100 * k['implied_min_residual_fail_fraction']:.1f} % of the "
        f"unattainable warm cases (best p99 ratio {k['best_residual_ratio_p99']:.3g}); by kind: "
        + ", ".join(
            f"{name} {100 * d['implied_min_residual_fail_fraction']:.1f} %"
            for name, d in k["by_kind"].items()
        )
    )

    hdr = (
        f"{'allocator':<22}{'mode':<5}{'J/Jmin p50':>11}{'p99':>10}{'inf%':>6}"
        f"{'res/opt p50':>12}{'p99':>10}{'att res p50':>12}{'p99':>10}{'pass%':>7}"
        f"{'t p50 us':>9}{'p99':>7}{'acc%':>6}"
    )
    print(hdr)
    for label, name, opts in VARIANTS:
        for mode in ("cold", "warm"):
            alloc = make_allocator(name, v, **opts)
            cases, (J_min, r_opt) = (cold, ref_cold) if mode == "cold" else (flat_warm, ref_warm)
            ev = evaluate(alloc, mode, cold, warm)
            m = metrics(P, ev["u"], cases, J_min, r_opt)
            J, r, una = m["J"], m["r"], m["unattainable"]
            fin = np.isfinite(J)
            jr = J[fin] / J_min[fin]
            rr = r[una] / r_opt[una]
            t_us = ev["t_ns"] / 1e3
            acc_s = f"{100.0 * ev['accepted'] / len(cases):6.1f}" if name == "paper" else ""
            print(
                f"{label:<22}{mode:<5}{pct(jr, 50):11.4g} {pct(jr, 99):9.4g}"
                f"{100.0 * (1 - fin.mean()):6.1f}{pct(rr, 50):12.4g} {pct(rr, 99):9.4g}"
                f"{pct(r[~una], 50):12.3g} {pct(r[~una], 99):9.3g}"
                f"{100.0 * m['res_pass'].mean():7.1f}"
                f"{pct(t_us, 50):9.1f}{pct(t_us, 99):7.1f}{acc_s}"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="smaller case set")
    a = ap.parse_args()
    run(a.seed, a.quick)


if __name__ == "__main__":
    main()
