"""The allocation problem eqs. (14)-(18) shared by all allocators.

Normalisation eqs. (15)-(16): u = u_min + S u_bar,
nu_bar = nu - B Lambda u_min = B_bar Lambda u_bar.
Row scaling (errata 4): each virtual-control row is divided by its nominal attainable range
`range_r = max over u_bar in [0,1]^N of |B_bar_r u_bar|` (Firefly: 35.3 N, 2.53, 2.19, 0.28 N m),
so that W = diag(100, 100, 20, 1) weighs dimensionless residuals. With `row_scaling=False` the
scale is 1 (the literal SI version of the paper).

In scaled units, with A = D^-1 B_bar (4xN, N the vehicle's rotors), nu_s = D^-1 nu_bar_d and
r = nu_s - A Lambda u_bar:

    J(u_bar) = 1/2 r' W r + sum_i mu/2 (1/(1 - u_i)^2 + 1/u_i^2)                    eq. (17)
    grad J   = -Lambda A' W r + mu (1/(1 - u_i)^3 - 1/u_i^3)_i                          eq. (18)
    Hess J   = Lambda A' W A Lambda + diag(3 mu (1/(1 - u_i)^4 + 1/u_i^4))

The allocators evaluate the quadratic part as 1/2 u'Q u - q'u + c0 with Q = Lambda G Lambda,
G = A' W A (constant), q = Lambda A' W nu_s: identical numbers, but the line searches then cost
only the barrier terms. The numpy functions here (`cost`, `gradient`, `hessian`, ...) are the
readable reference versions, used by tests and tools; the hot paths are scalar Python.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from hexftc.control.config import DEFAULT_MU, DEFAULT_W  # noqa: F401 (Table 1; re-exported)
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.vehicle import Vehicle

# Demands beyond this many attainable ranges are clipped there (keeps the arithmetic finite for
# absurd inputs such as 1e300 N; the answer is saturated long before).
DEMAND_CLIP_RANGES = 1e6


def attainable_range(vehicle: Vehicle) -> np.ndarray:
    """Nominal AVCS extent of each row of eq. (16): max over u_bar in [0,1]^N of |B_bar_r u_bar|.

    Returns (4,) in N, N m, N m, N m (Firefly: 35.3, 2.53, 2.19, 0.28).
    """
    Bb = np.asarray(vehicle.B_bar, dtype=float)
    return np.maximum(np.clip(Bb, 0.0, None).sum(axis=1), -np.clip(Bb, None, 0.0).sum(axis=1))


def as_floats(x, n: int, name: str) -> list[float]:
    """`x` as a list of `n` finite floats, or ValueError naming `name` and the bad value."""
    try:
        vals = x.tolist() if isinstance(x, np.ndarray) else x
        if type(vals) is not list and type(vals) is not tuple:
            vals = list(vals)
        if len(vals) != n:
            raise ValueError
        out = [float(v) for v in vals]
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {x!r} must be a sequence of {n} numbers") from None
    if not math.isfinite(sum(out)):  # a NaN or inf somewhere (or an overflow of the sum)
        for i, v in enumerate(out):
            if not math.isfinite(v):
                raise ValueError(f"{name}[{i}] = {v!r} is not finite")
    return out


class Problem:
    """The normalised, optionally row-scaled problem eqs. (16)-(17) for one vehicle.

    Inputs of the methods: nu_d (4,) = (T [N], L, M, N [N m]) in the body frame of eq. (5); lam (N,)
    effectiveness in [0, 1]; u_bar (N,) normalised commands eq. (15); N = vehicle.n_rotors.
    """

    def __init__(self, vehicle: Vehicle | None = None, W=DEFAULT_W, row_scaling: bool = True):
        self.vehicle = vehicle if vehicle is not None else Vehicle()
        W = np.asarray(W, dtype=float)
        if W.shape == (4, 4):
            if np.any(W != np.diag(np.diag(W))):
                raise ValueError(f"W = {W.tolist()!r} must be diagonal")
            W = np.diag(W).copy()
        if W.shape != (4,) or not np.all(np.isfinite(W)) or np.any(W <= 0):
            raise ValueError(f"W = {W.tolist()!r} must be 4 positive weights (or a 4x4 diagonal)")
        self.W = W
        self.row_scaling = bool(row_scaling)
        self.range = attainable_range(self.vehicle)  # (4,) N, N m
        self.scale = self.range.copy() if self.row_scaling else np.ones(4)
        v = self.vehicle
        self.n_rotors = n = v.n_rotors
        self.A = v.B_bar / self.scale[:, None]  # D^-1 B_bar, (4, N)
        self.G = self.A.T @ (self.W[:, None] * self.A)  # A' W A, (N, N)
        self.P = v.B_nu_omega * v.u_min / self.scale[:, None]  # D^-1 B diag(u_min), (4, N)
        self.clip = DEMAND_CLIP_RANGES * self.range / self.scale  # (4,), in scaled units
        # Scalar copies for the hot paths.
        self._B = tuple(tuple(float(b) for b in row) for row in v.B_nu_omega)
        self._u_min = tuple(float(x) for x in v.u_min)
        self._u_span = tuple(float(x) for x in (v.u_max - v.u_min))
        self._A = tuple(tuple(float(a) for a in row) for row in self.A)
        self._AW = tuple(tuple(float(self.A[r, j] * self.W[r]) for r in range(4)) for j in range(n))
        self._G = tuple(tuple(float(g) for g in row) for row in self.G)
        self._P = tuple(tuple(float(p) for p in row) for row in self.P)
        self._inv_scale = tuple(float(1.0 / s) for s in self.scale)
        self._clip = tuple(float(c) for c in self.clip)
        self._W = tuple(float(w) for w in self.W)

    # -- hot-path pieces (scalar Python) ---------------------------------------------------------
    def check(self, nu_d, lam_hat) -> tuple[list[float], list[float]]:
        """Validate; return (nu_s (4,) scaled nu_bar_d of eq. (16), lam (N,) clipped to [0, 1])."""
        nu = as_floats(nu_d, 4, "nu_d")
        lam = [
            0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x)
            for x in as_floats(lam_hat, self.n_rotors, "lam_hat")
        ]
        return self.nu_s_fast(nu, lam), lam

    def nu_s_fast(self, nu_d, lam) -> list[float]:
        """nu_s (4,) = D^-1 (clip(nu_d) - nu_offset(lam)) of eq. (16), no checks.

        nu_d: 4 finite floats [N, N m]; lam: N floats already clipped to [0, 1].
        """
        n0, n1, n2, n3 = nu_d
        s0, s1, s2, s3 = self._inv_scale
        k0, k1, k2, k3 = self._clip
        # D^-1 nu_offset eq. (16): left to right from the first rotor's term, as the reference
        o0, o1, o2, o3 = (_dot(row, lam) for row in self._P)
        n0 *= s0
        n1 *= s1
        n2 *= s2
        n3 *= s3
        return [
            (k0 if n0 >= k0 else (-k0 if n0 <= -k0 else n0)) - o0,
            (k1 if n1 >= k1 else (-k1 if n1 <= -k1 else n1)) - o1,
            (k2 if n2 >= k2 else (-k2 if n2 <= -k2 else n2)) - o2,
            (k3 if n3 >= k3 else (-k3 if n3 <= -k3 else n3)) - o3,
        ]

    def quadratic(self, nu_s, lam) -> tuple[list[list[float]], list[float], float]:
        """(Q, q, c0): 1/2 r'W r = 1/2 u'Qu - q'u + c0, Q = Lambda G Lambda, q = Lambda A'W nu_s."""
        Q = [
            [li * lj * Gij for lj, Gij in zip(lam, Gi, strict=True)]
            for li, Gi in zip(lam, self._G, strict=True)
        ]
        n0, n1, n2, n3 = nu_s
        q = [
            lj * (a0 * n0 + a1 * n1 + a2 * n2 + a3 * n3)
            for lj, (a0, a1, a2, a3) in zip(lam, self._AW, strict=True)
        ]
        W0, W1, W2, W3 = self._W
        c0 = 0.5 * (W0 * n0**2 + W1 * n1**2 + W2 * n2**2 + W3 * n3**2)
        return Q, q, c0

    # -- numpy reference versions (tests, tools) -------------------------------------------------
    def nu_s(self, nu_d, lam) -> np.ndarray:
        """Scaled transformed demand D^-1 (nu_d - nu_offset) of eq. (16), (4,)."""
        lam = np.clip(np.asarray(lam, dtype=float), 0.0, 1.0)
        nu = np.clip(np.asarray(nu_d, dtype=float) / self.scale, -self.clip, self.clip)
        return nu - self.P @ lam

    def residual(self, u_bar, nu_d, lam) -> np.ndarray:
        """Scaled residual r = D^-1 (nu_d - B Lambda u(u_bar)), (4,) (dimensionless if scaled)."""
        lam = np.clip(np.asarray(lam, dtype=float), 0.0, 1.0)
        return self.nu_s(nu_d, lam) - self.A @ (lam * np.asarray(u_bar, dtype=float))

    def weighted_residual(self, u_bar, nu_d, lam) -> float:
        """r' W r, the primary objective (without the 1/2 of eq. (17))."""
        r = self.residual(u_bar, nu_d, lam)
        return float(r @ (self.W * r))

    def cost(self, u_bar, nu_d, lam, mu: float = DEFAULT_MU) -> float:
        """J of eq. (17); +inf outside the open box (0, 1)^6."""
        u = np.asarray(u_bar, dtype=float)
        if np.any(u <= 0.0) or np.any(u >= 1.0):
            return math.inf
        r = self.residual(u, nu_d, lam)
        return float(0.5 * r @ (self.W * r) + 0.5 * mu * np.sum(1.0 / (1.0 - u) ** 2 + 1.0 / u**2))

    def gradient(self, u_bar, nu_d, lam, mu: float = DEFAULT_MU) -> np.ndarray:
        """grad J of eq. (18), (N,)."""
        lam = np.clip(np.asarray(lam, dtype=float), 0.0, 1.0)
        u = np.asarray(u_bar, dtype=float)
        r = self.residual(u, nu_d, lam)
        return -lam * (self.A.T @ (self.W * r)) + mu * (1.0 / (1.0 - u) ** 3 - 1.0 / u**3)

    def hessian(self, u_bar, lam, mu: float = DEFAULT_MU) -> np.ndarray:
        """Hessian of eq. (17), (N, N)."""
        lam = np.clip(np.asarray(lam, dtype=float), 0.0, 1.0)
        u = np.asarray(u_bar, dtype=float)
        return lam[:, None] * self.G * lam[None, :] + np.diag(
            3.0 * mu * (1.0 / (1.0 - u) ** 4 + 1.0 / u**4)
        )

    def nu_achieved(self, u_bar, lam) -> np.ndarray:
        """B Lambda u(u_bar) in SI, (4,) (T [N], L, M, N [N m]); lam clipped to [0, 1].

        Scalar sums (it runs once per trace row): equal to the numpy product to rounding.
        """
        return np.array(self.nu_achieved_list(u_bar, lam))

    def nu_achieved_list(self, u_bar, lam) -> list:
        """`nu_achieved` as a list of 4 Python floats (the same values, no array: trace rows)."""
        lu = [
            (0.0 if l <= 0.0 else (1.0 if l >= 1.0 else l)) * (m + s * x)
            for l, m, s, x in zip(lam, self._u_min, self._u_span, u_bar, strict=True)
        ]
        return [sum(map(operator.mul, row, lu)) for row in self._B]


def _dot(row, x) -> float:
    """row . x summed left to right from the first term (the unrolled sums' order)."""
    s = row[0] * x[0]
    for i in range(1, len(row)):
        s += row[i] * x[i]
    return s


def chol_solve(H, b, idx) -> list[float]:
    """Solve H[idx, idx] x = b[idx] by Cholesky (H symmetric positive definite, lists of lists).

    Returns x as a list aligned with `idx`. Scalar Python: faster than numpy for n <= 12. Reads
    the lower triangle of H[idx, idx] only. n <= 12 runs unrolled code (`_CHOL`), with the
    operations in the same order as `chol_solve_loops`, hence the same numbers.
    """
    n = len(idx)
    if n <= _CHOL_MAX_N:
        return _CHOL[n](H, b, idx)
    return chol_solve_loops(H, b, idx)


def chol_solve_loops(H, b, idx) -> list[float]:
    """`chol_solve` with loops, for any n: the reference for the unrolled versions."""
    n = len(idx)
    L = [[0.0] * n for _ in range(n)]
    for a in range(n):
        Ha = H[idx[a]]
        La = L[a]
        for k in range(a + 1):
            Lk = L[k]
            s = Ha[idx[k]]
            for m in range(k):
                s -= La[m] * Lk[m]
            if k == a:
                if s <= 0.0:
                    s = 1e-300  # numerically singular: keeps the result finite, caller checks
                La[a] = math.sqrt(s)
            else:
                La[k] = s / Lk[k]
    y = [0.0] * n
    for a in range(n):
        s = b[idx[a]]
        La = L[a]
        for m in range(a):
            s -= La[m] * y[m]
        y[a] = s / La[a]
    for a in range(n - 1, -1, -1):
        s = y[a]
        for m in range(a + 1, n):
            s -= L[m][a] * y[m]
        y[a] = s / L[a][a]
    return y


def _chol_source(n: int) -> str:
    """Source of an unrolled `chol_solve` for size n (same operation order as the loops)."""
    lines = [f"def _chol_{n}(H, b, idx):"]
    if n == 0:
        return lines[0] + "\n    return []\n"
    ix = ", ".join(f"i{a}" for a in range(n))
    lines.append(f"    {ix}, = idx")
    for a in range(n):
        lines.append(f"    R{a} = H[i{a}]")
        lines += [f"    h{a}_{k} = R{a}[i{k}]" for k in range(a + 1)]
    for a in range(n):
        for k in range(a):
            terms = "".join(f" - L{a}_{m} * L{k}_{m}" for m in range(k))
            lines.append(f"    L{a}_{k} = (h{a}_{k}{terms}) / L{k}_{k}")
        terms = "".join(f" - L{a}_{m} * L{a}_{m}" for m in range(a))
        lines.append(f"    s = h{a}_{a}{terms}")
        lines.append(f"    L{a}_{a} = sqrt(1e-300 if s <= 0.0 else s)")
    for a in range(n):
        terms = "".join(f" - L{a}_{m} * y{m}" for m in range(a))
        lines.append(f"    y{a} = (b[i{a}]{terms}) / L{a}_{a}")
    for a in range(n - 1, -1, -1):
        terms = "".join(f" - L{m}_{a} * x{m}" for m in range(a + 1, n))
        lines.append(f"    x{a} = (y{a}{terms}) / L{a}_{a}")
    lines.append(f"    return [{', '.join(f'x{a}' for a in range(n))}]")
    return "\n".join(lines) + "\n"


def _make_chol(n: int):
    scope = {"sqrt": math.sqrt}
    exec(_chol_source(n), scope)  # generated from the fixed template above, no outside input
    return scope[f"_chol_{n}"]


_CHOL_MAX_N = MAX_ROTORS
_CHOL = [_make_chol(n) for n in range(_CHOL_MAX_N + 1)]
