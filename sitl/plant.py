"""Hexacopter plant: rigid body (1)-(3), first-order motors, effectiveness (14), drag, ground.

Pure and deterministic: numbers in, numbers out; the only randomness is the wind's seeded noise.

State: position_ned_m, velocity_ned_m_s, quaternion_wxyz (body FRD -> NED), omega_body_rad_s,
and the squared rotor speeds u_i = omega_i^2. Model (see docs/plant.md):

    x' = v                                                          (2)
    m v' = R (F_prop + F_rd + F_fus) + m g e_z  (+ ground reaction)   (1)
    J w' = -w x J w + M_prop + M_rd - d_rot w                         (3)
    q' = q (x) (0, w) / 2
    (T, L, M, N) = B_nu_omega Lambda u,  F_prop = (0, 0, -T)          (5), (14)
    u_i' = (u_cmd,i - u_i) / T_act,  u_cmd = u_bar_to_u(clip(u_bar, 0, 1))   (15)
    F_rd,i = -k_D lambda_i omega_i v_perp,i at hub r_i (RotorS' rotor drag)
    F_fus = -c |v_air| v_air

Integration: classical RK4 with step <= integration_step_s. The motor ODE is linear and decoupled
with the command held over a `step()` call, so the motor state is included exactly: every RK4
stage uses u(tau) = u_cmd + (u_0 - u_cmd) exp(-tau / T_act), the exact solution at the stage's
time. Rotor drag depends on sqrt(u); its coefficients are exact at the stage times 0 and h and
averaged between them for the two h/2 stages (an O(h^2 / T_act^2) relative error on a small
force). The quaternion is renormalised after each RK4 step. The wind is sampled once per RK4 step.

Ground (NED z = ground_z_m, z > ground is below): in contact the net downward acceleration is
cancelled (normal reaction, part of the specific force), z is clamped, downward velocity killed,
horizontal velocity reduced by Coulomb friction mu N / m per step (static friction holds the
position), body rates damped with time constant ground_rate_damping_time_s. Events: touchdown at
first contact (vertical speed at the crossing), crash if that speed > crash_impact_speed_m_s, crash
whenever the tilt passes 90 deg (R_33 < 0), in the air or on the ground.

Compiled path (hexftc.model.jit, numba; HEXFTC_JIT=0 turns it off): the scalar cores (_rk4_core,
_deriv_core, _sums_core, _drag_core, _specific_force_core) are the same source for CPython (the
reference) and numba. Without wind and in the air, a step() is one _step_kernel call (the
substep loop, plus the outputs at the end state); wind, ground contact and tilt events run the
Python loop with the compiled RK4 step. Both paths give bit-identical numbers
(tests/test_jit_plant.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2, N_ROTORS, Vehicle
from sitl.wind import Wind

_RAD2DEG = 180.0 / math.pi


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


def _rigid_constants(veh: Vehicle) -> tuple[float, ...]:
    """K for _deriv_core / _rk4_core: 1/m (1/kg), g (m/s^2), fuselage drag c (N s^2/m^2),
    d_rot (N m s), J (9, kg m^2, row-major), J^-1 (9)."""
    return (
        1.0 / veh.mass_kg,
        G_M_S2,
        veh.body_drag_coeff_N_s2_m2,
        veh.rot_damping_N_m_s,
        *veh.J.ravel().tolist(),
        *veh.J_inv.ravel().tolist(),
    )


def _deriv_core(
    vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, T, L, M, N, C, Cx, Cy, Crr, wn, we, wd, contact, K
):
    """The rigid-body right-hand side; K = _rigid_constants(vehicle) (see _make_derivative)."""
    (inv_m, g, c_fus, d_rot, j00, j01, j02, j10, j11, j12, j20, j21, j22,
     i00, i01, i02, i10, i11, i12, i20, i21, i22) = K  # fmt: skip
    # R_IB from q (body -> NED)
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    sx, sy, sz = qw * qx, qw * qy, qw * qz
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - sz)
    r02 = 2.0 * (xz + sy)
    r10 = 2.0 * (xy + sz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - sx)
    r20 = 2.0 * (xz - sy)
    r21 = 2.0 * (yz + sx)
    r22 = 1.0 - 2.0 * (xx + yy)
    # air-relative velocity in body axes
    an, ae, ad = vx - wn, vy - we, vz - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    # fuselage drag F = -c |v_air| v_air; rotor drag sum_i -c_i (v_air + w x r_i)_perp
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - C) * bx + wz * Cy
    fy = (f - C) * by - wz * Cx
    fz = f * bz - T  # thrust along -z_B, (1) with t = -T z_B
    # (1): m v' = R F + m g
    ax = (r00 * fx + r01 * fy + r02 * fz) * inv_m
    ay = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    if contact and az > 0.0:
        az = 0.0  # ground reaction cancels the net downward force
    # (3): J w' = -w x J w + M_p + M_rd - d w;  M_rd,z = sum r_i x F_rd,i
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


def _make_derivative(veh: Vehicle):
    """The rigid-body right-hand side with the vehicle constants bound (scalar maths).

    Inputs: 10 state floats (v NED, q wxyz, w body), propulsion (T_N, L, M, N in N m),
    rotor-drag sums (C = sum c_i, Cx = sum c_i r_x,i, Cy = sum c_i r_y,i, Crr = sum c_i |r_i|^2
    with c_i = k_D lambda_i omega_i, N s/m), wind NED (m/s), contact flag.
    Output: the 10 derivatives of (v, q, w).
    """
    K = _rigid_constants(veh)

    def deriv(
        vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, T, L, M, N, C, Cx, Cy, Crr, wn, we, wd, contact
    ):
        return _deriv_core(
            vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, T, L, M, N, C, Cx, Cy, Crr, wn, we, wd,
            contact, K,
        )  # fmt: skip

    return deriv


def _rk4_core(s, h, p0, pm, p1, d0, dm, d1, wn, we, wd, contact, K):
    """One RK4 step; K = _rigid_constants(vehicle); returns a 13-tuple (see _make_rk4)."""
    (inv_m, g, c_fus, d_rot, j00, j01, j02, j10, j11, j12, j20, j21, j22,
     i00, i01, i02, i10, i11, i12, i20, i21, i22) = K  # fmt: skip
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    T0, L0, M0, N0 = p0
    Tm, Lm, Mm, Nm = pm
    T1, L1, M1, N1 = p1
    C0, Cx0, Cy0, Crr0 = d0
    Cm, Cxm, Cym, Crrm = dm
    C1, Cx1, Cy1, Crr1 = d1
    hh = 0.5 * h
    # stage 1: derivative at (s, t); R_IB from q
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    sx, sy, sz = qw * qx, qw * qy, qw * qz
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - sz)
    r02 = 2.0 * (xz + sy)
    r10 = 2.0 * (xy + sz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - sx)
    r20 = 2.0 * (xz - sy)
    r21 = 2.0 * (yz + sx)
    r22 = 1.0 - 2.0 * (xx + yy)
    an, ae, ad = vx - wn, vy - we, vz - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - C0) * bx + wz * Cy0
    fy = (f - C0) * by - wz * Cx0
    fz = f * bz - T0
    ax1 = (r00 * fx + r01 * fy + r02 * fz) * inv_m  # (1)
    ay1 = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az1 = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    if contact and az1 > 0.0:
        az1 = 0.0
    hx = j00 * wx + j01 * wy + j02 * wz
    hy = j10 * wx + j11 * wy + j12 * wz
    hz = j20 * wx + j21 * wy + j22 * wz
    mx = L0 - d_rot * wx - (wy * hz - wz * hy)  # (3)
    my = M0 - d_rot * wy - (wz * hx - wx * hz)
    mz = N0 + bx * Cy0 - by * Cx0 - wz * Crr0 - d_rot * wz - (wx * hy - wy * hx)
    dqw1 = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx1 = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy1 = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz1 = 0.5 * (qw * wz + qx * wy - qy * wx)
    dwx1 = i00 * mx + i01 * my + i02 * mz
    dwy1 = i10 * mx + i11 * my + i12 * mz
    dwz1 = i20 * mx + i21 * my + i22 * mz
    # stage 2 state: s + hh * k1
    vx2 = vx + hh * ax1
    vy2 = vy + hh * ay1
    vz2 = vz + hh * az1
    qw2 = qw + hh * dqw1
    qx2 = qx + hh * dqx1
    qy2 = qy + hh * dqy1
    qz2 = qz + hh * dqz1
    wx2 = wx + hh * dwx1
    wy2 = wy + hh * dwy1
    wz2 = wz + hh * dwz1
    # stage 2: derivative at (t + h/2, from k1); R_IB from q
    xx, yy, zz = qx2 * qx2, qy2 * qy2, qz2 * qz2
    xy, xz, yz = qx2 * qy2, qx2 * qz2, qy2 * qz2
    sx, sy, sz = qw2 * qx2, qw2 * qy2, qw2 * qz2
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - sz)
    r02 = 2.0 * (xz + sy)
    r10 = 2.0 * (xy + sz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - sx)
    r20 = 2.0 * (xz - sy)
    r21 = 2.0 * (yz + sx)
    r22 = 1.0 - 2.0 * (xx + yy)
    an, ae, ad = vx2 - wn, vy2 - we, vz2 - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - Cm) * bx + wz2 * Cym
    fy = (f - Cm) * by - wz2 * Cxm
    fz = f * bz - Tm
    ax2 = (r00 * fx + r01 * fy + r02 * fz) * inv_m  # (1)
    ay2 = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az2 = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    if contact and az2 > 0.0:
        az2 = 0.0
    hx = j00 * wx2 + j01 * wy2 + j02 * wz2
    hy = j10 * wx2 + j11 * wy2 + j12 * wz2
    hz = j20 * wx2 + j21 * wy2 + j22 * wz2
    mx = Lm - d_rot * wx2 - (wy2 * hz - wz2 * hy)  # (3)
    my = Mm - d_rot * wy2 - (wz2 * hx - wx2 * hz)
    mz = Nm + bx * Cym - by * Cxm - wz2 * Crrm - d_rot * wz2 - (wx2 * hy - wy2 * hx)
    dqw2 = -0.5 * (qx2 * wx2 + qy2 * wy2 + qz2 * wz2)
    dqx2 = 0.5 * (qw2 * wx2 + qy2 * wz2 - qz2 * wy2)
    dqy2 = 0.5 * (qw2 * wy2 - qx2 * wz2 + qz2 * wx2)
    dqz2 = 0.5 * (qw2 * wz2 + qx2 * wy2 - qy2 * wx2)
    dwx2 = i00 * mx + i01 * my + i02 * mz
    dwy2 = i10 * mx + i11 * my + i12 * mz
    dwz2 = i20 * mx + i21 * my + i22 * mz
    # stage 3 state: s + hh * k2
    vx3 = vx + hh * ax2
    vy3 = vy + hh * ay2
    vz3 = vz + hh * az2
    qw3 = qw + hh * dqw2
    qx3 = qx + hh * dqx2
    qy3 = qy + hh * dqy2
    qz3 = qz + hh * dqz2
    wx3 = wx + hh * dwx2
    wy3 = wy + hh * dwy2
    wz3 = wz + hh * dwz2
    # stage 3: derivative at (t + h/2, from k2); R_IB from q
    xx, yy, zz = qx3 * qx3, qy3 * qy3, qz3 * qz3
    xy, xz, yz = qx3 * qy3, qx3 * qz3, qy3 * qz3
    sx, sy, sz = qw3 * qx3, qw3 * qy3, qw3 * qz3
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - sz)
    r02 = 2.0 * (xz + sy)
    r10 = 2.0 * (xy + sz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - sx)
    r20 = 2.0 * (xz - sy)
    r21 = 2.0 * (yz + sx)
    r22 = 1.0 - 2.0 * (xx + yy)
    an, ae, ad = vx3 - wn, vy3 - we, vz3 - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - Cm) * bx + wz3 * Cym
    fy = (f - Cm) * by - wz3 * Cxm
    fz = f * bz - Tm
    ax3 = (r00 * fx + r01 * fy + r02 * fz) * inv_m  # (1)
    ay3 = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az3 = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    if contact and az3 > 0.0:
        az3 = 0.0
    hx = j00 * wx3 + j01 * wy3 + j02 * wz3
    hy = j10 * wx3 + j11 * wy3 + j12 * wz3
    hz = j20 * wx3 + j21 * wy3 + j22 * wz3
    mx = Lm - d_rot * wx3 - (wy3 * hz - wz3 * hy)  # (3)
    my = Mm - d_rot * wy3 - (wz3 * hx - wx3 * hz)
    mz = Nm + bx * Cym - by * Cxm - wz3 * Crrm - d_rot * wz3 - (wx3 * hy - wy3 * hx)
    dqw3 = -0.5 * (qx3 * wx3 + qy3 * wy3 + qz3 * wz3)
    dqx3 = 0.5 * (qw3 * wx3 + qy3 * wz3 - qz3 * wy3)
    dqy3 = 0.5 * (qw3 * wy3 - qx3 * wz3 + qz3 * wx3)
    dqz3 = 0.5 * (qw3 * wz3 + qx3 * wy3 - qy3 * wx3)
    dwx3 = i00 * mx + i01 * my + i02 * mz
    dwy3 = i10 * mx + i11 * my + i12 * mz
    dwz3 = i20 * mx + i21 * my + i22 * mz
    # stage 4 state: s + h * k3
    vx4 = vx + h * ax3
    vy4 = vy + h * ay3
    vz4 = vz + h * az3
    qw4 = qw + h * dqw3
    qx4 = qx + h * dqx3
    qy4 = qy + h * dqy3
    qz4 = qz + h * dqz3
    wx4 = wx + h * dwx3
    wy4 = wy + h * dwy3
    wz4 = wz + h * dwz3
    # stage 4: derivative at (t + h, from k3); R_IB from q
    xx, yy, zz = qx4 * qx4, qy4 * qy4, qz4 * qz4
    xy, xz, yz = qx4 * qy4, qx4 * qz4, qy4 * qz4
    sx, sy, sz = qw4 * qx4, qw4 * qy4, qw4 * qz4
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - sz)
    r02 = 2.0 * (xz + sy)
    r10 = 2.0 * (xy + sz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - sx)
    r20 = 2.0 * (xz - sy)
    r21 = 2.0 * (yz + sx)
    r22 = 1.0 - 2.0 * (xx + yy)
    an, ae, ad = vx4 - wn, vy4 - we, vz4 - wd
    bx = r00 * an + r10 * ae + r20 * ad
    by = r01 * an + r11 * ae + r21 * ad
    bz = r02 * an + r12 * ae + r22 * ad
    f = -c_fus * math.sqrt(bx * bx + by * by + bz * bz)
    fx = (f - C1) * bx + wz4 * Cy1
    fy = (f - C1) * by - wz4 * Cx1
    fz = f * bz - T1
    ax4 = (r00 * fx + r01 * fy + r02 * fz) * inv_m  # (1)
    ay4 = (r10 * fx + r11 * fy + r12 * fz) * inv_m
    az4 = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    if contact and az4 > 0.0:
        az4 = 0.0
    hx = j00 * wx4 + j01 * wy4 + j02 * wz4
    hy = j10 * wx4 + j11 * wy4 + j12 * wz4
    hz = j20 * wx4 + j21 * wy4 + j22 * wz4
    mx = L1 - d_rot * wx4 - (wy4 * hz - wz4 * hy)  # (3)
    my = M1 - d_rot * wy4 - (wz4 * hx - wx4 * hz)
    mz = N1 + bx * Cy1 - by * Cx1 - wz4 * Crr1 - d_rot * wz4 - (wx4 * hy - wy4 * hx)
    dqw4 = -0.5 * (qx4 * wx4 + qy4 * wy4 + qz4 * wz4)
    dqx4 = 0.5 * (qw4 * wx4 + qy4 * wz4 - qz4 * wy4)
    dqy4 = 0.5 * (qw4 * wy4 - qx4 * wz4 + qz4 * wx4)
    dqz4 = 0.5 * (qw4 * wz4 + qx4 * wy4 - qy4 * wx4)
    dwx4 = i00 * mx + i01 * my + i02 * mz
    dwy4 = i10 * mx + i11 * my + i12 * mz
    dwz4 = i20 * mx + i21 * my + i22 * mz
    h6 = h / 6.0
    return (
        px + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),  # (2)
        py + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
        pz + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
        vx + h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4),  # (1)
        vy + h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4),
        vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
        qw + h6 * (dqw1 + 2.0 * (dqw2 + dqw3) + dqw4),
        qx + h6 * (dqx1 + 2.0 * (dqx2 + dqx3) + dqx4),
        qy + h6 * (dqy1 + 2.0 * (dqy2 + dqy3) + dqy4),
        qz + h6 * (dqz1 + 2.0 * (dqz2 + dqz3) + dqz4),
        wx + h6 * (dwx1 + 2.0 * (dwx2 + dwx3) + dwx4),  # (3)
        wy + h6 * (dwy1 + 2.0 * (dwy2 + dwy3) + dwy4),
        wz + h6 * (dwz1 + 2.0 * (dwz2 + dwz3) + dwz4),
    )


def _make_rk4(veh):
    """One classical RK4 step of (v, q, w) and (2), the derivative of _make_derivative inlined.

    Inputs: state s (13: p, v, q, w), step h (s), propulsion (T, L, M, N) at the stage times
    0, h/2, h (p0, pm, p1), rotor-drag sums (C, Cx, Cy, Crr) at those times (d0, dm, d1), wind
    NED, contact flag. Output: the new 13-state as a list, quaternion not yet renormalised.
    Bit-identical to four `deriv` calls (same operations in the same order), ~2x faster.
    """
    K = _rigid_constants(veh)
    core = _rk4_core

    def rk4(s, h, p0, pm, p1, d0, dm, d1, wn, we, wd, contact):
        return list(core(s, h, p0, pm, p1, d0, dm, d1, wn, we, wd, contact, K))

    return rk4


def _sums_core(lam, u, B):
    """(T, L, M, N) = B_nu_omega Lambda u, (5) and (14), unrolled over the six rotors.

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


def _make_sums(veh: Vehicle):
    """sums(lam, u) = _sums_core(lam, u, B_nu_omega) for this vehicle."""
    B = tuple(veh.B_nu_omega.ravel().tolist())
    core = _sums_core

    def sums(lam, u):
        return core(lam, u, B)

    return sums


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


def _make_drag_sums(veh: Vehicle):
    """drag_sums(kl, uc, du, e) = _drag_core(kl, uc, du, e, R) for this vehicle."""
    R = _rotor_geometry(veh)
    core = _drag_core

    def drag_sums(kl, uc, du, e):
        return core(kl, uc, du, e, R)

    return drag_sums


def _specific_force_core(qw, qx, qy, qz, ax, ay, az):
    """R^T (ax, ay, az): NED acceleration less gravity to body FRD (m/s^2)."""
    r = (
        1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
        2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
        2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy),
    )  # fmt: skip
    return (
        r[0] * ax + r[3] * ay + r[6] * az,
        r[1] * ax + r[4] * ay + r[7] * az,
        r[2] * ax + r[5] * ay + r[8] * az,
    )


# -- compiled path (numba, optional; see hexftc/jit.py) ------------------------------------------
# The cores above run as they are under CPython (the reference) and compiled under numba.
# Params array P (float64): K (0:22), B_nu_omega (22:46), R (46:64), u_min (64:70),
# u_max - u_min (70:76), k_D (76). Work array W (float64, in/out): s (0:13), u (13:19),
# u_cmd (19:25), t_s (25), motor decay factor e (26), derivative at the end state (27:37),
# specific force FRD (37:40), rotor speeds sqrt(u) (40:46), nu_true (46:50).
_P_LEN, _W_LEN = 77, 50
_RK4_J = jit.njit(_rk4_core)
_DERIV_J = jit.njit(_deriv_core)
_SUMS_J = jit.njit(_sums_core)
_DRAG_J = jit.njit(_drag_core)
_SF_J = jit.njit(_specific_force_core)


def _step_kernel(W, ub, LK, P, n, h, e_half, e_full, zg, tilted):
    """`Plant.step`'s substep loop without wind, airborne: the same operations as the Python loop.

    ub (6) normalised commands (finite, checked by the caller); LK: lambda (6), k_D lambda (6);
    n substeps of h (s); e_half, e_full = exp(-h / (2 T_act)), exp(-h / T_act); zg ground z (m);
    tilted: R_33 < 0 at the start. Runs substeps until n are done, or stops before committing one
    that ends at or below the ground or changes the tilt state (the caller redoes it in Python).
    Writes s, t_s, e, u_cmd into W (and u and the end-state outputs when all n are done).
    Returns the number of substeps completed.
    """
    K, B, R = P[0:22], P[22:46], P[46:64]
    lam, kl = LK[0:6], LK[6:12]
    no_drag = P[76] == 0.0
    x0, x1, x2, x3, x4, x5 = ub
    m0, m1, m2, m3, m4, m5 = P[64:70]
    s0, s1, s2, s3, s4, s5 = P[70:76]
    # (15): u_cmd = u_min + (u_max - u_min) clip(u_bar)
    c0 = m0 + s0 * (0.0 if x0 < 0.0 else 1.0 if x0 > 1.0 else x0)
    c1 = m1 + s1 * (0.0 if x1 < 0.0 else 1.0 if x1 > 1.0 else x1)
    c2 = m2 + s2 * (0.0 if x2 < 0.0 else 1.0 if x2 > 1.0 else x2)
    c3 = m3 + s3 * (0.0 if x3 < 0.0 else 1.0 if x3 > 1.0 else x3)
    c4 = m4 + s4 * (0.0 if x4 < 0.0 else 1.0 if x4 > 1.0 else x4)
    c5 = m5 + s5 * (0.0 if x5 < 0.0 else 1.0 if x5 > 1.0 else x5)
    uc = (c0, c1, c2, c3, c4, c5)
    du = (W[13] - c0, W[14] - c1, W[15] - c2, W[16] - c3, W[17] - c4, W[18] - c5)
    Tc, Lc, Mc, Nc = _SUMS_J(lam, uc, B)  # (5), (14)
    dT, dL, dM, dN = _SUMS_J(lam, du, B)
    e0 = 1.0
    zero4 = (0.0, 0.0, 0.0, 0.0)
    drag0 = zero4 if no_drag else _DRAG_J(kl, uc, du, e0, R)
    drag1 = drag0
    settled = no_drag or (
        du[0] == 0.0 and du[1] == 0.0 and du[2] == 0.0
        and du[3] == 0.0 and du[4] == 0.0 and du[5] == 0.0
    )  # fmt: skip
    s = (W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7], W[8], W[9], W[10], W[11], W[12])
    t = W[25]
    k = 0
    while k < n:
        em, e1 = e0 * e_half, e0 * e_full
        if settled:
            dragm = drag0
        else:
            drag1 = _DRAG_J(kl, uc, du, e1, R)
            dragm = (
                0.5 * (drag0[0] + drag1[0]), 0.5 * (drag0[1] + drag1[1]),
                0.5 * (drag0[2] + drag1[2]), 0.5 * (drag0[3] + drag1[3]),
            )  # fmt: skip
        sn = _RK4_J(
            s, h,
            (Tc + dT * e0, Lc + dL * e0, Mc + dM * e0, Nc + dN * e0),
            (Tc + dT * em, Lc + dL * em, Mc + dM * em, Nc + dN * em),
            (Tc + dT * e1, Lc + dL * e1, Mc + dM * e1, Nc + dN * e1),
            drag0, dragm, drag1, 0.0, 0.0, 0.0, False, K,
        )  # fmt: skip
        qw, qx, qy, qz = sn[6], sn[7], sn[8], sn[9]
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        if sn[2] >= zg:
            break  # ground contact: Python
        if (1.0 - 2.0 * (qx * qx + qy * qy) < 0.0) != tilted:
            break  # tilt event (R_33 = cos(tilt) changes sign): Python
        s = (sn[0], sn[1], sn[2], sn[3], sn[4], sn[5], qw, qx, qy, qz, sn[10], sn[11], sn[12])
        t += h
        e0, drag0 = e1, drag1
        k += 1
    for i in range(13):
        W[i] = s[i]
    for i in range(6):
        W[19 + i] = uc[i]
    W[25] = t
    W[26] = e0
    if k < n:
        return k
    u = (c0 + du[0] * e0, c1 + du[1] * e0, c2 + du[2] * e0,
         c3 + du[3] * e0, c4 + du[4] * e0, c5 + du[5] * e0)  # fmt: skip
    # outputs at the end state (as Plant._eval_current, specific_force, trace_tuple compute them)
    nu = _SUMS_J(lam, u, B)
    dc = zero4 if no_drag else _DRAG_J(kl, u, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0, R)
    d = _DERIV_J(
        s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12],
        nu[0], nu[1], nu[2], nu[3], dc[0], dc[1], dc[2], dc[3], 0.0, 0.0, 0.0, False, K,
    )  # fmt: skip
    f = _SF_J(s[6], s[7], s[8], s[9], d[0], d[1], d[2] - K[1])
    for i in range(6):
        W[13 + i] = u[i]
        W[40 + i] = math.sqrt(u[i])
    for i in range(10):
        W[27 + i] = d[i]
    for i in range(3):
        W[37 + i] = f[i]
    for i in range(4):
        W[46 + i] = nu[i]
    return k


_STEP_J = jit.njit(_step_kernel)


class Plant:
    """Hexacopter physics. SI units; NED inertial, FRD body; rotors numbered 1..6 (paper Fig. 1).

    Construction: see the keyword list below; `wind` is None (still air), a `Wind`, or a dict of
    `Wind` keyword arguments (its seed defaults to this plant's `seed`).
    `step(u_bar, dt_s)` advances dt_s seconds holding the six normalised commands u_bar (15).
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
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed = {seed!r} must be an integer")
        self.seed = int(seed)
        self.integration_step_s = _scalar("integration_step_s", integration_step_s, 0.0, True)
        self.T_act_s = (
            veh.T_act_s if T_act_s is None else _scalar("T_act_s", T_act_s, 0.0, lo_open=True)
        )
        self.ground_z_m = _scalar("ground_z_m", ground_z_m)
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
        self._s = [px, py, pz, vx, vy, vz, *q, wx, wy, wz]
        if initial_rotor_speed_rad_s is None:
            w0 = veh.omega_min_rad_s if self._on_ground else veh.omega_hover_rad_s
            w_rot = (w0,) * N_ROTORS
        elif np.ndim(initial_rotor_speed_rad_s) == 0:
            w_rot = (_scalar("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, 0.0),) * 6
        else:
            w_rot = _vec("initial_rotor_speed_rad_s", initial_rotor_speed_rad_s, N_ROTORS)
            if min(w_rot) < 0.0:
                raise ValueError(f"initial_rotor_speed_rad_s = {w_rot!r} must be >= 0")
        self._u = [w * w for w in w_rot]  # squared rotor speeds, (rad/s)^2
        self._u_cmd = list(self._u)
        self._lam = [1.0] * N_ROTORS

        # -- constants for the hot path --------------------------------------------------------
        self._deriv = _make_derivative(veh)
        self._rk4 = _make_rk4(veh)
        self._sums_of = _make_sums(veh)
        self._drag_of = _make_drag_sums(veh)
        self._u_min = veh.u_min.tolist()
        self._u_span = (veh.u_max - veh.u_min).tolist()
        self._kD = veh.rotor_drag_k_D_N_s_m
        self._kl = [self._kD * lam for lam in self._lam]  # k_D lambda_i, N s/m
        self._exp_cache = (None, 0.0, 0.0)
        self._t_s = 0.0
        self._wind_ned = self._wind.wind_ned_m_s if self._wind is not None else (0.0, 0.0, 0.0)
        self._events: list[dict] = []
        self._crashed = False
        self._tilted = self._tilt_cos() < 0.0
        if self._tilted:
            self._record("crash", self._t_s, None)
        self._current = None  # cache of (derivative at the current state)
        self._sf = None  # cache of the specific force at the current state
        self._rot_nu = None  # cache of (sqrt(u) (6), nu_true (4)) at the current state

        # -- compiled path: one kernel call per step() without wind in the air ----------------
        self._jstep = _STEP_J if jit.use_jit() else None
        if self._jstep is not None:
            self._jp = np.array(
                [*_rigid_constants(veh), *veh.B_nu_omega.ravel().tolist(),
                 *_rotor_geometry(veh), *self._u_min, *self._u_span, self._kD],
                dtype=np.float64,
            )  # fmt: skip
            assert self._jp.shape == (_P_LEN,)
            self._jlk = np.array([*self._lam, *self._kl], dtype=np.float64)  # lambda, k_D lambda
            self._jw = np.zeros(_W_LEN)
            self._jub = np.zeros(N_ROTORS)
            self._jsync = False  # W holds s, u, t_s of the lists
            jK = self._jp[0:22]
            rk4_j, deriv_j = _RK4_J, _DERIV_J

            def rk4(s, h, p0, pm, p1, d0, dm, d1, wn, we, wd, contact):  # the Python loop's
                return list(rk4_j(tuple(s), h, p0, pm, p1, d0, dm, d1, wn, we, wd, contact, jK))

            def deriv(*a):
                return deriv_j(*a, jK)

            self._rk4, self._deriv = rk4, deriv

    # -- effectiveness (14) -------------------------------------------------------------------
    def set_effectiveness(self, rotor: int, value: float) -> None:
        """Set lambda of `rotor` (1..6) to `value` in [0, 1]; scales its thrust and drag, (14)."""
        if isinstance(rotor, bool) or not isinstance(rotor, (int, np.integer)):
            raise ValueError(f"rotor = {rotor!r} must be an integer 1..6")
        if not 1 <= rotor <= N_ROTORS:
            raise ValueError(f"rotor = {rotor!r} must be in 1..6")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"effectiveness value = {value!r} for rotor {rotor} must be a number")
        value = float(value)
        if not (0.0 <= value <= 1.0):
            raise ValueError(f"effectiveness value = {value!r} for rotor {rotor} not in [0, 1]")
        self._lam[int(rotor) - 1] = value
        self._kl[int(rotor) - 1] = self._kD * value
        if self._jstep is not None:
            self._jlk[int(rotor) - 1] = value
            self._jlk[int(rotor) + 5] = self._kl[int(rotor) - 1]
        self._current = self._sf = self._rot_nu = None

    @property
    def effectiveness(self) -> np.ndarray:
        """(6,) copy of lambda_1..6."""
        return np.array(self._lam)

    # -- stepping -----------------------------------------------------------------------------
    def _sums(self, u) -> tuple[float, float, float, float]:
        """(T, L, M, N) = B_nu_omega Lambda u for squared speeds u, (5) and (14)."""
        return self._sums_of(self._lam, u)

    def _drag_sums(self, uc, du, e) -> tuple[float, float, float, float]:
        """Rotor-drag sums (C, Cx, Cy, Crr) at squared speeds u = uc + du e."""
        if self._kD == 0.0:
            return 0.0, 0.0, 0.0, 0.0
        return self._drag_of(self._kl, uc, du, e)

    def step(self, u_bar, dt_s: float) -> None:
        """Advance by dt_s (s) holding the normalised commands u_bar (6, clipped to [0, 1]).

        Substeps of at most integration_step_s. Non-finite input -> ValueError.
        """
        if not (isinstance(dt_s, (int, float, np.floating)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s = {dt_s!r} must be finite and > 0")
        fast = type(u_bar) is np.ndarray and u_bar.dtype == np.float64 and u_bar.shape == (6,)
        if fast:
            ub = u_bar.tolist()  # fast path for the controller's output: same floats
        else:
            try:
                ub = list(map(float, u_bar))
            except (TypeError, ValueError):
                raise ValueError(f"u_bar = {u_bar!r} must be 6 numbers") from None
            if len(ub) != N_ROTORS:
                raise ValueError(f"u_bar has {len(ub)} entries, expected 6")
        x0, x1, x2, x3, x4, x5 = ub
        if (x0 + x1 + x2 + x3 + x4 + x5) * 0.0 != 0.0 and not all(map(math.isfinite, ub)):
            i = next(i for i, x in enumerate(ub) if not math.isfinite(x))
            raise ValueError(f"u_bar[{i}] (rotor {i + 1}) = {ub[i]!r} is not finite")
        n = max(1, math.ceil(dt_s / self.integration_step_s - 1e-9))
        h = dt_s / n
        key, e_half, e_full = self._exp_cache
        if key != (h, self.T_act_s):
            e_half = math.exp(-0.5 * h / self.T_act_s)
            e_full = e_half * e_half
            self._exp_cache = ((h, self.T_act_s), e_half, e_full)
        e0 = 1.0
        if self._jstep is not None and self._wind is None and not self._on_ground:
            w = self._jw
            if not self._jsync:
                w[0:13] = self._s
                w[13:19] = self._u
                w[25] = self._t_s
            if fast:
                ub_a = u_bar
            else:
                ub_a = self._jub
                ub_a[:] = ub
            k0 = self._jstep(w, ub_a, self._jlk, self._jp, n, h, e_half, e_full,
                             self.ground_z_m, self._tilted)  # fmt: skip
            v = w.tolist()
            self._s = v[0:13]
            self._t_s = v[25]
            if k0 == n:
                self._u = v[13:19]
                self._u_cmd = v[19:25]
                self._current = tuple(v[27:37])
                self._sf = (v[37], v[38], v[39])
                self._rot_nu = v[40:50]
                self._jsync = True
                return
            n -= k0  # the rest, from the substep that touches the ground or tilts, in Python
            e0 = v[26]
        # (15): u_cmd = u_min + (u_max - u_min) clip(u_bar)
        m0, m1, m2, m3, m4, m5 = self._u_min
        s0, s1, s2, s3, s4, s5 = self._u_span
        uc = [
            m0 + s0 * (0.0 if x0 < 0.0 else 1.0 if x0 > 1.0 else x0),
            m1 + s1 * (0.0 if x1 < 0.0 else 1.0 if x1 > 1.0 else x1),
            m2 + s2 * (0.0 if x2 < 0.0 else 1.0 if x2 > 1.0 else x2),
            m3 + s3 * (0.0 if x3 < 0.0 else 1.0 if x3 > 1.0 else x3),
            m4 + s4 * (0.0 if x4 < 0.0 else 1.0 if x4 > 1.0 else x4),
            m5 + s5 * (0.0 if x5 < 0.0 else 1.0 if x5 > 1.0 else x5),
        ]
        self._u_cmd = uc
        u0, u1, u2, u3, u4, u5 = self._u
        c0, c1, c2, c3, c4, c5 = uc
        du = [u0 - c0, u1 - c1, u2 - c2, u3 - c3, u4 - c4, u5 - c5]
        sums, lam = self._sums_of, self._lam
        Tc, Lc, Mc, Nc = sums(lam, uc)
        dT, dL, dM, dN = sums(lam, du)

        rk4 = self._rk4
        wind = self._wind
        zg = self.ground_z_m
        s = self._s
        no_drag = self._kD == 0.0
        drag_of, kl = self._drag_of, self._kl
        drag0 = drag1 = (0.0, 0.0, 0.0, 0.0) if no_drag else drag_of(kl, uc, du, e0)
        motors_settled = no_drag or not any(du)  # drag sums constant
        for _ in range(n):
            em, e1 = e0 * e_half, e0 * e_full
            # drag coefficients (sqrt u) at h/2 by averaging the ends: O(h^2), see docstring
            if motors_settled:
                dragm = drag0
            else:
                drag1 = drag_of(kl, uc, du, e1)
                d0c, d0x, d0y, d0r = drag0
                d1c, d1x, d1y, d1r = drag1
                dragm = (0.5 * (d0c + d1c), 0.5 * (d0x + d1x), 0.5 * (d0y + d1y), 0.5 * (d0r + d1r))
            if wind is not None:
                w_old = self._wind_ned
                airspeed = math.sqrt(
                    (s[3] - w_old[0]) ** 2 + (s[4] - w_old[1]) ** 2 + (s[5] - w_old[2]) ** 2
                )
                wn, we, wd = self._wind_ned = wind.step(h, airspeed, zg - s[2])
            else:
                wn = we = wd = 0.0
            contact = self._on_ground
            # RK4; motor state exact at each stage time (0, h/2, h/2, h)
            s_new = rk4(
                s, h,
                (Tc + dT * e0, Lc + dL * e0, Mc + dM * e0, Nc + dN * e0),
                (Tc + dT * em, Lc + dL * em, Mc + dM * em, Nc + dN * em),
                (Tc + dT * e1, Lc + dL * e1, Mc + dM * e1, Nc + dN * e1),
                drag0, dragm, drag1, wn, we, wd, contact,
            )  # fmt: skip
            qw, qx, qy, qz = s_new[6:10]
            qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            s_new[6] = qw / qn
            s_new[7] = qx / qn
            s_new[8] = qy / qn
            s_new[9] = qz / qn
            if s_new[2] >= zg or contact:
                self._contact(s, s_new, h, Tc + dT * e1)
            s = self._s = s_new
            self._t_s += h
            e0, drag0 = e1, drag1
            tilted = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8]) < 0.0  # R_33 = cos(tilt) < 0
            if tilted != self._tilted:
                self._tilted = tilted
                if tilted:
                    self._record("crash", self._t_s, None)
        d0, d1, d2, d3, d4, d5 = du
        self._u = [
            c0 + d0 * e0,
            c1 + d1 * e0,
            c2 + d2 * e0,
            c3 + d3 * e0,
            c4 + d4 * e0,
            c5 + d5 * e0,
        ]
        self._current = self._sf = self._rot_nu = None
        self._jsync = False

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
            t_imp = self._t_s + frac * h
            self._record("touchdown", t_imp, v_imp)
            if v_imp > self.crash_impact_speed_m_s:
                self._record("crash", t_imp, v_imp)
            self._on_ground = True
        s1[2] = zg
        if s1[5] > 0.0:
            s1[5] = 0.0
        # Coulomb friction mu * N / m on horizontal velocity, N / m from the clamped reaction
        r22 = 1.0 - 2.0 * (s1[7] * s1[7] + s1[8] * s1[8])
        normal_acc = max(G_M_S2 - r22 * T_N / self.vehicle.mass_kg, 0.0)
        vh = math.hypot(s1[3], s1[4])
        dv = self.ground_friction_coeff * normal_acc * h
        if vh <= dv:
            s1[0], s1[1], s1[3], s1[4] = s0[0], s0[1], 0.0, 0.0  # static: stays put
        else:
            f = 1.0 - dv / vh
            s1[3] *= f
            s1[4] *= f
        d = math.exp(-h / self.ground_rate_damping_time_s)
        s1[10] *= d
        s1[11] *= d
        s1[12] *= d

    def _tilt_cos(self) -> float:
        s = self._s
        return 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])  # R_33 = cos(tilt)

    def _record(self, kind: str, t_s: float, impact_speed_m_s) -> None:
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, self._tilt_cos()))))
        self._events.append(
            {"t_s": t_s, "kind": kind, "impact_speed_m_s": impact_speed_m_s, "tilt_deg": tilt}
        )
        if kind == "crash":
            self._crashed = True

    # -- outputs ------------------------------------------------------------------------------
    def _eval_current(self):
        if self._current is None:
            s = self._s
            zero = [0.0] * N_ROTORS
            self._current = self._deriv(
                *s[3:],
                *self._sums(self._u),
                *self._drag_sums(self._u, zero, 0.0),
                *self._wind_ned,
                self._on_ground,
            )
        return self._current

    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def state(self) -> PlantState:
        s = self._s
        return PlantState(
            t_s=self._t_s,
            position_ned_m=np.array(s[0:3]),
            velocity_ned_m_s=np.array(s[3:6]),
            quaternion_wxyz=np.array(s[6:10]),
            omega_body_rad_s=np.array(s[10:13]),
            rotor_speed_rad_s=np.sqrt(np.array(self._u)),
        )

    def state_tuple(self) -> tuple[float, ...]:
        """The state as 13 floats, no arrays (cheap, for sensors and traces): position NED (m),
        velocity NED (m/s), quaternion wxyz (body FRD -> NED), body rates FRD (rad/s)."""
        return tuple(self._s)

    def trace_tuple(self) -> tuple[float, ...]:
        """Everything a trace row records of the plant, as 32 floats (no arrays):
        `state_tuple()` (13), lambda (6), rotor speeds sqrt(u) (6, rad/s), nu_true (4: T in N,
        L, M, N in N m), wind NED of the last substep (3, m/s). Equal to the array properties."""
        tail = self._rot_nu
        if tail is None:
            sqrt = math.sqrt
            u0, u1, u2, u3, u4, u5 = u = self._u
            tail = self._rot_nu = [
                sqrt(u0), sqrt(u1), sqrt(u2), sqrt(u3), sqrt(u4), sqrt(u5),
                *self._sums_of(self._lam, u),
            ]  # fmt: skip
        return (*self._s, *self._lam, *tail, *self._wind_ned)

    @property
    def specific_force_frd_m_s2(self) -> tuple[float, float, float]:
        """Ideal accelerometer reading (m/s^2, body FRD): non-gravitational force / m, including
        the ground reaction when resting. R^T (a - g e_z)."""
        sf = self._sf
        if sf is None:
            d = self._eval_current()
            s = self._s
            sf = self._sf = _specific_force_core(s[6], s[7], s[8], s[9], d[0], d[1], d[2] - G_M_S2)
        return sf

    @property
    def omega_dot_body_rad_s2(self) -> tuple[float, float, float]:
        """Angular acceleration (rad/s^2, body) at the current state, from (3)."""
        d = self._eval_current()
        return (d[7], d[8], d[9])

    @property
    def nu_true(self) -> np.ndarray:
        """(4,) actual (T in N, L, M, N in N m) = B_nu_omega Lambda u from the rotor states."""
        return np.array(self._sums(self._u))

    @property
    def u_true(self) -> np.ndarray:
        """(6,) actual squared rotor speeds u = omega^2, (rad/s)^2."""
        return np.array(self._u)

    @property
    def wind_ned_m_s(self) -> np.ndarray:
        """(3,) wind NED (m/s) of the last substep."""
        return np.array(self._wind_ned)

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
