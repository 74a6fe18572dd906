"""A rotational-dynamics harness for the attitude loop alone (no allocation, no plant)."""

from __future__ import annotations

import math

import numpy as np

from hexftc.control.attitude import AttitudeConfig, AttitudeLoop
from hexftc.model.rotation import quat_from_rotvec, quat_multiply, quat_normalize, quat_to_rot
from hexftc.model.vehicle import Vehicle


def fly_attitude(
    cfg: AttitudeConfig, tilt0_deg=20.0, T_s=4.0, T_act_s=0.08, a_c=None, yaw_rate_rad_s=0.0
):
    """Rigid-body rotation with first-order lag on the moments and thrust (T_act).

    Returns (t, tilt_deg, tau_u, omega_norm) arrays.
    """
    v = Vehicle()
    J, Jinv = v.J, v.J_inv
    loop = AttitudeLoop(J, cfg, mass_kg=v.mass_kg)
    q = quat_from_rotvec((math.radians(tilt0_deg), 0.0, 0.0))
    w = np.zeros(3)
    M = np.zeros(3)
    a_c = a_c or (0.0, 0.0, -9.80665)
    dt_c, sub = 0.003, 3
    out = []
    for k in range(int(T_s / dt_c)):
        R = quat_to_rot(q)
        tau, M_d = loop.step(a_c, R, tuple(w), yaw_rate_rad_s, dt_c)
        for _ in range(sub):
            h = dt_c / sub
            M += (np.asarray(M_d) - M) * (1.0 - math.exp(-h / T_act_s))
            wdot = Jinv @ (M - _cross(w.tolist(), (J @ w).tolist()))
            w = w + wdot * h
            q = quat_normalize(quat_multiply(q, quat_from_rotvec(tuple(w * h))))
        zB = quat_to_rot(q)[8]
        w_norm = float(np.linalg.norm(w))
        out.append((k * dt_c, math.degrees(math.acos(max(-1.0, min(1.0, zB)))), tau, w_norm))
        if not np.all(np.isfinite(w)) or w_norm > 100:
            break
    return np.array(out).T


def _cross(a, b) -> np.ndarray:
    """np.cross of two 3-vectors (lists of floats) with the same operations (a1 b2 - a2 b1, ...,
    each product rounded, then the difference), without its general-axis machinery."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )
