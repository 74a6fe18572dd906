"""`newton`: the exact minimiser of eq. (17), damped Newton with backtracking inside the box.

Each iteration solves Hess J p = -grad J (Cholesky, scalar Python), limits the step to stay a
fraction `tau` of the way to the box boundary, and backtracks (Armijo, c = 1e-4) on J of eq. (17).
Stops when the Newton decrement -grad' p / 2 < tol, or after a full step with a decrement
< sqrt(tol) (quadratic convergence: the next one would be below tol). Warm-started: a few
iterations per call.
"""

from __future__ import annotations

from operator import mul as _mul

from hexftc.control.allocation.base import Allocator
from hexftc.control.allocation.common import chol_solve
from hexftc.control.config import NewtonOptions
from hexftc.model.vehicle import Vehicle


class NewtonAllocator(Allocator):
    """Options (`NewtonOptions`): max_iter (per call), tol (on the Newton decrement of J), mu,
    W, row_scaling, margin (warm starts are moved at least `margin` inside the box), tau
    (fraction to boundary)."""

    name = "newton"
    Options = NewtonOptions
    stat_keys = ("calls", "iterations", "converged_calls", "backtracks")

    def __init__(self, vehicle: Vehicle | None = None, options: NewtonOptions | None = None, **kw):
        super().__init__(vehicle, options, **kw)
        o = self.options
        self.max_iter, self.tol, self.mu = o.max_iter, o.tol, o.mu
        self.margin, self.tau = o.margin, o.tau
        self._quad_tol = self.tol**0.5
        self._idx = list(range(self.n_rotors))

    def _solve(self, nu_s, lam, start):
        Q, q, _ = self.problem.quadratic(nu_s, lam)
        mu, half_mu, tau = self.mu, 0.5 * self.mu, self.tau
        three_mu = 3.0 * mu
        lo, hi = self.margin, 1.0 - self.margin
        u = [lo if x <= lo else (hi if x >= hi else x) for x in start]
        st = self.stats
        for _ in range(self.max_iter):
            st["iterations"] += 1
            g_ls = [sum(map(_mul, Qi, u)) - qi for Qi, qi in zip(Q, q, strict=True)]
            inv_a = [1.0 / (1.0 - x) for x in u]
            inv_b = [1.0 / x for x in u]
            g = [
                gi + mu * (a**3 - b**3) for gi, a, b in zip(g_ls, inv_a, inv_b, strict=True)
            ]  # eq. (18)
            H = [list(Qi) for Qi in Q]
            for i in self._idx:
                H[i][i] += three_mu * (inv_a[i] ** 4 + inv_b[i] ** 4)  # Hessian of eq. (17)
            p = chol_solve(H, [-gi for gi in g], self._idx)
            gp = sum(map(_mul, g, p))
            dec = -0.5 * gp  # Newton decrement^2 / 2: predicted decrease of J
            if dec < self.tol:
                st["converged_calls"] += 1
                break
            s = 1.0
            for pi, ui in zip(p, u, strict=True):  # fraction to the boundary
                if pi < 0.0:
                    t = -tau * ui / pi
                    if t < s:
                        s = t
                elif pi > 0.0:
                    t = tau * (1.0 - ui) / pi
                    if t < s:
                        s = t
            pQp = sum(map(_mul, p, [sum(map(_mul, Qi, p)) for Qi in Q]))
            gls_p = sum(map(_mul, g_ls, p))
            Jb0 = half_mu * sum([a * a + b * b for a, b in zip(inv_a, inv_b, strict=True)])
            for _ in range(60):
                trial = [ui + s * pi for ui, pi in zip(u, p, strict=True)]
                Jb1 = half_mu * sum([1.0 / (1.0 - x) ** 2 + 1.0 / x**2 for x in trial])
                if s * gls_p + 0.5 * s * s * pQp + (Jb1 - Jb0) <= 1e-4 * s * gp:
                    break
                st["backtracks"] += 1
                s *= 0.5
            else:
                break  # no decrease possible at machine precision
            u = trial
            if s == 1.0 and dec < self._quad_tol:  # quadratic convergence: next dec < ~tol
                st["converged_calls"] += 1
                break
        return u
