"""Hexacopter plant: rigid body eqs. (1)-(3), first-order motors, effectiveness eq. (14), drag.

Pure and deterministic: numbers in, numbers out; the only randomness is the wind's seeded noise.

State: position_ned_m, velocity_ned_m_s, quaternion_wxyz (body FRD -> NED), omega_body_rad_s,
and the squared rotor speeds u_i = omega_i^2. Model (see docs/plant.md):

    x' = v                                                          eq. (2)
    m v' = R (F_prop + F_rd + F_fus) + m g e_z  (+ ground reaction)   eq. (1)
    J w' = -w x J w + M_prop + M_rd - d_rot w                         eq. (3)
    q' = q (x) (0, w) / 2
    (T, L, M, N) = B_nu_omega Lambda u,  F_prop = (0, 0, -T)          eqs. (5), (14)
    u_i' = (u_cmd,i - u_i) / T_act,  u_cmd = u_bar_to_u(clip(u_bar, 0, 1))   eq. (15)
    F_rd,i = -k_D lambda_i omega_i v_perp,i at hub r_i (RotorS' rotor drag)
    F_fus = -c |v_air| v_air

Integration: classical RK4 with step <= integration_step_s. The motor ODE is linear and decoupled
with the command held over a `step()` call, so the motor state is included exactly: every RK4
stage uses u(tau) = u_cmd + (u_0 - u_cmd) exp(-tau / T_act), the exact solution at the stage's
time. Rotor drag depends on sqrt(u); its coefficients are exact at the stage times 0 and h and
averaged between them for the two h/2 stages (an O(h^2 / T_act^2) relative error on a small
force). The quaternion is renormalised after each RK4 step. The wind is sampled once per RK4 step,
before it, from its start state (sitl/wind.py's Dryden cores, called by the substep kernel).

Ground (NED z = ground_z_m, z > ground is below): in contact the net downward acceleration is
cancelled (normal reaction, part of the specific force), z is clamped, downward velocity killed,
horizontal velocity reduced by Coulomb friction mu N / m per step (static friction holds the
position), body rates damped with time constant ground_rate_damping_time_s. The velocity these
contact corrections take away (the touchdown's impulse, friction) is a force the ground applies:
it is summed in `contact_dv_ned_m_s`, which the IMU model adds to the specific force over its
sample interval (sitl/sensors.py), so that the accelerometer integrates to the motion. Events:
touchdown at first contact (vertical speed at the crossing), crash if that speed >
crash_impact_speed_m_s, crash whenever the tilt passes 90 deg (R_33 < 0), in the air or on the
ground.

One source (hexftc.model.jit): the physics is scalar cores (`_deriv_core`, `_rk4_core`, ...) and
the substep loop is one kernel (`_run`, entered through `_step` with the command shaping eq. (15)),
compiled by numba or run unchanged by CPython (HEXFTC_JIT=0), on the flat buffers `_P`
(parameters) and `_W` (state and work), with the wind's buffers (`sitl.wind`: its state `D`
and the white noise `N`, topped up by the shell before a step). `Plant.step` calls the kernel the
same way in both modes, once per step in the air, in still air and in wind alike; the kernel
returns early only at a substep that touches the ground or changes the tilt state (contact,
friction and events in Python, then the kernel resumes). Both modes give bit-identical numbers
(tests/test_jit_plant.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.rotation import quat_to_euler, rot_from_quat
from hexftc.model.vehicle import G_M_S2, Vehicle
from sitl.wind import _D as _WIND_D
from sitl.wind import Wind, airspeed_core, dryden_step


@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant (copies). SI units, NED / body FRD."""

    t_s: float
    position_ned_m: np.ndarray  # (3,)
    velocity_ned_m_s: np.ndarray  # (3,)
    quaternion_wxyz: np.ndarray  # (4,) body FRD -> NED
    omega_body_rad_s: np.ndarray  # (3,)
    rotor_speed_rad_s: np.ndarray  # (N,) actual rotor speeds, sqrt(u)


def _vec(name: str, value, n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be {n} numbers") from None
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise ValueError(f"{name} = {value!r} must be {n} finite numbers")
    return out


def _scalar(name: str, value, lo: float = -math.inf, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} = {value!r} must be a number")
    value = float(value)
    if not math.isfinite(value) or value < lo or (lo_open and value == lo):
        raise ValueError(f"{name} = {value!r} must be finite and {'>' if lo_open else '>='} {lo}")
    return value


# -- physics: scalar cores (tuples of floats in, tuples out; one source for CPython and numba) ---
def _rigid_constants(veh: Vehicle) -> tuple[float, ...]:
    """K for _deriv_core: 1/m (1/kg), g (m/s^2), fuselage drag c (N s^2/m^2), d_rot (N m s),
    J (9, kg m^2, row-major), J^-1 (9)."""
    return (
        1.0 / veh.mass_kg,
        G_M_S2,
        veh.body_drag_coeff_N_s2_m2,
        veh.rot_damping_N_m_s,
        *veh.J.ravel().tolist(),
        *veh.J_inv.ravel().tolist(),
    )


def _deriv_core(y, nu, drag, G, og, wind, contact, K):
    """The rigid-body right-hand side: (v', q', w') of y = (v NED m/s, q wxyz, w body rad/s).

    nu = (T N, L, M, N N m, Fx, Fy N) propulsion, eqs. (5) and (14) (Fx, Fy: the lateral thrust
    of tilted rotors); drag = rotor-drag sums of upright rotors in the body plane (C = sum c_i,
    Cx = sum c_i r_x,i, Cy = sum c_i r_y,i, Crr = sum c_i |r_xy,i|^2, c_i = k_D lambda_i omega_i,
    N s/m); og >= 0: the general rotor drag (tilted axes, hub heights) instead, its 3x3 sums at
    G[og:] (`_gdrag_core`), with the lateral thrust; wind NED (m/s); contact: on the ground
    (the reaction cancels a net downward force); K = _rigid_constants(vehicle). Returns the
    10 derivatives.
    """
    (inv_m, g, c_fus, d_rot, j00, j01, j02, j10, j11, j12, j20, j21, j22,
     i00, i01, i02, i10, i11, i12, i20, i21, i22) = K  # fmt: skip
    vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
    T, L, M, N = nu[0], nu[1], nu[2], nu[3]
    C, Cx, Cy, Crr = drag
    wn, we, wd = wind
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot_from_quat(qw, qx, qy, qz)  # R_IB
    # air-relative velocity in body axes, R^T (v - wind)
    an, ae, ad = vx - wn, vy - we, vz - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    # fuselage drag F = -c |v_air| v_air; rotor drag sum_i -c_i (v_air + w x r_i)_perp
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - C) * bx + wz * Cy
    fy = (f - C) * by - wz * Cx
    fz = f * bz - T  # thrust along -z_B, eq. (1) with t = -T z_B
    gx = gy = gz = 0.0
    if og >= 0:  # F_rd = -A v_air + Bm w, M_rd = -Cm v_air + Dm w (sums of _gdrag_core)
        fx += nu[4] - (G[og] * bx + G[og + 1] * by + G[og + 2] * bz) + (
            G[og + 9] * wx + G[og + 10] * wy + G[og + 11] * wz)  # fmt: skip
        fy += nu[5] - (G[og + 3] * bx + G[og + 4] * by + G[og + 5] * bz) + (
            G[og + 12] * wx + G[og + 13] * wy + G[og + 14] * wz)  # fmt: skip
        fz += (G[og + 15] * wx + G[og + 16] * wy + G[og + 17] * wz) - (
            G[og + 6] * bx + G[og + 7] * by + G[og + 8] * bz)  # fmt: skip
        gx = (G[og + 27] * wx + G[og + 28] * wy + G[og + 29] * wz) - (
            G[og + 18] * bx + G[og + 19] * by + G[og + 20] * bz)  # fmt: skip
        gy = (G[og + 30] * wx + G[og + 31] * wy + G[og + 32] * wz) - (
            G[og + 21] * bx + G[og + 22] * by + G[og + 23] * bz)  # fmt: skip
        gz = (G[og + 33] * wx + G[og + 34] * wy + G[og + 35] * wz) - (
            G[og + 24] * bx + G[og + 25] * by + G[og + 26] * bz)  # fmt: skip
    # eq. (1): m v' = R F + m g
    ax = (r00 * fx + r01 * fy + r02 * fz) * inv_m
    ay = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    az = 0.0 if contact and az > 0.0 else az  # the ground's reaction cancels a net downward force
    # eq. (3): J w' = -w x J w + M_p + M_rd - d w;  M_rd,z = sum r_i x F_rd,i
    hx = j00 * wx + j01 * wy + j02 * wz
    hy = j10 * wx + j11 * wy + j12 * wz
    hz = j20 * wx + j21 * wy + j22 * wz
    mx = L - d_rot * wx - (wy * hz - wz * hy)
    my = M - d_rot * wy - (wz * hx - wx * hz)
    mz = N + bx * Cy - by * Cx - wz * Crr - d_rot * wz - (wx * hy - wy * hx)
    if og >= 0:
        mx += gx
        my += gy
        mz += gz
    return (
        ax,
        ay,
        az,
        -0.5 * (qx * wx + qy * wy + qz * wz),  # q' = q (x) (0, w) / 2
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
        i00 * mx + i01 * my + i02 * mz,
        i10 * mx + i11 * my + i12 * mz,
        i20 * mx + i21 * my + i22 * mz,
    )


def _stage(y, a, k):
    """y + a k on the 10-tuples of (v, q, w): an RK4 stage's state."""
    return (
        y[0] + a * k[0], y[1] + a * k[1], y[2] + a * k[2], y[3] + a * k[3], y[4] + a * k[4],
        y[5] + a * k[5], y[6] + a * k[6], y[7] + a * k[7], y[8] + a * k[8], y[9] + a * k[9],
    )  # fmt: skip


def _rk4_core(s, h, nu0, nu_m, nu1, drag0, drag_m, drag1, G, og0, og_m, og1, wind, contact, K):
    """One classical RK4 step of h (s): eq. (2) and _deriv_core at the stage times 0, h/2, h/2, h.

    s: the 13-state (p, v, q, w); nu*, drag* (and the general drag sums at G[og*:]):
    propulsion and rotor-drag sums at the stage times 0, h/2, h. Returns the new 13-state,
    quaternion not yet renormalised.
    """
    y1 = (s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12])
    hh = 0.5 * h
    k1 = _deriv_core(y1, nu0, drag0, G, og0, wind, contact, K)
    y2 = _stage(y1, hh, k1)
    k2 = _deriv_core(y2, nu_m, drag_m, G, og_m, wind, contact, K)
    y3 = _stage(y1, hh, k2)
    k3 = _deriv_core(y3, nu_m, drag_m, G, og_m, wind, contact, K)
    y4 = _stage(y1, h, k3)
    k4 = _deriv_core(y4, nu1, drag1, G, og1, wind, contact, K)
    h6 = h / 6.0
    return (
        s[0] + h6 * (y1[0] + 2.0 * (y2[0] + y3[0]) + y4[0]),  # eq. (2): x' = v
        s[1] + h6 * (y1[1] + 2.0 * (y2[1] + y3[1]) + y4[1]),
        s[2] + h6 * (y1[2] + 2.0 * (y2[2] + y3[2]) + y4[2]),
        y1[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),  # eq. (1)
        y1[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        y1[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        y1[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),  # q
        y1[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
        y1[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
        y1[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
        y1[7] + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),  # eq. (3)
        y1[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
        y1[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
    )


def _sums_core(P, U, ou, g):
    """(T, L, M, N, Fx, Fy) = B Lambda u, eqs. (5) and (14), u = U[ou : ou + n] (squared speeds,
    (rad/s)^2), over the rotors of motor group g (all rotors if g < 0). Left to right from the
    first rotor's term (the order of the unrolled six-rotor sums before, bit for bit)."""
    n, oB, ol, og = int(P[_P.n]), _P.B, _P.lam, _P.grp
    T = L = M = N = X = Y = 0.0
    first = True
    for i in range(n):
        if g >= 0 and P[og + i] != g:
            continue
        a = P[ol + i] * U[ou + i]
        if first:
            T, L, M = P[oB + i] * a, P[oB + _NR + i] * a, P[oB + 2 * _NR + i] * a
            N, X, Y = P[oB + 3 * _NR + i] * a, P[oB + 4 * _NR + i] * a, P[oB + 5 * _NR + i] * a
            first = False
        else:
            T += P[oB + i] * a
            L += P[oB + _NR + i] * a
            M += P[oB + 2 * _NR + i] * a
            N += P[oB + 3 * _NR + i] * a
            X += P[oB + 4 * _NR + i] * a
            Y += P[oB + 5 * _NR + i] * a
    return (T, L, M, N, X, Y)


def _rotor_geometry(veh: Vehicle) -> list:
    """R for _drag_core, stride _NR: rotor x (m), y (m), x^2 + y^2 (m^2), FRD."""
    n, rp = veh.n_rotors, veh.rotor_position_frd_m
    R = [0.0] * (3 * _NR)
    R[0:n] = rp[:, 0].tolist()
    R[_NR : _NR + n] = rp[:, 1].tolist()
    R[2 * _NR : 2 * _NR + n] = [float(r[0] ** 2 + r[1] ** 2) for r in rp]
    return R


def _drag_matrices(veh: Vehicle) -> list:
    """Per rotor (stride 36) the general rotor drag's matrices, row-major 3x3: P = I - a a'
    (the rotor plane of thrust axis a), P [r]x, [r]x P, [r]x P [r]x (r the hub, [r]x w = r x w):
    the hub's air velocity is v_air + w x r = v_air - [r]x w, so rotor i adds
    F = -c_i P (v_air - [r]x w) and M = [r]x F (`_deriv_core` with og >= 0)."""
    out = []
    for r, a in zip(veh.rotor_position_frd_m, veh.rotor_axis_frd, strict=True):
        Pm = np.eye(3) - np.outer(a, a)
        S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        for m in (Pm, Pm @ S, S @ Pm, S @ Pm @ S):
            out += m.ravel().tolist()
    return out


def _drag_core(P, W, ou, odu, oe):
    """Upright rotors' drag sums (C, Cx, Cy, Crr) at squared speeds u_i = W[ou+i] +
    W[odu+i] e_g (e_g = W[oe+g], g the rotor's motor group), P from _rotor_geometry:
    c_i = k_D lambda_i sqrt(max(u_i, 0)); C = sum c_i, Cx = sum c_i r_x,i, Cy = sum c_i r_y,i,
    Crr = sum c_i |r_xy,i|^2 (left to right from the first rotor's)."""
    n, okl, oR, og = int(P[_P.n]), _P.kl, _P.R, _P.grp
    u = W[ou] + W[odu] * W[oe + int(P[og])]
    c = P[okl] * math.sqrt(u if u > 0.0 else 0.0)
    C, Cx, Cy, Crr = c, c * P[oR], c * P[oR + _NR], c * P[oR + 2 * _NR]
    for i in range(1, n):
        u = W[ou + i] + W[odu + i] * W[oe + int(P[og + i])]
        c = P[okl + i] * math.sqrt(u if u > 0.0 else 0.0)
        C += c
        Cx += c * P[oR + i]
        Cy += c * P[oR + _NR + i]
        Crr += c * P[oR + 2 * _NR + i]
    return (C, Cx, Cy, Crr)


def _gdrag_core(P, W, ou, odu, oe, o_out):
    """The general rotor drag's sums into W[o_out : o_out + 36]: sum_i c_i D_i (the four 3x3
    matrices of _drag_matrices), c_i as in _drag_core."""
    n, okl, oD, og = int(P[_P.n]), _P.kl, _P.D, _P.grp
    for k in range(36):
        W[o_out + k] = 0.0
    for i in range(n):
        u = W[ou + i] + W[odu + i] * W[oe + int(P[og + i])]
        c = P[okl + i] * math.sqrt(u if u > 0.0 else 0.0)
        d = oD + 36 * i
        for k in range(36):
            W[o_out + k] += c * P[d + k]


def _specific_force_core(qw, qx, qy, qz, ax, ay, az):
    """R^T (ax, ay, az): NED acceleration less gravity to body FRD (m/s^2)."""
    r = rot_from_quat(qw, qx, qy, qz)
    return (
        r[0] * ax + r[3] * ay + r[6] * az,
        r[1] * ax + r[4] * ay + r[7] * az,
        r[2] * ax + r[5] * ay + r[8] * az,
    )


def _cos_tilt(qx, qy):
    """R_33 = cos(tilt) of a unit quaternion; < 0 past 90 deg."""
    return 1.0 - 2.0 * (qx * qx + qy * qy)


# -- the substep loop: one kernel on two flat buffers ---------------------------------------------
# Per-rotor fields have room for MAX_ROTORS (stride _NR); P.n says how many are used, so one
# compiled kernel flies every airframe (the layouts are module constants numba folds).
_NR = MAX_ROTORS
# Parameters: the vehicle's, fixed at construction but for lam / kl (set_effectiveness).
_P = jit.layout(
    "PlantParams",
    K=22,  # _rigid_constants
    n=1,  # rotors
    groups=1,  # motor groups: rotors sharing one time constant T_act (the Firefly: 1)
    general=1,  # 1.0: tilted axes or hub heights: lateral thrust and the general rotor drag
    B=6 * _NR,  # rows T, L, M, N (B_nu_omega) and Fx, Fy per squared speed; row r at B + _NR r
    R=3 * _NR,  # _rotor_geometry
    D=36 * _NR,  # _drag_matrices
    grp=_NR,  # each rotor's motor group (0..groups - 1)
    u_min=_NR,  # (rad/s)^2
    u_span=_NR,  # u_max - u_min, (rad/s)^2
    k_D=1,  # N s/m
    lam=_NR,  # effectiveness eq. (14)
    kl=_NR,  # k_D lambda_i, N s/m
    z_ground=1,  # ground_z_m (NED, m)
    turbulent=1,  # 1.0: the Dryden wind is sampled before each substep (sitl.wind.dryden_step)
    eager=1,  # 1.0: the outputs at the step's end in the kernel call (else when first read)
)
# State and work. First what the accessors read (the compiled path's list copy is the first
# _N_PUBLIC), then the step's terms, then a substep the kernel left to the shell.
_W = jit.layout(
    "PlantWork",
    s=13,  # p NED (m), v NED (m/s), q wxyz body -> NED, w body FRD (rad/s)
    t=1,  # t_s (s)
    u=_NR,  # squared rotor speeds at t_s, (rad/s)^2
    deriv=10,  # outputs at the current state: _deriv_core (v', q', w')
    sf=3,  # specific force FRD (m/s^2)
    rotor=_NR,  # rotor speeds sqrt(u) (rad/s)
    nu=4,  # nu_true (T N, L, M, N N m)
    wind=3,  # wind NED of the (last) substep (m/s)
    h=1,  # substep (s); per motor group the decay over h/2 and h (the shell: Plant._motor_decay)
    e_half=_NR,
    e_full=_NR,
    u_cmd=_NR,  # eq. (15), held over the step, (rad/s)^2
    du=_NR,  # u - u_cmd at the step's start: u(tau) = u_cmd + du exp(-tau / T_act)
    nu_cmd=6,  # B Lambda u_cmd (T, L, M, N, Fx, Fy)
    nu_du=6 * _NR,  # per motor group g (at 6 g): B Lambda du over its rotors
    e=_NR,  # per motor group: exp(-tau / T_act) at t_s
    e_mid=_NR,  # ... at the substep's h/2 and h
    e_end=_NR,
    zero=_NR,  # zeros (no lag, for the outputs)
    drag=4,  # upright rotor-drag sums at t_s
    gd0=36,  # general rotor-drag sums at t_s, h/2, h, and of the outputs
    gd_mid=36,
    gd_end=36,
    gd_out=36,
    pending=1,  # 1.0: the kernel left a substep to the shell (Plant._finish_substep):
    s_new=13,  # its end state, e (per group) and drag sums (the general ones in gd_end)
    e_new=_NR,
    drag_new=4,
)
_N_PUBLIC = _W.wind + 3
# what the accessors read
_T, _STATE, _SF = _W.t, slice(_W.s, _W.s + 13), slice(_W.sf, _W.sf + 3)
_OMEGA_DOT, _NU_WIND = slice(_W.deriv + 7, _W.deriv + 10), slice(_W.nu, _W.wind + 3)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
# where `sensor_buffer()` holds what `state_tuple()` (13) and `specific_force_frd_m_s2` (3) read
SENSOR_STATE, SENSOR_SF = _W.s, _W.sf
_F64 = np.dtype(np.float64)
# The kernels read constants through slices (a view under numba, a copy under CPython) and never
# write through one; they write by slice assignment from tuples (a copy into W in both).


def _nu_at(W, oe, ng):
    """(T, L, M, N, Fx, Fy) at the stage whose motor decays are W[oe : oe + ng]:
    B Lambda u_cmd + sum_g (B Lambda du)_g e_g, eqs. (5), (14)."""
    o = _W.nu_cmd
    T, L, M, N, X, Y = W[o], W[o + 1], W[o + 2], W[o + 3], W[o + 4], W[o + 5]
    for g in range(ng):
        e, d = W[oe + g], _W.nu_du + 6 * g
        T = T + W[d] * e
        L = L + W[d + 1] * e
        M = M + W[d + 2] * e
        N = N + W[d + 3] * e
        X = X + W[d + 4] * e
        Y = Y + W[d + 5] * e
    return (T, L, M, N, X, Y)


def _shape_command(W, P, ub):
    """u_cmd = u_min + (u_max - u_min) clip(u_bar, 0, 1) (eq. (15)), held over the step; the lag's
    du = u - u_cmd; their B-sums eqs. (5), (14) (du's per motor group); the rotor-drag sums at
    the step's start."""
    o_min, o_span, o_cmd, o_du, o_u = _P.u_min, _P.u_span, _W.u_cmd, _W.du, _W.u
    n, ng = int(P[_P.n]), int(P[_P.groups])
    for i in range(n):
        x = ub[i]
        c = P[o_min + i] + P[o_span + i] * (0.0 if x < 0.0 else 1.0 if x > 1.0 else x)
        W[o_cmd + i] = c
        W[o_du + i] = W[o_u + i] - c
    W[_W.nu_cmd : _W.nu_cmd + 6] = _sums_core(P, W, o_cmd, -1)
    for g in range(ng):
        o = _W.nu_du + 6 * g
        W[o : o + 6] = _sums_core(P, W, o_du, g)
        W[_W.e + g] = 1.0
    if P[_P.k_D] == 0.0:
        drag = _ZERO4
        for k in range(36):
            W[_W.gd0 + k] = 0.0
    elif P[_P.general] != 0.0:
        drag = _ZERO4
        _gdrag_core(P, W, o_cmd, o_du, _W.e, _W.gd0)
    else:
        drag = _drag_core(P, W, o_cmd, o_du, _W.e)
    W[_W.drag : _W.drag + 4] = drag


def _substeps(W, P, D, N, m, contact, tilted):
    """Up to m RK4 substeps of h, the motor state exact at each stage time; returns how many.

    contact: on the ground; tilted: R_33 < 0 now. Stops before committing a substep that ends at
    or below the ground, starts in contact, or changes the tilt state: that one is left in
    s_new, e_new, drag_new (and gd_end) with pending = 1 for the shell, which commits it. With
    turbulence, the wind over each substep is drawn first (D, N: sitl.wind's buffers), from the
    substep's start state and the wind of the one before; without, the wind in W stays as it is.
    """
    K = P[_P.K : _P.K + 22]
    z_ground, h = P[_P.z_ground], W[_W.h]
    n, ng, general = int(P[_P.n]), int(P[_P.groups]), P[_P.general] != 0.0
    o_s, o_dr = _W.s, _W.drag
    o = o_s
    s = (W[o], W[o + 1], W[o + 2], W[o + 3], W[o + 4], W[o + 5], W[o + 6],
         W[o + 7], W[o + 8], W[o + 9], W[o + 10], W[o + 11], W[o + 12])  # fmt: skip
    drag0 = (W[o_dr], W[o_dr + 1], W[o_dr + 2], W[o_dr + 3])
    o = _W.wind
    wind = (W[o], W[o + 1], W[o + 2])
    t = W[_W.t]
    turbulent = P[_P.turbulent] != 0.0
    settled = P[_P.k_D] == 0.0  # drag sums constant over the step
    if not settled:
        settled = True
        for i in range(n):
            if W[_W.du + i] != 0.0:
                settled = False
    og0 = _W.gd0 if general else -1
    og_m, og1 = og0, og0
    if general and not settled:
        og_m, og1 = _W.gd_mid, _W.gd_end
    W[_W.pending] = 0.0
    k = 0
    while k < m:
        if turbulent:  # airspeed against the last wind; altitude above the ground
            va = airspeed_core(D, s[3], s[4], s[5])
            wind = dryden_step(D, N, h, va, z_ground - s[2])
        for g in range(ng):
            e0 = W[_W.e + g]
            W[_W.e_mid + g] = e0 * W[_W.e_half + g]
            W[_W.e_end + g] = e0 * W[_W.e_full + g]
        if settled:
            drag_m = drag1 = drag0
        elif general:  # sqrt(u) at h/2 by averaging the ends: O(h^2), see the module docstring
            drag_m = drag1 = drag0
            _gdrag_core(P, W, _W.u_cmd, _W.du, _W.e_end, _W.gd_end)
            for j in range(36):
                W[_W.gd_mid + j] = 0.5 * (W[_W.gd0 + j] + W[_W.gd_end + j])
        else:  # sqrt(u) at h/2 by averaging the ends: O(h^2), see the module docstring
            drag1 = _drag_core(P, W, _W.u_cmd, _W.du, _W.e_end)
            drag_m = (
                0.5 * (drag0[0] + drag1[0]), 0.5 * (drag0[1] + drag1[1]),
                0.5 * (drag0[2] + drag1[2]), 0.5 * (drag0[3] + drag1[3]),
            )  # fmt: skip
        sn = _rk4_core(
            s, h, _nu_at(W, _W.e, ng), _nu_at(W, _W.e_mid, ng), _nu_at(W, _W.e_end, ng),  # eq. (5)
            drag0, drag_m, drag1, W, og0, og_m, og1, wind, contact, K,
        )  # fmt: skip
        qw, qx, qy, qz = sn[6], sn[7], sn[8], sn[9]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        sn = (sn[0], sn[1], sn[2], sn[3], sn[4], sn[5], qw, qx, qy, qz, sn[10], sn[11], sn[12])
        if sn[2] >= z_ground or contact or (_cos_tilt(qx, qy) < 0.0) != tilted:
            W[_W.s_new : _W.s_new + 13] = sn
            W[_W.drag_new : _W.drag_new + 4] = drag1
            for g in range(ng):
                W[_W.e_new + g] = W[_W.e_end + g]
            if general and settled:  # the shell commits gd_end
                for j in range(36):
                    W[_W.gd_end + j] = W[_W.gd0 + j]
            W[_W.pending] = 1.0
            break
        s, t, drag0 = sn, t + h, drag1
        for g in range(ng):
            W[_W.e + g] = W[_W.e_end + g]
        if general and not settled:
            for j in range(36):
                W[_W.gd0 + j] = W[_W.gd_end + j]
        k += 1
    W[o_s : o_s + 13] = s
    W[o_dr : o_dr + 4] = drag0
    W[_W.wind : _W.wind + 3] = wind
    W[_W.t] = t
    return k


def _outputs(W, P, contact):
    """At the current state: derivative, specific force R^T (a - g e_z), rotor speeds, nu_true."""
    K, o, o_u = P[_P.K : _P.K + 22], _W.s, _W.u
    n = int(P[_P.n])
    nu = _sums_core(P, W, o_u, -1)
    og = -1
    if P[_P.general] != 0.0:
        og = _W.gd_out
        drag = _ZERO4
        if P[_P.k_D] == 0.0:
            for k in range(36):
                W[og + k] = 0.0
        else:
            _gdrag_core(P, W, o_u, _W.zero, _W.zero, og)
    else:
        drag = _ZERO4 if P[_P.k_D] == 0.0 else _drag_core(P, W, o_u, _W.zero, _W.zero)
    y = (W[o + 3], W[o + 4], W[o + 5], W[o + 6], W[o + 7],
         W[o + 8], W[o + 9], W[o + 10], W[o + 11], W[o + 12])  # fmt: skip
    o = _W.wind
    d = _deriv_core(y, nu, drag, W, og, (W[o], W[o + 1], W[o + 2]), contact, K)
    f = _specific_force_core(y[3], y[4], y[5], y[6], d[0], d[1], d[2] - K[1])
    W[_W.deriv : _W.deriv + 10] = d
    W[_W.sf : _W.sf + 3] = f
    W[_W.nu : _W.nu + 4] = (nu[0], nu[1], nu[2], nu[3])
    o = _W.rotor
    for i in range(n):
        W[o + i] = math.sqrt(W[o_u + i])


def _run(W, P, D, N, n_left, contact, tilted):
    """The substep loop kernel: `_substeps` of the n_left, then, when the step's last is done,
    the motor state at its end and (eager) the outputs. Returns the number of substeps done:
    fewer than asked at an event (pending)."""
    k = _substeps(W, P, D, N, n_left, contact, tilted) if n_left > 0 else 0
    if k == n_left:
        o_u, o_c, o_d, o_e, o_g = _W.u, _W.u_cmd, _W.du, _W.e, _P.grp
        for i in range(int(P[_P.n])):
            W[o_u + i] = W[o_c + i] + W[o_d + i] * W[o_e + int(P[o_g + i])]
        if P[_P.eager] != 0.0:
            _outputs(W, P, contact)
    return k


def _step(W, P, D, N, ub, n, contact, tilted):
    """A step()'s first kernel call: -1 if a command of ub (P.n) is not finite (nothing
    changed); else eq. (15) from the commands, then `_run` of its n."""
    for i in range(int(P[_P.n])):
        if ub[i] - ub[i] != 0.0:  # NaN or +-inf
            return -1
    _shape_command(W, P, ub)
    return _run(W, P, D, N, n, contact, tilted)


def _trace_row(row, t_s, W, P, u_bar, gps, n, has_gps):
    """A plant trace row into `row` (hexftc.outputs.trace.plant_layout(n, has_gps)), the values
    of plant_values: t_s, p v q, euler(q) (rotation.quat_to_euler), w, lambda, rotor speeds,
    nu_true, u_bar (n), wind, and with has_gps the GPS error `gps` (3). W's outputs valid."""
    row[0] = t_s
    o = _W.s
    for i in range(10):
        row[1 + i] = W[o + i]
    roll, pitch, yaw = quat_to_euler((W[o + 6], W[o + 7], W[o + 8], W[o + 9]))
    row[11] = roll
    row[12] = pitch
    row[13] = yaw
    for i in range(3):
        row[14 + i] = W[o + 10 + i]
    k = 17
    for i in range(n):
        row[k + i] = P[_P.lam + i]
        row[k + n + i] = W[_W.rotor + i]
    k += 2 * n
    for i in range(4):
        row[k + i] = W[_W.nu + i]
    k += 4
    for i in range(n):
        row[k + i] = u_bar[i]
    k += n
    for i in range(3):
        row[k + i] = W[_W.wind + i]
        if has_gps:
            row[k + 3 + i] = gps[i]


# The compiled path: twins of these functions (the same code) calling each other compiled, the
# scalar cores inlined into the kernels (None without numba); the pure path runs them as they are.
_TWINS = jit.twins(
    globals(),
    compiled=("_step", "_run", "_outputs", "_shape_command", "_substeps", "_trace_row"),
    inline=("rot_from_quat", "_deriv_core", "_stage", "_rk4_core", "_sums_core", "_nu_at",
            "_drag_core", "_gdrag_core", "_specific_force_core", "_cos_tilt"),
)  # fmt: skip
_STEP_J, _RUN_J, _OUTPUTS_J = (_TWINS.get(k) for k in ("_step", "_run", "_outputs"))
_COMPILED = (_STEP_J, _RUN_J, _OUTPUTS_J)  # (step, run, outputs) kernels, as Plant calls them
_PURE = (_step, _run, _outputs)
_TRACE_ROW_J = _TWINS.get("_trace_row")
_NAN3 = (math.nan, math.nan, math.nan)


class Plant:
    """Multirotor physics. SI units; NED inertial, FRD body; rotors numbered 1..N in the
    airframe's order (the Firefly's: paper Fig. 1).

    Construction: see the keyword list below; `wind` is None (still air), a `Wind`, or a dict of
    `Wind` keyword arguments (its seed defaults to this plant's `seed`). `T_act_s` given: every
    rotor's motor time constant (else each rotor's own, `Vehicle.rotor_T_act_s`).
    `step(u_bar, dt_s)` advances dt_s seconds holding the N normalised commands u_bar eq. (15).
    """

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        seed: int = 0,
        integration_step_s: float = 0.001,
        wind: Wind | dict | None = None,
        initial_position_ned_m=(0.0, 0.0, 0.0),
        initial_yaw_rad: float = 0.0,
        initial_rotor_speed_rad_s=None,
        ground_z_m: float = 0.0,
        T_act_s: float | None = None,
        *,
        initial_velocity_ned_m_s=(0.0, 0.0, 0.0),
        initial_quaternion_wxyz=None,
        initial_omega_body_rad_s=(0.0, 0.0, 0.0),
        crash_impact_speed_m_s: float = 3.0,
        ground_friction_coeff: float = 0.6,
        ground_rate_damping_time_s: float = 0.05,
    ) -> None:
        veh = vehicle if vehicle is not None else Vehicle()
        if not isinstance(veh, Vehicle):
            raise ValueError(f"vehicle = {veh!r} must be a hexftc.model.vehicle.Vehicle")
        self.vehicle = veh
        self.n_rotors = n = veh.n_rotors
        self.trace_layout = veh.truth_layout
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed = {seed!r} must be an integer")
        self.seed = int(seed)
        self.integration_step_s = _scalar("integration_step_s", integration_step_s, 0.0, True)
        self.T_act_s = (
            veh.T_act_s if T_act_s is None else _scalar("T_act_s", T_act_s, 0.0, lo_open=True)
        )
        taus = veh.rotor_T_act_s.tolist() if T_act_s is None else [self.T_act_s] * n
        self.rotor_T_act_s = tuple(taus)
        # motor groups: rotors sharing a time constant share the lag's decay (one for the Firefly)
        self._group_T = tuple(dict.fromkeys(taus))
        self._group = [self._group_T.index(x) for x in taus]
        self._ground_z_m = _scalar("ground_z_m", ground_z_m)  # read-only: the kernel has it
        self.crash_impact_speed_m_s = _scalar("crash_impact_speed_m_s", crash_impact_speed_m_s, 0)
        self.ground_friction_coeff = _scalar("ground_friction_coeff", ground_friction_coeff, 0.0)
        self.ground_rate_damping_time_s = _scalar(
            "ground_rate_damping_time_s", ground_rate_damping_time_s, 0.0, lo_open=True
        )
        if wind is None or isinstance(wind, Wind):
            self._wind = wind
        elif isinstance(wind, dict):
            self._wind = Wind(**{"seed": self.seed, **wind})
        else:
            raise ValueError(f"wind = {wind!r} must be None, a sitl.wind.Wind or a dict")

        # -- initial state ---------------------------------------------------------------------
        px, py, pz = _vec("initial_position_ned_m", initial_position_ned_m, 3)
        if pz > self.ground_z_m:
            raise ValueError(
                f"initial_position_ned_m z = {pz!r} is below the ground (ground_z_m = "
                f"{self.ground_z_m!r}; NED z is down)"
            )
        self._on_ground = pz == self.ground_z_m
        if initial_quaternion_wxyz is None:
            yaw = _scalar("initial_yaw_rad", initial_yaw_rad)
            q = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        else:
            q = _vec("initial_quaternion_wxyz", initial_quaternion_wxyz, 4)
            n = math.sqrt(sum(c * c for c in q))
            if n < 1e-9:
                raise ValueError(f"initial_quaternion_wxyz = {q!r} has zero norm")
            q = tuple(c / n for c in q)
        vx, vy, vz = _vec("initial_velocity_ned_m_s", initial_velocity_ned_m_s, 3)
        wx, wy, wz = _vec("initial_omega_body_rad_s", initial_omega_body_rad_s, 3)
        nr = self.n_rotors
        if initial_rotor_speed_rad_s is None:  # idle on the ground (each rotor's), else hover
            w_rot = (
                tuple(math.sqrt(u) for u in veh.u_min.tolist())
                if self._on_ground
                else (veh.omega_hover_rad_s,) * nr
            )
        elif np.ndim(initial_rotor_speed_rad_s) == 0:
            w_rot = (_scalar("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, 0.0),) * nr
        else:
            w_rot = _vec("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, nr)
            if min(w_rot) < 0.0:
                raise ValueError(f"initial_rotor_speed_rad_s = {w_rot!r} must be >= 0")
        u0 = [w * w for w in w_rot]  # squared rotor speeds, (rad/s)^2
        self._lam = [1.0] * nr
        self._kD = veh.rotor_drag_k_D_N_s_m

        self._compiled = jit.use_jit()
        self._kernels = _COMPILED if self._compiled else _PURE
        self._P = self._params(veh)
        # the wind's buffers (state D, noise N) shared with it; placeholders in still air
        if self._wind is not None:
            self._D, self._N = self._wind.buffers(self._compiled)
        else:
            self._D = jit.new_buffer(_WIND_D, self._compiled)
            self._N = jit.new_buffer(_WIND_D, self._compiled)
        self._turbulent = self._wind is not None and self._wind.turbulent
        self._W = self._work([px, py, pz, vx, vy, vz, *q, wx, wy, wz], u0)
        self._ub = np.zeros(nr) if self._compiled else None  # commands for numba
        self._stale = None if self._compiled else self._W  # `_values` after W changed: _vals
        self._values = self._stale
        self._outputs_valid = False  # deriv, sf, rotor, nu of W at the current state
        self._h = None  # (h, T_act_s) of W's h, e_half, e_full
        self._events: list[dict] = []
        self._contact_dv = [0.0, 0.0, 0.0]  # velocity the ground's corrections removed, NED m/s
        self._crashed = False
        self._tilted = self._tilt_cos() < 0.0
        if self._tilted:
            self._record("crash", 0.0, None)

    def _params(self, veh: Vehicle):
        """The kernel's parameter buffer _P (numpy for numba, a list for CPython)."""
        P = jit.new_buffer(_P, self._compiled)
        n = self.n_rotors
        P[_P.K : _P.K + 22] = _rigid_constants(veh)
        P[_P.n] = n
        P[_P.groups] = len(self._group_T)
        # tilted axes or hubs off the body plane: lateral thrust and the general rotor drag
        general = bool(
            np.any(veh.rotor_axis_frd != (0.0, 0.0, -1.0)) or np.any(veh.rotor_position_frd_m[:, 2])
        )
        P[_P.general] = 1.0 if general else 0.0
        W6 = veh.B_wrench_omega
        for r, row in enumerate((*veh.B_nu_omega, W6[0], W6[1])):  # T, L, M, N, Fx, Fy
            P[_P.B + _NR * r : _P.B + _NR * r + n] = row.tolist()
        P[_P.R : _P.R + 3 * _NR] = _rotor_geometry(veh)
        P[_P.D : _P.D + 36 * n] = _drag_matrices(veh)
        P[_P.grp : _P.grp + n] = [float(g) for g in self._group]
        P[_P.u_min : _P.u_min + n] = veh.u_min.tolist()
        P[_P.u_span : _P.u_span + n] = (veh.u_max - veh.u_min).tolist()
        P[_P.k_D] = self._kD
        P[_P.lam : _P.lam + n] = self._lam
        P[_P.kl : _P.kl + n] = [self._kD * lam for lam in self._lam]  # k_D lambda_i, N s/m
        P[_P.z_ground] = self._ground_z_m
        P[_P.turbulent] = 1.0 if self._wind is not None and self._wind.turbulent else 0.0
        # a compiled call makes the outputs for ~0.3 us; under CPython they wait to be read
        self._eager_outputs = self._compiled
        P[_P.eager] = 1.0 if self._eager_outputs else 0.0
        return P

    def _work(self, s0, u0):
        """The kernel's state and work buffer _W at the initial state s0 (13 values), rotor speeds^2
        u0."""
        W = jit.new_buffer(_W, self._compiled)
        W[_W.s : _W.s + 13] = s0
        n = self.n_rotors
        W[_W.u : _W.u + n] = u0
        W[_W.u_cmd : _W.u_cmd + n] = u0
        if self._wind is not None:
            W[_W.wind : _W.wind + 3] = self._wind.wind_ned_m_s
        W[_W.t] = 0.0
        W[_W.e : _W.e + len(self._group_T)] = [1.0] * len(self._group_T)
        return W

    # -- buffer access ------------------------------------------------------------------------
    def _vals(self) -> list:
        """W's public fields (_N_PUBLIC) as Python floats: the buffer itself under CPython, a
        list copy of the numpy buffer on the compiled path, cached until `_changed`."""
        v = self._values
        if v is None:
            v = self._values = self._W[:_N_PUBLIC].tolist()
        return v

    def _all(self) -> list:
        """All of W as Python floats (the shell's event and wind code; not cached)."""
        return self._W.tolist() if self._compiled else self._W

    def _changed(self) -> None:
        self._values = self._stale

    def _view(self) -> list:
        """`_vals()` with the outputs (deriv, sf, rotor, nu) valid at the current state."""
        if not self._outputs_valid:
            self._kernels[2](self._W, self._P, self._on_ground)
            self._outputs_valid = True
            self._changed()
        return self._vals()

    # -- effectiveness eq. (14) -------------------------------------------------------------------
    def set_effectiveness(self, rotor: int, value: float) -> None:
        """Set lambda of `rotor` (1..N) to `value` in [0, 1] (eq. (14)): its thrust and drag."""
        n = self.n_rotors
        if isinstance(rotor, bool) or not isinstance(rotor, (int, np.integer)):
            raise ValueError(f"rotor = {rotor!r} must be an integer 1..{n}")
        if not 1 <= rotor <= n:
            raise ValueError(f"rotor = {rotor!r} must be in 1..{n}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"effectiveness value = {value!r} for rotor {rotor} must be a number")
        value = float(value)
        if not (0.0 <= value <= 1.0):
            raise ValueError(f"effectiveness value = {value!r} for rotor {rotor} not in [0, 1]")
        i = int(rotor) - 1
        self._lam[i] = value
        self._P[_P.lam + i] = value
        self._P[_P.kl + i] = self._kD * value
        self._outputs_valid = False

    @property
    def effectiveness(self) -> np.ndarray:
        """(N,) copy of lambda_1..N."""
        return np.array(self._lam)

    # -- stepping -----------------------------------------------------------------------------
    def step(self, u_bar, dt_s: float) -> None:
        """Advance by dt_s (s) holding the normalised commands u_bar (N, clipped to [0, 1]).

        Substeps of at most integration_step_s. Non-finite input -> ValueError.
        """
        if not (isinstance(dt_s, (int, float, np.floating)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s = {dt_s!r} must be finite and > 0")
        ub = self._checked_command(u_bar)
        n = max(1, math.ceil(dt_s / self.integration_step_s - 1e-9))
        h = dt_s / n
        self._motor_decay(h)
        valid, self._outputs_valid = self._outputs_valid, False
        if not self._substep_loop(ub, n, h):  # the kernel refused a non-finite command
            self._outputs_valid = valid
            vals = ub.tolist() if type(ub) is np.ndarray else ub
            i = next(i for i, x in enumerate(vals) if not math.isfinite(x))
            raise ValueError(f"u_bar[{i}] (rotor {i + 1}) = {vals[i]!r} is not finite")
        self._outputs_valid = self._eager_outputs
        self._changed()

    def _checked_command(self, u_bar):
        """u_bar as the kernel's eq. (15) takes it: N floats, a list (CPython) or a float64 array
        (compiled); ValueError otherwise. A float64 (N,) array is the fast path (the
        controller's output). Finiteness is the kernel's first check (`_step`: -1, nothing
        changed), named by `step`."""
        n = self.n_rotors
        if type(u_bar) is np.ndarray and u_bar.dtype is _F64 and u_bar.shape == (n,):
            return u_bar if self._compiled else u_bar.tolist()
        try:
            ub = list(map(float, u_bar))
        except (TypeError, ValueError):
            raise ValueError(f"u_bar = {u_bar!r} must be {n} numbers") from None
        if len(ub) != n:
            raise ValueError(f"u_bar has {len(ub)} entries, expected {n}")
        if not self._compiled:
            return ub
        self._ub[:] = ub
        return self._ub

    def _motor_decay(self, h: float) -> None:
        """The substep h and, per motor group, the motor lag over h/2 and h, exp(-h / (2 T_act)),
        exp(-h / T_act), into W when h changes (exp stays in Python: both modes use the same
        libm value)."""
        if self._h != h:
            W = self._W
            W[_W.h] = h
            for g, tau in enumerate(self._group_T):
                e_half = math.exp(-0.5 * h / tau)
                W[_W.e_half + g], W[_W.e_full + g] = e_half, e_half * e_half
            self._h = h

    def _substep_loop(self, ub, n: int, h: float) -> bool:
        """n substeps of h: one kernel call, and more only after a substep the kernel left to
        Python (contact and events). With turbulence the noise for the n substeps (5 normals
        each) is reserved first; the kernel draws the wind before each substep. False: the
        kernel refused a non-finite command (nothing changed)."""
        k_step, k_run, _ = self._kernels
        W, P, D = self._W, self._P, self._D
        N = self._wind.reserve(5 * n) if self._turbulent else self._N
        done = k_step(W, P, D, N, ub, n, self._on_ground, self._tilted)
        if done < 0:
            return False
        while done < n:  # stopped early at an event
            if W[_W.pending] != 0.0:  # substep `done` reached the ground, is in contact or tilts
                self._finish_substep(h)
                done += 1
            done += k_run(W, P, D, N, n - done, self._on_ground, self._tilted)  # may be 0
        return True

    def _finish_substep(self, h: float) -> None:
        """The substep the kernel left (s_new): ground contact, commit, then the tilt event."""
        W = self._W
        self._changed()
        v = self._all()
        s0, s1 = v[_W.s : _W.s + 13], v[_W.s_new : _W.s_new + 13]
        ng = len(self._group_T)
        if s1[2] >= self.ground_z_m or self._on_ground:
            T_N = v[_W.nu_cmd]  # thrust at its end
            for g in range(ng):
                T_N = T_N + v[_W.nu_du + 6 * g] * v[_W.e_new + g]
            self._contact(s0, s1, h, T_N)
        t_s = v[_W.t] + h
        W[_W.s : _W.s + 13] = s1
        W[_W.t] = t_s
        W[_W.e : _W.e + ng] = v[_W.e_new : _W.e_new + ng]
        W[_W.drag : _W.drag + 4] = v[_W.drag_new : _W.drag_new + 4]
        W[_W.gd0 : _W.gd0 + 36] = v[_W.gd_end : _W.gd_end + 36]
        self._changed()
        tilted = _cos_tilt(s1[7], s1[8]) < 0.0
        if tilted != self._tilted:
            self._tilted = tilted
            if tilted:
                self._record("crash", t_s, None)

    def _contact(self, s0, s1, h, T_N) -> None:
        """Ground: clamp, record touchdown/crash, friction and rate damping while in contact.

        s0, s1: state before / after the RK4 step (s1 modified in place); T_N thrust at its end.
        """
        zg = self.ground_z_m
        if s1[2] < zg:
            self._on_ground = False
            return
        if not self._on_ground:
            # first contact: vertical speed at the crossing, linearly interpolated in the step
            dz = s1[2] - s0[2]
            frac = (zg - s0[2]) / dz if dz > 0.0 else 1.0
            v_imp = s0[5] + frac * (s1[5] - s0[5])
            t_imp = self.t_s + frac * h
            self._record("touchdown", t_imp, v_imp)
            if v_imp > self.crash_impact_speed_m_s:
                self._record("crash", t_imp, v_imp)
            self._on_ground = True
        v0 = (s1[3], s1[4], s1[5])  # before the ground's corrections
        s1[2] = zg
        if s1[5] > 0.0:
            s1[5] = 0.0
        # Coulomb friction mu * N / m on horizontal velocity, N / m from the clamped reaction
        r22 = _cos_tilt(s1[7], s1[8])
        normal_acc = max(G_M_S2 - r22 * T_N / self.vehicle.mass_kg, 0.0)
        vh = math.hypot(s1[3], s1[4])
        dv = self.ground_friction_coeff * normal_acc * h
        if vh <= dv:
            s1[0], s1[1], s1[3], s1[4] = s0[0], s0[1], 0.0, 0.0  # static: stays put
        else:
            f = 1.0 - dv / vh
            s1[3] *= f
            s1[4] *= f
        dv = self._contact_dv  # the impulse (touchdown, friction): an accelerometer senses it
        dv[0] += s1[3] - v0[0]
        dv[1] += s1[4] - v0[1]
        dv[2] += s1[5] - v0[2]
        d = math.exp(-h / self.ground_rate_damping_time_s)
        s1[10] *= d
        s1[11] *= d
        s1[12] *= d

    def _tilt_cos(self) -> float:
        v = self._vals()
        return _cos_tilt(v[_W.s + 7], v[_W.s + 8])  # R_33 = cos(tilt)

    def _record(self, kind: str, t_s: float, impact_speed_m_s) -> None:
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, self._tilt_cos()))))
        self._events.append(
            {"t_s": t_s, "kind": kind, "impact_speed_m_s": impact_speed_m_s, "tilt_deg": tilt}
        )
        if kind == "crash":
            self._crashed = True

    # -- outputs ------------------------------------------------------------------------------
    @property
    def ground_z_m(self) -> float:
        """Ground level (NED z, m), fixed at construction."""
        return self._ground_z_m

    @property
    def t_s(self) -> float:
        return (self._values or self._vals())[_T]

    @property
    def state(self) -> PlantState:
        v = self._vals()
        o = _W.s
        return PlantState(
            t_s=v[_T],
            position_ned_m=np.array(v[o : o + 3]),
            velocity_ned_m_s=np.array(v[o + 3 : o + 6]),
            quaternion_wxyz=np.array(v[o + 6 : o + 10]),
            omega_body_rad_s=np.array(v[o + 10 : o + 13]),
            rotor_speed_rad_s=np.sqrt(np.array(v[_W.u : _W.u + self.n_rotors])),
        )

    def state_tuple(self) -> tuple[float, ...]:
        """The state as 13 floats, no arrays (cheap, for sensors and traces): position NED (m),
        velocity NED (m/s), quaternion wxyz (body FRD -> NED), body rates FRD (rad/s)."""
        return tuple((self._values or self._vals())[_STATE])

    def trace_tuple(self) -> tuple[float, ...]:
        """Everything a trace row records of the plant, as floats (no arrays), in the layout
        `self.trace_layout` (`hexftc.model.vehicle.truth_layout`, read by name): position,
        velocity, quaternion, body rates (`state_tuple()`, 13), lambda (N), rotor speeds sqrt(u)
        (N, rad/s), nu_true (4: T in N, L, M, N in N m), wind NED of the last substep (3, m/s).
        Equal to the array properties."""
        v = self._values if self._outputs_valid else None
        v = v or self._view()
        return (*v[_STATE], *self._lam, *v[_W.rotor : _W.rotor + self.n_rotors], *v[_NU_WIND])

    def trace_writer(self, sensors=None):
        """A compiled writer of this plant's trace rows, write(row, t_s, u_bar): into `row`
        (float64, hexftc.outputs.trace.plant_layout(N, sensors is not None)) the values of
        plant_values(self, t_s, u_bar, sensors), from the work buffer (no Python float per
        value); u_bar N floats (a float64 array, or a list or tuple: copied into one, so that
        the kernel has one signature for every N). None on the pure path."""
        if not self._compiled or _TRACE_ROW_J is None:
            return None
        kernel, W, P, n = _TRACE_ROW_J, self._W, self._P, self.n_rotors
        u_arr = np.empty(n)
        has_gps = sensors is not None

        def write(row, t_s, u_bar):
            if type(u_bar) is not np.ndarray:
                u_arr[:] = u_bar
                u_bar = u_arr
            if not self._outputs_valid:
                self._view()
            gps = sensors.gps_error_ned_m if has_gps else _NAN3
            kernel(row, t_s, W, P, u_bar, gps, n, has_gps)

        return write

    def sensor_buffer(self):
        """The compiled path's work buffer (float64 numpy) with the outputs valid at the current
        state, for the sensor models' kernel (sitl/sensors.py): from SENSOR_STATE the 13 floats
        of `state_tuple()`, from SENSOR_SF the 3 of `specific_force_frd_m_s2`. Read only. None
        on the pure path."""
        if not self._compiled:
            return None
        if not self._outputs_valid:
            self._view()
        return self._W

    @property
    def specific_force_frd_m_s2(self) -> tuple[float, float, float]:
        """Ideal accelerometer reading (m/s^2, body FRD): non-gravitational force / m, including
        the ground reaction when resting. R^T (a - g e_z)."""
        v = self._values if self._outputs_valid else None
        return tuple((v or self._view())[_SF])

    @property
    def contact_dv_ned_m_s(self) -> tuple[float, float, float]:
        """Velocity change (NED, m/s) the ground's contact corrections made since the start,
        summed: the clamp of the downward velocity at a touchdown (an impulse, within one
        substep) and the friction. Not in `specific_force_frd_m_s2` (a reading at an instant);
        its change over an IMU sample interval, divided by that interval, is the mean
        acceleration the ground gave (a delta-velocity IMU senses it). Zero in the air."""
        return tuple(self._contact_dv)

    @property
    def omega_dot_body_rad_s2(self) -> tuple[float, float, float]:
        """Angular acceleration (rad/s^2, body) at the current state, from eq. (3)."""
        return tuple(self._view()[_OMEGA_DOT])

    @property
    def nu_true(self) -> np.ndarray:
        """(4,) actual (T in N, L, M, N in N m) = B_nu_omega Lambda u from the rotor states."""
        return np.array(self._view()[_W.nu : _W.nu + 4])

    @property
    def u_true(self) -> np.ndarray:
        """(N,) actual squared rotor speeds u = omega^2, (rad/s)^2."""
        return np.array(self._vals()[_W.u : _W.u + self.n_rotors])

    @property
    def wind_ned_m_s(self) -> np.ndarray:
        """(3,) wind NED (m/s) of the last substep."""
        return np.array(self._vals()[_W.wind : _W.wind + 3])

    @property
    def on_ground(self) -> bool:
        return self._on_ground

    @property
    def events(self) -> list[dict]:
        """Touchdown / crash events (copies): dicts {t_s, kind, impact_speed_m_s, tilt_deg}.

        impact_speed_m_s is the vertical speed at first contact (m/s), None for a tilt crash.
        """
        return [dict(e) for e in self._events]

    @property
    def crashed(self) -> bool:
        return self._crashed
