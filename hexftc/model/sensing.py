"""Sensor samples as the controller receives them: the content of the MAVLink messages.

The plant's sensor models (`sitl.sensors`) produce these; the in-process simulator hands them to
the controller directly, the MAVLink shells encode/decode them (HIGHRES_IMU, ATTITUDE,
GLOBAL_POSITION_INT). Values are already quantised as on the wire (`quantize_*`), so an
in-process run and a lockstep MAVLink run feed the controller identical numbers.

The barometer rides in HIGHRES_IMU (`abs_pressure`, `pressure_alt`, `temperature`, flagged in
`fields_updated`), so it is part of `ImuSample` (`baro`, None when no new reading). Its altitude
is the ISA pressure altitude (`isa_altitude_m`), as an autopilot computes `pressure_alt`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# International Standard Atmosphere, troposphere (ICAO Doc 7488; as PX4 / ArduPilot use it).
ISA_P0_PA = 101325.0  # sea-level pressure
ISA_T0_K = 288.15  # sea-level temperature
ISA_LAPSE_K_M = 0.0065  # temperature lapse rate
ISA_EXPONENT = 5.255877  # g M / (R L)


def isa_pressure_pa(alt_m: float) -> float:
    """Static pressure (Pa) at pressure altitude alt_m (m above mean sea level), ISA."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude (m) of a static pressure (Pa): the inverse of `isa_pressure_pa`."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


def isa_temperature_c(alt_m: float) -> float:
    """ISA air temperature (deg C) at pressure altitude alt_m."""
    return ISA_T0_K - ISA_LAPSE_K_M * alt_m - 273.15


@dataclass(slots=True)
class BaroSample:
    """The barometer fields of HIGHRES_IMU (float32 on the wire): a new reading."""

    abs_pressure_hpa: float
    pressure_alt_m: float  # ISA pressure altitude of abs_pressure, m above mean sea level
    temperature_c: float


@dataclass(slots=True)
class ImuSample:
    """HIGHRES_IMU: specific force and angular rate, body FRD; `baro` when a new barometer
    reading came with it (fields_updated bits 9, 11, 12), else None."""

    time_us: int
    accel_frd_m_s2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]
    baro: BaroSample | None = None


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


def quantize_baro(b: BaroSample | None) -> BaroSample | None:
    """As HIGHRES_IMU carries it: float32 fields."""
    if b is None:
        return None
    return BaroSample(_f32(b.abs_pressure_hpa), _f32(b.pressure_alt_m), _f32(b.temperature_c))


def baro_from_pressure(pressure_pa: float) -> BaroSample:
    """The reading of a sensor whose compensated output is `pressure_pa` (Pa) with the air at
    ISA temperature, quantised as on the wire: hPa, ISA altitude and deg C as float32."""
    alt = isa_altitude_m(pressure_pa)
    return BaroSample(_f32(pressure_pa / 100.0), _f32(alt), _f32(isa_temperature_c(alt)))


def quantize_imu(s: ImuSample) -> ImuSample:
    """As HIGHRES_IMU carries it: float32 fields."""
    return ImuSample(
        s.time_us,
        (_f32(s.accel_frd_m_s2[0]), _f32(s.accel_frd_m_s2[1]), _f32(s.accel_frd_m_s2[2])),
        (_f32(s.gyro_frd_rad_s[0]), _f32(s.gyro_frd_rad_s[1]), _f32(s.gyro_frd_rad_s[2])),
        quantize_baro(s.baro),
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
