"""`wls`: active-set solver of the box-constrained weighted least-squares allocation.

    min over u_bar in [0, 1]^6 of gamma ||W^(1/2) (nu_s - A Lambda u_bar)||^2 + ||u_bar - u_pref||^2

(Haerkegaard 2002's WLS with W_u = I, W_v = W; A, nu_s the row-scaled problem of common.py). The
small secondary term picks one solution among the redundant ones (u_pref = hover command by
default). Unlike the barrier of (17) it reaches the bounds. Primal active-set method on the
normal equations H u = c, H = gamma Lambda G Lambda + I, c = gamma q + u_pref; warm-started
from the previous solution and its active set (entries exactly at 0 or 1). H depends on lam only
and is kept from the last call while lam is unchanged (29 % of the paper scenario's steps); gamma,
G are fixed at construction.

Compiled path (numba, `model.jit`): one call of `_wls_kernel` per `allocate_fast` does the lam and
start clipping, the row-scaled demand (16), H, c, the active-set iterations and the output guard,
with the operations of the pure code in the same order (bit-identical outputs and counters). The
pure `_solve` stays the reference; HEXFTC_JIT=0 (or no numba) selects it.
"""

from __future__ import annotations

import math
from operator import mul as _mul

import numpy as np

from hexftc.control.allocation.base import Allocator
from hexftc.control.allocation.common import DEFAULT_W, as_floats, chol_solve
from hexftc.model import jit
from hexftc.model.vehicle import N_ROTORS, Vehicle

R6 = range(N_ROTORS)
# sum() of floats is compensated (Neumaier) from CPython 3.12 on; the kernel copies whichever
# the pure path's `sum(map(mul, ...))` does (`jit.sumprod`).
_NEUMAIER_SUM = jit.PY_SUM_NEUMAIER
_clip01, _sumprod = jit.clip01, jit.sumprod
# Layout of the kernel's constant vector (float64): offsets of each block.
_K_P, _K_SCALE, _K_CLIP, _K_G, _K_AW, _K_UPREF = 0, 24, 28, 32, 68, 92
_K_GAMMA, _K_TOL, _K_MAXIT, _K_NEUM, _K_LEN = 98, 99, 100, 101, 102
_WORK_ROWS = 21  # kernel work array (21, 6); row 0 is the output u_bar


def _wls_kernel(n0, n1, n2, n3, l0, l1, l2, l3, l4, l5, s0, s1, s2, s3, s4, s5, wk, k):
    """One `allocate_fast` (after the start choice): the pure path's numbers, compiled.

    nu_d = (n0..n3) [N, N m]; lam_hat (l0..l5), unclipped; start (s0..s5), unclipped. wk (21, 6)
    float64 work array, row 0 receives u_bar; k the constants (layout _K_*). Returns
    4 * iterations + 2 * (max_iter hit) + (non-finite fallback).
    """
    u, lam, c, ws, free, x = wk[0], wk[1], wk[2], wk[3], wk[4], wk[5]
    rhs, start, H, L, nus = wk[6], wk[7], wk[8:14], wk[14:20], wk[20]
    lam[0], lam[1], lam[2] = _clip01(l0), _clip01(l1), _clip01(l2)
    lam[3], lam[4], lam[5] = _clip01(l3), _clip01(l4), _clip01(l5)
    start[0], start[1], start[2] = _clip01(s0), _clip01(s1), _clip01(s2)
    start[3], start[4], start[5] = _clip01(s3), _clip01(s4), _clip01(s5)
    # nu_s = D^-1 (clip(nu_d) - nu_offset(lam)) (16), as Problem.nu_s_fast
    ns = (n0 * k[_K_SCALE], n1 * k[_K_SCALE + 1], n2 * k[_K_SCALE + 2], n3 * k[_K_SCALE + 3])
    for r in range(4):
        o = k[_K_P + 6 * r] * lam[0]
        for j in range(1, 6):
            o += k[_K_P + 6 * r + j] * lam[j]
        kr, nr = k[_K_CLIP + r], ns[r]
        nus[r] = (kr if nr >= kr else (-kr if nr <= -kr else nr)) - o
    # H = gamma Lambda G Lambda + I, c = gamma Lambda A'W nu_s + u_pref (normal equations)
    gam = k[_K_GAMMA]
    for i in range(6):
        g = gam * lam[i]
        for j in range(6):
            H[i, j] = g * lam[j] * k[_K_G + 6 * i + j]
        H[i, i] += 1.0
        a = k[_K_AW + 4 * i] * nus[0] + k[_K_AW + 4 * i + 1] * nus[1]
        a = a + k[_K_AW + 4 * i + 2] * nus[2] + k[_K_AW + 4 * i + 3] * nus[3]
        c[i] = gam * lam[i] * a + k[_K_UPREF + i]
    tol, max_iter, neumaier = k[_K_TOL], int(k[_K_MAXIT]), k[_K_NEUM] != 0.0
    for i in range(6):
        ui = start[i]
        u[i] = ui
        ws[i] = -1.0 if ui <= 0.0 else (1.0 if ui >= 1.0 else 0.0)
    iters, hit, done = 0, 0, False
    while iters < max_iter:
        iters += 1
        nf = 0
        for i in range(6):
            if ws[i] == 0.0:
                free[nf] = i
                nf += 1
        if nf > 0:
            for a in range(nf):
                i = int(free[a])
                if nf < 6:
                    s = 0.0
                    for j in range(6):
                        if ws[j] != 0.0:
                            s += H[i, j] * u[j]
                    rhs[i] = c[i] - s
                else:
                    rhs[i] = c[i]
            # Cholesky of H[free, free], then the two triangular solves (as chol_solve_loops)
            for a in range(nf):
                ia = int(free[a])
                for b in range(a + 1):
                    s = H[ia, int(free[b])]
                    for m in range(b):
                        s -= L[a, m] * L[b, m]
                    if b == a:
                        L[a, a] = math.sqrt(1e-300 if s <= 0.0 else s)
                    else:
                        L[a, b] = s / L[b, b]
            for a in range(nf):
                s = rhs[int(free[a])]
                for m in range(a):
                    s -= L[a, m] * x[m]
                x[a] = s / L[a, a]
            for a in range(nf - 1, -1, -1):
                s = x[a]
                for m in range(a + 1, nf):
                    s -= L[m, a] * x[m]
                x[a] = s / L[a, a]
        # Largest feasible step from u towards x (1 if x is feasible).
        step, block, xb = 1.0, -1, 0.0
        for a in range(nf):
            i, xi = int(free[a]), x[a]
            if xi < 0.0:
                ui = u[i]
                t = ui / (ui - xi)
                if t < step:
                    step, block, xb = t, i, xi
            elif xi > 1.0:
                ui = u[i]
                t = (1.0 - ui) / (xi - ui)
                if t < step:
                    step, block, xb = t, i, xi
        if block >= 0:
            for a in range(nf):
                i = int(free[a])
                u[i] += step * (x[a] - u[i])
            u[block] = 0.0 if xb < 0.0 else 1.0
            ws[block] = -1.0 if u[block] == 0.0 else 1.0
            continue
        for a in range(nf):
            u[int(free[a])] = x[a]
        # KKT: multipliers of the active bounds from the gradient H u - c.
        worst, worst_i = -tol, -1
        for i in range(6):
            w = ws[i]
            if w != 0.0:
                gi = _sumprod(H[i], u, 6, neumaier) - c[i]
                m = gi if w < 0.0 else -gi
                if m < worst:
                    worst, worst_i = m, i
        if worst_i < 0:
            done = True
            break
        ws[worst_i] = 0.0
    if not done:
        hit = 1
    # Output guard of Allocator.allocate_fast: clip, or the start if anything is not finite.
    fallback = 0
    for i in range(6):
        if not math.isfinite(u[i]):
            fallback = 1
    for i in range(6):
        u[i] = start[i] if fallback else _clip01(u[i])
    return 4 * iters + 2 * hit + fallback


_KERNEL = jit.njit(_wls_kernel)


class WlsAllocator(Allocator):
    """Options: gamma (primary weight), u_pref (6,) or None (hover), max_iter, W, row_scaling."""

    name = "wls"
    stat_keys = ("calls", "iterations", "max_iter_hits")

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        *,
        gamma: float = 1e6,
        u_pref=None,
        max_iter: int = 20,
        W=DEFAULT_W,
        row_scaling: bool = True,
    ):
        if not gamma > 0:
            raise ValueError(f"wls allocator: gamma = {gamma!r} must be > 0")
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ValueError(f"wls allocator: max_iter = {max_iter!r} must be an int >= 1")
        super().__init__(vehicle, W=W, row_scaling=row_scaling)
        self.gamma, self.max_iter = float(gamma), max_iter
        if u_pref is None:
            self.u_pref = list(self.u_neutral)
        else:
            self.u_pref = as_floats(u_pref, N_ROTORS, "u_pref")
            if not all(0.0 <= x <= 1.0 for x in self.u_pref):
                raise ValueError(f"wls allocator: u_pref = {u_pref!r} must lie in [0, 1]^6")
        self._tol = 1e-9 * self.gamma  # multiplier tolerance, in units of the scaled gradient
        self._kernel = _KERNEL if jit.use_jit() else None
        if self._kernel is not None:
            P = self.problem
            k = np.zeros(_K_LEN)
            k[_K_P : _K_P + 24] = np.asarray(P._P, dtype=float).ravel()
            k[_K_SCALE : _K_SCALE + 4] = P._inv_scale
            k[_K_CLIP : _K_CLIP + 4] = P._clip
            k[_K_G : _K_G + 36] = np.asarray(P._G, dtype=float).ravel()
            k[_K_AW : _K_AW + 24] = np.asarray(P._AW, dtype=float).ravel()
            k[_K_UPREF : _K_UPREF + 6] = self.u_pref
            k[_K_GAMMA], k[_K_TOL], k[_K_MAXIT] = self.gamma, self._tol, max_iter
            k[_K_NEUM] = 1.0 if _NEUMAIER_SUM else 0.0
            self._k = k
            self._wk = np.zeros((_WORK_ROWS, N_ROTORS))
            self._out = self._wk[0]

    def reset(self) -> None:
        super().reset()
        self._H_lam: list[float] | None = None  # lam of the cached normal matrix self._H
        self._H: list[list[float]] = []

    def allocate_fast(self, nu_d, lam_hat, u_prev) -> list[float]:
        """`Allocator.allocate_fast` (same numbers and counters); compiled: one kernel call."""
        kern = self._kernel
        if kern is None:
            return Allocator.allocate_fast(self, nu_d, lam_hat, u_prev)
        if type(lam_hat) is np.ndarray:
            lam_hat = lam_hat.tolist()
        if u_prev is None:
            u_prev = self._last if self._last is not None else self.u_neutral
        elif type(u_prev) is np.ndarray:
            u_prev = u_prev.tolist()
        n0, n1, n2, n3 = nu_d
        l0, l1, l2, l3, l4, l5 = lam_hat
        s0, s1, s2, s3, s4, s5 = u_prev
        st = self.stats
        st["calls"] += 1
        r = kern(n0, n1, n2, n3, l0, l1, l2, l3, l4, l5, s0, s1, s2, s3, s4, s5, self._wk, self._k)
        st["iterations"] += r >> 2
        if r & 3:
            st["max_iter_hits"] += (r >> 1) & 1
            st["nonfinite_fallbacks"] += r & 1
        out = self._out.tolist()
        self._last = out
        return out[:]

    def _solve(self, nu_s, lam, start):
        if lam == self._H_lam:  # same lam_hat as the last call (frequent): same H
            H = self._H
        else:
            gam = self.gamma
            l0, l1, l2, l3, l4, l5 = lam
            H = []
            for i, (G0, G1, G2, G3, G4, G5) in enumerate(self.problem._G):
                g = gam * lam[i]
                Hi = [g * l0 * G0, g * l1 * G1, g * l2 * G2, g * l3 * G3, g * l4 * G4, g * l5 * G5]
                Hi[i] += 1.0  # W_u = I
                H.append(Hi)
            self._H, self._H_lam = H, list(lam)
        n0, n1, n2, n3 = nu_s
        gam = self.gamma
        c = [
            gam * li * (a0 * n0 + a1 * n1 + a2 * n2 + a3 * n3) + upi
            for li, (a0, a1, a2, a3), upi in zip(lam, self.problem._AW, self.u_pref, strict=True)
        ]
        u = list(start)  # feasible, in [0, 1]
        # Working set from the warm start: -1 at the lower bound, +1 at the upper, 0 free.
        ws = [-1 if x <= 0.0 else (1 if x >= 1.0 else 0) for x in u]
        st = self.stats
        tol = self._tol
        for _ in range(self.max_iter):
            st["iterations"] += 1
            free = [i for i in R6 if ws[i] == 0]
            if free:
                rhs = c
                if len(free) < N_ROTORS:
                    bound = [i for i in R6 if ws[i] != 0]
                    rhs = list(c)
                    for i in free:
                        Hi = H[i]
                        s = 0
                        for j in bound:
                            s += Hi[j] * u[j]
                        rhs[i] -= s
                x = chol_solve(H, rhs, free)  # optimum on the free variables
            else:
                x = []
            # Largest feasible step from u towards x (1 if x is feasible).
            step, block = 1.0, -1
            for k, i in enumerate(free):
                xi = x[k]
                if xi < 0.0:
                    ui = u[i]
                    t = ui / (ui - xi)
                    if t < step:
                        step, block = t, i
                elif xi > 1.0:
                    ui = u[i]
                    t = (1.0 - ui) / (xi - ui)
                    if t < step:
                        step, block = t, i
            if block >= 0:
                for k, i in enumerate(free):
                    u[i] += step * (x[k] - u[i])
                u[block] = 0.0 if x[free.index(block)] < 0.0 else 1.0
                ws[block] = -1 if u[block] == 0.0 else 1
                continue
            for k, i in enumerate(free):
                u[i] = x[k]
            # KKT: multipliers of the active bounds from the gradient H u - c.
            worst, worst_i = -tol, -1
            for i in R6:
                w = ws[i]
                if w != 0:
                    gi = sum(map(_mul, H[i], u)) - c[i]
                    m = gi if w < 0 else -gi
                    if m < worst:
                        worst, worst_i = m, i
            if worst_i < 0:
                return u
            ws[worst_i] = 0
        st["max_iter_hits"] += 1
        return u
