"""`paper`: gradient descent on (17) with Armijo-Goldstein backtracking (section 4.1, Fig. 5).

Fig. 5 as read in ERRATA: k_max outer steps; each tries s = eps, then s *= alpha, at most i_max
trials, until J(u + s d) <= J(u) + c s grad' d with d = -grad J (18); a step that never passes
is skipped. Trial points outside the open box (0, 1)^6 have J = inf and fail. Table 1 values by
default; `row_scaling=True` applies ERRATA 4's fix (with False, the literal SI version never
accepts a step).
"""

from __future__ import annotations

from hexftc.allocation.base import Allocator
from hexftc.allocation.common import DEFAULT_MU, DEFAULT_W
from hexftc.vehicle import N_ROTORS, Vehicle

R6 = range(N_ROTORS)


class PaperAllocator(Allocator):
    """Options: k_max, i_max, eps, alpha, c, mu, W, row_scaling, margin (warm starts are moved
    at least `margin` inside the box, where the barrier is finite)."""

    name = "paper"
    stat_keys = (
        "calls",
        "calls_with_an_accepted_step",
        "iterations",
        "accepted_steps",
        "line_search_trials",
    )

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        *,
        k_max: int = 5,
        i_max: int = 30,
        eps: float = 10.0,
        alpha: float = 0.5,
        c: float = 0.3,
        mu: float = DEFAULT_MU,
        W=DEFAULT_W,
        row_scaling: bool = True,
        margin: float = 1e-3,
    ):
        checks = {
            "k_max": isinstance(k_max, int) and k_max >= 0,
            "i_max": isinstance(i_max, int) and i_max >= 1,
            "eps": eps > 0,
            "alpha": 0 < alpha < 1,
            "c": 0 < c < 1,
            "mu": mu > 0,
            "margin": 0 < margin < 0.5,
        }
        for key, ok in checks.items():
            if not ok:
                raise ValueError(f"paper allocator: {key} = {locals()[key]!r} is out of range")
        self.k_max, self.i_max = k_max, i_max
        self.eps, self.alpha, self.c, self.mu = float(eps), float(alpha), float(c), float(mu)
        self.margin = float(margin)
        super().__init__(vehicle, W=W, row_scaling=row_scaling)

    def _solve(self, nu_s, lam, start):
        Q, q, _ = self.problem.quadratic(nu_s, lam)
        mu, half_mu, c, alpha = self.mu, 0.5 * self.mu, self.c, self.alpha
        lo, hi = self.margin, 1.0 - self.margin
        u = [min(hi, max(lo, x)) for x in start]
        st = self.stats
        accepted_any = False
        for _ in range(self.k_max):
            st["iterations"] += 1
            Qu = [sum(Qi[j] * u[j] for j in R6) for Qi in Q]
            g_ls = [Qu[i] - q[i] for i in R6]  # quadratic part of (18)
            d = [-(g_ls[i] + mu * (1.0 / (1.0 - u[i]) ** 3 - 1.0 / u[i] ** 3)) for i in R6]  # (18)
            gd = -sum(di * di for di in d)  # grad' d
            if gd == 0.0:
                break
            gls_d = sum(g_ls[i] * d[i] for i in R6)
            dQd = sum(d[i] * sum(Q[i][j] * d[j] for j in R6) for i in R6)
            Jb0 = half_mu * sum(1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in u)  # barrier of (17)
            s = self.eps
            for _ in range(self.i_max):
                st["line_search_trials"] += 1
                trial = [u[i] + s * d[i] for i in R6]
                if all(0.0 < x < 1.0 for x in trial):
                    Jb1 = half_mu * sum(1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in trial)
                    dJ = s * gls_d + 0.5 * s * s * dQd + (Jb1 - Jb0)  # J(u + s d) - J(u), (17)
                    if dJ <= c * s * gd:  # Armijo-Goldstein
                        u = trial
                        accepted_any = True
                        st["accepted_steps"] += 1
                        break
                s *= alpha
        if accepted_any:
            st["calls_with_an_accepted_step"] += 1
        return u
