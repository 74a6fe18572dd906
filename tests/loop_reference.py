"""Readable numpy references of the position loop, eqs. (6)-(7), and the attitude loop,
eqs. (9)-(12), one function per equation, in the paper's matrix form (errata 1-3 applied).

Independent of hexftc's kernels (no shared code but the configuration objects): tests/
test_loop_reference.py compares the kernels against these within a stated tolerance. Units:
SI; NED inertial, FRD body; the attitude loop in specific thrust (tau = T / m, errata 3).
"""

from __future__ import annotations

import math

import numpy as np

G_NED = np.array([0.0, 0.0, 9.80665])  # g in NED (m/s^2)
E3 = np.array([0.0, 0.0, 1.0])


def skew(w) -> np.ndarray:
    """w^x: skew(w) @ a == np.cross(w, a)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def cross(a, b) -> np.ndarray:
    """a x b of two 3-vectors: np.cross's products and differences in its order (the same
    numbers), without its generic axis handling (most of the references' time)."""
    a0, a1, a2 = np.asarray(a, dtype=float).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def expm_so3(phi) -> np.ndarray:
    """exp(phi^x) (Rodrigues)."""
    a = np.linalg.norm(phi)
    K = skew(phi)
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / a**2 * (K @ K)


def rot_of_quat(q) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# -- position loop ---------------------------------------------------------------------------
def reference_model_6(x_d, v_d, x_c, K_p, K_d):
    """eq. (6): d/dt (x_d, v_d) = [[0, I], [-K_p, -K_d]] (x_d, v_d) + [[0], [K_p]] x_c."""
    Kp, Kd, Z, eye = np.diag(K_p), np.diag(K_d), np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, eye], [-Kp, -Kd]])
    B = np.vstack([Z, Kp])
    d = A @ np.concatenate([x_d, v_d]) + B @ np.asarray(x_c, float)
    return d[:3], d[3:]


def control_law_7(vdot_d, x_d, v_d, x, v, e_xi, K_x, K_v, K_i):
    """eq. (7) divided by m: t_c / m = v_d_dot - g + K_x e_x + K_v e_v + K_i e_xi."""
    e_x, e_v = np.asarray(x_d) - x, np.asarray(v_d) - v
    return vdot_d - G_NED + np.diag(K_x) @ e_x + np.diag(K_v) @ e_v + np.diag(K_i) @ e_xi


def thrust_limits(a, up_min, up_max, max_tilt_deg, a_max):
    """The command limits of PositionLoop: upward thrust -a_z in [up_min, up_max], then the
    horizontal part scaled to at most min(tan(max_tilt) up, sqrt(a_max^2 - up^2)).
    Returns (a limited, horizontal limited, vertical limited)."""
    up = float(np.clip(-a[2], up_min, up_max))
    lim_v = up != -a[2]
    h = np.linalg.norm(a[:2])
    h_max = min(math.tan(math.radians(max_tilt_deg)) * up, math.sqrt(max(a_max**2 - up**2, 0.0)))
    s = h_max / h if h > h_max else 1.0
    return np.array([a[0] * s, a[1] * s, -up]), h > h_max, lim_v


def position_step(state: dict, x_c, x, v, dt_s: float, cfg) -> tuple[np.ndarray, dict]:
    """One period of PositionLoop: eqs. (6) and (7), the limits, conditional integration of
    e_xi (bounded by integral_limit / K_i) and the reference model by semi-implicit Euler.
    state: x_d, v_d, e_xi (3,) each. Returns (a_c, new state incl. vdot_d and limited)."""
    w, z = np.asarray(cfg.ref_omega_n_rad_s), np.asarray(cfg.ref_zeta)
    x_d, v_d, e_xi = (np.asarray(state[k], float) for k in ("x_d", "v_d", "e_xi"))
    _, vdot_d = reference_model_6(x_d, v_d, x_c, w**2, 2.0 * z * w)
    a = control_law_7(vdot_d, x_d, v_d, x, v, e_xi, cfg.K_x, cfg.K_v, cfg.K_i)
    up_max = cfg.max_specific_thrust_m_s2 * math.cos(math.radians(cfg.max_tilt_deg))
    a_c, lim_h, lim_v = thrust_limits(
        a, cfg.min_specific_thrust_m_s2, up_max, cfg.max_tilt_deg, cfg.max_specific_thrust_m_s2
    )
    limited = np.array([lim_h, lim_h, lim_v])
    e_x = x_d - np.asarray(x, float)
    K_i = np.asarray(cfg.K_i, float)
    bound = np.where(K_i > 0, np.asarray(cfg.integral_limit_m_s2) / np.where(K_i > 0, K_i, 1), 0)
    run = ~limited | (e_x * e_xi < 0.0)
    e_xi = np.where(run, np.clip(e_xi + e_x * dt_s, -bound, bound), e_xi)
    v_d = v_d + vdot_d * dt_s
    x_d = x_d + v_d * dt_s
    new = {"x_d": x_d, "v_d": v_d, "vdot_d": vdot_d, "e_xi": e_xi, "limited": lim_h or lim_v}
    return a_c, new


# -- attitude loop ---------------------------------------------------------------------------
def command_split(a_c, z_prev):
    """T_c = |t_c|, z_c = -t_c / T_c (|t_c| < 1e-6: T_c = 0, z_c = the last z_d)."""
    tau_c = np.linalg.norm(a_c)
    if tau_c < 1e-6:
        return 0.0, np.asarray(z_prev, float)
    return tau_c, -np.asarray(a_c, float) / tau_c


def thrust_filter_9(tau_d, tau_c, K):
    """eq. (9): tau_d_dot = -K (tau_d - tau_c) (and tau_d_ddot with tau_c constant)."""
    tau_dot = -K * (tau_d - tau_c)
    return tau_dot, -K * tau_dot


def reference_model_10(R_IR, w_r, z_c, K_p, K_d):
    """eq. (10) with errata 1's sign: R_IR_dot = R_IR w_r^x,
    w_r_dot = -K_d w_r + K_p R_IR^T (z_d x z_c), z_d = R_IR e3."""
    z_d = R_IR @ E3
    return R_IR @ skew(w_r), -K_d * np.asarray(w_r) + K_p * (R_IR.T @ cross(z_d, z_c))


def z_d_derivatives(R_IR, w_r, w_r_dot):
    """z_d = R_IR e3 differentiated twice along eq. (10)."""
    S, Sd = skew(w_r), skew(w_r_dot)
    return R_IR @ E3, R_IR @ S @ E3, R_IR @ (S @ S + Sd) @ E3


def desired_thrust_11(tau_d, tau_dot_d, tau_ddot_d, z, z_dot, z_ddot):
    """eq. (11) per unit mass, a_d = -tau_d z_d, and its first two derivatives."""
    a_d = -tau_d * z
    a_d_dot = -tau_dot_d * z - tau_d * z_dot
    a_d_ddot = -tau_ddot_d * z - 2.0 * tau_dot_d * z_dot - tau_d * z_ddot
    return a_d, a_d_dot, a_d_ddot


def T_u(tau):
    """a_dot = R_IB T_u (omega_x, omega_y, tau_dot) for a = -tau R_IB e3 (tests check it)."""
    return np.array([[0.0, -tau, 0.0], [tau, 0.0, 0.0], [0.0, 0.0, -1.0]])


def T_omega(tau):
    """The rate part of T_u (its third column zero): a_dot's omega_x, omega_y terms."""
    return np.array([[0.0, -tau, 0.0], [tau, 0.0, 0.0], [0.0, 0.0, 0.0]])


def u2_12(R_IB, e_t, ff, tau, K_t, rate_max):
    """eq. (12), first step: u_2 = T_u^-1 R_BI (ff + K_t e_t), ff = t_d_dot (errata 2);
    u_2x, u_2y clipped to rate_max (an addition of ours). Returns (u_2, R_BI (ff + K_t e_t))."""
    w = R_IB.T @ (ff + np.diag(K_t) @ e_t)
    u2 = np.linalg.solve(T_u(tau), w)
    u2[:2] = np.clip(u2[:2], -rate_max, rate_max)
    return u2, w


def omega_d_dot(R_IB, omega, w, a_d_dot, a_d_ddot, tau_u, u2z, tau, K_t):
    """d/dt (T_u(tau)^-1 w)_xy for w = R_BI (a_d_dot + K_t e_t), the thrust rate tau_dot = u_2z
    and a_dot = R_IB T_u(tau_u) (omega_x, omega_y, u_2z); z component 0 (omega_z_c held)."""
    a_dot = R_IB @ T_u(tau_u) @ np.array([omega[0], omega[1], u2z])
    v_dot = a_d_ddot + np.diag(K_t) @ (a_d_dot - a_dot)
    w_dot = -cross(omega, w) + R_IB.T @ v_dot
    Tinv = np.linalg.inv(T_u(tau))
    dTinv = np.array([[0.0, -u2z / tau**2, 0.0], [u2z / tau**2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    d = Tinv @ w_dot + dTinv @ w
    return np.array([d[0], d[1], 0.0])


def moment_12(R_IB, omega, e_t, omega_d, omega_dot_d, tau, coupling, K_w, J):
    """eq. (12), second step: M_d = omega x J omega + J (T_w^T R_BI e_t + w_d_dot + K_w e_w)."""
    J = np.asarray(J, float)
    inner = coupling * T_omega(tau).T @ R_IB.T @ e_t + omega_dot_d
    inner = inner + np.diag(K_w) @ (np.asarray(omega_d) - omega)
    return cross(omega, J @ omega) + J @ inner


def spin_lag(M_d, omega_z, T_s):
    """(L, M) rotated by -atan(omega_z T_s) about z (T_s = 0: unchanged)."""
    if T_s <= 0.0:
        return M_d
    phi = -math.atan(omega_z * T_s)
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ M_d


def attitude_step(state: dict, a_c, R_IB, omega, omega_z_c, dt_s, cfg, J, mass_kg):
    """One period of AttitudeLoop from state {R_IR (3, 3), omega_r, tau_d, tau_u, z_d}.

    Returns ({tau, M_d, z_d, e_a, omega_d, omega_dot_d, tau_dot_d}, new state)."""
    R_IB, omega = np.asarray(R_IB, float).reshape(3, 3), np.asarray(omega, float)
    R_IR, w_r = state["R_IR"], np.asarray(state["omega_r"], float)
    tau_d, tau_u = state["tau_d"], state["tau_u"]
    tau_c, z_c = command_split(a_c, state["z_d"])
    tau_dot_d, tau_ddot_d = thrust_filter_9(tau_d, tau_c, cfg.K_thrust_rad_s)
    K_p = cfg.ref_omega_n_rad_s**2 * (-1.0 if cfg.literal_ref_sign else 1.0)
    _, w_r_dot = reference_model_10(R_IR, w_r, z_c, K_p, 2 * cfg.ref_zeta * cfg.ref_omega_n_rad_s)
    z, z_dot, z_ddot = z_d_derivatives(R_IR, w_r, w_r_dot)
    a_d, a_d_dot, a_d_ddot = desired_thrust_11(tau_d, tau_dot_d, tau_ddot_d, z, z_dot, z_ddot)
    tau = max(tau_u, cfg.tau_min_m_s2)
    e_t = a_d - (-tau_u * (R_IB @ E3))
    ff = a_d if cfg.literal_td_in_u2 else a_d_dot
    u2, w = u2_12(R_IB, e_t, ff, tau, cfg.K_t, cfg.max_rate_cmd_rad_s)
    omega_d = np.array([u2[0], u2[1], omega_z_c])
    wdd = omega_d_dot(R_IB, omega, w, a_d_dot, a_d_ddot, tau_u, u2[2], tau, cfg.K_t)
    coupling = mass_kg**2 if cfg.literal_newton_units else 1.0
    M_d = moment_12(R_IB, omega, e_t, omega_d, wdd, tau, coupling, cfg.K_omega, J)
    M_d = spin_lag(M_d, omega[2], cfg.spin_lag_T_s)
    out = {"tau": tau, "M_d": M_d, "z_d": z, "e_a": e_t, "omega_d": omega_d,
           "omega_dot_d": wdd, "tau_dot_d": tau_dot_d}  # fmt: skip
    new = {
        "R_IR": R_IR @ expm_so3(w_r * dt_s),  # exact rotation over the period
        "omega_r": w_r + w_r_dot * dt_s,
        "tau_d": tau_d + tau_dot_d * dt_s,
        "tau_u": float(np.clip(tau_u + u2[2] * dt_s, cfg.tau_min_m_s2, cfg.tau_max_m_s2)),
        "z_d": z,
    }
    return out, new
