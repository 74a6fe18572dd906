"""MAVLink 2 wire format of the SITL pair: encode/decode and validation of its messages, the fast
framing of the 333 Hz ones, and the datagram parser. No sockets (those are `hexftc.link.transport`).

Shared by the plant process (`sitl.autopilot.node`) and the companion (`hexftc.companion.process`).
Sensor samples (`hexftc.model.sensing`) map 1:1 onto HIGHRES_IMU, ATTITUDE and GLOBAL_POSITION_INT;
the normalised rotor commands u_bar (eq. 15) of the vehicle's N rotors onto
ACTUATOR_OUTPUT_STATUS.actuator[0..N-1], its `active` bitmask the N low bits.
Decoders validate: a non-finite or out-of-range field raises `MavlinkInputError` naming it, so
the shells drop and count bad traffic instead of passing a NaN on. Dialect: MAVLink 2 `common`
(`mavlink2`, from `hexftc.link.mavlink_compat`, the one place that uses pymavlink internals).
"""

from __future__ import annotations

import hashlib
import math
import operator
import struct
import time

from hexftc.link.mavlink_compat import (
    MessageLayout,
    crc16,
    crc_checks_enabled,
    mark_decoded,
    mavlink2,
    reset_parser,
)
from hexftc.model.config import MAX_TARGET_DISTANCE_M, MAX_YAW_RATE_RAD_S  # as scenarios
from hexftc.model.sensing import AttitudeSample, BaroSample, GpsSample, ImuSample

SYSID = 1
COMPID_PLANT = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
COMPID_COMPANION = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
PERIOD_US = 3000  # control / sensor period of the pair, us
MAX_MOTORS = 32  # ACTUATOR_OUTPUT_STATUS.actuator holds 32 outputs


def active_mask(n_motors: int) -> int:
    """ACTUATOR_OUTPUT_STATUS.active for n motors: actuator[0..n-1] used (0x3f for six)."""
    return (1 << n_motors) - 1


# SET_POSITION_TARGET_LOCAL_NED: position valid, velocity/accel/yaw ignored, yaw rate valid.
POS_YAWRATE_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
_POS_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_isfinite = math.isfinite


class MavlinkInputError(ValueError):
    """A received MAVLink message has a malformed or out-of-range field."""


def make_mav(src_system: int, src_component: int) -> mavlink2.MAVLink:
    """A MAVLink 2 encoder/parser without a file; parse errors become BAD_DATA messages."""
    mav = mavlink2.MAVLink(None, src_system, src_component)
    mav.robust_parsing = True
    return mav


def signing_timestamp_now() -> int:
    """MAVLink 2 signing time: 10 us units since 2015-01-01 00:00:00 UTC."""
    return max(0, int((time.time() - 1_420_070_400) * 1e5))


def pack(mav: mavlink2.MAVLink, msg) -> bytes:
    """Serialise `msg` with `mav`'s ids and next sequence number (what `mav.send` does); a
    signing `mav`'s timestamp is kept at the clock at least (pymavlink only adds 1 a packet,
    and a stream that falls 60 s behind is refused by a ground station that joins late).
    Message types without strings are framed here (`_Wire`, the bytes of pymavlink's `pack`;
    `msg` itself is left as encoded, no `_msgbuf` set); the others by pymavlink."""
    w = _layout(type(msg))
    if w is not None:  # the same bytes, framed here (`_Wire`): no pymavlink header objects
        return w.frame(mav, w.payload.pack(*w.values(msg)))
    if mav.signing.sign_outgoing:
        mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now())
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


_LAYOUTS: dict = {}


def _layout(cls):
    """The `_Wire` of a message class, or None where `MessageLayout` does not apply (strings,
    reordered fields: pymavlink packs those); cached per class."""
    try:
        return _LAYOUTS[cls]
    except KeyError:
        pass
    try:
        w = _Wire(cls)
    except (TypeError, AttributeError):
        w = None
    _LAYOUTS[cls] = w
    return w


# ---------------------------------------------------------------- sensor samples


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not _isfinite(v):
            raise MavlinkInputError(f"{name} = {v!r} is not finite")


# HIGHRES_IMU.fields_updated: bits 0..5 x/y/z acc, x/y/z gyro; with a barometer reading also
# abs_pressure (bit 9), pressure_alt (bit 11) and temperature (bit 12).
IMU_FIELDS = 0x3F
BARO_FIELDS = (
    mavlink2.HIGHRES_IMU_UPDATED_ABS_PRESSURE
    | mavlink2.HIGHRES_IMU_UPDATED_PRESSURE_ALT
    | mavlink2.HIGHRES_IMU_UPDATED_TEMPERATURE
)
MAX_ABS_PRESSURE_HPA = 1200.0  # the MS5611's range is 10..1200 mbar
MAX_PRESSURE_ALT_M = 50000.0


def _baro_fields(imu: ImuSample) -> tuple[float, float, float, int]:
    """(abs_pressure hPa, pressure_alt m, temperature C, fields_updated) of a sample."""
    b = imu.baro
    if b is None:
        return 0.0, 0.0, 0.0, IMU_FIELDS
    return b.abs_pressure_hpa, b.pressure_alt_m, b.temperature_c, IMU_FIELDS | BARO_FIELDS


def imu_to_msg(mav, imu: ImuSample, instance: int = 0):
    """HIGHRES_IMU: time_usec = sample time, acc (m/s^2) and gyro (rad/s) body FRD, and a
    barometer reading (abs_pressure hPa, pressure_alt m, temperature C) when `imu.baro`;
    `id` = the IMU `instance` (0 primary, 1 second: pymavlink's instance field)."""
    a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
    p, h, temp, bits = _baro_fields(imu)
    return mav.highres_imu_encode(
        imu.time_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, p, 0.0, h, temp, bits,
        instance,
    )  # fmt: skip


def msg_to_imu(msg) -> ImuSample:
    """HIGHRES_IMU -> ImuSample (float32 values as the wire carries them); `baro` set when
    fields_updated flags abs_pressure and pressure_alt. The instance is `msg.id`."""
    return _imu(
        msg.time_usec, msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro,
        msg.fields_updated, msg.abs_pressure, msg.pressure_alt, msg.temperature,
    )  # fmt: skip


def imu_from_values(t: tuple) -> ImuSample:
    """`msg_to_imu` of a raw HIGHRES_IMU (`DatagramParser.parse(..., raw_ids)`: its payload
    values in wire order): the same sample, the same errors."""
    return _imu(t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[14], t[10], t[12], t[13])


def _imu(time_usec, ax, ay, az, gx, gy, gz, fields_updated, p, h, temp) -> ImuSample:
    a = (ax, ay, az)
    g = (gx, gy, gz)
    if (ax + ay + az + gx + gy + gz) * 0.0 != 0.0:  # a NaN or inf among them
        _finite("HIGHRES_IMU.acc", *a)
        _finite("HIGHRES_IMU.gyro", *g)
    baro = None
    if fields_updated & BARO_FIELDS == BARO_FIELDS:
        if not (_isfinite(p) and 0.0 < p <= MAX_ABS_PRESSURE_HPA):
            raise MavlinkInputError(f"HIGHRES_IMU.abs_pressure = {p!r} hPa is out of range")
        if not (_isfinite(h) and abs(h) <= MAX_PRESSURE_ALT_M):
            raise MavlinkInputError(f"HIGHRES_IMU.pressure_alt = {h!r} m is out of range")
        _finite("HIGHRES_IMU.temperature", temp)
        baro = BaroSample(p, h, temp)
    return ImuSample(int(time_usec), a, g, baro)


def attitude_to_msg(mav, att: AttitudeSample, gyro_frd_rad_s=(0.0, 0.0, 0.0)):
    """ATTITUDE: time_boot_ms (sample time, ms), Euler ZYX (rad), body rates (rad/s)."""
    g = gyro_frd_rad_s
    return mav.attitude_encode(
        att.time_us // 1000, att.roll_rad, att.pitch_rad, att.yaw_rad, g[0], g[1], g[2]
    )


def msg_to_attitude(msg) -> AttitudeSample:
    """ATTITUDE -> AttitudeSample; angles must be finite and within +-2 pi."""
    return _attitude(msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw)


def attitude_from_values(t: tuple) -> AttitudeSample:
    """`msg_to_attitude` of a raw ATTITUDE (payload values in wire order)."""
    return _attitude(t[0], t[1], t[2], t[3])


def _attitude(time_boot_ms, r, p, y) -> AttitudeSample:
    if not (abs(r) <= _ANGLE_MAX and abs(p) <= _ANGLE_MAX and abs(y) <= _ANGLE_MAX):  # NaN too
        for name, v in (("roll", r), ("pitch", p), ("yaw", y)):
            if not (_isfinite(v) and abs(v) <= _ANGLE_MAX):
                raise MavlinkInputError(f"ATTITUDE.{name} = {v!r} is out of range")
    return AttitudeSample(int(time_boot_ms) * 1000, r, p, y)


_ANGLE_MAX = 2.0 * math.pi + 1e-6  # ATTITUDE angles, rad


def _i16(name: str, x: float) -> int:
    v = round(x)
    if not -32768 <= v <= 32767:
        raise MavlinkInputError(f"{name} = {x!r} does not fit GLOBAL_POSITION_INT int16")
    return v


def gps_to_msg(mav, gps: GpsSample, home_alt_m: float = 0.0):
    """GLOBAL_POSITION_INT: time_boot_ms = time of validity, degE7, mm (MSL, above home), cm/s."""
    _finite("GpsSample", gps.lat_deg, gps.lon_deg, gps.alt_m, *gps.vel_ned_m_s)
    v = gps.vel_ned_m_s
    course = math.degrees(math.atan2(v[1], v[0])) % 360.0
    return mav.global_position_int_encode(
        gps.time_us // 1000,
        round(gps.lat_deg * 1e7),
        round(gps.lon_deg * 1e7),
        round(gps.alt_m * 1000.0),
        round((gps.alt_m - home_alt_m) * 1000.0),
        _i16("vx", v[0] * 100.0),
        _i16("vy", v[1] * 100.0),
        _i16("vz", v[2] * 100.0),
        round(course * 100.0) % 36000,
    )


def msg_to_gps(msg) -> GpsSample:
    """GLOBAL_POSITION_INT -> GpsSample (exactly `quantize_gps` of what was encoded)."""
    return _gps(msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.vx, msg.vy, msg.vz)


def gps_from_values(t: tuple) -> GpsSample:
    """`msg_to_gps` of a raw GLOBAL_POSITION_INT (payload values in wire order)."""
    return _gps(t[0], t[1], t[2], t[3], t[5], t[6], t[7])


def _gps(time_boot_ms, lat, lon, alt, vx, vy, vz) -> GpsSample:
    if not (-900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000):
        raise MavlinkInputError(f"GLOBAL_POSITION_INT lat/lon = {lat}, {lon} out of range")
    return GpsSample(
        int(time_boot_ms) * 1000,
        lat / 1e7,
        lon / 1e7,
        alt / 1000.0,
        (vx / 100.0, vy / 100.0, vz / 100.0),
    )


# ---------------------------------------------------------------- rotor commands


def u_bar_to_msg(mav, time_us: int, u_bar):
    """ACTUATOR_OUTPUT_STATUS of the len(u_bar) rotors: time_usec answers the HIGHRES_IMU it was
    computed from."""
    act = [0.0] * MAX_MOTORS
    n = len(u_bar)
    if not 1 <= n <= MAX_MOTORS:
        raise MavlinkInputError(f"u_bar has {n} entries: ACTUATOR_OUTPUT_STATUS holds 1..32")
    for i in range(n):
        v = float(u_bar[i])
        if not (_isfinite(v) and 0.0 <= v <= 1.0):
            raise MavlinkInputError(f"u_bar[{i}] = {v!r} is not in [0, 1]")
        act[i] = v
    return mav.actuator_output_status_encode(time_us, active_mask(n), act)


def msg_to_u_bar(msg, n_motors: int = 6) -> tuple:
    """ACTUATOR_OUTPUT_STATUS -> u_bar (n_motors,) in [0, 1] (the receiver's rotor count: its
    `active` bitmask must be exactly the n low bits); anything else raises."""
    return _u_bar(msg.active, tuple(msg.actuator[:n_motors]), n_motors)


def u_bar_from_values(t: tuple, n_motors: int = 6) -> tuple:
    """`msg_to_u_bar` of a raw ACTUATOR_OUTPUT_STATUS (payload values in wire order: time_usec,
    active, actuator[32])."""
    return _u_bar(t[1], t[2 : 2 + min(n_motors, MAX_MOTORS)], n_motors)


def _u_bar(active: int, u: tuple, n_motors: int) -> tuple:
    want = active_mask(n_motors)
    if active != want:
        raise MavlinkInputError(
            f"ACTUATOR_OUTPUT_STATUS.active = {active:#x}, want {want:#x} ({n_motors} motors)"
        )
    for i, v in enumerate(u):
        if not (_isfinite(v) and 0.0 <= v <= 1.0):
            raise MavlinkInputError(f"ACTUATOR_OUTPUT_STATUS.actuator[{i}] = {v!r} not in [0, 1]")
    return u


# ---------------------------------------------------------------- fast path (333 Hz messages)
# The hot messages are framed here from pymavlink's own generated classes (payload struct,
# crc_extra, id) and pymavlink's CRC (fastcrc when installed): the same bytes as `msg.pack`,
# without building a message object, a header object and four bytearrays per packet.
# MAVLink 2, unsigned or signed as pymavlink's `sign_packet` signs (a signing `mav`). Equality
# with pymavlink is tested byte for byte (tests/test_mavlink_io.py).

_HDR2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id lo, id hi
_CRC16 = struct.Struct("<H")
_SIGN_TAIL = struct.Struct("<BQ")  # link id, timestamp (48 bits used)
_SIG_LEN = 13


def _sign(s, pkt: bytes) -> bytes:
    """`pkt` + signature block, as pymavlink's `sign_packet` (link id, timestamp, first 6 bytes
    of SHA-256(secret + packet + link id + timestamp)); the timestamp at the clock at least, as
    in `pack`."""
    ts = max(s.timestamp, signing_timestamp_now())
    s.timestamp = ts + 1
    tail = _SIGN_TAIL.pack(s.link_id, ts)[:7]
    return pkt + tail + hashlib.sha256(s.secret_key + pkt + tail).digest()[:6]


class _Wire(MessageLayout):
    """A message type's layout (`MessageLayout`, from its pymavlink class) and its framing."""

    __slots__ = ("_get",)

    def __init__(self, cls) -> None:
        super().__init__(cls)
        names = cls.ordered_fieldnames
        self._get = operator.attrgetter(*names) if len(names) > 1 else None

    def values(self, msg) -> tuple | list:
        """A message's field values in wire order, arrays flattened (as its `pack` does)."""
        v = (getattr(msg, self.cls.ordered_fieldnames[0]),) if self._get is None else self._get(msg)
        if self.fields is None:
            return v
        out: list = []
        for (_, k), x in zip(self.fields, v, strict=True):
            if k == 1:
                out.append(x)
            else:
                out.extend(x)
        return out

    def frame(self, mav, payload: bytes) -> bytes:
        """Header + payload (trailing zeros cut, MAVLink 2) + CRC [+ signature if `mav`
        signs]; advances mav.seq (and the signing timestamp)."""
        p = payload.rstrip(b"\x00") or payload[:1]
        signing = mav.signing
        signed = 1 if signing.sign_outgoing else 0
        hdr = _HDR2.pack(
            253, len(p), signed, 0, mav.seq, mav.srcSystem, mav.srcComponent, self.id_lo, self.id_hi
        )
        body = hdr[1:] + p
        mav.seq = (mav.seq + 1) & 0xFF
        pkt = b"\xfd" + body + _CRC16.pack(crc16(body, self.extra))
        return _sign(signing, pkt) if signed else pkt


_W_IMU = _Wire(mavlink2.MAVLink_highres_imu_message)
_W_ATT = _Wire(mavlink2.MAVLink_attitude_message)
_W_ACT = _Wire(mavlink2.MAVLink_actuator_output_status_message)
_W_GPI = _Wire(mavlink2.MAVLink_global_position_int_message)
_FAST_DECODE = {w.cls.id: w for w in (_W_IMU, _W_ATT, _W_ACT, _W_GPI)}
_ZEROS = tuple((0.0,) * (MAX_MOTORS - n) for n in range(MAX_MOTORS + 1))  # the unused outputs
_PACK_IMU = _W_IMU.payload.pack
_PACK_ATT = _W_ATT.payload.pack
_PACK_ACT = _W_ACT.payload.pack


def pack_imu(mav, imu: ImuSample, instance: int = 0) -> bytes:
    """Bytes of `pack(mav, imu_to_msg(mav, imu, instance))` (HIGHRES_IMU), built directly."""
    a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
    if imu.baro is None:
        payload = _PACK_IMU(
            imu.time_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            IMU_FIELDS, instance,
        )  # fmt: skip
    else:
        p, h, temp, bits = _baro_fields(imu)
        payload = _PACK_IMU(
            imu.time_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, p, 0.0, h, temp, bits,
            instance,
        )  # fmt: skip
    return _W_IMU.frame(mav, payload)


def pack_attitude(mav, att: AttitudeSample, gyro_frd_rad_s=(0.0, 0.0, 0.0)) -> bytes:
    """Bytes of `pack(mav, attitude_to_msg(mav, att, gyro_frd_rad_s))` (ATTITUDE)."""
    g = gyro_frd_rad_s
    payload = _PACK_ATT(
        att.time_us // 1000, att.roll_rad, att.pitch_rad, att.yaw_rad, g[0], g[1], g[2]
    )
    return _W_ATT.frame(mav, payload)


def pack_u_bar(mav, time_us: int, u_bar) -> bytes:
    """Bytes of `pack(mav, u_bar_to_msg(mav, time_us, u_bar))`; same validation (raises
    `MavlinkInputError` naming u_bar[i] unless 0 <= u_bar[i] <= 1)."""
    u = [float(x) for x in u_bar]
    n = len(u)
    if not 1 <= n <= MAX_MOTORS:
        raise MavlinkInputError(f"u_bar has {n} entries: ACTUATOR_OUTPUT_STATUS holds 1..32")
    for i, v in enumerate(u):
        if not 0.0 <= v <= 1.0:  # False for NaN too
            raise MavlinkInputError(f"u_bar[{i}] = {v!r} is not in [0, 1]")
    return _W_ACT.frame(mav, _PACK_ACT(time_us, (1 << n) - 1, *u, *_ZEROS[n]))


def pack_u_bar_unit(mav, time_us: int, u_bar) -> bytes:
    """`pack_u_bar` of 1..32 finite floats already in [0, 1] (the companion's clipped
    command): the same bytes, without the checks."""
    n = len(u_bar)
    return _W_ACT.frame(mav, _PACK_ACT(time_us, (1 << n) - 1, *u_bar, *_ZEROS[n]))


# ---------------------------------------------------------------- position targets


def position_target_to_msg(
    mav, time_boot_ms: int, position_ned_m, yaw_rate_rad_s: float, target_component: int
):
    """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED): position (m) and yaw rate (rad/s)."""
    x, y, z = position_ned_m
    return mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF,
        SYSID,
        target_component,
        mavlink2.MAV_FRAME_LOCAL_NED,
        POS_YAWRATE_TYPE_MASK,
        x,
        y,
        z,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        yaw_rate_rad_s,
    )


def msg_to_position_target(msg) -> tuple[tuple[float, float, float], float]:
    """SET_POSITION_TARGET_LOCAL_NED -> (position_ned_m, yaw_rate_rad_s); validates frame/mask."""
    if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
        raise MavlinkInputError(
            f"SET_POSITION_TARGET_LOCAL_NED.coordinate_frame = {msg.coordinate_frame}, "
            "only MAV_FRAME_LOCAL_NED (1) is supported"
        )
    if msg.type_mask & _POS_IGNORE:
        raise MavlinkInputError(
            f"SET_POSITION_TARGET_LOCAL_NED.type_mask = {msg.type_mask:#x}: position required"
        )
    pos = (msg.x, msg.y, msg.z)
    for name, v in zip("xyz", pos, strict=True):
        if not (_isfinite(v) and abs(v) <= MAX_TARGET_DISTANCE_M):
            raise MavlinkInputError(f"SET_POSITION_TARGET_LOCAL_NED.{name} = {v!r} out of range")
    r = 0.0
    if not msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        r = msg.yaw_rate
        if not (_isfinite(r) and abs(r) <= MAX_YAW_RATE_RAD_S):
            raise MavlinkInputError(f"SET_POSITION_TARGET_LOCAL_NED.yaw_rate = {r!r} out of range")
    return pos, r


# ---------------------------------------------------------------- STATUSTEXT

STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT
STATUSTEXT_MAX_CHUNKS = 20  # longer texts are cut (with "...") after 1000 bytes
_statustext_id = [0]


def statustext_packets(mav, severity: int, text: str) -> list[bytes]:
    """STATUSTEXT packets of `text` (MAVLink 2): one packet with id 0 up to 50 bytes; longer
    texts in 50-byte chunks sharing a non-zero id (1..65535, per process) with chunk_seq 0, 1,
    ...; a text that fills its last chunk exactly is closed by an empty chunk, as the spec asks
    (a receiver knows the text is complete at a chunk shorter than 50 bytes)."""
    raw = str(text).encode("utf-8", errors="replace")
    if len(raw) <= STATUSTEXT_CHUNK:
        return [pack(mav, mav.statustext_encode(severity, raw, 0, 0))]
    limit = STATUSTEXT_CHUNK * STATUSTEXT_MAX_CHUNKS - 1
    if len(raw) > limit:
        raw = raw[: limit - 3] + b"..."
    _statustext_id[0] = _statustext_id[0] % 65535 + 1
    sid = _statustext_id[0]
    chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK:
        chunks.append(b"")
    return [pack(mav, mav.statustext_encode(severity, c, sid, k)) for k, c in enumerate(chunks)]


# ---------------------------------------------------------------- parsing


# Message ids the shells take raw (`DatagramParser.parse(data, raw_ids)`), and the payload
# positions the raw converters read (checked against pymavlink's field names at import).
HIGHRES_IMU_ID = _W_IMU.cls.id
ATTITUDE_ID = _W_ATT.cls.id
ACTUATOR_OUTPUT_STATUS_ID = _W_ACT.cls.id
GLOBAL_POSITION_INT_ID = _W_GPI.cls.id
RAW_NAMES = {w.cls.id: w.cls.msgname for w in (_W_IMU, _W_ATT, _W_ACT, _W_GPI)}
IMU_INSTANCE = 15  # HIGHRES_IMU.id in a raw payload
for _cls, _names in (
    (_W_IMU.cls, {0: "time_usec", 1: "xacc", 4: "xgyro", 10: "abs_pressure", 12: "pressure_alt",
                  13: "temperature", 14: "fields_updated", 15: "id"}),
    (_W_ATT.cls, {0: "time_boot_ms", 1: "roll", 2: "pitch", 3: "yaw"}),
    (_W_GPI.cls, {0: "time_boot_ms", 1: "lat", 2: "lon", 3: "alt", 5: "vx", 6: "vy", 7: "vz"}),
    (_W_ACT.cls, {0: "time_usec", 1: "active", 2: "actuator"}),
):  # fmt: skip
    if any(_cls.fieldnames[i] != name for i, name in _names.items()):
        raise ImportError(f"pymavlink's {_cls.msgname} fields moved: {_cls.fieldnames}")


class DatagramParser:
    """Parse one UDP datagram at a time (a datagram holds whole packets; leftovers are bad).

    MAVLink 2 packets (unsigned or signed) of the 333 Hz types (HIGHRES_IMU, ATTITUDE,
    ACTUATOR_OUTPUT_STATUS, and GLOBAL_POSITION_INT) with a good CRC are decoded here into the
    same pymavlink message objects `MAVLink.decode` builds (without a key: a signature is kept
    in the message buffer, unchecked, as pymavlink does; `hexftc.link.security` checks it);
    everything else (other types, bad CRC, other flags, MAVLink 1, garbage) goes through
    pymavlink's parser packet by packet, so the result equals pymavlink's on any input
    (`fast=False`: pymavlink only, the reference).

    `parse(data, raw_ids)`: the good packets of those types whose id is in `raw_ids` come as
    raw tuples instead of message objects (the shells' hot path: no pymavlink objects),
    `(msg_id, values, src_system, src_component, seq, incompat_flags, packet)`: the payload
    values in wire order (arrays flattened, trailing zeros restored) and the packet's bytes
    (signature included). The same packets, in the same order, as the objects would be.
    """

    def __init__(self, fast: bool = True) -> None:
        self._mav = make_mav(0, 0)
        self._fast = bool(fast) and crc_checks_enabled()
        self.bad = 0  # bad CRC, bad prefix, unknown id, truncated packets

    def parse(self, data: bytes, raw_ids=()) -> list:
        """Messages in `data` (BAD_DATA / unknown-id ones counted in `bad` and left out);
        those of `raw_ids` as raw tuples (see the class)."""
        if not self._fast:
            out: list = []
            self._slow(data, out)
            return out
        if type(data) is not bytes:
            data = bytes(data)
        out = []
        n = len(data)
        i = 0
        fast = _FAST_DECODE
        while n - i >= 12 and data[i] == 253 and data[i + 2] <= 1:  # MAVLink 2 [signed]
            mlen = data[i + 1]
            flags = data[i + 2]
            end = i + 12 + mlen + (_SIG_LEN if flags else 0)
            if end > n:
                break  # cut by the datagram end: pymavlink counts it
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            w = fast.get(msg_id)
            c = i + 10 + mlen  # the CRC
            crc = data[c] | data[c + 1] << 8
            if w is None or crc16(data[i + 1 : c], w.extra) != crc:
                self._slow(data[i:end], out)  # other type or bad CRC: pymavlink decides
                i = end
                continue
            size = w.size
            if mlen == size:
                t = w.payload.unpack_from(data, i + 10)
            elif mlen < size:  # MAVLink 2 trailing-zero truncation
                t = w.payload.unpack(data[i + 10 : c] + bytes(size - mlen))
            else:
                t = w.payload.unpack_from(data, i + 10)  # the first `size` bytes
            if msg_id in raw_ids:
                out.append((msg_id, t, data[i + 5], data[i + 6], data[i + 4], flags, data[i:end]))
                i = end
                continue
            if w.fields is None:
                m = w.cls(*t)
            else:
                m = w.cls(*[t[a] if k == 1 else list(t[a : a + k]) for a, k in w.fields])
            mark_decoded(m, bytearray(data[i:end]), crc, msg_id, flags)  # as MAVLink.decode
            out.append(m)
            i = end
        if i < n:
            self._slow(data[i:], out)
        return out

    def _slow(self, data, out: list) -> None:
        """pymavlink's parser on `data` (whole packets expected); appends good messages."""
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - untrusted bytes must never raise out of here
            msgs = [None]
        if mav.buf_len() > 0:  # a packet cut short by the datagram end
            self.bad += 1
        reset_parser(mav)
        for m in msgs:
            if m is None or isinstance(m, mavlink2.MAVLink_bad_data | mavlink2.MAVLink_unknown):
                self.bad += 1
            else:
                out.append(m)
