"""2. Allocation quality on the seeded case set of tools/alloc_quality.py (cold, warm): J eq. (17)
over its true minimum, r'Wr over the lsq_linear optimum, fraction not worse than pinv, per-call
time, and whether any allocator meets the cost and residual targets together."""

from __future__ import annotations

import math

import alloc_quality as aq  # tools/alloc_quality.py: case set and references
import numpy as np

from hexftc.control.allocation import Problem, make_allocator
from hexftc.model.vehicle import Vehicle

from .common import Size, finite_or_none, pct


def bench_allocation(size: Size, seed: int = 1) -> dict:
    v = Vehicle()
    P = Problem(v)
    n_cold, n_seq, seq_len = size.alloc_cases
    cold, warm = aq.case_set(seed, n_cold, n_seq, seq_len, v)
    flat_warm = [(lam, nu) for lam, seq in warm for nu in seq]
    ref = aq.reference_allocator(v)
    refs = {"cold": aq.references(P, ref, cold), "warm": aq.references(P, ref, flat_warm)}
    cases = {"cold": cold, "warm": flat_warm}
    k = size.alloc_check_stride
    check = reference_check(P, cold[::k], refs["cold"][0][::k])
    # pinv per case, the "never worse than pinv" baseline (same mode)
    r_pinv = {}
    for mode in ("cold", "warm"):
        ev = aq.evaluate(make_allocator("pinv", v), mode, cold, warm, repeats=1)
        r_pinv[mode] = aq.metrics(P, ev["u"], cases[mode], *refs[mode])["r"]
    out = {}
    for label, name, opts in aq.VARIANTS:
        entry = {"allocator": name, "options": opts}
        for mode in ("warm", "cold"):
            ev = aq.evaluate(make_allocator(name, v, **opts), mode, cold, warm)
            m = aq.metrics(P, ev["u"], cases[mode], *refs[mode])
            d = quality(m, refs[mode][1], r_pinv[mode], ev, name)
            if mode == "warm":
                entry.update(d)
            else:
                entry["cold"] = d
        out[label] = entry
    att = int(np.sum(refs["cold"][1] < aq.ATTAINABLE))
    # can any allocator meet (a) and (b) together? On the warm demands (the targets' set)
    compat = aq.compatibility(P, flat_warm, *refs["warm"], ref, n_check=size.compat_checks)
    meta = {
        "cases_cold": len(cold),
        "cases_warm": len(flat_warm),
        "warm_sequences": len(warm),
        "attainable_cold": att,
        "reference_check": check,
    }
    return {"cases": meta, "allocators": out, "compatibility": compat}


def quality(m: dict, r_opt, r_pinv, ev: dict, name: str) -> dict:
    """The allocation keys of the JSON from per-case metrics (definitions: docs/benchmarks.md)."""
    jr, una, r = m["J_ratio"], m["unattainable"], m["r"]
    fin = np.isfinite(jr)
    rr = r[una] / r_opt[una]
    t_us = ev["t_ns"] / 1e3
    d = {
        # J/J_min over all cases (boundary outputs count as +inf): p99 null when > 1 % are inf.
        "cost_ratio_p99": finite_or_none(pct(jr, 99)),
        "cost_ratio_p50": finite_or_none(pct(jr, 50)),
        "cost_ratio_p99_finite": pct(jr[fin], 99) if fin.any() else None,
        "cost_boundary_fraction": float(1.0 - fin.mean()),
        "cost_within_5pct_fraction": float(np.mean(jr <= 1.05)),
        "residual_ratio_p99": pct(rr, 99),
        "residual_ratio_p50": pct(rr, 50),
        "residual_attainable_p99": pct(r[~una], 99),
        "residual_pass_fraction": float(m["res_pass"].mean()),
        "worse_than_pinv_fraction": float(np.mean(r > r_pinv + aq.RES_TOL_ABS)),
        "step_us_median": pct(t_us, 50),
        "step_us_p99": pct(t_us, 99),
    }
    if name == "paper":
        d["accepted_step_fraction"] = ev["accepted"] / len(t_us)
    return d


def reference_check(P: Problem, cases, J_ref) -> dict:
    """Is the newton reference the true minimum of eq. (17)? scipy minimize (L-BFGS-B, tight) from
    hover and from the reference on a subset; reports the largest relative improvement found."""
    from scipy.optimize import minimize

    eps = 1e-9
    worst = 0.0
    for (lam, nu), J0 in zip(cases, J_ref, strict=True):
        for x0 in (np.full(6, P.vehicle.u_bar_hover), None):
            if x0 is None:
                ref = aq.reference_allocator(P.vehicle)
                x0 = np.clip(ref.allocate(nu, lam), eps, 1 - eps)
            res = minimize(
                P.cost,
                x0,
                args=(nu, lam),
                jac=P.gradient,
                method="L-BFGS-B",
                bounds=[(eps, 1 - eps)] * 6,
                options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000},
            )
            J = P.cost(res.x, nu, lam)
            if math.isfinite(J):
                worst = max(worst, (J0 - J) / J0)
    return {"cases": len(cases), "max_relative_improvement_by_scipy": worst}
