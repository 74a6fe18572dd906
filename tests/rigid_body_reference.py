"""Readable numpy reference of the plant's rigid-body model, written from the equations (the
paper's eqs. (1)-(3), (5), (14) and the drag and damping terms of docs/plant.md), not from
sitl/plant.py, for tests/test_plant.py to compare `sitl.plant._deriv_core` against.

Frames: NED inertial, FRD body, q = (w, x, y, z) maps body to NED. Per rotor i at r_i (FRD),
thrust axis a_i (unit; (0, 0, -1) upright), spin sign s_i (+1 ccw), its own k_T,i and k_M,i
(m), effectiveness lambda_i, squared speed u_i = omega_i^2:

    thrust       f_T,i = k_T,i lambda_i u_i a_i at r_i                               eqs. (5), (14)
    yaw reaction M_Q,i = -s_i k_M,i k_T,i lambda_i u_i a_i          (PX4's drag moment, eq. (5))
    rotor drag   f_D,i = -k_D lambda_i omega_i P_i (v_a + w x r_i) at r_i   (RotorS' rotor drag)
    fuselage     F_fus = -c |v_a| v_a

with v_a = R^T (v - wind) the body air velocity and P_i = I - a_i a_i' the rotor plane. Then

    (2)  x' = v
    (1)  m v' = R F_B + m g e_z,   F_B = sum_i (f_T,i + f_D,i) + F_fus
         (on the ground a net downward v'_z is cancelled by the normal reaction)
    eq. (3)  J w' = -w x J w + sum_i (r_i x (f_T,i + f_D,i) + M_Q,i) - d_rot w
         q' = q (x) (0, w) / 2

R(q) here is the Euler-Rodrigues form R = (w^2 - e.e) I + 2 e e^T + 2 w [e]_x (e the vector
part), independent of `rotation.rot_from_quat`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hexftc.model.vehicle import G_M_S2


class Derivative(NamedTuple):
    v_dot_ned_m_s2: np.ndarray  # (3,) eq. (1)
    q_dot: np.ndarray  # (4,) wxyz
    w_dot_body_rad_s2: np.ndarray  # (3,) eq. (3)
    specific_force_frd_m_s2: np.ndarray  # (3,) F_B / m (+ the ground reaction), body


def skew(a) -> np.ndarray:
    """[a]_x, so that skew(a) @ b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rotation_matrix(q) -> np.ndarray:
    """R_IB (body -> NED) of a unit quaternion (w, x, y, z), Euler-Rodrigues form."""
    w, e = q[0], np.asarray(q[1:], dtype=float)
    return (w * w - e @ e) * np.eye(3) + 2.0 * np.outer(e, e) + 2.0 * w * skew(e)


def quat_product(p, q) -> np.ndarray:
    """Hamilton product p (x) q of quaternions (w, x, y, z)."""
    pw, pv = p[0], np.asarray(p[1:], dtype=float)
    qw, qv = q[0], np.asarray(q[1:], dtype=float)
    return np.concatenate([[pw * qw - pv @ qv], pw * qv + qw * pv + np.cross(pv, qv)])


def derivative(veh, v, q, w, u, lam, wind_ned=(0.0, 0.0, 0.0), contact=False) -> Derivative:
    """The right-hand side of eqs. (1), (3) and q' for `veh` (a hexftc.model.vehicle.Vehicle).

    v NED (m/s), q wxyz, w body (rad/s), u (N) squared rotor speeds ((rad/s)^2), lam (N)
    effectiveness, wind NED (m/s), contact: resting on the ground.
    """
    v, q, w = (np.asarray(a, dtype=float) for a in (v, q, w))
    u, lam = np.asarray(u, dtype=float), np.asarray(lam, dtype=float)
    R = rotation_matrix(q)
    v_air = R.T @ (v - np.asarray(wind_ned, dtype=float))
    F, M = np.zeros(3), np.zeros(3)
    for i in range(len(u)):
        r, a = veh.rotor_position_frd_m[i], veh.rotor_axis_frd[i]
        kT, kM_m = veh.rotor_k_T_N_s2[i], veh.rotor_k_M_N_m_s2[i] / veh.rotor_k_T_N_s2[i]
        plane = np.eye(3) - np.outer(a, a)
        f_thrust = kT * lam[i] * u[i] * a
        v_hub = v_air + skew(w) @ r  # the hub's air velocity, body axes
        f_drag = -veh.rotor_drag_k_D_N_s_m * lam[i] * np.sqrt(u[i]) * (plane @ v_hub)
        F += f_thrust + f_drag
        M += np.cross(r, f_thrust + f_drag)
        M += -veh.rotor_yaw_sign[i] * kM_m * kT * lam[i] * u[i] * a
    F += -veh.body_drag_coeff_N_s2_m2 * np.linalg.norm(v_air) * v_air
    M += -veh.rot_damping_N_m_s * w
    v_dot = R @ F / veh.mass_kg + np.array([0.0, 0.0, G_M_S2])
    if contact and v_dot[2] > 0.0:
        v_dot[2] = 0.0  # normal reaction
    w_dot = np.linalg.solve(veh.J, M - np.cross(w, veh.J @ w))
    q_dot = 0.5 * quat_product(q, np.concatenate([[0.0], w]))
    f_specific = R.T @ (v_dot - np.array([0.0, 0.0, G_M_S2]))
    return Derivative(v_dot, q_dot, w_dot, f_specific)
