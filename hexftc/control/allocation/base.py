"""The allocator interface shared by all methods.

    alloc.allocate(nu_d, lam_hat, u_prev=None) -> u_bar (N,) in [0, 1], finite
    alloc.allocate_fast(nu_d, lam_hat, u_prev) -> list of N floats in [0, 1], finite
    alloc.nu_achieved(u_bar, lam_hat) -> (4,) = B Lambda u(u_bar), SI
    alloc.name, alloc.options, alloc.stats (dict of counters), alloc.reset()

Each allocator is built from its options schema object (`Options`, in hexftc.control.config:
defaults and ranges in one place): `Cls(vehicle, options)` or `Cls(vehicle, **overrides)` (the
schema's defaults with the keys given; a bad value raises its one-line ConfigError, a
ValueError).

nu_d = (T [N], L, M, N [N m]) in the body frame of eq. (5); lam_hat (N,) effectiveness estimates
of the vehicle's N rotors,
clipped to [0, 1] internally. u_prev is the warm start; None means the allocator's own last
output (hover command on the first call). Non-finite or mis-shaped inputs raise ValueError.
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.control.allocation.common import Problem, as_floats
from hexftc.model.vehicle import Vehicle

_isfinite = math.isfinite


class Allocator:
    """Base: input checks, warm-start bookkeeping, output guard. Subclasses define `_solve`."""

    name = "base"
    Options: type  # the options schema (hexftc.control.config), set by each allocator
    stat_keys: tuple[str, ...] = ("calls",)

    def __init__(self, vehicle: Vehicle | None = None, options=None, **overrides):
        """`options`: an `Options` object (default: the schema's defaults), with `overrides`
        (option name -> value) applied and validated."""
        self.options = opts = self.Options.from_overrides(overrides, base=options)
        self.vehicle = vehicle if vehicle is not None else Vehicle()
        self.problem = Problem(self.vehicle, W=opts.W, row_scaling=opts.row_scaling)
        self.n_rotors = self.vehicle.n_rotors
        self.u_neutral = [float(self.vehicle.u_bar_hover)] * self.n_rotors
        self.reset()

    def reset(self) -> None:
        """Forget the last output (next cold start from hover) and zero the counters."""
        self._last: list[float] | None = None
        self.stats = dict.fromkeys(self.stat_keys, 0)
        self.stats["nonfinite_fallbacks"] = 0

    def allocate(self, nu_d, lam_hat, u_prev=None) -> np.ndarray:
        """u_bar (N,) in [0, 1] for demand nu_d (4,) [N, N m] and effectiveness lam_hat (N,)."""
        nu = as_floats(nu_d, 4, "nu_d")
        lam = as_floats(lam_hat, self.n_rotors, "lam_hat")
        if u_prev is not None:
            u_prev = as_floats(u_prev, self.n_rotors, "u_prev")
        return np.array(self.allocate_fast(nu, lam, u_prev))

    def allocate_fast(self, nu_d, lam_hat, u_prev) -> list[float]:
        """`allocate` without input validation, for callers that guarantee the contract.

        Contract: nu_d a sequence of 4 finite floats [N, N m]; lam_hat a list, tuple or numpy
        array of N finite floats (any value: clipped to [0, 1]); u_prev None or N finite floats
        (list, tuple or numpy array; clipped to [0, 1]). Non-finite inputs here give undefined
        (but in-box, finite) outputs instead of a ValueError. Returns a new list of N floats in
        [0, 1], the same numbers `allocate` returns.
        """
        if type(lam_hat) is np.ndarray:
            lam_hat = lam_hat.tolist()
        lam = [0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x) for x in lam_hat]
        if u_prev is not None:
            if type(u_prev) is np.ndarray:
                u_prev = u_prev.tolist()
            start = [0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x) for x in u_prev]
        elif self._last is not None:
            start = self._last
        else:
            start = self.u_neutral
        self.stats["calls"] += 1
        u = self._solve(self.problem.nu_s_fast(nu_d, lam), lam, start)
        s = u[0]
        for x in u[1:]:
            s += x
        if _isfinite(s):  # all finite (or an overflow: checked below)
            out = [0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x) for x in u]
        else:
            out = [x for x in u if _isfinite(x)]
            if len(out) == self.n_rotors:
                out = [0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x) for x in u]
            else:  # never expected; a guard, counted
                self.stats["nonfinite_fallbacks"] += 1
                out = list(start)
        self._last = out
        return list(out)

    def nu_achieved(self, u_bar, lam_hat) -> np.ndarray:
        """B Lambda u(u_bar) (4,) in SI (T [N], L, M, N [N m]), lam_hat clipped to [0, 1]."""
        u = as_floats(u_bar, self.n_rotors, "u_bar")
        lam = as_floats(lam_hat, self.n_rotors, "lam_hat")
        return self.problem.nu_achieved(u, lam)

    def _solve(self, nu_s: list[float], lam: list[float], start: list[float]) -> list[float]:
        raise NotImplementedError
