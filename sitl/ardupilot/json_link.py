"""ArduPilot's JSON physics link, pure: the servo datagram in, the state line out.

ArduPilot SITL (`--model JSON`, libraries/SITL/SIM_JSON.cpp) sends one UDP datagram per physics
step: little-endian uint16 magic, uint16 frame_rate (Hz, SIM_RATE_HZ), uint32 frame_count,
then 16 uint16 pwm values (magic 18458, 40 bytes) or 32 (magic 29569, 72 bytes, with
SERVO_32_ENABLE); pwm[k] (us) is SERVO k+1. It waits for one line of JSON back, to the
datagram's source address, ending in a newline. Its parser looks keys up by substring and
reads a value right after `"key":`, vectors as `[a,b,c]`, so the line is compact: no space
after a colon. Keys used here: timestamp (s, physics time; a step outside (0, 0.1) s is not
taken, a step back is a physics reset), imu.gyro (rad/s, body FRD), imu.accel_body (m/s^2,
specific force in body FRD: level at rest [0, 0, -g]), position (m, NED from home), velocity
(m/s, NED), quaternion [w, x, y, z] (body FRD -> NED), no_time_sync (1: do not pace the
answers to the wall clock: as fast as they come).

Frames: the plant's body is ours; ArduPilot's body axes are turned by the motor map's yaw
offset beta (`frames.MotorMap`): v_AP = Rz(-beta) v_ours for body vectors, q_AP = q_ours (x)
qz(beta). Position and velocity (NED) are the same for both.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAGIC_16, MAGIC_32 = 18458, 29569
_HEAD = struct.Struct("<HHI")
_PWM16 = struct.Struct("<16H")
_PWM32 = struct.Struct("<32H")
SIZE_16 = _HEAD.size + _PWM16.size  # 40 bytes
SIZE_32 = _HEAD.size + _PWM32.size  # 72 bytes
DEFAULT_PORT = 9002  # + 10 * instance (ArduPilot's -I)


@dataclass(frozen=True)
class ServoPacket:
    """One servo datagram: frame rate (Hz), frame count, pwm (us) of SERVO1.. in order."""

    frame_rate_hz: int
    frame_count: int
    pwm: tuple[int, ...]


def pack_servo(frame_rate_hz: int, frame_count: int, pwm) -> bytes:
    """The datagram ArduPilot sends (tests and stand-ins): 16 pwm -> magic 18458, 32 -> 29569."""
    pwm = tuple(int(p) for p in pwm)
    if len(pwm) == 16:
        return _HEAD.pack(MAGIC_16, frame_rate_hz, frame_count) + _PWM16.pack(*pwm)
    if len(pwm) == 32:
        return _HEAD.pack(MAGIC_32, frame_rate_hz, frame_count) + _PWM32.pack(*pwm)
    raise ValueError(f"{len(pwm)} pwm values: ArduPilot sends 16 or 32")


def parse_servo(data: bytes) -> ServoPacket:
    """The datagram's fields; ValueError (one line) for anything else."""
    if len(data) < _HEAD.size:
        raise ValueError(f"servo datagram of {len(data)} bytes: too short")
    magic, rate, count = _HEAD.unpack_from(data)
    if magic == MAGIC_16:
        size, body = SIZE_16, _PWM16
    elif magic == MAGIC_32:
        size, body = SIZE_32, _PWM32
    else:
        raise ValueError(f"servo datagram magic {magic}: not {MAGIC_16} or {MAGIC_32}")
    if len(data) != size:
        raise ValueError(f"servo datagram magic {magic} of {len(data)} bytes: expected {size}")
    if rate == 0:
        raise ValueError("servo datagram frame_rate 0")
    return ServoPacket(rate, count, body.unpack_from(data, _HEAD.size))


def _f(x: float) -> str:
    return repr(float(x))


def state_line(t_s, gyro_frd, accel_frd, position_ned, velocity_ned, quat_wxyz) -> bytes:
    """The JSON line ArduPilot reads (units and frames in the module docstring)."""
    g, a, p, v, q = gyro_frd, accel_frd, position_ned, velocity_ned, quat_wxyz
    return (
        f'{{"timestamp":{_f(t_s)},"imu":{{"gyro":[{_f(g[0])},{_f(g[1])},{_f(g[2])}],'
        f'"accel_body":[{_f(a[0])},{_f(a[1])},{_f(a[2])}]}},'
        f'"position":[{_f(p[0])},{_f(p[1])},{_f(p[2])}],'
        f'"velocity":[{_f(v[0])},{_f(v[1])},{_f(v[2])}],'
        f'"quaternion":[{_f(q[0])},{_f(q[1])},{_f(q[2])},{_f(q[3])}],'
        '"no_time_sync":1}\n'
    ).encode()


@dataclass(frozen=True)
class BodyTurn:
    """The turn from our body axes to ArduPilot's, by beta (deg) about body z: body vectors
    v_AP = Rz(-beta) v, quaternions q_AP = q (x) qz(beta)."""

    yaw_offset_deg: float = 0.0

    def __post_init__(self) -> None:
        b = math.radians(self.yaw_offset_deg)
        object.__setattr__(self, "_c", math.cos(b))
        object.__setattr__(self, "_s", math.sin(b))
        object.__setattr__(self, "_qc", math.cos(0.5 * b))
        object.__setattr__(self, "_qs", math.sin(0.5 * b))

    def vector(self, v) -> tuple[float, float, float]:
        """A body FRD vector of ours in ArduPilot's body axes: Rz(beta)^T v."""
        c, s = self._c, self._s
        return (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])

    def quaternion(self, q) -> tuple[float, float, float, float]:
        """Body -> NED of ArduPilot's axes: q (x) (cos b/2, 0, 0, sin b/2)."""
        w, x, y, z = q
        c, s = self._qc, self._qs
        return (w * c - z * s, x * c + y * s, y * c - x * s, z * c + w * s)


def plant_state_line(state13, specific_force_frd, t_s: float, turn: BodyTurn) -> bytes:
    """The line for a plant's `state_tuple()` (p NED, v NED, q wxyz, w FRD) and specific force
    (body FRD), in ArduPilot's body axes."""
    s = state13
    return state_line(
        t_s,
        turn.vector(s[10:13]),
        turn.vector(specific_force_frd),
        s[0:3],
        s[3:6],
        turn.quaternion(s[6:10]),
    )
