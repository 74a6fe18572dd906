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

import numpy as np

from hexftc.control.config import AttitudeConfig
from hexftc.model import jit
from hexftc.model.rotation import quat_from_rotvec, quat_multiply, quat_normalize, quat_to_rot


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
        # Compiled path (hexftc/jit.py): the same step in one kernel call, constants in _par.
        self._kernel = _KERNEL if jit.use_jit() else None
        if self._kernel is not None:
            self._par = np.array(
                (cfg.K_thrust_rad_s, self._kp * self._ref_sign, self._kd, cfg.tau_min_m_s2,
                 cfg.tau_max_m_s2, *cfg.K_t, *cfg.K_omega, cfg.max_rate_cmd_rad_s,
                 self._coupling, cfg.spin_lag_T_s, 1.0 if cfg.literal_td_in_u2 else 0.0,
                 *(x for row in self.J for x in row)),
                dtype=np.float64,
            )  # fmt: skip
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
        if self._kernel is not None:
            r = self._kernel(a_c, R_IB, omega, omega_z_c, dt_s, self.q_r, self.omega_r,
                             self.tau_d, self.tau_u, self.z_d, self._par)  # fmt: skip
            self.z_d, self.e_a, self.omega_d = r[4:7], r[7:10], r[10:13]
            self.omega_dot_d, self.q_r, self.omega_r = r[13:16], r[16:20], r[20:23]
            self.tau_d, self.tau_dot_d, self.tau_u = r[23], r[24], r[25]
            self.M_d = M_d = r[1:4]
            return r[0], M_d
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


def _step_kernel(a_c, R_IB, omega, omega_z_c, dt_s, q_r, omega_r, tau_d, tau_u, z_d_prev, par):
    """`AttitudeLoop.step` as one function for numba: the same expressions in the same order.

    par: K_thrust, K_p (signed), K_d, tau_min, tau_max, K_t (3), K_omega (3), max_rate_cmd,
    coupling, spin_lag_T_s, literal_td_in_u2 (0/1), J row-major (9). Returns the flat tuple
    (tau, M_d (3), z_d (3), e_a (3), omega_d (3), omega_dot_d (3), q_r (4), omega_r (3),
    tau_d, tau_dot_d, tau_u) with the states after the step.
    """
    K_thr, kp, kd, tau_min, tau_max = par[0], par[1], par[2], par[3], par[4]
    Kt0, Kt1, Kt2, Kw0, Kw1, Kw2 = par[5], par[6], par[7], par[8], par[9], par[10]
    lim, coupling, spin_T, literal_td = par[11], par[12], par[13], par[14]
    J00, J01, J02, J10, J11, J12, J20, J21, J22 = (
        par[15], par[16], par[17], par[18], par[19], par[20], par[21], par[22], par[23],
    )  # fmt: skip
    ac0, ac1, ac2 = a_c
    R0, R1, R2, R3, R4, R5, R6, R7, R8 = R_IB
    om0, om1, om2 = omega
    qw, qx, qy, qz = q_r
    wr0, wr1, wr2 = omega_r

    # Command split: T_c = |t_c|, z_c = -t_c / T_c.
    tau_c = math.sqrt(ac0 * ac0 + ac1 * ac1 + ac2 * ac2)
    if tau_c < 1e-6:
        zc0, zc1, zc2 = z_d_prev
        tau_c = 0.0
    else:
        zc0, zc1, zc2 = -ac0 / tau_c, -ac1 / tau_c, -ac2 / tau_c

    # Thrust reference model (9).
    tau_dot_d = -K_thr * (tau_d - tau_c)
    tau_ddot_d = -K_thr * tau_dot_d

    # Reduced-attitude reference model (10): Rr = R_IR of q_r (quat_to_rot).
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    Rr0, Rr1, Rr2 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    Rr3, Rr4, Rr5 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    Rr6, Rr7, Rr8 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
    zd0, zd1, zd2 = Rr2, Rr5, Rr8
    zx0 = zd1 * zc2 - zd2 * zc1
    zx1 = zd2 * zc0 - zd0 * zc2
    zx2 = zd0 * zc1 - zd1 * zc0
    zxr0 = Rr0 * zx0 + Rr3 * zx1 + Rr6 * zx2
    zxr1 = Rr1 * zx0 + Rr4 * zx1 + Rr7 * zx2
    zxr2 = Rr2 * zx0 + Rr5 * zx1 + Rr8 * zx2
    wrd0 = -kd * wr0 + kp * zxr0
    wrd1 = -kd * wr1 + kp * zxr1
    wrd2 = -kd * wr2 + kp * zxr2
    c10, c11, c12 = wr1, -wr0, 0.0
    c20 = wr1 * c12 - wr2 * c11 + wrd1
    c21 = wr2 * c10 - wr0 * c12 - wrd0
    c22 = wr0 * c11 - wr1 * c10
    zdd0 = Rr0 * c10 + Rr1 * c11
    zdd1 = Rr3 * c10 + Rr4 * c11
    zdd2 = Rr6 * c10 + Rr7 * c11
    zddd0 = Rr0 * c20 + Rr1 * c21 + Rr2 * c22
    zddd1 = Rr3 * c20 + Rr4 * c21 + Rr5 * c22
    zddd2 = Rr6 * c20 + Rr7 * c21 + Rr8 * c22

    # Desired specific thrust vector (11) and its first two derivatives.
    ad0, ad1, ad2 = -tau_d * zd0, -tau_d * zd1, -tau_d * zd2
    add0 = -tau_dot_d * zd0 - tau_d * zdd0
    add1 = -tau_dot_d * zd1 - tau_d * zdd1
    add2 = -tau_dot_d * zd2 - tau_d * zdd2
    addd0 = -tau_ddot_d * zd0 - 2.0 * tau_dot_d * zdd0 - tau_d * zddd0
    addd1 = -tau_ddot_d * zd1 - 2.0 * tau_dot_d * zdd1 - tau_d * zddd1
    addd2 = -tau_ddot_d * zd2 - 2.0 * tau_dot_d * zdd2 - tau_d * zddd2

    # (12), first step: u_2 = T_u^-1 R_BI (t_d_dot + K_t e_t).
    tau = max(tau_u, tau_min)
    ea0 = ad0 + tau_u * R2
    ea1 = ad1 + tau_u * R5
    ea2 = ad2 + tau_u * R8
    if literal_td != 0.0:
        ff0, ff1, ff2 = ad0, ad1, ad2
    else:
        ff0, ff1, ff2 = add0, add1, add2
    v0, v1, v2 = ff0 + Kt0 * ea0, ff1 + Kt1 * ea1, ff2 + Kt2 * ea2
    w0 = R0 * v0 + R3 * v1 + R6 * v2
    w1 = R1 * v0 + R4 * v1 + R7 * v2
    w2 = R2 * v0 + R5 * v1 + R8 * v2
    u2x, u2y, u2z = w1 / tau, -w0 / tau, -w2
    u2x = min(lim, max(-lim, u2x))
    u2y = min(lim, max(-lim, u2y))

    # omega_d_dot analytically (see AttitudeLoop.step).
    p0, p1, p2 = -tau_u * om1, tau_u * om0, -u2z
    adot0 = R0 * p0 + R1 * p1 + R2 * p2
    adot1 = R3 * p0 + R4 * p1 + R5 * p2
    adot2 = R6 * p0 + R7 * p1 + R8 * p2
    vd0 = addd0 + Kt0 * (add0 - adot0)
    vd1 = addd1 + Kt1 * (add1 - adot1)
    vd2 = addd2 + Kt2 * (add2 - adot2)
    r0 = R0 * vd0 + R3 * vd1 + R6 * vd2  # (w_dot z is not needed)
    r1 = R1 * vd0 + R4 * vd1 + R7 * vd2
    wd0 = r0 - (om1 * w2 - om2 * w1)
    wd1 = r1 - (om2 * w0 - om0 * w2)
    tau_dot = u2z
    od0, od1, od2 = u2x, u2y, omega_z_c
    odd0 = wd1 / tau - w1 * tau_dot / (tau * tau)
    odd1 = -wd0 / tau + w0 * tau_dot / (tau * tau)
    odd2 = 0.0

    # Second step: M_d = omega x J omega + J (T_w^T R_BI e_t + w_d_dot + K_w e_w).
    b0 = R0 * ea0 + R3 * ea1 + R6 * ea2
    b1 = R1 * ea0 + R4 * ea1 + R7 * ea2
    b2 = R2 * ea0 + R5 * ea1 + R8 * ea2
    b0, b1, b2 = coupling * b0, coupling * b1, coupling * b2
    ew0, ew1, ew2 = od0 - om0, od1 - om1, od2 - om2
    in0 = tau * b1 + odd0 + Kw0 * ew0
    in1 = -tau * b0 + odd1 + Kw1 * ew1
    in2 = odd2 + Kw2 * ew2
    Jw0 = J00 * om0 + J01 * om1 + J02 * om2
    Jw1 = J10 * om0 + J11 * om1 + J12 * om2
    Jw2 = J20 * om0 + J21 * om1 + J22 * om2
    Ji0 = J00 * in0 + J01 * in1 + J02 * in2
    Ji1 = J10 * in0 + J11 * in1 + J12 * in2
    Ji2 = J20 * in0 + J21 * in1 + J22 * in2
    M0 = om1 * Jw2 - om2 * Jw1 + Ji0
    M1 = om2 * Jw0 - om0 * Jw2 + Ji1
    M2 = om0 * Jw1 - om1 * Jw0 + Ji2
    if spin_T > 0.0:  # spin-lag compensation: rotate (L, M) ahead by atan(r T_act)
        phi = -math.atan(om2 * spin_T)
        c, s = math.cos(phi), math.sin(phi)
        M0, M1 = c * M0 - s * M1, s * M0 + c * M1

    # States: thrust filter, reference model (exact rotation, quat_from_rotvec), T_d = int u_2z.
    ph0, ph1, ph2 = wr0 * dt_s, wr1 * dt_s, wr2 * dt_s
    ang = math.sqrt(ph0 * ph0 + ph1 * ph1 + ph2 * ph2)
    if ang < 1e-12:
        ew, ex, ey, ez = 1.0, 0.5 * ph0, 0.5 * ph1, 0.5 * ph2
        n = math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
        ew, ex, ey, ez = ew / n, ex / n, ey / n, ez / n
    else:
        sa = math.sin(0.5 * ang) / ang
        ew, ex, ey, ez = math.cos(0.5 * ang), sa * ph0, sa * ph1, sa * ph2
    nw = qw * ew - qx * ex - qy * ey - qz * ez
    nx = qw * ex + qx * ew + qy * ez - qz * ey
    ny = qw * ey - qx * ez + qy * ew + qz * ex
    nz = qw * ez + qx * ey - qy * ex + qz * ew
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    tau_u_new = min(tau_max, max(tau_min, tau_u + u2z * dt_s))
    return (
        tau, M0, M1, M2, zd0, zd1, zd2, ea0, ea1, ea2, od0, od1, od2, odd0, odd1, odd2,
        nw / n, nx / n, ny / n, nz / n,
        wr0 + wrd0 * dt_s, wr1 + wrd1 * dt_s, wr2 + wrd2 * dt_s,
        tau_d + tau_dot_d * dt_s, tau_dot_d, tau_u_new,
    )  # fmt: skip


_KERNEL = jit.njit(_step_kernel)
