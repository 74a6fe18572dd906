"""Attitude loop (section 3.2): thrust filter (9), reduced-attitude reference model (10)-(11),
thrust-vector backstepping (12).

Corrections of the literal paper (ERRATA 1-3), each covered by a test:
- (10) uses K_p R_RI (z_d x z_c): with the paper's z_c x z_d the equilibrium z_d = z_c is
  unstable (positive feedback).
- (12) needs the time derivative of the desired thrust vector in u_2 (the error dynamics above
  it contain t_d_dot), not t_d itself.
- The loop is written in specific thrust a = t / m (m/s^2): the coupling term T_omega^T R_BI e_t
  then adds a stiffness tau^2 ~ 96 1/s^2 instead of T^2 ~ 216 1/s^2, which with the 0.08 s motor
  lag and K_omega = 20 keeps the inner loop damped. The error dynamics keep the skew-symmetric
  structure of the paper, so the Lyapunov argument is unchanged.
Symbols: tau = T / m (specific thrust, m/s^2); a = -tau z_B (specific thrust vector, NED).
`tau_d` is the filtered thrust of (9); `tau_u` is the integral of u_2z in (12) (the thrust that is
allocated): the paper calls both T_d (ERRATA 2), we keep them apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexftc.rotation import quat_from_rotvec, quat_multiply, quat_normalize, quat_to_rot


@dataclass(frozen=True)
class AttitudeConfig:
    K_t: tuple = (4.0, 4.0, 4.0)  # 1/s, Table 1
    K_omega: tuple = (20.0, 20.0, 5.0)  # 1/s, Table 1
    K_thrust_rad_s: float = 15.0  # K of the thrust filter (9)
    # Reference model (10): K_p = w_n^2, K_d = 2 zeta w_n; slower than the tracking loop.
    ref_omega_n_rad_s: float = 8.0
    ref_zeta: float = 0.9
    tau_min_m_s2: float = 2.0  # T = 0 guard: the inverse of T_u uses max(tau, tau_min)
    tau_max_m_s2: float = 22.0  # upper bound of the allocated specific thrust
    max_rate_cmd_rad_s: float = 6.0  # bound on omega_d x/y (keeps a bad estimate from flipping)
    # Motor lag in a spinning body: a moment commanded now is produced T_act later, when the body
    # has turned by r T_act about z; the produced (L, M) lag the demand by atan(r T_act) in the
    # body frame. Rotating the demand ahead by that angle removes the roll/pitch cross-coupling
    # that otherwise destabilises the loop in the fast spin after a rotor failure. 0 disables.
    spin_lag_T_s: float = 0.08
    # Literal-paper switches, only for the ERRATA tests: the sign of (10), t_d instead of its
    # derivative in u_2 of (12), and thrust in newtons instead of specific thrust.
    literal_ref_sign: bool = False
    literal_td_in_u2: bool = False
    literal_newton_units: bool = False


class AttitudeLoop:
    """Thrust-vector attitude controller. Inputs NED / body FRD, SI; outputs tau_u and M_d / J."""

    def __init__(self, J, config: AttitudeConfig | None = None, mass_kg: float = 1.5) -> None:
        self.cfg = cfg = config or AttitudeConfig()
        self.J = tuple(tuple(float(x) for x in row) for row in J)
        # In newtons the coupling T_w^T R_BI e_t is m^2 times the specific-thrust one (ERRATA 3).
        self._coupling = mass_kg**2 if cfg.literal_newton_units else 1.0
        self._ref_sign = -1.0 if cfg.literal_ref_sign else 1.0
        self._kp = cfg.ref_omega_n_rad_s**2
        self._kd = 2.0 * cfg.ref_zeta * cfg.ref_omega_n_rad_s
        self.initialized = False
        self.q_r = (1.0, 0.0, 0.0, 0.0)  # R_IR of (10) as a quaternion
        self.omega_r = (0.0, 0.0, 0.0)
        self.tau_d = 9.81
        self.tau_dot_d = 0.0
        self.tau_u = 9.81
        self.z_d = (0.0, 0.0, 1.0)
        self.omega_d = (0.0, 0.0, 0.0)
        self.omega_dot_d = (0.0, 0.0, 0.0)
        self.e_a = (0.0, 0.0, 0.0)
        self.M_d = (0.0, 0.0, 0.0)

    def reset(self, R_IB, tau0: float) -> None:
        """Start the reference model at the measured attitude (z_d = z_B), at rest."""
        # R_IR = R_IB: quaternion from the rotation matrix.
        self.q_r = _rot_to_quat(R_IB)
        self.omega_r = (0.0, 0.0, 0.0)
        self.tau_d = self.tau_u = max(tau0, self.cfg.tau_min_m_s2)
        self.tau_dot_d = 0.0
        self.initialized = True

    def step(self, a_c, R_IB, omega, omega_z_c: float, dt_s: float):
        """One period.

        a_c: commanded specific thrust vector (NED, m/s^2) from (7); R_IB: measured attitude
        (row-major 9-tuple, body -> NED); omega: measured body rate (rad/s); omega_z_c: yaw rate
        command (rad/s). Returns (T_d / m in m/s^2, M_d in N m).
        """
        cfg = self.cfg
        if not self.initialized:
            self.reset(R_IB, math.sqrt(a_c[0] ** 2 + a_c[1] ** 2 + a_c[2] ** 2))
        # Command split: T_c = |t_c|, z_c = -t_c / T_c.
        tau_c = math.sqrt(a_c[0] * a_c[0] + a_c[1] * a_c[1] + a_c[2] * a_c[2])
        if tau_c < 1e-6:
            z_c = self.z_d
            tau_c = 0.0
        else:
            z_c = (-a_c[0] / tau_c, -a_c[1] / tau_c, -a_c[2] / tau_c)

        # Thrust reference model (9).
        tau_d = self.tau_d
        tau_dot_d = -cfg.K_thrust_rad_s * (tau_d - tau_c)
        tau_ddot_d = -cfg.K_thrust_rad_s * tau_dot_d  # T_c treated as constant over a period

        # Reduced-attitude reference model (10), sign of ERRATA 1: K_p R_RI (z_d x z_c).
        Rr = quat_to_rot(self.q_r)
        z_d = (Rr[2], Rr[5], Rr[8])  # R_IR (0, 0, 1)
        zx = (z_d[1] * z_c[2] - z_d[2] * z_c[1],
              z_d[2] * z_c[0] - z_d[0] * z_c[2],
              z_d[0] * z_c[1] - z_d[1] * z_c[0])  # fmt: skip
        zx_r = (
            Rr[0] * zx[0] + Rr[3] * zx[1] + Rr[6] * zx[2],
            Rr[1] * zx[0] + Rr[4] * zx[1] + Rr[7] * zx[2],
            Rr[2] * zx[0] + Rr[5] * zx[1] + Rr[8] * zx[2],
        )  # R_RI (z_d x z_c)
        wr = self.omega_r
        kp, kd = self._kp * self._ref_sign, self._kd
        wr_dot = (
            -kd * wr[0] + kp * zx_r[0],
            -kd * wr[1] + kp * zx_r[1],
            -kd * wr[2] + kp * zx_r[2],
        )
        # z_d_dot = R_IR (w_r x e3), z_d_ddot = R_IR (w_r x (w_r x e3) + w_r_dot x e3).
        c1 = (wr[1], -wr[0], 0.0)
        c2 = (wr[1] * c1[2] - wr[2] * c1[1] + wr_dot[1],
              wr[2] * c1[0] - wr[0] * c1[2] - wr_dot[0],
              wr[0] * c1[1] - wr[1] * c1[0])  # fmt: skip
        zd_dot = (Rr[0] * c1[0] + Rr[1] * c1[1],
                  Rr[3] * c1[0] + Rr[4] * c1[1],
                  Rr[6] * c1[0] + Rr[7] * c1[1])  # fmt: skip
        zd_ddot = (Rr[0] * c2[0] + Rr[1] * c2[1] + Rr[2] * c2[2],
                   Rr[3] * c2[0] + Rr[4] * c2[1] + Rr[5] * c2[2],
                   Rr[6] * c2[0] + Rr[7] * c2[1] + Rr[8] * c2[2])  # fmt: skip

        # Desired specific thrust vector (11) and its first two derivatives.
        a_d = (-tau_d * z_d[0], -tau_d * z_d[1], -tau_d * z_d[2])
        ad_dot = (
            -tau_dot_d * z_d[0] - tau_d * zd_dot[0],
            -tau_dot_d * z_d[1] - tau_d * zd_dot[1],
            -tau_dot_d * z_d[2] - tau_d * zd_dot[2],
        )
        ad_ddot = (
            -tau_ddot_d * z_d[0] - 2.0 * tau_dot_d * zd_dot[0] - tau_d * zd_ddot[0],
            -tau_ddot_d * z_d[1] - 2.0 * tau_dot_d * zd_dot[1] - tau_d * zd_ddot[1],
            -tau_ddot_d * z_d[2] - 2.0 * tau_dot_d * zd_dot[2] - tau_d * zd_ddot[2],
        )

        # Current thrust vector a = -tau_u z_B (allocated thrust, measured attitude).
        tau = max(self.tau_u, cfg.tau_min_m_s2)  # T = 0 guard
        zB = (R_IB[2], R_IB[5], R_IB[8])
        e_a = (
            a_d[0] + self.tau_u * zB[0],
            a_d[1] + self.tau_u * zB[1],
            a_d[2] + self.tau_u * zB[2],
        )
        Kt = cfg.K_t
        ff = a_d if cfg.literal_td_in_u2 else ad_dot
        v = (ff[0] + Kt[0] * e_a[0], ff[1] + Kt[1] * e_a[1], ff[2] + Kt[2] * e_a[2])
        w = _mul_T(R_IB, v)  # R_BI (t_d_dot + K_t e_t)
        # (12): u_2 = T_u^-1 R_BI (t_d_dot + K_t e_t); T_u^-1 maps (a, b, c) to (b/T, -a/T, -c)
        u2x, u2y, u2z = w[1] / tau, -w[0] / tau, -w[2]
        lim = cfg.max_rate_cmd_rad_s
        u2x = min(lim, max(-lim, u2x))
        u2y = min(lim, max(-lim, u2y))

        # omega_d_dot analytically: d/dt R_BI v = -omega x w + R_BI v_dot,
        # v_dot = t_d_ddot + K_t (t_d_dot - a_dot), a_dot = R_IB (-tau w_y, tau w_x, -tau_dot).
        a_dot = _mul(R_IB, (-self.tau_u * omega[1], self.tau_u * omega[0], -u2z))
        v_dot = (
            ad_ddot[0] + Kt[0] * (ad_dot[0] - a_dot[0]),
            ad_ddot[1] + Kt[1] * (ad_dot[1] - a_dot[1]),
            ad_ddot[2] + Kt[2] * (ad_dot[2] - a_dot[2]),
        )
        r = _mul_T(R_IB, v_dot)
        w_dot = (r[0] - (omega[1] * w[2] - omega[2] * w[1]),
                 r[1] - (omega[2] * w[0] - omega[0] * w[2]),
                 r[2] - (omega[0] * w[1] - omega[1] * w[0]))  # fmt: skip
        tau_dot = u2z
        omega_d = (u2x, u2y, omega_z_c)
        omega_dot_d = (
            w_dot[1] / tau - w[1] * tau_dot / (tau * tau),
            -w_dot[0] / tau + w[0] * tau_dot / (tau * tau),
            0.0,
        )

        # Second backstepping step: M_d = omega x J omega + J (T_w^T R_BI e_t + w_d_dot + K_w e_w).
        b = _mul_T(R_IB, e_a)
        c = self._coupling
        b = (c * b[0], c * b[1], c * b[2])
        Kw = cfg.K_omega
        e_w = (omega_d[0] - omega[0], omega_d[1] - omega[1], omega_d[2] - omega[2])
        inner = (
            tau * b[1] + omega_dot_d[0] + Kw[0] * e_w[0],  # T_w^T b = (T b_y, -T b_x, 0)
            -tau * b[0] + omega_dot_d[1] + Kw[1] * e_w[1],
            omega_dot_d[2] + Kw[2] * e_w[2],
        )
        J = self.J
        Jw = _mul3(J, omega)
        Jin = _mul3(J, inner)
        M_d = (
            omega[1] * Jw[2] - omega[2] * Jw[1] + Jin[0],
            omega[2] * Jw[0] - omega[0] * Jw[2] + Jin[1],
            omega[0] * Jw[1] - omega[1] * Jw[0] + Jin[2],
        )

        if cfg.spin_lag_T_s > 0.0:
            phi = -math.atan(omega[2] * cfg.spin_lag_T_s)
            c, s = math.cos(phi), math.sin(phi)
            M_d = (c * M_d[0] - s * M_d[1], s * M_d[0] + c * M_d[1], M_d[2])

        # Integrate the states: thrust filter, reference model (exact rotation), T_d = int u_2z.
        self.tau_d = tau_d + tau_dot_d * dt_s
        self.tau_dot_d = tau_dot_d
        self.q_r = quat_normalize(
            quat_multiply(self.q_r, quat_from_rotvec((wr[0] * dt_s, wr[1] * dt_s, wr[2] * dt_s)))
        )
        self.omega_r = (
            wr[0] + wr_dot[0] * dt_s,
            wr[1] + wr_dot[1] * dt_s,
            wr[2] + wr_dot[2] * dt_s,
        )
        self.tau_u = min(cfg.tau_max_m_s2, max(cfg.tau_min_m_s2, self.tau_u + u2z * dt_s))

        self.z_d, self.e_a, self.omega_d, self.omega_dot_d, self.M_d = (
            z_d,
            e_a,
            omega_d,
            omega_dot_d,
            M_d,
        )
        return tau, M_d


def _mul(R, v):
    return (R[0] * v[0] + R[1] * v[1] + R[2] * v[2],
            R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
            R[6] * v[0] + R[7] * v[1] + R[8] * v[2])  # fmt: skip


def _mul_T(R, v):
    return (R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
            R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
            R[2] * v[0] + R[5] * v[1] + R[8] * v[2])  # fmt: skip


def _mul3(J, v):
    return (J[0][0] * v[0] + J[0][1] * v[1] + J[0][2] * v[2],
            J[1][0] * v[0] + J[1][1] * v[1] + J[1][2] * v[2],
            J[2][0] * v[0] + J[2][1] * v[1] + J[2][2] * v[2])  # fmt: skip


def _rot_to_quat(R):
    """Quaternion (wxyz) of a row-major rotation matrix (Shepperd's method)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return quat_normalize(q)
