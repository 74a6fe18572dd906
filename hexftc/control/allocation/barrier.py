"""What the compiled paths of the two eq. (17) solvers share (`paper.py`, Fig. 5; `newton.py`).

Kernel cores on a flat buffer, each taking its fields' offsets (the two buffers' layouts
differ): Q and q of eq. (17) (`quadratic_at`, as `Problem.quadratic`), the warm start clipped
into the box (`clip_start_at`), and the barrier sum of eq. (17) (`barrier_at`, C pow() with a
run-time exponent and CPython's sum(), so the kernel is the pure path bit for bit). And the
Python side of calling such a kernel (`BarrierKernel`): the buffer filled from the problem,
nu_s, lam and the start passed as MAX_ROTORS scalars each, the pure path run where the kernel
says CPython could raise, the kernel's counts into the allocator's stats.
"""

from __future__ import annotations

import math

from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS

TINY = 2.2250738585072014e-308  # the smallest normal double
_INF = math.inf
_sum_at = jit.sum_at
PAD = (0.0,) * MAX_ROTORS  # lam and the start are passed as MAX_ROTORS scalars (nr, then zeros)


@jit.core
def quadratic_at(b, Q, q, G, AW, nr, n0, n1, n2, n3, lam):
    """b[Q:] = Lambda G Lambda and b[q:] = Lambda A'W nu_s (`Problem.quadratic`, the same order);
    G (nr x nr) and AW (nr x 4) row-major at their offsets."""
    for i in range(nr):
        li, row = lam[i], nr * i
        for j in range(nr):
            b[Q + row + j] = li * lam[j] * b[G + row + j]
        aw = AW + 4 * i
        b[q + i] = li * (b[aw] * n0 + b[aw + 1] * n1 + b[aw + 2] * n2 + b[aw + 3] * n3)


@jit.core
def clip_start_at(b, u, start, nr, lo, hi):
    """b[u : u + nr] = the start clipped to [lo, hi] (the pure paths' list comprehension)."""
    for i in range(nr):
        x = start[i]
        b[u + i] = lo if x <= lo else (hi if x >= hi else x)


@jit.core
def barrier_at(b, x, terms, two, nr, neumaier):
    """sum of 1/(1 - x)^2 + 1/x^2 over b[x : x + nr] (eq. (17) without mu/2; the summands left
    at b[terms:]), and False where CPython may raise (a power not a finite normal number)."""
    for i in range(nr):
        xi = b[x + i]
        pa = math.pow(1.0 - xi, two)
        pb = math.pow(xi, two)
        if not (pa >= TINY and pb >= TINY and pa < _INF and pb < _INF):
            return 0.0, False
        b[terms + i] = 1.0 / pa + 1.0 / pb
    return _sum_at(b, terms, nr, neumaier), True


class BarrierKernel:
    """Mixin of an `Allocator` with a compiled solver: `_kernel(b, n0..n3, lam x MAX_ROTORS,
    start x MAX_ROTORS)` returning counts (the first -1: run `_solve_pure`), `_count(*counts)`
    adding them to the stats, and a layout with the fields filled here (nr, G, AW, mu, half_mu,
    lo, hi, two, three, neumaier, u)."""

    def _init_kernel(self, layout, kernel, fields: dict) -> None:
        """The buffer of `layout` filled with the shared fields and `fields` (name -> values,
        per-rotor fields their first values); `kernel` the compiled solver (None: pure path)."""
        compiled = jit.use_jit()
        self._kernel = kernel if compiled else None
        n = self.n_rotors
        self._pad = PAD[n:]
        self._b = b = jit.new_buffer(layout, compiled)
        P = self.problem
        fields = dict(
            nr=[n],
            G=[x for row in P._G for x in row],
            AW=[x for row in P._AW for x in row],
            mu=[self.mu],
            half_mu=[0.5 * self.mu],
            lo=[self.margin],
            hi=[1.0 - self.margin],
            two=[2.0],
            three=[3.0],
            neumaier=[1.0 if jit.PY_SUM_NEUMAIER else 0.0],
            **fields,
        )
        for name, vals in fields.items():
            off = getattr(layout, name)
            b[off : off + len(vals)] = [float(x) for x in vals]
        self._u_view = None if type(b) is list else b[layout.u : layout.u + n]

    def _solve(self, nu_s, lam, start):
        kernel = self._kernel
        if kernel is None:
            return self._solve_pure(nu_s, lam, start)
        n0, n1, n2, n3 = nu_s
        pad = self._pad
        counts = kernel(self._b, n0, n1, n2, n3, *lam, *pad, *start, *pad)
        if counts[0] < 0:  # where CPython may raise: the reference decides
            return self._solve_pure(nu_s, lam, start)
        self._count(*counts)
        return self._u_view.tolist()

    def warm_up(self) -> None:
        """Load (or compile) the kernel: one hover allocation on a scratch copy of the buffer."""
        if self._kernel is None:
            return
        T = float(self.vehicle.hover_thrust_N)
        ones = [1.0] * self.n_rotors
        nu_s = self.problem.nu_s_fast((T, 0.0, 0.0, 0.0), ones)
        pad = self._pad
        self._kernel(self._b.copy(), *nu_s, *ones, *pad, *self.u_neutral, *pad)
