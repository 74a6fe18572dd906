"""`pinv`: the pseudo-inverse baseline of section 5, u = sat(pinv(B Lambda_hat) nu_d).

The paper writes sat(Lambda_hat^-1 B^+ nu_d), undefined at lam_hat = 0 (errata 8); this is the
prototype's reading: the minimum-norm absolute squared speeds for nu_d, saturated to
[u_min, u_max], then eq. (15) inverted and clipped to [0, 1]. No optimisation, no prioritisation.

Scalar closed form: for full row rank, pinv(B Lambda) = M' (M M')^-1 D^-1 with the row-scaled
M = D^-1 B Lambda (cond(M) 2.5-4.3 with up to two failed rotors that are not opposite). The
4x4 normal equations are solved by Cholesky; if a pivot shows M M' near singular (pivot below
PIVOT_RTOL of the largest diagonal entry: opposite rotors both failed, lam_hat ~ 0), numpy's
SVD pinv with `rcond` runs instead, so the rank-deficient answer is numpy's as before.
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.control.allocation.base import Allocator
from hexftc.control.allocation.common import _dot
from hexftc.control.config import PinvOptions
from hexftc.model.vehicle import Vehicle

# Below this pivot / max diagonal ratio of M M' (cond(M)^2 ~ 1e2 or more) the SVD path runs:
# the normal equations then lose more than ~1e-13 relative to the SVD.
PIVOT_RTOL = 1e-2
_PAIRS = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 0), (3, 1), (3, 2), (3, 3))


class PinvAllocator(Allocator):
    """Options (`PinvOptions`): rcond (relative cut-off of numpy.linalg.pinv, on the
    rank-deficient path). W and row_scaling only affect the problem used by the shared helpers;
    the pseudo-inverse itself is unweighted."""

    name = "pinv"
    Options = PinvOptions
    stat_keys = ("calls", "saturated_calls", "svd_calls")

    def __init__(self, vehicle: Vehicle | None = None, options: PinvOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        self.rcond = self.options.rcond
        v = self.vehicle
        self._B = np.array(v.B_nu_omega)
        self._u_min, self._u_max = np.array(v.u_min), np.array(v.u_max)
        self._S = self._u_max - self._u_min
        self._nu_max = 1e6 * self.problem.range  # same demand clip as the other allocators
        # Scalar constants: the row-scaled B (range-scaled rows, whatever row_scaling says) and
        # the products of its rows for M M' = sum_j lam_j^2 Bs_r,j Bs_s,j.
        rng = self.problem.range
        Bs = self._B / rng[:, None]
        n = self.n_rotors
        self._Bs_cols = tuple(tuple(float(x) for x in Bs[:, j]) for j in range(n))
        self._K = tuple(tuple(float(Bs[r, j] * Bs[s, j]) for j in range(n)) for r, s in _PAIRS)
        # D^-1 nu_d = nu_s * scale / range + (B diag(u_min) / range) lam, per row.
        self._ns_gain = tuple(float(x) for x in self.problem.scale / rng)
        self._Pr = tuple(
            tuple(float(x) for x in row) for row in self._B * self._u_min / rng[:, None]
        )
        self._umin = tuple(float(x) for x in v.u_min)
        self._umax = tuple(float(x) for x in v.u_max)
        self._inv_S = tuple(float(1.0 / x) for x in self._S)

    def _solve(self, nu_s, lam, start):
        q = [x * x for x in lam]
        # N = M M' (lower triangle), M = D^-1 B Lambda
        n00, n10, n11, n20, n21, n22, n30, n31, n32, n33 = [_dot(k, q) for k in self._K]
        # Cholesky N = L L' with a conditioning check on the pivots
        tiny = PIVOT_RTOL * max(n00, n11, n22, n33)
        if not (n00 > tiny and tiny > 0.0):
            return self._solve_svd(nu_s, lam)
        L00 = math.sqrt(n00)
        L10 = n10 / L00
        L20 = n20 / L00
        L30 = n30 / L00
        p = n11 - L10 * L10
        if not p > tiny:
            return self._solve_svd(nu_s, lam)
        L11 = math.sqrt(p)
        L21 = (n21 - L20 * L10) / L11
        L31 = (n31 - L30 * L10) / L11
        p = n22 - L20 * L20 - L21 * L21
        if not p > tiny:
            return self._solve_svd(nu_s, lam)
        L22 = math.sqrt(p)
        L32 = (n32 - L30 * L20 - L31 * L21) / L22
        p = n33 - L30 * L30 - L31 * L31 - L32 * L32
        if not p > tiny:
            return self._solve_svd(nu_s, lam)
        L33 = math.sqrt(p)
        # z = D^-1 nu_d (the demand in SI, row-scaled), then N y = z
        z = [g * ns + _dot(a, lam) for g, ns, a in zip(self._ns_gain, nu_s, self._Pr, strict=True)]
        y0 = z[0] / L00
        y1 = (z[1] - L10 * y0) / L11
        y2 = (z[2] - L20 * y0 - L21 * y1) / L22
        y3 = (z[3] - L30 * y0 - L31 * y1 - L32 * y2) / L33
        y3 = y3 / L33
        y2 = (y2 - L32 * y3) / L22
        y1 = (y1 - L21 * y2 - L31 * y3) / L11
        y0 = (y0 - L10 * y1 - L20 * y2 - L30 * y3) / L00
        out = []
        saturated = False
        for lj, (b0, b1, b2, b3), lo, hi, inv_s in zip(
            lam, self._Bs_cols, self._umin, self._umax, self._inv_S, strict=True
        ):
            u = lj * (b0 * y0 + b1 * y1 + b2 * y2 + b3 * y3)  # M' y = pinv(B Lambda) nu_d, eq. (13)
            if u < lo:  # sat()
                u, saturated = lo, True
            elif u > hi:
                u, saturated = hi, True
            x = (u - lo) * inv_s  # eq. (15) inverted
            out.append(0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x))
        if saturated:
            self.stats["saturated_calls"] += 1
        return out

    def _solve_svd(self, nu_s, lam):
        """numpy's SVD pseudo-inverse with rcond: the rank-deficient case (errata 8)."""
        self.stats["svd_calls"] += 1
        # nu_d back in SI from the scaled transformed demand: nu_d = D nu_s + B Lambda u_min.
        lam_a = np.array(lam)
        nu_d = np.array(nu_s) * self.problem.scale + self._B @ (lam_a * self._u_min)
        u = np.linalg.pinv(self._B * lam_a, rcond=self.rcond) @ nu_d  # errata 8
        u_sat = np.clip(u, self._u_min, self._u_max)  # sat()
        if np.any(u_sat != u):
            self.stats["saturated_calls"] += 1
        return np.clip((u_sat - self._u_min) / self._S, 0.0, 1.0).tolist()  # eq. (15) inverted
