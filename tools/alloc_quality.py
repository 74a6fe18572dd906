"""Quality and speed of the allocators on a fixed seeded case set (prints the docs table).

Cases: nominal and each rotor at 0, 0.3, 0.7 effectiveness (19 configurations); demands around
hover, T in [0.6, 1.4] mg, L, M in +-1.5 N m, N in +-0.3 N m (attainable and unattainable).
Cold: each demand alone after reset(). Warm: sequences of slowly varying demands (linear ramps
between two random demands over 100 calls), warm-started over consecutive calls.

(a) J (17) over the true minimum of (17) (newton, converged tight);
(b) weighted residual r'W r (row-scaled) over the box-constrained optimum (lsq_linear, bvls);
(c) per-call time (median, p99);  (d) for paper: fraction of calls accepting a step.

Usage: .venv/bin/python tools/alloc_quality.py [--seed 1] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import lsq_linear

from hexftc.allocation import Problem, make_allocator
from hexftc.vehicle import G_M_S2, Vehicle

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
    ("paper(i_max=10,SI)", "paper", {"i_max": 10, "row_scaling": False}),  # ERRATA 4
    ("newton", "newton", {}),
    ("wls", "wls", {}),
    ("pinv", "pinv", {}),
]


def reference_allocator(v: Vehicle):
    """The converged minimiser of (17) used as J_min (newton, 200 iterations, tol 1e-22)."""
    return make_allocator("newton", v, max_iter=200, tol=1e-22)


def references(P: Problem, ref, cases) -> tuple[np.ndarray, np.ndarray]:
    """(J_min, r_opt) per case (lam, nu_d): min of (17) from hover, and the lsq_linear r'Wr."""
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
    """Per-case arrays: J (17), r'Wr, and the masks used by the table (see the module doc)."""
    J = np.array([P.cost(u, nu, lam) for u, (lam, nu) in zip(us, cases, strict=True)])
    r = np.array([P.weighted_residual(u, nu, lam) for u, (lam, nu) in zip(us, cases, strict=True)])
    return {
        "J": J,
        "r": r,
        "J_ratio": J / J_min,  # +inf where the output is on the box boundary
        "unattainable": r_opt >= ATTAINABLE,
        "res_pass": r <= 1.25 * r_opt + RES_TOL_ABS,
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
