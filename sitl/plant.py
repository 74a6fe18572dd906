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
from hexftc.model.rotation import rot_from_quat
from hexftc.model.vehicle import G_M_S2, N_ROTORS, Vehicle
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
    rotor_speed_rad_s: np.ndarray  # (6,) actual rotor speeds, sqrt(u)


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


def _deriv_core(y, nu, drag, wind, contact, K):
    """The rigid-body right-hand side: (v', q', w') of y = (v NED m/s, q wxyz, w body rad/s).

    nu = (T N, L, M, N N m) propulsion, eqs. (5) and (14); drag = rotor-drag sums (C = sum c_i,
    Cx = sum c_i r_x,i, Cy = sum c_i r_y,i, Crr = sum c_i |r_i|^2, c_i = k_D lambda_i omega_i,
    N s/m); wind NED (m/s); contact: on the ground (the reaction cancels a net downward force);
    K = _rigid_constants(vehicle). Returns the 10 derivatives.
    """
    (inv_m, g, c_fus, d_rot, j00, j01, j02, j10, j11, j12, j20, j21, j22,
     i00, i01, i02, i10, i11, i12, i20, i21, i22) = K  # fmt: skip
    vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
    T, L, M, N = nu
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


def _rk4_core(s, h, nu0, nu_m, nu1, drag0, drag_m, drag1, wind, contact, K):
    """One classical RK4 step of h (s): eq. (2) and _deriv_core at the stage times 0, h/2, h/2, h.

    s: the 13-state (p, v, q, w); nu*, drag*: propulsion and rotor-drag sums at the stage times
    0, h/2, h. Returns the new 13-state, quaternion not yet renormalised.
    """
    y1 = (s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12])
    hh = 0.5 * h
    k1 = _deriv_core(y1, nu0, drag0, wind, contact, K)
    y2 = _stage(y1, hh, k1)
    k2 = _deriv_core(y2, nu_m, drag_m, wind, contact, K)
    y3 = _stage(y1, hh, k2)
    k3 = _deriv_core(y3, nu_m, drag_m, wind, contact, K)
    y4 = _stage(y1, h, k3)
    k4 = _deriv_core(y4, nu1, drag1, wind, contact, K)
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


def _sums_core(lam, u, B):
    """(T, L, M, N) = B_nu_omega Lambda u, eqs. (5) and (14), unrolled over the six rotors.

    lam (6), u (6 squared speeds, (rad/s)^2), B = B_nu_omega row-major (24). Same operation
    order as a loop accumulating from 0.0 (so bit-identical to it).
    """
    (t0, t1, t2, t3, t4, t5, l0, l1, l2, l3, l4, l5,
     m0, m1, m2, m3, m4, m5, n0, n1, n2, n3, n4, n5) = B  # fmt: skip
    a0, a1, a2, a3, a4, a5 = lam
    u0, u1, u2, u3, u4, u5 = u
    lu0, lu1, lu2, lu3, lu4, lu5 = a0 * u0, a1 * u1, a2 * u2, a3 * u3, a4 * u4, a5 * u5
    return (
        t0 * lu0 + t1 * lu1 + t2 * lu2 + t3 * lu3 + t4 * lu4 + t5 * lu5,
        l0 * lu0 + l1 * lu1 + l2 * lu2 + l3 * lu3 + l4 * lu4 + l5 * lu5,
        m0 * lu0 + m1 * lu1 + m2 * lu2 + m3 * lu3 + m4 * lu4 + m5 * lu5,
        n0 * lu0 + n1 * lu1 + n2 * lu2 + n3 * lu3 + n4 * lu4 + n5 * lu5,
    )


def _rotor_geometry(veh: Vehicle) -> tuple[float, ...]:
    """R for _drag_core: rotor x (6, m), y (6, m), x^2 + y^2 (6, m^2), FRD."""
    rp = veh.rotor_position_frd_m
    return (
        *rp[:, 0].tolist(),
        *rp[:, 1].tolist(),
        *(float(r[0] ** 2 + r[1] ** 2) for r in rp),
    )


def _drag_core(kl, uc, du, e, R):
    """Rotor-drag sums (C, Cx, Cy, Crr) at squared speeds u = uc + du e, unrolled.

    kl (6: k_D lambda_i, N s/m), uc, du (6 each, (rad/s)^2), e (decay factor), R from
    _rotor_geometry. c_i = k_D lambda_i sqrt(max(u_i, 0)); C = sum c_i, Cx = sum c_i r_x,i,
    Cy = sum c_i r_y,i, Crr = sum c_i |r_xy,i|^2 (same order as a loop from 0.0).
    """
    (x0, x1, x2, x3, x4, x5, y0, y1, y2, y3, y4, y5,
     r0, r1, r2, r3, r4, r5) = R  # fmt: skip
    k0, k1, k2, k3, k4, k5 = kl
    a0, a1, a2, a3, a4, a5 = uc
    b0, b1, b2, b3, b4, b5 = du
    u = a0 + b0 * e
    c0 = k0 * math.sqrt(u if u > 0.0 else 0.0)
    u = a1 + b1 * e
    c1 = k1 * math.sqrt(u if u > 0.0 else 0.0)
    u = a2 + b2 * e
    c2 = k2 * math.sqrt(u if u > 0.0 else 0.0)
    u = a3 + b3 * e
    c3 = k3 * math.sqrt(u if u > 0.0 else 0.0)
    u = a4 + b4 * e
    c4 = k4 * math.sqrt(u if u > 0.0 else 0.0)
    u = a5 + b5 * e
    c5 = k5 * math.sqrt(u if u > 0.0 else 0.0)
    return (
        c0 + c1 + c2 + c3 + c4 + c5,
        c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3 + c4 * x4 + c5 * x5,
        c0 * y0 + c1 * y1 + c2 * y2 + c3 * y3 + c4 * y4 + c5 * y5,
        c0 * r0 + c1 * r1 + c2 * r2 + c3 * r3 + c4 * r4 + c5 * r5,
    )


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
# Parameters: the vehicle's, fixed at construction but for lam / kl (set_effectiveness).
_P = jit.layout(
    "PlantParams",
    K=22,  # _rigid_constants
    B=24,  # B_nu_omega, row-major
    R=18,  # _rotor_geometry
    u_min=6,  # (rad/s)^2
    u_span=6,  # u_max - u_min, (rad/s)^2
    k_D=1,  # N s/m
    lam=6,  # effectiveness eq. (14)
    kl=6,  # k_D lambda_i, N s/m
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
    u=6,  # squared rotor speeds at t_s, (rad/s)^2
    deriv=10,  # outputs at the current state: _deriv_core (v', q', w')
    sf=3,  # specific force FRD (m/s^2)
    rotor=6,  # rotor speeds sqrt(u) (rad/s)
    nu=4,  # nu_true (T N, L, M, N N m)
    wind=3,  # wind NED of the (last) substep (m/s); rotor .. wind: trace_tuple's tail
    h=1,  # substep (s), and the motor decay over h/2 and h (set by the shell, Plant._motor_decay)
    e_half=1,
    e_full=1,
    u_cmd=6,  # eq. (15), held over the step, (rad/s)^2
    du=6,  # u - u_cmd at the step's start: u(tau) = u_cmd + du exp(-tau / T_act)
    nu_cmd=4,  # B_nu_omega Lambda u_cmd
    nu_du=4,  # B_nu_omega Lambda du
    e=1,  # exp(-tau / T_act) at t_s
    drag=4,  # rotor-drag sums at t_s
    pending=1,  # 1.0: the kernel left a substep to the shell (Plant._finish_substep):
    s_new=13,  # its end state, e and drag sums
    e_new=1,
    drag_new=4,
)
_N_PUBLIC = _W.wind + 3
# what the accessors read
_T, _STATE, _SF = _W.t, slice(_W.s, _W.s + 13), slice(_W.sf, _W.sf + 3)
_OMEGA_DOT, _TRACE_TAIL = slice(_W.deriv + 7, _W.deriv + 10), slice(_W.rotor, _W.wind + 3)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_F64 = np.dtype(np.float64)
_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
# The kernels read constants through slices (a view under numba, a copy under CPython) and never
# write through one; they write by slice assignment from tuples (a copy into W in both).


def _shape_command(W, P, ub):
    """u_cmd = u_min + (u_max - u_min) clip(u_bar, 0, 1) (eq. (15)), held over the step; the lag's
    du = u - u_cmd; their B-sums eqs. (5), (14); the rotor-drag sums at the step's start."""
    o_min, o_span, o_cmd, o_du, o_u = _P.u_min, _P.u_span, _W.u_cmd, _W.du, _W.u
    for i in range(6):
        x = ub[i]
        c = P[o_min + i] + P[o_span + i] * (0.0 if x < 0.0 else 1.0 if x > 1.0 else x)
        W[o_cmd + i] = c
        W[o_du + i] = W[o_u + i] - c
    lam, B = P[_P.lam : _P.lam + 6], P[_P.B : _P.B + 24]
    uc, du = W[o_cmd : o_cmd + 6], W[o_du : o_du + 6]
    nc = _sums_core(lam, uc, B)
    nd = _sums_core(lam, du, B)
    drag = _ZERO4 if P[_P.k_D] == 0.0 else _drag_core(P[_P.kl : _P.kl + 6], uc, du, 1.0,
                                                      P[_P.R : _P.R + 18])  # fmt: skip
    W[_W.nu_cmd : _W.nu_cmd + 4] = nc
    W[_W.nu_du : _W.nu_du + 4] = nd
    W[_W.drag : _W.drag + 4] = drag
    W[_W.e] = 1.0


def _substeps(W, P, D, N, m, contact, tilted):
    """Up to m RK4 substeps of h, the motor state exact at each stage time; returns how many.

    contact: on the ground; tilted: R_33 < 0 now. Stops before committing a substep that ends at
    or below the ground, starts in contact, or changes the tilt state: that one is left in
    s_new, e_new, drag_new (pending = 1) for the shell, which commits it. With turbulence, the
    wind over each substep is drawn first (D, N: sitl.wind's buffers), from the substep's start
    state and the wind of the one before; without, the wind in W stays as it is.
    """
    K, R = P[_P.K : _P.K + 22], P[_P.R : _P.R + 18]
    kl, z_ground = P[_P.kl : _P.kl + 6], P[_P.z_ground]
    h, e_half, e_full = W[_W.h], W[_W.e_half], W[_W.e_full]
    o_s, o_dr = _W.s, _W.drag
    o = o_s
    s = (W[o], W[o + 1], W[o + 2], W[o + 3], W[o + 4], W[o + 5], W[o + 6],
         W[o + 7], W[o + 8], W[o + 9], W[o + 10], W[o + 11], W[o + 12])  # fmt: skip
    o = _W.u_cmd
    uc = (W[o], W[o + 1], W[o + 2], W[o + 3], W[o + 4], W[o + 5])
    o = _W.du
    du = (W[o], W[o + 1], W[o + 2], W[o + 3], W[o + 4], W[o + 5])
    o = _W.nu_cmd
    Tc, Lc, Mc, Nc = W[o], W[o + 1], W[o + 2], W[o + 3]
    o = _W.nu_du
    dT, dL, dM, dN = W[o], W[o + 1], W[o + 2], W[o + 3]
    drag0 = (W[o_dr], W[o_dr + 1], W[o_dr + 2], W[o_dr + 3])
    o = _W.wind
    wind = (W[o], W[o + 1], W[o + 2])
    t, e0 = W[_W.t], W[_W.e]
    turbulent = P[_P.turbulent] != 0.0
    settled = P[_P.k_D] == 0.0 or (  # drag sums constant over the step
        du[0] == 0.0 and du[1] == 0.0 and du[2] == 0.0
        and du[3] == 0.0 and du[4] == 0.0 and du[5] == 0.0
    )  # fmt: skip
    W[_W.pending] = 0.0
    k = 0
    while k < m:
        if turbulent:  # airspeed against the last wind; altitude above the ground
            va = airspeed_core(D, s[3], s[4], s[5])
            wind = dryden_step(D, N, h, va, z_ground - s[2])
        em, e1 = e0 * e_half, e0 * e_full
        if settled:
            drag_m = drag1 = drag0
        else:  # sqrt(u) at h/2 by averaging the ends: O(h^2), see the module docstring
            drag1 = _drag_core(kl, uc, du, e1, R)
            drag_m = (
                0.5 * (drag0[0] + drag1[0]), 0.5 * (drag0[1] + drag1[1]),
                0.5 * (drag0[2] + drag1[2]), 0.5 * (drag0[3] + drag1[3]),
            )  # fmt: skip
        sn = _rk4_core(
            s, h,
            (Tc + dT * e0, Lc + dL * e0, Mc + dM * e0, Nc + dN * e0),  # eq. (5) at 0, h/2, h
            (Tc + dT * em, Lc + dL * em, Mc + dM * em, Nc + dN * em),
            (Tc + dT * e1, Lc + dL * e1, Mc + dM * e1, Nc + dN * e1),
            drag0, drag_m, drag1, wind, contact, K,
        )  # fmt: skip
        qw, qx, qy, qz = sn[6], sn[7], sn[8], sn[9]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        sn = (sn[0], sn[1], sn[2], sn[3], sn[4], sn[5], qw, qx, qy, qz, sn[10], sn[11], sn[12])
        if sn[2] >= z_ground or contact or (_cos_tilt(qx, qy) < 0.0) != tilted:
            W[_W.s_new : _W.s_new + 13] = sn
            W[_W.drag_new : _W.drag_new + 4] = drag1
            W[_W.e_new] = e1
            W[_W.pending] = 1.0
            break
        s, t, e0, drag0 = sn, t + h, e1, drag1
        k += 1
    W[o_s : o_s + 13] = s
    W[o_dr : o_dr + 4] = drag0
    W[_W.wind : _W.wind + 3] = wind
    W[_W.t] = t
    W[_W.e] = e0
    return k


def _outputs(W, P, contact):
    """At the current state: derivative, specific force R^T (a - g e_z), rotor speeds, nu_true."""
    K, o, o_u = P[_P.K : _P.K + 22], _W.s, _W.u
    u = W[o_u : o_u + 6]
    nu = _sums_core(P[_P.lam : _P.lam + 6], u, P[_P.B : _P.B + 24])
    drag = _ZERO4 if P[_P.k_D] == 0.0 else _drag_core(P[_P.kl : _P.kl + 6], u, _ZERO6, 0.0,
                                                      P[_P.R : _P.R + 18])  # fmt: skip
    y = (W[o + 3], W[o + 4], W[o + 5], W[o + 6], W[o + 7],
         W[o + 8], W[o + 9], W[o + 10], W[o + 11], W[o + 12])  # fmt: skip
    o = _W.wind
    d = _deriv_core(y, nu, drag, (W[o], W[o + 1], W[o + 2]), contact, K)
    f = _specific_force_core(y[3], y[4], y[5], y[6], d[0], d[1], d[2] - K[1])
    W[_W.deriv : _W.deriv + 10] = d
    W[_W.sf : _W.sf + 3] = f
    W[_W.nu : _W.nu + 4] = nu
    o = _W.rotor
    for i in range(6):
        W[o + i] = math.sqrt(u[i])


def _run(W, P, D, N, n_left, contact, tilted):
    """The substep loop kernel: `_substeps` of the n_left, then, when the step's last is done,
    the motor state at its end and (eager) the outputs. Returns the number of substeps done:
    fewer than asked at an event (pending)."""
    k = _substeps(W, P, D, N, n_left, contact, tilted) if n_left > 0 else 0
    if k == n_left:
        e, o_u, o_c, o_d = W[_W.e], _W.u, _W.u_cmd, _W.du
        for i in range(6):
            W[o_u + i] = W[o_c + i] + W[o_d + i] * e
        if P[_P.eager] != 0.0:
            _outputs(W, P, contact)
    return k


def _step(W, P, D, N, ub, n, contact, tilted):
    """A step()'s first kernel call: -1 if a command of ub (6) is not finite (nothing changed);
    else eq. (15) from the commands, then `_run` of its n."""
    for i in range(6):
        if ub[i] - ub[i] != 0.0:  # NaN or +-inf
            return -1
    _shape_command(W, P, ub)
    return _run(W, P, D, N, n, contact, tilted)


# The compiled path: twins of these functions (the same code) calling each other compiled, the
# scalar cores inlined into the kernels (None without numba); the pure path runs them as they are.
_TWINS = jit.twins(
    globals(),
    compiled=("_step", "_run", "_outputs", "_shape_command", "_substeps"),
    inline=("rot_from_quat", "_deriv_core", "_stage", "_rk4_core",
            "_sums_core", "_drag_core", "_specific_force_core", "_cos_tilt"),
)  # fmt: skip
_STEP_J, _RUN_J, _OUTPUTS_J = (_TWINS.get(k) for k in ("_step", "_run", "_outputs"))
_COMPILED = (_STEP_J, _RUN_J, _OUTPUTS_J)  # (step, run, outputs) kernels, as Plant calls them
_PURE = (_step, _run, _outputs)


class Plant:
    """Hexacopter physics. SI units; NED inertial, FRD body; rotors numbered 1..6 (paper Fig. 1).

    Construction: see the keyword list below; `wind` is None (still air), a `Wind`, or a dict of
    `Wind` keyword arguments (its seed defaults to this plant's `seed`).
    `step(u_bar, dt_s)` advances dt_s seconds holding the six normalised commands u_bar eq. (15).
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
        why = veh.flight_limits()
        if why is not None:
            raise ValueError(f"vehicle.airframe = {veh.airframe!r}: the plant cannot fly it: {why}")
        self.vehicle = veh
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed = {seed!r} must be an integer")
        self.seed = int(seed)
        self.integration_step_s = _scalar("integration_step_s", integration_step_s, 0.0, True)
        self.T_act_s = (
            veh.T_act_s if T_act_s is None else _scalar("T_act_s", T_act_s, 0.0, lo_open=True)
        )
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
        if initial_rotor_speed_rad_s is None:
            w0 = veh.omega_min_rad_s if self._on_ground else veh.omega_hover_rad_s
            w_rot = (w0,) * N_ROTORS
        elif np.ndim(initial_rotor_speed_rad_s) == 0:
            w_rot = (_scalar("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, 0.0),) * 6
        else:
            w_rot = _vec("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, N_ROTORS)
            if min(w_rot) < 0.0:
                raise ValueError(f"initial_rotor_speed_rad_s = {w_rot!r} must be >= 0")
        u0 = [w * w for w in w_rot]  # squared rotor speeds, (rad/s)^2
        self._lam = [1.0] * N_ROTORS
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
        self._ub = np.zeros(N_ROTORS) if self._compiled else None  # commands for numba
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
        P[_P.K : _P.K + 22] = _rigid_constants(veh)
        P[_P.B : _P.B + 24] = veh.B_nu_omega.ravel().tolist()
        P[_P.R : _P.R + 18] = _rotor_geometry(veh)
        P[_P.u_min : _P.u_min + 6] = veh.u_min.tolist()
        P[_P.u_span : _P.u_span + 6] = (veh.u_max - veh.u_min).tolist()
        P[_P.k_D] = self._kD
        P[_P.lam : _P.lam + 6] = self._lam
        P[_P.kl : _P.kl + 6] = [self._kD * lam for lam in self._lam]  # k_D lambda_i, N s/m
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
        W[_W.u : _W.u + 6] = u0
        W[_W.u_cmd : _W.u_cmd + 6] = u0
        if self._wind is not None:
            W[_W.wind : _W.wind + 3] = self._wind.wind_ned_m_s
        W[_W.t] = 0.0
        W[_W.e] = 1.0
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
        """Set lambda of `rotor` (1..6) to `value` in [0, 1] (eq. (14)): its thrust and drag."""
        if isinstance(rotor, bool) or not isinstance(rotor, (int, np.integer)):
            raise ValueError(f"rotor = {rotor!r} must be an integer 1..6")
        if not 1 <= rotor <= N_ROTORS:
            raise ValueError(f"rotor = {rotor!r} must be in 1..6")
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
        """(6,) copy of lambda_1..6."""
        return np.array(self._lam)

    # -- stepping -----------------------------------------------------------------------------
    def step(self, u_bar, dt_s: float) -> None:
        """Advance by dt_s (s) holding the normalised commands u_bar (6, clipped to [0, 1]).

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
        """u_bar as the kernel's eq. (15) takes it: 6 floats, a list (CPython) or a float64 array
        (compiled); ValueError otherwise. A float64 (6,) array is the fast path (the
        controller's output). Finiteness is the kernel's first check (`_step`: -1, nothing
        changed), named by `step`."""
        if type(u_bar) is np.ndarray and u_bar.dtype is _F64 and u_bar.shape == (6,):
            return u_bar if self._compiled else u_bar.tolist()
        try:
            ub = list(map(float, u_bar))
        except (TypeError, ValueError):
            raise ValueError(f"u_bar = {u_bar!r} must be 6 numbers") from None
        if len(ub) != N_ROTORS:
            raise ValueError(f"u_bar has {len(ub)} entries, expected 6")
        if not self._compiled:
            return ub
        self._ub[:] = ub
        return self._ub

    def _motor_decay(self, h: float) -> None:
        """The substep h and the motor lag over h/2 and h, exp(-h / (2 T_act)), exp(-h / T_act),
        into W when h changes (exp stays in Python: both modes use the same libm value)."""
        if self._h != (h, self.T_act_s):
            e_half = math.exp(-0.5 * h / self.T_act_s)
            W = self._W
            W[_W.h], W[_W.e_half], W[_W.e_full] = h, e_half, e_half * e_half
            self._h = (h, self.T_act_s)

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
        if s1[2] >= self.ground_z_m or self._on_ground:
            e1 = v[_W.e_new]
            self._contact(s0, s1, h, v[_W.nu_cmd] + v[_W.nu_du] * e1)  # thrust at its end
        t_s = v[_W.t] + h
        W[_W.s : _W.s + 13] = s1
        W[_W.t] = t_s
        W[_W.e] = v[_W.e_new]
        W[_W.drag : _W.drag + 4] = v[_W.drag_new : _W.drag_new + 4]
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
            rotor_speed_rad_s=np.sqrt(np.array(v[_W.u : _W.u + 6])),
        )

    def state_tuple(self) -> tuple[float, ...]:
        """The state as 13 floats, no arrays (cheap, for sensors and traces): position NED (m),
        velocity NED (m/s), quaternion wxyz (body FRD -> NED), body rates FRD (rad/s)."""
        return tuple((self._values or self._vals())[_STATE])

    def trace_tuple(self) -> tuple[float, ...]:
        """Everything a trace row records of the plant, as 32 floats (no arrays):
        `state_tuple()` (13), lambda (6), rotor speeds sqrt(u) (6, rad/s), nu_true (4: T in N,
        L, M, N in N m), wind NED of the last substep (3, m/s). Equal to the array properties."""
        v = self._values if self._outputs_valid else None
        v = v or self._view()
        return (*v[_STATE], *self._lam, *v[_TRACE_TAIL])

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
        """(6,) actual squared rotor speeds u = omega^2, (rad/s)^2."""
        return np.array(self._vals()[_W.u : _W.u + 6])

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
