"""Attainable virtual control set (AVCS) of eq. (14): V = {B_nu_omega Lambda u : u in U}.

U is the box u_min <= u <= u_max of squared rotor speeds [rad^2/s^2], so V is a zonotope: the
convex hull of the images of the 64 box corners. Computed exactly:

    corners  = avcs_vertices(vehicle, lam)      (64, 4) nu = (T [N], L, M, N [N m])
    A, b     = avcs_halfspaces(vehicle, lam)    A nu <= b, unit-norm rows, duplicates merged
    verts    = avcs_slice(vehicle, lam, {0: m g})        (k, 3) in (L, M, N): Fig. 3
    verts    = avcs_slice(vehicle, lam, {1: 0.0, 2: 0.0}) (k, 2) in (T, N): Fig. 4

A slice fixes some coordinates of nu; it is the polytope {x : A_free x <= b - A_fixed v}, whose
vertices come from `scipy.spatial.HalfspaceIntersection` around its Chebyshev centre (a linear
program). Not a hot path (milliseconds per call); for figures, tools and tests.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from hexftc.model.vehicle import Vehicle

NU_NAMES = ("T", "L", "M", "N")
NU_UNITS = ("N", "N m", "N m", "N m")


@functools.cache
def _corners(n: int) -> np.ndarray:
    """The 2^n corners of [0, 1]^n (u_bar), (2^n, n)."""
    return np.array(list(itertools.product((0.0, 1.0), repeat=n)))


class AvcsError(ValueError):
    """The AVCS or a slice of it cannot be formed (degenerate effectiveness, empty slice)."""


def check_lam(lam, n_rotors: int = 6) -> np.ndarray:
    """lam as a (n_rotors,) float array in [0, 1]; ValueError naming the bad entry otherwise."""
    a = np.asarray(lam, dtype=float).reshape(-1)
    if a.shape != (n_rotors,):
        raise ValueError(f"lam = {lam!r} must have {n_rotors} entries (one per rotor)")
    for i, x in enumerate(a):
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise ValueError(f"lam[{i}] = {float(x)!r} must be a finite number in [0, 1]")
    return a


def avcs_vertices(vehicle: Vehicle, lam) -> np.ndarray:
    """Images B Lambda u of the 2^N corners of U eq. (14): (2^N, 4) [N, N m, N m, N m]."""
    lam_a = check_lam(lam, vehicle.n_rotors)
    B = np.asarray(vehicle.B_nu_omega, dtype=float)
    u_min, u_max = np.asarray(vehicle.u_min), np.asarray(vehicle.u_max)
    U = u_min + _corners(vehicle.n_rotors) * (
        u_max - u_min
    )  # eq. (15) at the corners, squared speeds
    return U @ (B * lam_a).T  # eq. (14)


def avcs_hull(vehicle: Vehicle, lam) -> tuple[ConvexHull, np.ndarray]:
    """4-D convex hull of the corner images, computed on nu / scale (each row scaled to its
    largest magnitude, so N [N m] and T [N] are equally well resolved). Returns (hull, scale);
    AvcsError if V is not full-dimensional."""
    V = avcs_vertices(vehicle, lam)
    n = vehicle.n_rotors
    scale = np.max(np.abs(avcs_vertices(vehicle, np.ones(n))), axis=0)
    rank = np.linalg.matrix_rank(np.asarray(vehicle.B_nu_omega) * check_lam(lam, n))
    if rank < 4:
        raise AvcsError(f"AVCS for lam = {np.round(lam, 4).tolist()} has rank {rank} < 4")
    try:
        return ConvexHull(V / scale), scale
    except QhullError as e:  # pragma: no cover - rank check above catches the usual cause
        raise AvcsError(f"AVCS hull failed for lam = {list(lam)}: {e}") from None


def avcs_halfspaces(vehicle: Vehicle, lam) -> tuple[np.ndarray, np.ndarray]:
    """Facets of V as A nu <= b: A (n, 4) unit normals, b (n,) [N or N m], duplicates merged."""
    hull, scale = avcs_hull(vehicle, lam)
    eq = hull.equations  # rows (a, c) with a . (nu / scale) + c <= 0 inside
    A = eq[:, :4] / scale
    nrm = np.linalg.norm(A, axis=1)
    eq = np.hstack([A / nrm[:, None], (-eq[:, 4] / nrm)[:, None]])
    _, first = np.unique(np.round(eq, 9), axis=0, return_index=True)  # merge, keep full precision
    eq = eq[np.sort(first)]
    return eq[:, :4].copy(), eq[:, 4].copy()


def _fixed_map(fixed: dict) -> dict[int, float]:
    out = {}
    for k, v in dict(fixed).items():
        i = NU_NAMES.index(k) if k in NU_NAMES else k if isinstance(k, int) else -1
        if not 0 <= i < 4:
            raise ValueError(f"slice coordinate {k!r} must be one of 0..3 or {NU_NAMES}")
        x = float(v)
        if not math.isfinite(x):
            raise ValueError(f"slice value {NU_NAMES[i]} = {v!r} is not finite")
        out[i] = x
    if not 1 <= len(out) <= 3:
        raise ValueError(f"slice must fix 1 to 3 of (T, L, M, N), got {fixed!r}")
    return out


def slice_halfspaces(A, b, fixed: dict) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Restrict A nu <= b to the plane nu[i] = v for (i, v) in `fixed`.

    Returns (A_s, b_s, free) with A_s x <= b_s over x = nu[free]; all-zero rows dropped.
    """
    fx = _fixed_map(fixed)
    free = [i for i in range(4) if i not in fx]
    A = np.asarray(A, dtype=float)
    b_s = np.asarray(b, dtype=float) - sum(A[:, i] * v for i, v in fx.items())
    A_s = A[:, free]
    keep = np.linalg.norm(A_s, axis=1) > 1e-12
    if np.any(~keep & (b_s < -1e-9)):
        raise AvcsError(f"slice {fixed!r} lies outside the AVCS")
    return A_s[keep], b_s[keep], free


def chebyshev_center(A, b) -> tuple[np.ndarray, float]:
    """Centre and radius of the largest ball in {x : A x <= b} (rows of A unit norm), by LP."""
    A = np.asarray(A, dtype=float)
    n = A.shape[1]
    norms = np.linalg.norm(A, axis=1)
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(
        c,
        A_ub=np.hstack([A, norms[:, None]]),
        b_ub=b,
        bounds=[(None, None)] * n + [(0, None)],
        method="highs",
    )
    if res.status != 0:
        return np.full(n, np.nan), -math.inf
    return res.x[:n], float(res.x[-1])


def polytope_vertices(A, b) -> np.ndarray:
    """Vertices (k, n) of the bounded polytope {x : A x <= b}; AvcsError if it is empty/flat."""
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    x0, r = chebyshev_center(A, b)
    scale = max(1.0, float(np.max(np.abs(b))))
    if not r > 1e-9 * scale:
        raise AvcsError(f"slice is empty or has no interior (radius {r:.3g})")
    hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), x0)
    pts = hs.intersections
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    hull = ConvexHull(pts)  # drop points that are not extreme (degenerate vertices repeat)
    return pts[hull.vertices]


def avcs_slice(vehicle: Vehicle, lam, fixed: dict) -> np.ndarray:
    """Vertices of the slice of V at the coordinates in `fixed` ({index or name: value}).

    fixed={"T": m g} gives (k, 3) in (L, M, N) [N m] (Fig. 3); fixed={"L": 0, "M": 0} gives
    (k, 2) in (T [N], N [N m]) (Fig. 4). In 2-D the vertices are in counter-clockwise order.
    """
    A, b = avcs_halfspaces(vehicle, lam)
    A_s, b_s, _ = slice_halfspaces(A, b, fixed)
    return polytope_vertices(A_s, b_s)


def support_lp(vehicle: Vehicle, lam, fixed: dict, direction) -> float:
    """Independent check: max d . nu[free] over u in U with nu = B Lambda u, nu[fixed] = v.

    A linear program over the box of squared speeds (scipy linprog, HiGHS). Returns the support
    value [N or N m]; AvcsError if the slice is empty.
    """
    fx = _fixed_map(fixed)
    free = [i for i in range(4) if i not in fx]
    BL = np.asarray(vehicle.B_nu_omega, dtype=float) * check_lam(lam, vehicle.n_rotors)
    d = np.asarray(direction, dtype=float)
    c = -(d @ BL[free])
    idx = sorted(fx)
    res = linprog(
        c,
        A_eq=BL[idx],
        b_eq=[fx[i] for i in idx],
        bounds=list(zip(vehicle.u_min, vehicle.u_max, strict=True)),
        method="highs",
    )
    if res.status != 0:
        raise AvcsError(f"LP for slice {fixed!r} failed: {res.message}")
    return float(-res.fun)


def facets_3d(vertices) -> list[np.ndarray]:
    """Planar faces of the 3-D convex polytope with these vertices, each (k, 3) ordered."""
    P = np.asarray(vertices, dtype=float)
    hull = ConvexHull(P)
    groups: dict[tuple, set] = {}
    for simplex, eq in zip(hull.simplices, hull.equations, strict=True):
        key = tuple(np.round(eq, 6))
        groups.setdefault(key, set()).update(simplex.tolist())
    faces = []
    for key, idx in groups.items():
        pts = P[sorted(idx)]
        n = np.array(key[:3])
        c = pts.mean(axis=0)
        e1 = pts[0] - c
        if np.linalg.norm(e1) < 1e-15:
            e1 = pts[1] - c
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        ang = np.arctan2((pts - c) @ e2, (pts - c) @ e1)
        faces.append(pts[np.argsort(ang)])
    return faces
