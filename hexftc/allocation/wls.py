"""`wls`: active-set solver of the box-constrained weighted least-squares allocation.

    min over u_bar in [0, 1]^6 of gamma ||W^(1/2) (nu_s - A Lambda u_bar)||^2 + ||u_bar - u_pref||^2

(Haerkegaard 2002's WLS with W_u = I, W_v = W; A, nu_s the row-scaled problem of common.py). The
small secondary term picks one solution among the redundant ones (u_pref = hover command by
default). Unlike the barrier of (17) it reaches the bounds. Primal active-set method on the
normal equations H u = c, H = gamma Lambda G Lambda + I, c = gamma q + u_pref; warm-started
from the previous solution and its active set (entries exactly at 0 or 1). H depends on lam only
and is kept from the last call while lam is unchanged (29 % of the paper scenario's steps); gamma,
G are fixed at construction.
"""

from __future__ import annotations

from operator import mul as _mul

from hexftc.allocation.base import Allocator
from hexftc.allocation.common import DEFAULT_W, as_floats, chol_solve
from hexftc.vehicle import N_ROTORS, Vehicle

R6 = range(N_ROTORS)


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

    def reset(self) -> None:
        super().reset()
        self._H_lam: list[float] | None = None  # lam of the cached normal matrix self._H
        self._H: list[list[float]] = []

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
