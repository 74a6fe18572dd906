"""The allocator interface shared by all methods.

    alloc.allocate(nu_d, lam_hat, u_prev=None) -> u_bar (6,) in [0, 1], finite
    alloc.nu_achieved(u_bar, lam_hat) -> (4,) = B Lambda u(u_bar), SI
    alloc.name, alloc.stats (dict of counters), alloc.reset()

nu_d = (T [N], L, M, N [N m]) in the body frame of (5); lam_hat (6,) effectiveness estimates,
clipped to [0, 1] internally. u_prev is the warm start; None means the allocator's own last
output (hover command on the first call). Non-finite or mis-shaped inputs raise ValueError.
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.allocation.common import DEFAULT_W, Problem, as_floats
from hexftc.vehicle import N_ROTORS, Vehicle


class Allocator:
    """Base: input checks, warm-start bookkeeping, output guard. Subclasses define `_solve`."""

    name = "base"
    stat_keys: tuple[str, ...] = ("calls",)

    def __init__(self, vehicle: Vehicle | None = None, W=DEFAULT_W, row_scaling: bool = True):
        self.vehicle = vehicle if vehicle is not None else Vehicle()
        self.problem = Problem(self.vehicle, W=W, row_scaling=row_scaling)
        self.u_neutral = [float(self.vehicle.u_bar_hover)] * N_ROTORS
        self.reset()

    def reset(self) -> None:
        """Forget the last output (next cold start from hover) and zero the counters."""
        self._last: list[float] | None = None
        self.stats = dict.fromkeys(self.stat_keys, 0)
        self.stats["nonfinite_fallbacks"] = 0

    def allocate(self, nu_d, lam_hat, u_prev=None) -> np.ndarray:
        """u_bar (6,) in [0, 1] for demand nu_d (4,) [N, N m] and effectiveness lam_hat (6,)."""
        nu_s, lam = self.problem.check(nu_d, lam_hat)
        if u_prev is not None:
            start = [min(1.0, max(0.0, x)) for x in as_floats(u_prev, N_ROTORS, "u_prev")]
        elif self._last is not None:
            start = self._last
        else:
            start = self.u_neutral
        self.stats["calls"] += 1
        u = self._solve(nu_s, lam, start)
        out = []
        for x in u:
            if not math.isfinite(x):  # never expected; a guard, counted
                self.stats["nonfinite_fallbacks"] += 1
                out = list(start)
                break
            out.append(min(1.0, max(0.0, x)))
        self._last = out
        return np.array(out)

    def nu_achieved(self, u_bar, lam_hat) -> np.ndarray:
        """B Lambda u(u_bar) (4,) in SI (T [N], L, M, N [N m]), lam_hat clipped to [0, 1]."""
        u = as_floats(u_bar, N_ROTORS, "u_bar")
        lam = as_floats(lam_hat, N_ROTORS, "lam_hat")
        return self.problem.nu_achieved(u, lam)

    def _solve(self, nu_s: list[float], lam: list[float], start: list[float]) -> list[float]:
        raise NotImplementedError
