"""`wls`: active-set solver of the box-constrained weighted least-squares allocation.

    min over u_bar in [0, 1]^N of gamma ||W^(1/2) (nu_s - A Lambda u_bar)||^2 + ||u_bar - u_pref||^2

(Haerkegaard 2002's WLS with W_u = I, W_v = W; A, nu_s the row-scaled problem of common.py). The
small secondary term picks one solution among the redundant ones (u_pref = hover command by
default). Unlike the barrier of eq. (17) it reaches the bounds. Primal active-set method on the
normal equations H u = c, H = gamma Lambda G Lambda + I, c = gamma q + u_pref; warm-started
from the previous solution and its active set (entries exactly at 0 or 1). H depends on lam only
and is kept from the last call while lam is unchanged (29 % of the paper scenario's steps); gamma,
G are fixed at construction.

One source (hexftc.model.jit): `_allocate` and the functions it calls are the solver, compiled
by numba or run as they are under CPython (HEXFTC_JIT=0); constants and work arrays live in one
flat buffer (layout `_L`). One call per `allocate_fast`: problem setup (lam and start clipping,
the demand of eq. (16), H, c), the active-set iterations, the output guard of
`Allocator.allocate_fast`. Checked against scipy's lsq_linear and the recorded references
(tests/test_allocation.py).
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.control.allocation.base import Allocator
from hexftc.control.config import WlsOptions
from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.vehicle import Vehicle

# sum() of floats is compensated (Neumaier) from CPython 3.12 on; the KKT sums follow this
# interpreter's flavour (`jit.sumprod_at`), as the pure path's sum() did before the kernel.
_NEUMAIER_SUM = jit.PY_SUM_NEUMAIER
_clip01, _sumprod_at = jit.clip01_py, jit.sumprod_at

# The solver's buffer: constants (set once), then the per-call work arrays. Per-rotor fields have
# room for MAX_ROTORS (the vehicle's nr = LI.nr are used); matrices are stored compact, row
# stride nr, so one compiled kernel serves every airframe.
_NR = MAX_ROTORS
_L = jit.layout(
    "WlsBuffer",
    P=4 * _NR,  # D^-1 B diag(u_min), 4 x nr: the offset of eq. (16) is P lam
    inv_scale=4,  # D^-1 (row scaling, errata 4)
    clip=4,  # demand bound (scaled units)
    G=_NR * _NR,  # A'WA, nr x nr
    AW=4 * _NR,  # A'W, nr x 4 (row j: A[r, j] W[r])
    u_pref=_NR,
    gamma=1,
    tol=1,  # multiplier tolerance (scaled gradient units)
    max_iter=1,
    neumaier=1,  # 1.0: compensated KKT sums (CPython >= 3.12's sum)
    lam=_NR,  # lam_hat clipped to [0, 1]
    start=_NR,  # warm start clipped to [0, 1]
    nu_s=4,  # scaled demand of eq. (16)
    H=_NR * _NR,  # gamma Lambda G Lambda + I
    H_lam=_NR,  # the lam H was built for
    H_ok=1,  # 1.0 once H is built (0 after reset)
    c=_NR,  # gamma Lambda A'W nu_s + u_pref
    u=_NR,  # iterate, then the output u_bar
    rhs=_NR,  # right-hand side of the free subproblem
    x=_NR,  # its solution (aligned with free)
    chol=_NR * _NR,  # Cholesky factor of H[free, free] (stride nr)
)
# ... and its integer buffer (the rotor count, the working set and the free indices).
_LI = jit.layout(
    "WlsIndex",
    nr=1,  # the vehicle's rotors
    ws=_NR,  # working set: -1 at the lower bound, +1 at the upper, 0 free
    free=_NR,  # indices of the free entries (the first nf)
)
PAD = (0.0,) * _NR  # lam_hat and the start are passed as _NR scalars each (nr, then zeros)


@jit.core
def _demand(b, r, n, nr):
    """Row r of nu_s = D^-1 (clip(nu_d) - nu_offset(lam)), eq. (16); n = nu_d[r] (N or N m)."""
    P, lam = _L.P + nr * r, _L.lam
    o = b[P] * b[lam]
    for j in range(1, nr):
        o += b[P + j] * b[lam + j]
    k, ns = b[_L.clip + r], n * b[_L.inv_scale + r]
    b[_L.nu_s + r] = (k if ns >= k else (-k if ns <= -k else ns)) - o


@jit.core
def _normal_matrix(b, nr):
    """H = gamma Lambda G Lambda + I, unless it is already built for this lam."""
    H, G, lam, H_lam = _L.H, _L.G, _L.lam, _L.H_lam
    if b[_L.H_ok] != 0.0:
        same = True
        for i in range(nr):
            if b[lam + i] != b[H_lam + i]:
                same = False
        if same:
            return
    gam = b[_L.gamma]
    for i in range(nr):
        g, row = gam * b[lam + i], nr * i
        for j in range(nr):
            b[H + row + j] = g * b[lam + j] * b[G + row + j]
        b[H + row + i] += 1.0
        b[H_lam + i] = b[lam + i]
    b[_L.H_ok] = 1.0


@jit.core
def _setup(b, n0, n1, n2, n3, lam_hat, start_u, nr):
    """lam and start (clipped to [0, 1]) into b, nu_s, H and c = gamma Lambda A'W nu_s +
    u_pref."""
    lam, start, nu_s, AW, c, u_pref = _L.lam, _L.start, _L.nu_s, _L.AW, _L.c, _L.u_pref
    for i in range(nr):
        b[lam + i] = lam_hat[i]
        b[start + i] = start_u[i]
    _demand(b, 0, n0, nr)
    _demand(b, 1, n1, nr)
    _demand(b, 2, n2, nr)
    _demand(b, 3, n3, nr)
    _normal_matrix(b, nr)
    gam = b[_L.gamma]
    for i in range(nr):
        aw = AW + 4 * i
        a = b[aw] * b[nu_s] + b[aw + 1] * b[nu_s + 1] + b[aw + 2] * b[nu_s + 2]
        a = a + b[aw + 3] * b[nu_s + 3]
        b[c + i] = gam * b[lam + i] * a + b[u_pref + i]


@jit.core
def _free_rhs(b, ib, nr):
    """Collects the free indices; rhs = c - H[:, bound] u[bound] on them. Returns their number."""
    L, LI = _L, _LI
    ws, free, H, u = LI.ws, LI.free, L.H, L.u
    nf = 0
    for i in range(nr):
        if ib[ws + i] == 0:
            ib[free + nf] = i
            nf += 1
    for a in range(nf):
        i = ib[free + a]
        hi, s = H + nr * i, 0.0
        for j in range(nr):
            if ib[ws + j] != 0:
                s += b[hi + j] * b[u + j]
        b[L.rhs + i] = b[L.c + i] - s
    return nf


@jit.core
def _cholesky(b, ib, nf, nr):
    """chol = the lower Cholesky factor of H[free, free] (a singular pivot becomes 1e-300)."""
    C, H, free = _L.chol, _L.H, _LI.free
    for a in range(nf):
        ra, ha = C + nr * a, H + nr * ib[free + a]
        for k in range(a):
            rk, s = C + nr * k, b[ha + ib[free + k]]
            for m in range(k):
                s -= b[ra + m] * b[rk + m]
            b[ra + k] = s / b[rk + k]
        s = b[ha + ib[free + a]]
        for m in range(a):
            s -= b[ra + m] * b[ra + m]
        b[ra + a] = math.sqrt(1e-300 if s <= 0.0 else s)


@jit.core
def _chol_solve(b, ib, nf, nr):
    """x = H[free, free]^-1 rhs[free] from the factor: forward, then back substitution."""
    C, x, rhs, free = _L.chol, _L.x, _L.rhs, _LI.free
    for a in range(nf):
        ra, s = C + nr * a, b[rhs + ib[free + a]]
        for m in range(a):
            s -= b[ra + m] * b[x + m]
        b[x + a] = s / b[ra + a]
    for a in range(nf - 1, -1, -1):
        s = b[x + a]
        for m in range(a + 1, nf):
            s -= b[C + nr * m + a] * b[x + m]
        b[x + a] = s / b[C + (nr + 1) * a]


@jit.core
def _step_to_box(b, ib, nf):
    """Largest step in [0, 1] from u towards x that stays in the box, and the entry that blocks
    it (-1 if x is feasible). Returns (step, block, x[block])."""
    u, x, free = _L.u, _L.x, _LI.free
    step, block, xb = 1.0, -1, 0.0
    for a in range(nf):
        i, xi = ib[free + a], b[x + a]
        if xi < 0.0:
            ui = b[u + i]
            t = ui / (ui - xi)
            if t < step:
                step, block, xb = t, i, xi
        elif xi > 1.0:
            ui = b[u + i]
            t = (1.0 - ui) / (xi - ui)
            if t < step:
                step, block, xb = t, i, xi
    return step, block, xb


@jit.core
def _worst_multiplier(b, ib, nr):
    """The active bound whose multiplier (from the gradient H u - c) is most negative below
    -tol: it leaves the working set. -1 if none (u is optimal)."""
    L, ws = _L, _LI.ws
    neumaier = b[L.neumaier] != 0.0
    worst, worst_i = -b[L.tol], -1
    for i in range(nr):
        w = ib[ws + i]
        if w != 0:
            g = _sumprod_at(b, L.H + nr * i, b, L.u, nr, neumaier) - b[L.c + i]
            m = g if w < 0 else -g
            if m < worst:
                worst, worst_i = m, i
    return worst_i


@jit.core
def _active_set(b, ib, nr):
    """Primal active-set iterations from u = start, the working set its entries at a bound.
    Returns (iterations, converged)."""
    u, x, start, ws, free = _L.u, _L.x, _L.start, _LI.ws, _LI.free
    for i in range(nr):
        ui = b[start + i]
        b[u + i] = ui
        ib[ws + i] = -1 if ui <= 0.0 else (1 if ui >= 1.0 else 0)
    max_iter = int(b[_L.max_iter])
    for it in range(1, max_iter + 1):
        nf = _free_rhs(b, ib, nr)
        if nf > 0:
            _cholesky(b, ib, nf, nr)
            _chol_solve(b, ib, nf, nr)  # optimum on the free entries, the bound ones fixed
        step, block, xb = _step_to_box(b, ib, nf)
        if block >= 0:  # move to the box boundary; the blocking entry becomes bound
            for a in range(nf):
                i = ib[free + a]
                b[u + i] += step * (b[x + a] - b[u + i])
            b[u + block] = 0.0 if xb < 0.0 else 1.0
            ib[ws + block] = -1 if b[u + block] == 0.0 else 1
            continue
        for a in range(nf):
            b[u + ib[free + a]] = b[x + a]
        worst = _worst_multiplier(b, ib, nr)
        if worst < 0:
            return it, True
        ib[ws + worst] = 0
    return max_iter, False


@jit.core
def _output_guard(b, nr):
    """u clipped to [0, 1], or the start if any entry is not finite. Returns 1 on the fallback."""
    u, start = _L.u, _L.start
    fallback = 0
    for i in range(nr):
        if not math.isfinite(b[u + i]):
            fallback = 1
    for i in range(nr):
        b[u + i] = b[start + i] if fallback else _clip01(b[u + i])
    return fallback


def _allocate(b, ib, n0, n1, n2, n3, l0, l1, l2, l3, l4, l5, l6, l7, l8, l9, l10, l11,
              s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11):  # fmt: skip
    """One `allocate_fast` after the start choice, on buffers b (layout _L) and ib (_LI).

    nu_d = (n0..n3) [N, N m]; lam_hat (l0..) and the start (s0..), unclipped, MAX_ROTORS of
    each (the first LI.nr used, zeros after; scalars, so that integers work as before). u_bar
    goes to b[_L.u:]. Returns 4 * iterations + 2 * (max_iter hit) + (non-finite fallback).
    """
    nr = ib[_LI.nr]
    lam = (
        _clip01(l0),
        _clip01(l1),
        _clip01(l2),
        _clip01(l3),
        _clip01(l4),
        _clip01(l5),
        _clip01(l6),
        _clip01(l7),
        _clip01(l8),
        _clip01(l9),
        _clip01(l10),
        _clip01(l11),
    )
    start = (
        _clip01(s0),
        _clip01(s1),
        _clip01(s2),
        _clip01(s3),
        _clip01(s4),
        _clip01(s5),
        _clip01(s6),
        _clip01(s7),
        _clip01(s8),
        _clip01(s9),
        _clip01(s10),
        _clip01(s11),
    )
    _setup(b, n0, n1, n2, n3, lam, start, nr)
    iterations, converged = _active_set(b, ib, nr)
    fallback = _output_guard(b, nr)
    return 4 * iterations + (0 if converged else 2) + fallback


_ALLOCATE_COMPILED, _ALLOCATE_PURE = jit.kernel(_allocate)


class WlsAllocator(Allocator):
    """Options (`WlsOptions`): gamma (primary weight), u_pref (N,) or None (hover), max_iter, W,
    row_scaling."""

    name = "wls"
    Options = WlsOptions
    stat_keys = ("calls", "iterations", "max_iter_hits")

    def __init__(self, vehicle: Vehicle | None = None, options: WlsOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        o = self.options
        self.gamma, self.max_iter = o.gamma, o.max_iter
        self.u_pref = list(self.u_neutral if o.u_pref is None else o.u_pref)
        n = self.n_rotors
        if len(self.u_pref) != n:
            raise ValueError(
                f"controller.allocator_options.u_pref = {self.u_pref!r}: must be {n} numbers "
                "(the vehicle's rotors)"
            )
        self._pad = PAD[n:]
        self._tol = 1e-9 * self.gamma  # multiplier tolerance, in units of the scaled gradient
        compiled = jit.use_jit()
        self._kernel = _ALLOCATE_COMPILED if compiled else None
        self._allocate = _ALLOCATE_COMPILED if compiled else _ALLOCATE_PURE
        self._b = b = jit.new_buffer(_L, compiled)
        self._ib = jit.new_buffer(_LI, compiled, int)
        P = self.problem
        fields = dict(
            P=[x for row in P._P for x in row],
            inv_scale=P._inv_scale,
            clip=P._clip,
            G=[x for row in P._G for x in row],
            AW=[x for row in P._AW for x in row],
            u_pref=self.u_pref,
            gamma=[self.gamma],
            tol=[self._tol],
            max_iter=[self.max_iter],
            neumaier=[1.0 if _NEUMAIER_SUM else 0.0],
        )
        for name, vals in fields.items():  # per-rotor fields: n values of their room
            off = getattr(_L, name)
            b[off : off + len(vals)] = [float(x) for x in vals]
        self._ib[_LI.nr] = n
        self._u_view = None if type(b) is list else b[_L.u : _L.u + n]  # numpy: a view

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "_b"):
            self._b[_L.H_ok] = 0.0  # rebuild H on the next call

    def allocate_fast(self, nu_d, lam_hat, u_prev) -> list[float]:
        """`Allocator.allocate_fast` (same contract, numbers and counters): one kernel call."""
        if type(lam_hat) is np.ndarray:
            lam_hat = lam_hat.tolist()
        if u_prev is None:
            u_prev = self._last if self._last is not None else self.u_neutral
        elif type(u_prev) is np.ndarray:
            u_prev = u_prev.tolist()
        n0, n1, n2, n3 = nu_d
        self.stats["calls"] += 1
        pad = self._pad
        r = self._allocate(self._b, self._ib, n0, n1, n2, n3, *lam_hat, *pad, *u_prev, *pad)
        return self.finish(r)

    def finish(self, r: int) -> list[float]:
        """After the kernel (here, or in the controller's `fastpath`, which counts the call
        in stats["calls"] first) returned r: the counters, the command (a new list)."""
        st = self.stats
        st["iterations"] += r >> 2
        if r & 3:
            st["max_iter_hits"] += (r >> 1) & 1
            st["nonfinite_fallbacks"] += r & 1
        view = self._u_view
        out = view.tolist() if view is not None else self._b[_L.u : _L.u + self.n_rotors]
        self._last = out
        return out[:]

    def warm_up(self) -> None:
        """Load (or compile) the kernel: one hover allocation on a scratch copy of the buffer."""
        T = float(self.vehicle.hover_thrust_N)
        b, ib = self._b.copy(), self._ib.copy()
        pad = self._pad
        self._allocate(b, ib, T, 0.0, 0.0, 0.0, *[1.0] * self.n_rotors, *pad,
                       *self.u_neutral, *pad)  # fmt: skip
