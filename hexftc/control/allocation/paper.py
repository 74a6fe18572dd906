"""`paper`: gradient descent on eq. (17) with Armijo-Goldstein backtracking (section 4.1, Fig. 5).

Fig. 5 as read in errata: k_max outer steps; each tries s = eps, then s *= alpha, at most i_max
trials, until J(u + s d) <= J(u) + c s grad' d with d = -grad J eq. (18); a step that never passes
is skipped. Trial points outside the open box (0, 1)^N have J = inf and fail. Table 1 values by
default; `row_scaling=True` applies errata 4's fix (with False, the literal SI version never
accepts a step).
"""

from __future__ import annotations

from operator import mul as _mul

from hexftc.control.allocation.base import Allocator
from hexftc.control.config import PaperOptions
from hexftc.model.vehicle import Vehicle


class PaperAllocator(Allocator):
    """Options (`PaperOptions`): k_max, i_max, eps, alpha, c, mu, W, row_scaling, margin (warm
    starts are moved at least `margin` inside the box, where the barrier is finite), g_tol (stop
    when ||grad J||_2 <= g_tol; 0, the default, is Fig. 5: no stop criterion)."""

    name = "paper"
    Options = PaperOptions
    stat_keys = (
        "calls",
        "calls_with_an_accepted_step",
        "iterations",
        "accepted_steps",
        "line_search_trials",
    )

    def __init__(self, vehicle: Vehicle | None = None, options: PaperOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        o = self.options
        self.k_max, self.i_max = o.k_max, o.i_max
        self.eps, self.alpha, self.c, self.mu = o.eps, o.alpha, o.c, o.mu
        self.margin, self.g_tol = o.margin, o.g_tol

    def _solve(self, nu_s, lam, start):
        Q, q, _ = self.problem.quadratic(nu_s, lam)
        mu, half_mu, c, alpha = self.mu, 0.5 * self.mu, self.c, self.alpha
        eps, i_max, g_tol2 = self.eps, self.i_max, self.g_tol * self.g_tol
        lo, hi = self.margin, 1.0 - self.margin
        u = [lo if x <= lo else (hi if x >= hi else x) for x in start]
        st = self.stats
        accepted_any = False
        iterations = trials = accepted = 0
        for _ in range(self.k_max):
            iterations += 1
            g_ls = [sum(map(_mul, Qi, u)) - qi for Qi, qi in zip(Q, q, strict=True)]  # of eq. (18)
            d = [
                -(gi + mu * (1.0 / (1.0 - x) ** 3 - 1.0 / x**3))
                for gi, x in zip(g_ls, u, strict=True)
            ]  # -grad J eq. (18)
            gd = -sum(map(_mul, d, d))  # grad' d
            if gd == 0.0 or -gd <= g_tol2:  # g_tol = 0 (default): Fig. 5, no stop criterion
                break
            gls_d = sum(map(_mul, g_ls, d))
            dQd = sum(map(_mul, d, [sum(map(_mul, Qi, d)) for Qi in Q]))
            Jb0 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in u])  # barrier eq. (17)
            s = eps
            for _ in range(i_max):
                trials += 1
                trial = [ui + s * di for ui, di in zip(u, d, strict=True)]
                if min(trial) > 0.0 and max(trial) < 1.0:
                    Jb1 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in trial])
                    dJ = s * gls_d + 0.5 * s * s * dQd + (Jb1 - Jb0)  # J(u + s d) - J(u), eq. (17)
                    if dJ <= c * s * gd:  # Armijo-Goldstein
                        u = trial
                        accepted_any = True
                        accepted += 1
                        break
                s *= alpha
        st["iterations"] += iterations
        st["line_search_trials"] += trials
        st["accepted_steps"] += accepted
        if accepted_any:
            st["calls_with_an_accepted_step"] += 1
        return u
