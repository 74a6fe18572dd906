"""Sensor samples as the controller receives them: the content of the MAVLink messages.

The plant's sensor models (`sitl.sensors`) produce these; the in-process simulator hands them to
the controller directly, the MAVLink shells encode/decode them (HIGHRES_IMU, ATTITUDE,
GLOBAL_POSITION_INT). Values are already quantised as on the wire (`quantize_*`), so an
in-process run and a lockstep MAVLink run feed the controller identical numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class ImuSample:
    """HIGHRES_IMU: specific force and angular rate, body FRD."""

    time_us: int
    accel_frd_m_s2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]


@dataclass(slots=True)
class AttitudeSample:
    """ATTITUDE: AHRS Euler angles ZYX (rad) and body rates (rad/s)."""

    time_us: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(slots=True)
class GpsSample:
    """GLOBAL_POSITION_INT: WGS-84 position and NED velocity.

    `time_us` is the time of validity of the fix (when it was true), not of its arrival; the
    navigation filter uses the difference to compensate the receiver latency.
    """

    time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # above mean sea level (we use the WGS-84 ellipsoid height)
    vel_ned_m_s: tuple[float, float, float]


def _f32(x: float) -> float:
    return float(np.float32(x))


def quantize_imu(s: ImuSample) -> ImuSample:
    """As HIGHRES_IMU carries it: float32 fields."""
    return ImuSample(
        s.time_us,
        (_f32(s.accel_frd_m_s2[0]), _f32(s.accel_frd_m_s2[1]), _f32(s.accel_frd_m_s2[2])),
        (_f32(s.gyro_frd_rad_s[0]), _f32(s.gyro_frd_rad_s[1]), _f32(s.gyro_frd_rad_s[2])),
    )


def quantize_attitude(s: AttitudeSample) -> AttitudeSample:
    """As ATTITUDE carries it: float32 angles, time in ms."""
    t_us = (s.time_us // 1000) * 1000
    return AttitudeSample(t_us, _f32(s.roll_rad), _f32(s.pitch_rad), _f32(s.yaw_rad))


def quantize_gps(s: GpsSample) -> GpsSample:
    """As GLOBAL_POSITION_INT carries it: degE7, mm, cm/s, time in ms."""
    return GpsSample(
        (s.time_us // 1000) * 1000,
        round(s.lat_deg * 1e7) / 1e7,
        round(s.lon_deg * 1e7) / 1e7,
        round(s.alt_m * 1000.0) / 1000.0,
        tuple(round(v * 100.0) / 100.0 for v in s.vel_ned_m_s),
    )
