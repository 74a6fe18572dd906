"""`paper`: gradient descent on eq. (17) with Armijo-Goldstein backtracking (section 4.1, Fig. 5).

Fig. 5 as read in errata: k_max outer steps; each tries s = eps, then s *= alpha, at most i_max
trials, until J(u + s d) <= J(u) + c s grad' d with d = -grad J eq. (18); a step that never passes
is skipped. Trial points outside the open box (0, 1)^N have J = inf and fail. Table 1 values by
default; `row_scaling=True` applies errata 4's fix (with False, the literal SI version never
accepts a step).

Two paths, the same numbers bit for bit (tests/test_jit_allocation.py): `_solve_pure`, scalar
Python on lists (the reference; HEXFTC_JIT=0), and `_solve_kernel`, the same operations in the
same order on a flat buffer, compiled by numba (hexftc.model.jit).
"""

from __future__ import annotations

import math
from operator import mul as _mul

from hexftc.control.allocation import barrier
from hexftc.control.allocation.base import Allocator
from hexftc.control.config import PaperOptions
from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.vehicle import Vehicle

# -- the compiled path ---------------------------------------------------------------------------
# `_solve_kernel` reproduces `_solve_pure`: CPython's sum() as `jit.sumprod_at`/`jit.sum_at`
# (Neumaier from 3.12), min()/max() as left-to-right scans (NaN semantics included), and x ** k
# as C pow(), which CPython's float ** int calls (numba's x ** 2 is x * x: it rounds differently
# in ~1 of 1000 cases). The exponents are read from the buffer, so LLVM cannot fold pow(x, 2.0)
# into x * x. Where the pure path could raise (a power that is 0 or subnormal: OverflowError or
# ZeroDivisionError in CPython) or meets a NaN there, the kernel gives up (returns -1) and the
# pure path runs that call instead.
_sumprod_at = jit.sumprod_at
_TINY = barrier.TINY

_NR = MAX_ROTORS
_L = jit.layout(
    "PaperBuffer",
    nr=1,  # the vehicle's rotors
    G=_NR * _NR,  # A'WA, nr x nr (row stride nr)
    AW=4 * _NR,  # A'W, nr x 4 (row j: A[r, j] W[r])
    mu=1,
    half_mu=1,
    c=1,
    alpha=1,
    eps=1,
    g_tol2=1,
    lo=1,  # margin
    hi=1,  # 1 - margin
    k_max=1,
    i_max=1,
    two=1,  # the exponents of eqs. (17)-(18), read at run time (see above)
    three=1,
    neumaier=1,  # 1.0: compensated sums (CPython >= 3.12's sum)
    Q=_NR * _NR,  # Lambda G Lambda
    q=_NR,  # Lambda A'W nu_s
    u=_NR,  # iterate, then the output
    g_ls=_NR,  # Q u - q
    d=_NR,  # -grad J
    Qd=_NR,  # Q d
    trial=_NR,  # u + s d
    terms=_NR,  # barrier terms of one point
)


@jit.core
def _descend(b, nr, neumaier):
    """Fig. 5 from u: returns (iterations, line-search trials, accepted steps), or iterations
    -1 where the pure path must run instead. The result is left in u."""
    L = _L
    Q, q, u, g_ls, d, Qd, T = L.Q, L.q, L.u, L.g_ls, L.d, L.Qd, L.trial
    mu, half_mu, c, alpha = b[L.mu], b[L.half_mu], b[L.c], b[L.alpha]
    eps, g_tol2, three = b[L.eps], b[L.g_tol2], b[L.three]
    i_max = int(b[L.i_max])
    iterations = trials = accepted = 0
    for _ in range(int(b[L.k_max])):
        iterations += 1
        for i in range(nr):
            b[g_ls + i] = _sumprod_at(b, Q + nr * i, b, u, nr, neumaier) - b[q + i]
        for i in range(nr):
            x = b[u + i]
            pa = math.pow(1.0 - x, three)
            pb = math.pow(x, three)
            if not (pa >= _TINY and pb >= _TINY):
                return -1, 0, 0
            b[d + i] = -(b[g_ls + i] + mu * (1.0 / pa - 1.0 / pb))  # -grad J eq. (18)
        gd = -_sumprod_at(b, d, b, d, nr, neumaier)  # grad' d
        if gd == 0.0 or -gd <= g_tol2:
            break
        gls_d = _sumprod_at(b, g_ls, b, d, nr, neumaier)
        for i in range(nr):
            b[Qd + i] = _sumprod_at(b, Q + nr * i, b, d, nr, neumaier)
        dQd = _sumprod_at(b, d, b, Qd, nr, neumaier)
        Jb0, ok = barrier.barrier_at(b, u, L.terms, b[L.two], nr, neumaier)
        if not ok:
            return -1, 0, 0
        Jb0 = half_mu * Jb0  # barrier eq. (17)
        s = eps
        for _ in range(i_max):
            trials += 1
            for i in range(nr):
                b[T + i] = b[u + i] + s * b[d + i]
            lo = hi = b[T]  # min(trial), max(trial)
            for i in range(1, nr):
                x = b[T + i]
                if x < lo:
                    lo = x
                if x > hi:
                    hi = x
            if lo > 0.0 and hi < 1.0:
                Jb1, ok = barrier.barrier_at(b, T, L.terms, b[L.two], nr, neumaier)
                if not ok:
                    return -1, 0, 0
                Jb1 = half_mu * Jb1
                dJ = s * gls_d + 0.5 * s * s * dQd + (Jb1 - Jb0)  # J(u + s d) - J(u), eq. (17)
                if dJ <= c * s * gd:  # Armijo-Goldstein
                    for i in range(nr):
                        b[u + i] = b[T + i]
                    accepted += 1
                    break
            s *= alpha
    return iterations, trials, accepted


def _solve_kernel(b, n0, n1, n2, n3, l0, l1, l2, l3, l4, l5, l6, l7, l8, l9, l10, l11,
                  s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11):  # fmt: skip
    """`PaperAllocator._solve_pure` on buffer b (layout _L): nu_s = (n0..n3), lam (l0..,
    clipped) and the start (s0..), MAX_ROTORS of each (the first nr used). u goes to b[_L.u:].
    Returns (iterations, trials, accepted steps); iterations -1: run the pure path instead."""
    L = _L
    nr = int(b[L.nr])
    neumaier = b[L.neumaier] != 0.0
    lam = (l0, l1, l2, l3, l4, l5, l6, l7, l8, l9, l10, l11)
    start = (s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11)
    barrier.quadratic_at(b, L.Q, L.q, L.G, L.AW, nr, n0, n1, n2, n3, lam)
    barrier.clip_start_at(b, L.u, start, nr, b[L.lo], b[L.hi])
    return _descend(b, nr, neumaier)


_SOLVE_COMPILED, _SOLVE_PURE = jit.kernel(_solve_kernel)


class PaperAllocator(barrier.BarrierKernel, Allocator):
    """Options (`PaperOptions`): k_max, i_max, eps, alpha, c, mu, W, row_scaling, margin (warm
    starts are moved at least `margin` inside the box, where the barrier is finite), g_tol (stop
    when ||grad J||_2 <= g_tol; 0, the default, is Fig. 5: no stop criterion)."""

    name = "paper"
    Options = PaperOptions
    stat_keys = (
        "calls",
        "calls_with_an_accepted_step",
        "iterations",
        "accepted_steps",
        "line_search_trials",
    )

    def __init__(self, vehicle: Vehicle | None = None, options: PaperOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        o = self.options
        self.k_max, self.i_max = o.k_max, o.i_max
        self.eps, self.alpha, self.c, self.mu = o.eps, o.alpha, o.c, o.mu
        self.margin, self.g_tol = o.margin, o.g_tol
        self._init_kernel(_L, _SOLVE_COMPILED, dict(
            c=[self.c], alpha=[self.alpha], eps=[self.eps], g_tol2=[self.g_tol * self.g_tol],
            k_max=[self.k_max], i_max=[self.i_max],
        ))  # fmt: skip

    def _count(self, iterations, trials, accepted) -> None:
        st = self.stats
        st["iterations"] += iterations
        st["line_search_trials"] += trials
        st["accepted_steps"] += accepted
        if accepted:
            st["calls_with_an_accepted_step"] += 1

    def _solve_pure(self, nu_s, lam, start):
        """Fig. 5 in scalar Python on lists: the reference the kernel reproduces."""
        Q, q, _ = self.problem.quadratic(nu_s, lam)
        mu, half_mu, c, alpha = self.mu, 0.5 * self.mu, self.c, self.alpha
        eps, i_max, g_tol2 = self.eps, self.i_max, self.g_tol * self.g_tol
        lo, hi = self.margin, 1.0 - self.margin
        u = [lo if x <= lo else (hi if x >= hi else x) for x in start]
        st = self.stats
        accepted_any = False
        iterations = trials = accepted = 0
        for _ in range(self.k_max):
            iterations += 1
            g_ls = [sum(map(_mul, Qi, u)) - qi for Qi, qi in zip(Q, q, strict=True)]  # eq. (18)
            d = [
                -(gi + mu * (1.0 / (1.0 - x) ** 3 - 1.0 / x**3))
                for gi, x in zip(g_ls, u, strict=True)
            ]  # -grad J eq. (18)
            gd = -sum(map(_mul, d, d))  # grad' d
            if gd == 0.0 or -gd <= g_tol2:  # g_tol = 0 (default): Fig. 5, no stop criterion
                break
            gls_d = sum(map(_mul, g_ls, d))
            dQd = sum(map(_mul, d, [sum(map(_mul, Qi, d)) for Qi in Q]))
            Jb0 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in u])  # barrier (17)
            s = eps
            for _ in range(i_max):
                trials += 1
                trial = [ui + s * di for ui, di in zip(u, d, strict=True)]
                if min(trial) > 0.0 and max(trial) < 1.0:
                    Jb1 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in trial])
                    dJ = s * gls_d + 0.5 * s * s * dQd + (Jb1 - Jb0)  # J(u + s d) - J(u), (17)
                    if dJ <= c * s * gd:  # Armijo-Goldstein
                        u = trial
                        accepted_any = True
                        accepted += 1
                        break
                s *= alpha
        st["iterations"] += iterations
        st["line_search_trials"] += trials
        st["accepted_steps"] += accepted
        if accepted_any:
            st["calls_with_an_accepted_step"] += 1
        return u
