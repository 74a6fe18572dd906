"""`pinv`: the pseudo-inverse baseline of section 5, u = sat(pinv(B Lambda_hat) nu_d).

The paper writes sat(Lambda_hat^-1 B^+ nu_d), undefined at lam_hat = 0 (ERRATA 8); this is the
prototype's reading: the minimum-norm absolute squared speeds for nu_d, saturated to
[u_min, u_max], then (15) inverted and clipped to [0, 1]. No optimisation, no prioritisation.
"""

from __future__ import annotations

import numpy as np

from hexftc.allocation.base import Allocator
from hexftc.allocation.common import DEFAULT_W
from hexftc.vehicle import Vehicle


class PinvAllocator(Allocator):
    """Options: rcond (relative cut-off of numpy.linalg.pinv). W and row_scaling only affect
    the problem used by the shared helpers; the pseudo-inverse itself is unweighted."""

    name = "pinv"
    stat_keys = ("calls", "saturated_calls")

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        *,
        rcond: float = 1e-10,
        W=DEFAULT_W,
        row_scaling: bool = True,
    ):
        if not 0 < rcond < 1:
            raise ValueError(f"pinv allocator: rcond = {rcond!r} must be in (0, 1)")
        self.rcond = float(rcond)
        super().__init__(vehicle, W=W, row_scaling=row_scaling)
        v = self.vehicle
        self._B = np.array(v.B_nu_omega)
        self._u_min, self._u_max = np.array(v.u_min), np.array(v.u_max)
        self._S = self._u_max - self._u_min
        self._nu_max = 1e6 * self.problem.range  # same demand clip as the other allocators

    def _solve(self, nu_s, lam, start):
        # nu_d back in SI from the scaled transformed demand: nu_d = D nu_s + B Lambda u_min.
        lam_a = np.array(lam)
        nu_d = np.array(nu_s) * self.problem.scale + self._B @ (lam_a * self._u_min)
        u = np.linalg.pinv(self._B * lam_a, rcond=self.rcond) @ nu_d  # ERRATA 8
        u_sat = np.clip(u, self._u_min, self._u_max)  # sat()
        if np.any(u_sat != u):
            self.stats["saturated_calls"] += 1
        return np.clip((u_sat - self._u_min) / self._S, 0.0, 1.0).tolist()  # (15) inverted
