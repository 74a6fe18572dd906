"""`newton`: the exact minimiser of eq. (17), damped Newton with backtracking inside the box.

Each iteration solves Hess J p = -grad J (Cholesky, scalar Python), limits the step to stay a
fraction `tau` of the way to the box boundary, and backtracks (Armijo, c = 1e-4) on J of eq. (17).
Stops when the Newton decrement -grad' p / 2 < tol, or after a full step with a decrement
< sqrt(tol) (quadratic convergence: the next one would be below tol). Warm-started: a few
iterations per call.

Two paths, the same numbers bit for bit (tests/test_jit_allocation.py): `_solve_pure`, scalar
Python on lists (the reference; HEXFTC_JIT=0), and `_solve_kernel`, the same operations in the
same order on a flat buffer, compiled by numba (hexftc.model.jit); as in paper.py, C pow() with
run-time exponents, and the pure path runs a call where CPython could raise.
"""

from __future__ import annotations

import math
from operator import mul as _mul

from hexftc.control.allocation import barrier
from hexftc.control.allocation.base import Allocator
from hexftc.control.allocation.common import chol_solve
from hexftc.control.config import NewtonOptions
from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.vehicle import Vehicle

_sumprod_at, _sum_at = jit.sumprod_at, jit.sum_at
_INF = math.inf

_NR = MAX_ROTORS
_L = jit.layout(
    "NewtonBuffer",
    nr=1,  # the vehicle's rotors
    G=_NR * _NR,  # A'WA, nr x nr (row stride nr)
    AW=4 * _NR,  # A'W, nr x 4 (row j: A[r, j] W[r])
    mu=1,
    half_mu=1,
    three_mu=1,
    tau=1,
    tol=1,
    quad_tol=1,  # sqrt(tol)
    lo=1,  # margin
    hi=1,  # 1 - margin
    max_iter=1,
    two=1,  # exponents, read at run time (paper.py: C pow(), never products)
    three=1,
    four=1,
    neumaier=1,  # 1.0: compensated sums (CPython >= 3.12's sum)
    Q=_NR * _NR,  # Lambda G Lambda
    q=_NR,  # Lambda A'W nu_s
    u=_NR,  # iterate, then the output
    g_ls=_NR,  # Q u - q
    inv_a=_NR,  # 1 / (1 - u)
    inv_b=_NR,  # 1 / u
    g=_NR,  # grad J
    H=_NR * _NR,  # Hess J (stride nr)
    C=_NR * _NR,  # its Cholesky factor (stride nr)
    y=_NR,  # forward substitution
    p=_NR,  # Newton step
    Qp=_NR,  # Q p
    trial=_NR,  # u + s p
    terms=_NR,  # summands of one sum
)


@jit.core
def _finite(x):
    """x neither inf nor NaN."""
    return abs(x) < _INF


@jit.core
def _chol_step(b, nr):
    """p = -H^-1 g (`common.chol_solve_loops`, the same operations in the same order)."""
    L = _L
    H, C, y, p, g = L.H, L.C, L.y, L.p, L.g
    for a in range(nr):
        ra, ha = C + nr * a, H + nr * a
        for k in range(a):
            rk, s = C + nr * k, b[ha + k]
            for m in range(k):
                s -= b[ra + m] * b[rk + m]
            b[ra + k] = s / b[rk + k]
        s = b[ha + a]
        for m in range(a):
            s -= b[ra + m] * b[ra + m]
        b[ra + a] = math.sqrt(1e-300 if s <= 0.0 else s)
    for a in range(nr):
        ra, s = C + nr * a, -b[g + a]
        for m in range(a):
            s -= b[ra + m] * b[y + m]
        b[y + a] = s / b[ra + a]
    for a in range(nr - 1, -1, -1):
        s = b[y + a]
        for m in range(a + 1, nr):
            s -= b[C + nr * m + a] * b[p + m]
        b[p + a] = s / b[C + (nr + 1) * a]


@jit.core
def _newton(b, nr, neumaier):
    """The iterations from u: returns (iterations, converged calls, backtracks), or iterations
    -1 where the pure path must run instead. The result is left in u."""
    L = _L
    Q, q, u, g_ls, g, H, p, T = L.Q, L.q, L.u, L.g_ls, L.g, L.H, L.p, L.trial
    inv_a, inv_b, terms = L.inv_a, L.inv_b, L.terms
    mu, half_mu, three_mu, tau = b[L.mu], b[L.half_mu], b[L.three_mu], b[L.tau]
    tol, quad_tol, three, four = b[L.tol], b[L.quad_tol], b[L.three], b[L.four]
    iterations = converged = backtracks = 0
    for _ in range(int(b[L.max_iter])):
        iterations += 1
        for i in range(nr):
            b[g_ls + i] = _sumprod_at(b, Q + nr * i, b, u, nr, neumaier) - b[q + i]
        for i in range(nr):
            x = b[u + i]
            da = 1.0 - x
            if da == 0.0 or x == 0.0:  # ZeroDivisionError in CPython
                return -1, 0, 0
            b[inv_a + i] = 1.0 / da
            b[inv_b + i] = 1.0 / x
        for i in range(nr):
            a, c = b[inv_a + i], b[inv_b + i]
            a3, c3 = math.pow(a, three), math.pow(c, three)
            if not (_finite(a3) and _finite(c3)):  # OverflowError (or NaN) in CPython
                return -1, 0, 0
            b[g + i] = b[g_ls + i] + mu * (a3 - c3)  # eq. (18)
        for i in range(nr * nr):
            b[H + i] = b[Q + i]
        for i in range(nr):
            a4, c4 = math.pow(b[inv_a + i], four), math.pow(b[inv_b + i], four)
            if not (_finite(a4) and _finite(c4)):
                return -1, 0, 0
            b[H + (nr + 1) * i] += three_mu * (a4 + c4)  # Hessian of eq. (17)
        _chol_step(b, nr)
        gp = _sumprod_at(b, g, b, p, nr, neumaier)
        dec = -0.5 * gp  # Newton decrement^2 / 2: predicted decrease of J
        if dec < tol:
            converged += 1
            break
        s = 1.0
        for i in range(nr):  # fraction to the boundary
            pi, ui = b[p + i], b[u + i]
            if pi < 0.0:
                t = -tau * ui / pi
                if t < s:
                    s = t
            elif pi > 0.0:
                t = tau * (1.0 - ui) / pi
                if t < s:
                    s = t
        for i in range(nr):
            b[L.Qp + i] = _sumprod_at(b, Q + nr * i, b, p, nr, neumaier)
        pQp = _sumprod_at(b, p, b, L.Qp, nr, neumaier)
        gls_p = _sumprod_at(b, g_ls, b, p, nr, neumaier)
        for i in range(nr):
            a, c = b[inv_a + i], b[inv_b + i]
            b[terms + i] = a * a + c * c
        Jb0 = half_mu * _sum_at(b, terms, nr, neumaier)
        decreased = False
        for _ in range(60):
            for i in range(nr):
                b[T + i] = b[u + i] + s * b[p + i]
            Jb1, ok = barrier.barrier_at(b, L.trial, L.terms, b[L.two], nr, neumaier)
            if not ok:
                return -1, 0, 0
            Jb1 = half_mu * Jb1
            if s * gls_p + 0.5 * s * s * pQp + (Jb1 - Jb0) <= 1e-4 * s * gp:
                decreased = True
                break
            backtracks += 1
            s *= 0.5
        if not decreased:
            break  # no decrease possible at machine precision
        for i in range(nr):
            b[u + i] = b[T + i]
        if s == 1.0 and dec < quad_tol:  # quadratic convergence: next dec < ~tol
            converged += 1
            break
    return iterations, converged, backtracks


def _solve_kernel(b, n0, n1, n2, n3, l0, l1, l2, l3, l4, l5, l6, l7, l8, l9, l10, l11,
                  s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11):  # fmt: skip
    """`NewtonAllocator._solve_pure` on buffer b (layout _L): nu_s = (n0..n3), lam (l0..,
    clipped) and the start (s0..), MAX_ROTORS of each (the first nr used). u goes to b[_L.u:].
    Returns (iterations, converged calls, backtracks); iterations -1: run the pure path."""
    L = _L
    nr = int(b[L.nr])
    neumaier = b[L.neumaier] != 0.0
    lam = (l0, l1, l2, l3, l4, l5, l6, l7, l8, l9, l10, l11)
    start = (s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11)
    barrier.quadratic_at(b, L.Q, L.q, L.G, L.AW, nr, n0, n1, n2, n3, lam)
    barrier.clip_start_at(b, L.u, start, nr, b[L.lo], b[L.hi])
    return _newton(b, nr, neumaier)


_SOLVE_COMPILED, _SOLVE_PURE = jit.kernel(_solve_kernel)


class NewtonAllocator(barrier.BarrierKernel, Allocator):
    """Options (`NewtonOptions`): max_iter (per call), tol (on the Newton decrement of J), mu,
    W, row_scaling, margin (warm starts are moved at least `margin` inside the box), tau
    (fraction to boundary)."""

    name = "newton"
    Options = NewtonOptions
    stat_keys = ("calls", "iterations", "converged_calls", "backtracks")

    def __init__(self, vehicle: Vehicle | None = None, options: NewtonOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        o = self.options
        self.max_iter, self.tol, self.mu = o.max_iter, o.tol, o.mu
        self.margin, self.tau = o.margin, o.tau
        self._quad_tol = self.tol**0.5
        self._idx = list(range(self.n_rotors))
        self._init_kernel(_L, _SOLVE_COMPILED, dict(
            three_mu=[3.0 * self.mu], tau=[self.tau], tol=[self.tol], quad_tol=[self._quad_tol],
            max_iter=[self.max_iter], four=[4.0],
        ))  # fmt: skip

    def _count(self, iterations, converged, backtracks) -> None:
        st = self.stats
        st["iterations"] += iterations
        st["converged_calls"] += converged
        st["backtracks"] += backtracks

    def _solve_pure(self, nu_s, lam, start):
        """Damped Newton in scalar Python on lists: the reference the kernel reproduces."""
        Q, q, _ = self.problem.quadratic(nu_s, lam)
        mu, half_mu, tau = self.mu, 0.5 * self.mu, self.tau
        three_mu = 3.0 * mu
        lo, hi = self.margin, 1.0 - self.margin
        u = [lo if x <= lo else (hi if x >= hi else x) for x in start]
        st = self.stats
        for _ in range(self.max_iter):
            st["iterations"] += 1
            g_ls = [sum(map(_mul, Qi, u)) - qi for Qi, qi in zip(Q, q, strict=True)]
            inv_a = [1.0 / (1.0 - x) for x in u]
            inv_b = [1.0 / x for x in u]
            g = [
                gi + mu * (a**3 - b**3) for gi, a, b in zip(g_ls, inv_a, inv_b, strict=True)
            ]  # eq. (18)
            H = [list(Qi) for Qi in Q]
            for i in self._idx:
                H[i][i] += three_mu * (inv_a[i] ** 4 + inv_b[i] ** 4)  # Hessian of eq. (17)
            p = chol_solve(H, [-gi for gi in g], self._idx)
            gp = sum(map(_mul, g, p))
            dec = -0.5 * gp  # Newton decrement^2 / 2: predicted decrease of J
            if dec < self.tol:
                st["converged_calls"] += 1
                break
            s = 1.0
            for pi, ui in zip(p, u, strict=True):  # fraction to the boundary
                if pi < 0.0:
                    t = -tau * ui / pi
                    if t < s:
                        s = t
                elif pi > 0.0:
                    t = tau * (1.0 - ui) / pi
                    if t < s:
                        s = t
            pQp = sum(map(_mul, p, [sum(map(_mul, Qi, p)) for Qi in Q]))
            gls_p = sum(map(_mul, g_ls, p))
            Jb0 = half_mu * sum([a * a + b * b for a, b in zip(inv_a, inv_b, strict=True)])
            for _ in range(60):
                trial = [ui + s * pi for ui, pi in zip(u, p, strict=True)]
                Jb1 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in trial])
                if s * gls_p + 0.5 * s * s * pQp + (Jb1 - Jb0) <= 1e-4 * s * gp:
                    break
                st["backtracks"] += 1
                s *= 0.5
            else:
                break  # no decrease possible at machine precision
            u = trial
            if s == 1.0 and dec < self._quad_tol:  # quadratic convergence: next dec < ~tol
                st["converged_calls"] += 1
                break
        return u
