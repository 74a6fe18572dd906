"""Attitude loop (section 3.2): thrust filter eq. (9), reduced-attitude reference model eq. (10),
desired thrust vector eq. (11), thrust-vector backstepping eq. (12).

Corrections of the literal paper (errata 1-3), each covered by a test:
- eq. (10) uses K_p R_RI (z_d x z_c): with the paper's z_c x z_d the equilibrium z_d = z_c is
  unstable (positive feedback).
- eq. (12) needs the time derivative of the desired thrust vector in u_2 (the error dynamics above
  it contain t_d_dot), not t_d itself.
- The loop is written in specific thrust a = t / m (m/s^2): the coupling term T_omega^T R_BI e_t
  then adds a stiffness tau^2 ~ 96 1/s^2 instead of T^2 ~ 216 1/s^2, which with the 0.08 s motor
  lag and K_omega = 20 keeps the inner loop damped. The error dynamics keep the skew-symmetric
  structure of the paper, so the Lyapunov argument is unchanged.
Symbols: tau = T / m (specific thrust, m/s^2); a = -tau z_B (specific thrust vector, NED).
`tau_d` is the filtered thrust of eq. (9); `tau_u` is the integral of u_2z in eq. (12) (the
thrust that is allocated): the paper calls both T_d (errata 2), we keep them apart.

One source (hexftc.model.jit): `_step` and the cores it calls are the loop, compiled by numba
or run as they are under CPython (HEXFTC_JIT=0); constants and state live in one flat buffer
(layout `_L`). The readable numpy version of each equation is tests/loop_reference.py.
"""

from __future__ import annotations

import math

from hexftc.control.config import AttitudeConfig
from hexftc.model import jit
from hexftc.model.rotation import (
    cross,
    quat_from_rot,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    rot_apply,
    rot_apply_T,
    rot_from_quat,
)
from hexftc.model.vehicle import G_M_S2

# The loop's buffer: constants (set once), the states, then the outputs of the last step.
_L = jit.layout(
    "AttitudeBuffer",
    K_thrust=1,  # K of eq. (9) (1/s)
    K_p=1,  # eq. (10): w_n^2 (1/s^2), negative for the literal sign (errata 1)
    K_d=1,  # eq. (10): 2 zeta w_n (1/s)
    K_t=3,  # eq. (12) (1/s)
    K_omega=3,  # eq. (12) (1/s)
    tau_min=1,  # bounds of the specific thrust (m/s^2)
    tau_max=1,
    rate_max=1,  # bound on omega_d x/y (rad/s)
    coupling=1,  # 1, or m^2 for thrust in newtons (errata 3)
    spin_lag_T=1,  # motor lag of the spin compensation (s), 0 = off
    literal_td=1,  # 1.0: t_d instead of t_d_dot in u_2 (errata 2)
    J=9,  # inertia (kg m^2), row-major
    q_r=4,  # R_IR of eq. (10) as a quaternion (w, x, y, z)
    omega_r=3,  # angular rate of the reference frame (rad/s)
    tau_d=1,  # filtered thrust of eq. (9) (m/s^2)
    tau_dot_d=1,
    tau_u=1,  # integral of u_2z, eq. (12): the allocated specific thrust (m/s^2)
    z_d=3,  # R_IR e3 of the last step (NED)
    e_a=3,  # thrust-vector error a_d - a (m/s^2)
    omega_d=3,  # (u_2x, u_2y, omega_z_c) (rad/s)
    omega_dot_d=3,  # its derivative (rad/s^2)
    M_d=3,  # moment demand (N m)
)


@jit.core
def _vec3(b, off):
    """b[off : off + 3] as a tuple (tuples are values for numba, free to pass around)."""
    return (b[off], b[off + 1], b[off + 2])


@jit.core
def _vec4(b, off):
    return (b[off], b[off + 1], b[off + 2], b[off + 3])


@jit.core
def _command_split(a_c, z_prev):
    """T_c = |t_c|, z_c = -t_c / T_c; for |t_c| < 1e-6 m/s^2 z_c holds the last z_d."""
    tau_c = math.sqrt(a_c[0] * a_c[0] + a_c[1] * a_c[1] + a_c[2] * a_c[2])
    if tau_c < 1e-6:
        return 0.0, z_prev
    return tau_c, (-a_c[0] / tau_c, -a_c[1] / tau_c, -a_c[2] / tau_c)


@jit.core
def _thrust_filter(tau_d, tau_c, K):
    """eq. (9): tau_d_dot = -K (tau_d - tau_c), and tau_d_ddot with tau_c held over a period."""
    tau_dot_d = -K * (tau_d - tau_c)
    return tau_dot_d, -K * tau_dot_d


@jit.core
def _reference_accel(Rr, w_r, z_c, K_p, K_d):
    """eq. (10), second row, sign of errata 1: w_r_dot = -K_d w_r + K_p R_RI (z_d x z_c)."""
    zx_r = rot_apply_T(Rr, cross((Rr[2], Rr[5], Rr[8]), z_c))
    return (
        -K_d * w_r[0] + K_p * zx_r[0],
        -K_d * w_r[1] + K_p * zx_r[1],
        -K_d * w_r[2] + K_p * zx_r[2],
    )


@jit.core
def _z_d_derivatives(Rr, w_r, w_r_dot):
    """eq. (10), first row (R_IR_dot = R_IR w_r^x) applied to e3: z_d = R_IR e3,
    z_d_dot = R_IR (w_r x e3), z_d_ddot = R_IR (w_r x (w_r x e3) + w_r_dot x e3)."""
    c1 = (w_r[1], -w_r[0], 0.0)  # w_r x e3
    c2 = cross(w_r, c1)
    c2 = (c2[0] + w_r_dot[1], c2[1] - w_r_dot[0], c2[2])  # + w_r_dot x e3
    z_d_dot = (
        Rr[0] * c1[0] + Rr[1] * c1[1],
        Rr[3] * c1[0] + Rr[4] * c1[1],
        Rr[6] * c1[0] + Rr[7] * c1[1],
    )  # R_IR c1 (c1_z = 0)
    return (Rr[2], Rr[5], Rr[8]), z_d_dot, rot_apply(Rr, c2)


@jit.core
def _desired_thrust(tau_d, tau_dot_d, tau_ddot_d, z_d, z_d_dot, z_d_ddot):
    """eq. (11) in specific thrust, a_d = -tau_d z_d, and its first two time derivatives."""
    a_d = (-tau_d * z_d[0], -tau_d * z_d[1], -tau_d * z_d[2])
    a_d_dot = (
        -tau_dot_d * z_d[0] - tau_d * z_d_dot[0],
        -tau_dot_d * z_d[1] - tau_d * z_d_dot[1],
        -tau_dot_d * z_d[2] - tau_d * z_d_dot[2],
    )
    a_d_ddot = (
        -tau_ddot_d * z_d[0] - 2.0 * tau_dot_d * z_d_dot[0] - tau_d * z_d_ddot[0],
        -tau_ddot_d * z_d[1] - 2.0 * tau_dot_d * z_d_dot[1] - tau_d * z_d_ddot[1],
        -tau_ddot_d * z_d[2] - 2.0 * tau_dot_d * z_d_dot[2] - tau_d * z_d_ddot[2],
    )
    return a_d, a_d_dot, a_d_ddot


@jit.core
def _u2(R_IB, a_d, ff, tau_u, tau, K_t, rate_max):
    """eq. (12), first step: u_2 = T_u^-1 R_BI (ff + K_t e_t), ff = t_d_dot (errata 2), with
    e_t = a_d - a, a = -tau_u z_B, and T_u^-1 (x, y, z) = (y / tau, -x / tau, -z).

    u_2x, u_2y (the rate commands) bounded by rate_max. Returns (e_t, w = R_BI (...), u_2).
    """
    e_t = (a_d[0] + tau_u * R_IB[2], a_d[1] + tau_u * R_IB[5], a_d[2] + tau_u * R_IB[8])
    v = (ff[0] + K_t[0] * e_t[0], ff[1] + K_t[1] * e_t[1], ff[2] + K_t[2] * e_t[2])
    w = rot_apply_T(R_IB, v)
    u2x = min(rate_max, max(-rate_max, w[1] / tau))
    u2y = min(rate_max, max(-rate_max, -w[0] / tau))
    return e_t, w, (u2x, u2y, -w[2])


@jit.core
def _omega_d_dot(R_IB, omega, w, a_d_dot, a_d_ddot, tau_u, u2z, tau, K_t):
    """d/dt (u_2x, u_2y) of eq. (12) analytically: with w = R_BI v, d/dt w = -omega x w +
    R_BI v_dot, v_dot = a_d_ddot + K_t (a_d_dot - a_dot), a_dot = R_IB (-tau_u omega_y,
    tau_u omega_x, -u_2z), tau_dot = u_2z. Returns omega_d_dot (z: 0, omega_z_c is held)."""
    a_dot = rot_apply(R_IB, (-tau_u * omega[1], tau_u * omega[0], -u2z))
    v_dot = (
        a_d_ddot[0] + K_t[0] * (a_d_dot[0] - a_dot[0]),
        a_d_ddot[1] + K_t[1] * (a_d_dot[1] - a_dot[1]),
        a_d_ddot[2] + K_t[2] * (a_d_dot[2] - a_dot[2]),
    )
    r = rot_apply_T(R_IB, v_dot)
    wx = cross(omega, w)
    w_dot0, w_dot1 = r[0] - wx[0], r[1] - wx[1]
    return (
        w_dot1 / tau - w[1] * u2z / (tau * tau),
        -w_dot0 / tau + w[0] * u2z / (tau * tau),
        0.0,
    )


@jit.core
def _inertia_times(b, v):
    """J v, J (kg m^2) row-major in the buffer."""
    J = _L.J
    return (
        b[J] * v[0] + b[J + 1] * v[1] + b[J + 2] * v[2],
        b[J + 3] * v[0] + b[J + 4] * v[1] + b[J + 5] * v[2],
        b[J + 6] * v[0] + b[J + 7] * v[1] + b[J + 8] * v[2],
    )


@jit.core
def _moment(b, R_IB, omega, e_t, omega_d, omega_dot_d, tau):
    """eq. (12), second step: M_d = omega x J omega + J (T_w^T R_BI e_t + omega_d_dot + K_w e_w),
    e_w = omega_d - omega, T_w^T v = (tau v_y, -tau v_x, 0); `coupling` scales R_BI e_t (1 in
    specific thrust, m^2 for thrust in newtons, errata 3)."""
    c, K_w = b[_L.coupling], _vec3(b, _L.K_omega)
    v = rot_apply_T(R_IB, e_t)
    v = (c * v[0], c * v[1], c * v[2])
    inner = (
        tau * v[1] + omega_dot_d[0] + K_w[0] * (omega_d[0] - omega[0]),
        -tau * v[0] + omega_dot_d[1] + K_w[1] * (omega_d[1] - omega[1]),
        omega_dot_d[2] + K_w[2] * (omega_d[2] - omega[2]),
    )
    gyro = cross(omega, _inertia_times(b, omega))
    Jin = _inertia_times(b, inner)
    return (gyro[0] + Jin[0], gyro[1] + Jin[1], gyro[2] + Jin[2])


@jit.core
def _spin_lag(M_d, omega_z, T_s):
    """(L, M) rotated ahead by atan(omega_z T_s), the turn of the body during the motor lag
    (T_s = 0: unchanged)."""
    if T_s > 0.0:
        phi = -math.atan(omega_z * T_s)
        c, s = math.cos(phi), math.sin(phi)
        return (c * M_d[0] - s * M_d[1], s * M_d[0] + c * M_d[1], M_d[2])
    return M_d


@jit.core
def _integrate(b, w_r_dot, tau_dot_d, u2z, dt_s):
    """The states over one period: eq. (9) (Euler), eq. (10) (exact rotation of R_IR by
    omega_r dt, then omega_r Euler), eq. (12) tau_u = int u_2z dt within [tau_min, tau_max]."""
    L = _L
    q, w = L.q_r, L.omega_r
    b[L.tau_d] += tau_dot_d * dt_s
    b[L.tau_dot_d] = tau_dot_d
    turn = quat_from_rotvec((b[w] * dt_s, b[w + 1] * dt_s, b[w + 2] * dt_s))
    b[q], b[q + 1], b[q + 2], b[q + 3] = quat_normalize(quat_multiply(_vec4(b, q), turn))
    b[w] += w_r_dot[0] * dt_s
    b[w + 1] += w_r_dot[1] * dt_s
    b[w + 2] += w_r_dot[2] * dt_s
    b[L.tau_u] = min(b[L.tau_max], max(b[L.tau_min], b[L.tau_u] + u2z * dt_s))


@jit.core
def _store_outputs(b, z_d, e_t, omega_d, omega_dot_d, M_d):
    """The step's outputs into the buffer (the loop's read-only attributes)."""
    z, e, w, wd, M = _L.z_d, _L.e_a, _L.omega_d, _L.omega_dot_d, _L.M_d
    b[z], b[z + 1], b[z + 2] = z_d
    b[e], b[e + 1], b[e + 2] = e_t
    b[w], b[w + 1], b[w + 2] = omega_d
    b[wd], b[wd + 1], b[wd + 2] = omega_dot_d
    b[M], b[M + 1], b[M + 2] = M_d


def _step(b, a_c, R_IB, omega, omega_z_c, dt_s):
    """One period on buffer b (layout _L); arguments as AttitudeLoop.step. Returns (tau, M_d)."""
    L = _L
    tau_c, z_c = _command_split(a_c, _vec3(b, L.z_d))
    tau_d = b[L.tau_d]
    tau_dot_d, tau_ddot_d = _thrust_filter(tau_d, tau_c, b[L.K_thrust])  # eq. (9)
    q_r, w_r = _vec4(b, L.q_r), _vec3(b, L.omega_r)
    Rr = rot_from_quat(q_r[0], q_r[1], q_r[2], q_r[3])  # R_IR
    w_r_dot = _reference_accel(Rr, w_r, z_c, b[L.K_p], b[L.K_d])  # eq. (10)
    z_d, z_dot, z_ddot = _z_d_derivatives(Rr, w_r, w_r_dot)
    a_d, a_d_dot, a_d_ddot = _desired_thrust(tau_d, tau_dot_d, tau_ddot_d, z_d, z_dot, z_ddot)
    tau_u, K_t = b[L.tau_u], _vec3(b, L.K_t)
    tau = max(tau_u, b[L.tau_min])  # T = 0 guard
    ff = a_d if b[L.literal_td] != 0.0 else a_d_dot  # errata 2
    e_t, w, u2 = _u2(R_IB, a_d, ff, tau_u, tau, K_t, b[L.rate_max])  # eq. (12), u_2
    omega_d = (u2[0], u2[1], omega_z_c)
    omega_dot_d = _omega_d_dot(R_IB, omega, w, a_d_dot, a_d_ddot, tau_u, u2[2], tau, K_t)
    M_d = _moment(b, R_IB, omega, e_t, omega_d, omega_dot_d, tau)  # eq. (12), M_d
    M_d = _spin_lag(M_d, omega[2], b[L.spin_lag_T])
    _integrate(b, w_r_dot, tau_dot_d, u2[2], dt_s)
    _store_outputs(b, z_d, e_t, omega_d, omega_dot_d, M_d)
    return tau, M_d


_STEP_COMPILED, _STEP_PURE = jit.kernel(_step)


def _read(name: str, n: int = 3, doc: str = ""):
    """A read-only attribute: field `name` of the buffer, a float (n = 1) or a tuple."""
    off = getattr(_L, name)
    if n == 1:
        return property(lambda self: float(self._b[off]), doc=doc)
    return property(lambda self: tuple(jit.read(self._b, off, n)), doc=doc)


class AttitudeLoop:
    """Thrust-vector attitude controller. Inputs NED / body FRD, SI; outputs tau_u and M_d / J."""

    def __init__(self, J, config: AttitudeConfig | None = None, mass_kg: float = 1.5) -> None:
        self.cfg = cfg = config or AttitudeConfig()
        self.J = tuple(tuple(float(x) for x in row) for row in J)
        compiled = jit.use_jit()
        self._kernel = _STEP_COMPILED if compiled else None
        self._step = _STEP_COMPILED if compiled else _STEP_PURE
        self._b = b = jit.new_buffer(_L, compiled)
        jit.fill(
            b,
            _L,
            K_thrust=cfg.K_thrust_rad_s,
            K_p=cfg.ref_omega_n_rad_s**2 * (-1.0 if cfg.literal_ref_sign else 1.0),  # errata 1
            K_d=2.0 * cfg.ref_zeta * cfg.ref_omega_n_rad_s,
            K_t=cfg.K_t,
            K_omega=cfg.K_omega,
            tau_min=cfg.tau_min_m_s2,
            tau_max=cfg.tau_max_m_s2,
            rate_max=cfg.max_rate_cmd_rad_s,
            # In newtons the coupling T_w^T R_BI e_t is m^2 times the specific-thrust one (errata 3)
            coupling=mass_kg**2 if cfg.literal_newton_units else 1.0,
            spin_lag_T=cfg.spin_lag_T_s,
            literal_td=1.0 if cfg.literal_td_in_u2 else 0.0,  # errata 2
            J=[x for row in self.J for x in row],
            q_r=(1.0, 0.0, 0.0, 0.0),  # R_IR = I
            tau_d=G_M_S2,  # until reset() starts the filter at the measured thrust
            tau_u=G_M_S2,
            z_d=(0.0, 0.0, 1.0),
        )
        self.initialized = False

    def reset(self, R_IB, tau0: float) -> None:
        """Start the reference model at the measured attitude (z_d = z_B), at rest."""
        tau = max(tau0, self.cfg.tau_min_m_s2)
        q_r = quat_from_rot(R_IB)  # R_IR = R_IB
        jit.fill(self._b, _L, q_r=q_r, omega_r=(0.0, 0.0, 0.0), tau_d=tau, tau_dot_d=0.0, tau_u=tau)
        self.initialized = True

    def step(self, a_c, R_IB, omega, omega_z_c: float, dt_s: float):
        """One period.

        a_c: commanded specific thrust vector (NED, m/s^2) from eq. (7); R_IB: measured attitude
        (row-major 9-tuple, body -> NED); omega: measured body rate (rad/s); omega_z_c: yaw rate
        command (rad/s). Returns (T_d / m in m/s^2, M_d in N m).
        """
        if not self.initialized:
            self.reset(R_IB, math.sqrt(a_c[0] ** 2 + a_c[1] ** 2 + a_c[2] ** 2))
        return self._step(self._b, a_c, R_IB, omega, omega_z_c, dt_s)

    def warm_up(self) -> None:
        """Load (or compile) the kernel: one step on a scratch copy of the buffer."""
        R = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self._step(self._b.copy(), (0.0, 0.0, -G_M_S2), R, (0.0, 0.0, 0.0), 0.0, 0.003)

    q_r = _read("q_r", 4, "R_IR of eq. (10) as a quaternion (w, x, y, z)")
    omega_r = _read("omega_r", 3, "rate of the reference frame (rad/s)")
    tau_d = _read("tau_d", 1, "filtered thrust of eq. (9) (m/s^2)")
    tau_dot_d = _read("tau_dot_d", 1, "its derivative (m/s^3)")
    tau_u = _read("tau_u", 1, "allocated specific thrust, int u_2z of eq. (12) (m/s^2)")
    z_d = _read("z_d", 3, "desired body z axis R_IR e3 (NED)")
    e_a = _read("e_a", 3, "thrust-vector error a_d - a (m/s^2)")
    omega_d = _read("omega_d", 3, "rate command (u_2x, u_2y, omega_z_c) (rad/s)")
    omega_dot_d = _read("omega_dot_d", 3, "its derivative (rad/s^2)")
    M_d = _read("M_d", 3, "moment demand (N m)")

    def z_d_e_a_omega_d_list(self) -> list:
        """z_d, e_a, omega_d (9 floats, in the layout's order) in one read (a trace row)."""
        return jit.read(self._b, _L.z_d, 9)


assert _L.e_a == _L.z_d + 3 and _L.omega_d == _L.e_a + 3  # z_d_e_a_omega_d_list, one read
