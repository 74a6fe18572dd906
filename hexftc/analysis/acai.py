"""Controllability before flying: Du et al.'s available control authority index (ACAI) of an
airframe, healthy and with rotors totally failed (`hexftc airframe`, docs/airframes.md).

Du, Quan, Yang and Cai, "Controllability analysis for multirotor helicopter rotor degradation
and failure", JGCD 38(5), 2015 (arXiv 1403.5986). The attainable set of the rotor thrusts
f (N) is the zonotope

    Omega = {B_f f : f_min,i <= f_i <= f_max,i},  f_min = k_T omega_min^2, f_max = k_T omega_max^2

(a failed rotor: f_i in [0, 0]), B_f mapping thrusts to (T, L, M, N) in N and N m (the
vehicle's B_nu_omega with column i divided by k_T,i). The ACAI is the signed distance from the
hover point G = (m g, 0, 0, 0) to the boundary of Omega: inside, the distance to the nearest
facet (> 0); 0 on the boundary; outside, or when Omega is flat (of lower dimension), minus the
Euclidean distance from G to Omega. `acai_yaw_free` is the same in (T, L, M): yaw given up.

The inside distance is Du et al.'s facet enumeration: every facet of a zonotope in R^d is
parallel to d - 1 of its generators, so the normals of all (d - 1)-subsets of generators,
with the support function h(n) = n.c + sum_i |n.g_i|, give every facet; the smallest
h(n) - n.G over them (both signs of n) is the distance to the boundary when positive (a
subset that spans no facet gives a supporting hyperplane farther away, so the minimum is the
facet's). Outside, the distance to the set is a bounded least-squares problem
(scipy.optimize.lsq_linear, BVLS). tests/test_acai.py checks both against independent
computations (scipy's ConvexHull of the vertices, a linear program, SLSQP).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from hexftc.model.vehicle import G_M_S2, Vehicle

REL_TOL = 1e-9  # |ACAI| below REL_TOL x (|G| + sum of generator lengths) is 0 (the boundary)


def thrust_effectiveness(v: Vehicle) -> np.ndarray:
    """B_f (4 x N): (T, L, M, N) per rotor thrust f_i (N): B_nu_omega / k_T,i column-wise."""
    return v.B_nu_omega / v.rotor_k_T_N_s2[None, :]


def thrust_bounds(v: Vehicle, failed=(), effectiveness: float = 0.0):
    """(f_min, f_max) per rotor (N); the rotors in `failed` (1-based) have them times
    `effectiveness` (lambda of eq. (14); 0, the default: a total failure, [0, 0])."""
    f_min = v.rotor_k_T_N_s2 * v.u_min
    f_max = v.rotor_k_T_N_s2 * v.u_max
    for r in failed:
        f_min[r - 1] *= effectiveness
        f_max[r - 1] *= effectiveness
    return f_min, f_max


def _tolerance(B, f_min, f_max, G) -> float:
    half = 0.5 * (f_max - f_min)
    return REL_TOL * (float(np.linalg.norm(G)) + float(np.sum(np.linalg.norm(B, axis=0) * half)))


def distance_to_set(B, f_min, f_max, G) -> tuple[float, np.ndarray]:
    """(Euclidean distance from G to {B f : f in the box}, the nearest f): bounded least
    squares; rotors with f_min = f_max are held there."""
    from scipy.optimize import lsq_linear

    B, G = np.asarray(B, float), np.asarray(G, float)
    free = f_max > f_min
    f = np.array(f_min, dtype=float)
    rhs = G - B[:, ~free] @ f[~free]
    if np.any(free):
        res = lsq_linear(
            B[:, free],
            rhs,
            bounds=(f_min[free], f_max[free]),
            method="bvls",
            tol=1e-14,
            lsmr_tol=None,
        )
        f[free] = np.clip(res.x, f_min[free], f_max[free])
    return float(np.linalg.norm(B @ f - G)), f


def facet_distance(B, f_min, f_max, G) -> float | None:
    """min over the facets of Omega of the signed distance from G to the facet's hyperplane
    (positive: inside that facet); None when Omega is flat (no facets in R^d)."""
    B, G = np.asarray(B, float), np.asarray(G, float)
    d = B.shape[0]
    half = 0.5 * (f_max - f_min)
    c = B @ (0.5 * (f_max + f_min))
    gens = (B * half[None, :])[:, half > 0.0]  # the zonotope's generators, d x k
    k = gens.shape[1]
    if k < d or np.linalg.matrix_rank(gens) < d:
        return None
    subsets = np.array(list(itertools.combinations(range(k), d - 1)))
    A = gens.T[subsets]  # (m, d-1, d): each subset's generators as rows
    _, s, vh = np.linalg.svd(A)
    n = vh[:, -1, :]  # unit normals of the subsets' spans
    spans = s[:, -1] > 1e-10 * s[:, 0]  # the subset spans a hyperplane
    n = n[spans]
    reach = np.abs(n @ gens).sum(axis=1)  # sum_i |n.g_i|
    nc, nG = n @ c, n @ G
    # h(n) - n.G and h(-n) + n.G, h the support function
    return float(min(np.min(nc + reach - nG), np.min(-nc + reach + nG)))


def acai(B, f_min, f_max, G) -> float:
    """Du et al.'s ACAI of G in {B f : f_min <= f <= f_max}: > 0 inside (distance to the
    boundary), 0 on it, < 0 outside or when the set is flat (minus the distance to the set)."""
    B, G = np.asarray(B, float), np.asarray(G, float)
    f_min, f_max = np.asarray(f_min, float), np.asarray(f_max, float)
    tol = _tolerance(B, f_min, f_max, G)
    r = facet_distance(B, f_min, f_max, G)
    if r is not None and r > tol:
        return r
    dist, _ = distance_to_set(B, f_min, f_max, G)
    return -dist if dist > tol else 0.0


def yaw_interval(B, f_min, f_max, hover_thrust_N: float):
    """The yaw moments N the set allows with T = m g, L = M = 0: (N_lo, N_hi, f at N_lo,
    f at N_hi) by two linear programs (HiGHS), or None when that slice is empty."""
    from scipy.optimize import linprog

    B = np.asarray(B, float)
    free = f_max > f_min
    b_eq = np.array([hover_thrust_N, 0.0, 0.0]) - B[:3, ~free] @ f_min[~free]
    out = []
    for sign in (1.0, -1.0):
        f = np.array(f_min, dtype=float)
        if np.any(free):
            res = linprog(
                sign * B[3, free],
                A_eq=B[:3, free],
                b_eq=b_eq,
                bounds=list(zip(f_min[free], f_max[free], strict=True)),
                method="highs",
            )
            if res.status != 0:
                return None
            f[free] = np.clip(res.x, f_min[free], f_max[free])
        elif np.linalg.norm(b_eq) > 1e-9:
            return None
        out.append(f)
    return float(B[3] @ out[0]), float(B[3] @ out[1]), out[0], out[1]


def yaw_damping_N_m_s(v: Vehicle, f, failed=(), effectiveness: float = 0.0) -> float:
    """The plant's yaw damping in a spin at rotor thrusts f (N): rotor drag
    k_D sum_i lambda_i omega_i (x_i^2 + y_i^2) plus the fuselage's d_rot (docs/plant.md), with
    omega_i = sqrt(f_i / (lambda_i k_T,i)) and lambda_i = `effectiveness` for a failed rotor
    (0: it adds nothing)."""
    lam = np.ones(v.n_rotors)
    for r in failed:
        lam[r - 1] = effectiveness
    kT = v.rotor_k_T_N_s2 * np.where(lam > 0.0, lam, 1.0)  # the thrust a speed gives now
    omega = np.sqrt(np.maximum(np.asarray(f, float), 0.0) / kT)
    p = v.rotor_position_frd_m
    r2 = p[:, 0] ** 2 + p[:, 1] ** 2
    return float(v.rotor_drag_k_D_N_s_m * np.sum(lam * omega * r2) + v.rot_damping_N_m_s)


def verdict(acai_full: float, acai_yaw_free: float) -> str:
    """ "full" (acai_full > 0), "yaw_free" (only acai_yaw_free > 0) or "none"."""
    if acai_full > 0.0:
        return "full"
    return "yaw_free" if acai_yaw_free > 0.0 else "none"


def failure_case(v: Vehicle, failed=(), effectiveness: float = 0.0) -> dict:
    """ACAI (T, L, M, N) and (T, L, M), verdict, the smallest |N| at T = m g, L = M = 0 and
    the predicted steady spin (that moment over the yaw damping) with `failed` rotors off (or
    at `effectiveness`, a degradation: their thrust bounds times it, as Du et al.)."""
    B = thrust_effectiveness(v)
    f_min, f_max = thrust_bounds(v, failed, effectiveness)
    mg = v.mass_kg * G_M_S2
    a4 = acai(B, f_min, f_max, np.array([mg, 0.0, 0.0, 0.0]))
    a3 = acai(B[:3], f_min, f_max, np.array([mg, 0.0, 0.0]))
    yaw = yaw_interval(B, f_min, f_max, mg)
    min_yaw = spin = damping = None
    if yaw is not None:
        lo, hi, f_lo, f_hi = yaw
        if lo <= 0.0 <= hi:
            min_yaw, spin = 0.0, 0.0
            damping = yaw_damping_N_m_s(v, f_lo if -lo < hi else f_hi, failed, effectiveness)
        else:
            n_yaw, f = (lo, f_lo) if lo > 0.0 else (hi, f_hi)
            min_yaw = abs(n_yaw)
            damping = yaw_damping_N_m_s(v, f, failed, effectiveness)
            spin = math.degrees(min_yaw / damping)
    return {
        "rotors": sorted(int(r) for r in failed),
        "acai_full": a4,
        "acai_yaw_free": a3,
        "min_yaw_moment_N_m": min_yaw,
        "verdict": verdict(a4, a3),
        "yaw_damping_N_m_s": damping,
        "steady_yaw_rate_deg_s": spin,
    }


def analyse(v: Vehicle, name: str, max_failed: int = 2) -> dict:
    """The `hexftc airframe` report: the healthy airframe and every set of up to `max_failed`
    totally failed rotors (singles, then pairs, each in ascending order)."""
    nominal = failure_case(v)
    failures = [
        failure_case(v, combo)
        for k in range(1, max_failed + 1)
        for combo in itertools.combinations(range(1, v.n_rotors + 1), k)
    ]
    return {
        "airframe": name,
        "n_rotors": v.n_rotors,
        "hover_thrust_N": v.mass_kg * G_M_S2,
        "nominal": {"acai_full": nominal["acai_full"], "acai_yaw_free": nominal["acai_yaw_free"]},
        "failures": failures,
    }
