"""Attitude maths shared by plant and controller: scalar code on 3-vectors and quaternions.

Conventions: quaternion (w, x, y, z), Hamilton product, q maps body FRD to inertial NED
(v_ned = R(q) v_frd, R = R_IB of the paper). Euler angles are ZYX (yaw, pitch, roll), used only
at interfaces (MAVLink ATTITUDE) and for display. Functions take and return plain floats/tuples:
on 3-vectors this is several times faster than numpy calls (np.cross costs ~17 us here).
Functions marked `@jit.core` are also callable from compiled kernels (hexftc.model.jit).
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.model import jit


@jit.core
def cross(a, b) -> tuple[float, float, float]:
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@jit.core
def norm(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@jit.core
def quat_multiply(p, q) -> tuple[float, float, float, float]:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


@jit.core
def quat_normalize(q) -> tuple[float, float, float, float]:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@jit.core
def rot_from_quat(qw, qx, qy, qz) -> tuple:
    """R_IB(q) as a row-major 9-tuple (body FRD -> NED): the one R(q) formula of the tree.

    A scalar core (`jit.core`): plain Python for CPython, compiled into the kernels that call
    it (the attitude loop; the plant inlines a twin, `jit.twins`). Every caller depends on this
    exact operation order (bit-identical results): do not reorder.
    """
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    sx, sy, sz = qw * qx, qw * qy, qw * qz
    return (
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - sz), 2.0 * (xz + sy),
        2.0 * (xy + sz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - sx),
        2.0 * (xz - sy), 2.0 * (yz + sx), 1.0 - 2.0 * (xx + yy),
    )  # fmt: skip


def quat_to_rot(q) -> tuple:
    """R_IB as a row-major tuple of 9 floats (body -> NED), `rot_from_quat` of q = (w, x, y, z)."""
    return rot_from_quat(q[0], q[1], q[2], q[3])


@jit.core
def rot_apply(R, v) -> tuple[float, float, float]:
    """R v for R a row-major 9-tuple."""
    return (
        R[0] * v[0] + R[1] * v[1] + R[2] * v[2],
        R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
        R[6] * v[0] + R[7] * v[1] + R[8] * v[2],
    )


@jit.core
def rot_apply_T(R, v) -> tuple[float, float, float]:
    """R^T v for R a row-major 9-tuple."""
    return (
        R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
        R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
        R[2] * v[0] + R[5] * v[1] + R[8] * v[2],
    )


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple:
    """ZYX Euler angles to quaternion (body -> NED)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@jit.core
def euler_to_rot(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple:
    """R_IB (row-major 9-tuple) of ZYX Euler angles: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )  # fmt: skip


@jit.core
def quat_to_euler(q) -> tuple[float, float, float]:
    """Quaternion to ZYX Euler (roll, pitch, yaw) in rad; pitch clamped at +-90 deg. A scalar
    core: the AHRS model's kernel (sitl/sensors.py) calls it compiled; do not reorder."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@jit.core
def quat_from_rotvec(phi) -> tuple[float, float, float, float]:
    """Quaternion of the rotation vector phi (rad), exact for any angle."""
    a = norm(phi)
    if a < 1e-12:
        return quat_normalize((1.0, 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]))
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * phi[0], s * phi[1], s * phi[2])


def quat_from_rot(R) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a row-major rotation matrix R (Shepperd's method)."""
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


def quats_to_euler_array(q_wxyz: np.ndarray) -> np.ndarray:
    """Vectorised quat_to_euler for an (N, 4) array: (N, 3) roll, pitch, yaw in rad."""
    w, x, y, z = (q_wxyz[:, i] for i in range(4))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)
