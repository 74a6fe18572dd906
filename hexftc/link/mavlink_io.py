"""MAVLink 2 wire format of the SITL pair: encode/decode, validation, tlog, UDP helpers.

Shared by the plant process (`sitl.mavlink_plant`) and the companion (`hexftc.link.companion`).
Sensor samples (`hexftc.model.sensing`) map 1:1 onto HIGHRES_IMU, ATTITUDE and GLOBAL_POSITION_INT;
the normalised rotor commands u_bar (eq. 15) onto ACTUATOR_OUTPUT_STATUS.actuator[0..5].
Decoders validate: a non-finite or out-of-range field raises `MavlinkInputError` naming it, so
the shells drop and count bad traffic instead of passing a NaN on.

Ports (`port_base` N): plant <- companion on N, companion on N+1, plant's ground-station
socket on N+2 (it sends to every `--gcs` address and answers whoever talks to it).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import struct

os.environ["MAVLINK20"] = "1"  # before any pymavlink.mavutil import in this process
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from hexftc.link.gcpacer import GcPacer  # noqa: F401 - re-exported for the shells
from hexftc.model.config import MAX_TARGET_DISTANCE_M, MAX_YAW_RATE_RAD_S  # noqa: E402 - as scenarios
from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample  # noqa: E402

SYSID = 1
COMPID_PLANT = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
COMPID_COMPANION = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
PERIOD_US = 3000  # control / sensor period of the pair, us
DEFAULT_PORT_BASE = 14600
DEFAULT_GCS_URL = "udp:127.0.0.1:14550"
N_MOTORS = 6
ACTIVE_MASK = (1 << N_MOTORS) - 1  # ACTUATOR_OUTPUT_STATUS.active: actuator[0..5] used
EARTH_RADIUS_M = 6378137.0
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


def pack(mav: mavlink2.MAVLink, msg) -> bytes:
    """Serialise `msg` with `mav`'s ids and next sequence number (what `mav.send` does)."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


# ---------------------------------------------------------------- sensor samples


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not _isfinite(v):
            raise MavlinkInputError(f"{name} = {v!r} is not finite")


def imu_to_msg(mav, imu: ImuSample):
    """HIGHRES_IMU: time_usec = sample time, acc (m/s^2) and gyro (rad/s) body FRD."""
    a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
    # fields_updated bits 0..5: x/y/z acc, x/y/z gyro
    return mav.highres_imu_encode(
        imu.time_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F
    )


def msg_to_imu(msg) -> ImuSample:
    """HIGHRES_IMU -> ImuSample (float32 values as the wire carries them)."""
    a = (msg.xacc, msg.yacc, msg.zacc)
    g = (msg.xgyro, msg.ygyro, msg.zgyro)
    _finite("HIGHRES_IMU.acc", *a)
    _finite("HIGHRES_IMU.gyro", *g)
    return ImuSample(int(msg.time_usec), a, g)


def attitude_to_msg(mav, att: AttitudeSample, gyro_frd_rad_s=(0.0, 0.0, 0.0)):
    """ATTITUDE: time_boot_ms (sample time, ms), Euler ZYX (rad), body rates (rad/s)."""
    g = gyro_frd_rad_s
    return mav.attitude_encode(
        att.time_us // 1000, att.roll_rad, att.pitch_rad, att.yaw_rad, g[0], g[1], g[2]
    )


def msg_to_attitude(msg) -> AttitudeSample:
    """ATTITUDE -> AttitudeSample; angles must be finite and within +-2 pi."""
    for name in ("roll", "pitch", "yaw"):
        v = getattr(msg, name)
        if not (_isfinite(v) and abs(v) <= 2.0 * math.pi + 1e-6):
            raise MavlinkInputError(f"ATTITUDE.{name} = {v!r} is out of range")
    return AttitudeSample(int(msg.time_boot_ms) * 1000, msg.roll, msg.pitch, msg.yaw)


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
    if not (-900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000):
        raise MavlinkInputError(f"GLOBAL_POSITION_INT lat/lon = {msg.lat}, {msg.lon} out of range")
    return GpsSample(
        int(msg.time_boot_ms) * 1000,
        msg.lat / 1e7,
        msg.lon / 1e7,
        msg.alt / 1000.0,
        (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
    )


# ---------------------------------------------------------------- rotor commands


def u_bar_to_msg(mav, time_us: int, u_bar):
    """ACTUATOR_OUTPUT_STATUS: time_usec answers the HIGHRES_IMU it was computed from."""
    act = [0.0] * 32
    for i in range(N_MOTORS):
        v = float(u_bar[i])
        if not (_isfinite(v) and 0.0 <= v <= 1.0):
            raise MavlinkInputError(f"u_bar[{i}] = {v!r} is not in [0, 1]")
        act[i] = v
    return mav.actuator_output_status_encode(time_us, ACTIVE_MASK, act)


def msg_to_u_bar(msg) -> tuple:
    """ACTUATOR_OUTPUT_STATUS -> u_bar (6,) in [0, 1]; anything else raises."""
    if msg.active != ACTIVE_MASK:
        raise MavlinkInputError(f"ACTUATOR_OUTPUT_STATUS.active = {msg.active:#x}, want 0x3f")
    u = tuple(msg.actuator[:N_MOTORS])
    for i, v in enumerate(u):
        if not (_isfinite(v) and 0.0 <= v <= 1.0):
            raise MavlinkInputError(f"ACTUATOR_OUTPUT_STATUS.actuator[{i}] = {v!r} not in [0, 1]")
    return u


# ---------------------------------------------------------------- fast path (333 Hz messages)
# The hot messages are framed here from pymavlink's own generated classes (payload struct,
# crc_extra, id) and pymavlink's CRC (fastcrc when installed): the same bytes as `msg.pack`,
# without building a message object, a header object and four bytearrays per packet.
# Unsigned MAVLink 2 only; a signing `mav` takes pymavlink's path. Equality with pymavlink is
# tested byte for byte (tests/test_mavlink_io.py).

_HDR2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id lo, id hi
_CRC16 = struct.Struct("<H")
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)


def _crc(buf: bytes, extra: bytes) -> int:
    """X.25 CRC of `buf` then the crc_extra byte, as pymavlink's `x25crc` computes it."""
    if _mcrf4xx is not None:
        return _mcrf4xx(extra, _mcrf4xx(buf, 0xFFFF))
    c = mavlink2.x25crc(buf)
    c.accumulate(extra)
    return c.crc


class _Wire:
    """One message type's wire layout, taken from its pymavlink class."""

    __slots__ = ("cls", "id_lo", "id_hi", "payload", "size", "extra", "fields")

    def __init__(self, cls) -> None:
        if cls.orders != list(range(len(cls.orders))) or any(
            t == "char" for t in cls.fieldtypes
        ):  # the fast decoder assumes wire order = field order and no strings
            raise TypeError(f"{cls.msgname}: not a fast-path message layout")
        self.cls = cls
        self.id_lo, self.id_hi = cls.id & 0xFFFF, cls.id >> 16
        self.payload = cls.unpacker  # struct of the payload in wire order
        self.size = cls.unpacker.size
        self.extra = bytes((cls.crc_extra,))
        # (start, length) in the unpacked tuple of each field (arrays as lists)
        self.fields = None if sum(cls.lengths) == len(cls.lengths) else _array_fields(cls)

    def frame(self, mav, payload: bytes) -> bytes:
        """Header + payload (trailing zeros cut, MAVLink 2) + CRC; advances mav.seq."""
        p = payload.rstrip(b"\x00") or payload[:1]
        hdr = _HDR2.pack(
            253, len(p), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, self.id_lo, self.id_hi
        )
        body = hdr[1:] + p
        mav.seq = (mav.seq + 1) & 0xFF
        return b"\xfd" + body + _CRC16.pack(_crc(body, self.extra))


def _array_fields(cls) -> tuple:
    out, tip = [], 0
    for n in cls.lengths:
        out.append((tip, n))
        tip += n
    return tuple(out)


_W_IMU = _Wire(mavlink2.MAVLink_highres_imu_message)
_W_ATT = _Wire(mavlink2.MAVLink_attitude_message)
_W_ACT = _Wire(mavlink2.MAVLink_actuator_output_status_message)
_W_GPI = _Wire(mavlink2.MAVLink_global_position_int_message)
_FAST_DECODE = {w.cls.id: w for w in (_W_IMU, _W_ATT, _W_ACT, _W_GPI)}
_ZEROS_26 = (0.0,) * 26
_PACK_IMU = _W_IMU.payload.pack
_PACK_ATT = _W_ATT.payload.pack
_PACK_ACT = _W_ACT.payload.pack


def pack_imu(mav, imu: ImuSample) -> bytes:
    """Bytes of `pack(mav, imu_to_msg(mav, imu))` (HIGHRES_IMU), built directly."""
    if mav.signing.sign_outgoing:
        return pack(mav, imu_to_msg(mav, imu))
    a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
    payload = _PACK_IMU(
        imu.time_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F, 0
    )
    return _W_IMU.frame(mav, payload)


def pack_attitude(mav, att: AttitudeSample, gyro_frd_rad_s=(0.0, 0.0, 0.0)) -> bytes:
    """Bytes of `pack(mav, attitude_to_msg(mav, att, gyro_frd_rad_s))` (ATTITUDE)."""
    if mav.signing.sign_outgoing:
        return pack(mav, attitude_to_msg(mav, att, gyro_frd_rad_s))
    g = gyro_frd_rad_s
    payload = _PACK_ATT(
        att.time_us // 1000, att.roll_rad, att.pitch_rad, att.yaw_rad, g[0], g[1], g[2]
    )
    return _W_ATT.frame(mav, payload)


def pack_u_bar(mav, time_us: int, u_bar) -> bytes:
    """Bytes of `pack(mav, u_bar_to_msg(mav, time_us, u_bar))`; same validation (raises
    `MavlinkInputError` naming u_bar[i] unless 0 <= u_bar[i] <= 1)."""
    u = [float(u_bar[i]) for i in range(N_MOTORS)]
    for i, v in enumerate(u):
        if not 0.0 <= v <= 1.0:  # False for NaN too
            raise MavlinkInputError(f"u_bar[{i}] = {v!r} is not in [0, 1]")
    if mav.signing.sign_outgoing:
        return pack(mav, u_bar_to_msg(mav, time_us, u))
    return _W_ACT.frame(mav, _PACK_ACT(time_us, ACTIVE_MASK, *u, *_ZEROS_26))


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


def ned_to_lla(home_lla, ned_m) -> tuple[float, float, float]:
    """Flat-earth NED offset (m) from home (deg, deg, m) -> (lat_deg, lon_deg, alt_m).

    Display only (ground-station telemetry of the true state); the sensor models own the GPS.
    """
    lat0, lon0, alt0 = home_lla
    lat = lat0 + math.degrees(ned_m[0] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(ned_m[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - ned_m[2]


# ---------------------------------------------------------------- parsing and statistics


class DatagramParser:
    """Parse one UDP datagram at a time (a datagram holds whole packets; leftovers are bad).

    Unsigned MAVLink 2 packets of the 333 Hz types (HIGHRES_IMU, ATTITUDE,
    ACTUATOR_OUTPUT_STATUS, and GLOBAL_POSITION_INT) with a good CRC are decoded here into the
    same pymavlink message objects `MAVLink.decode` builds; everything else (other types, bad
    CRC, signed, MAVLink 1, garbage) goes through pymavlink's parser packet by packet, so the
    result equals pymavlink's on any input (`fast=False`: pymavlink only, the reference).
    """

    def __init__(self, fast: bool = True) -> None:
        self._mav = make_mav(0, 0)
        self._fast = bool(fast) and not mavlink2.MAVLINK_IGNORE_CRC
        self.bad = 0  # bad CRC, bad prefix, unknown id, truncated packets

    def parse(self, data: bytes) -> list:
        """Messages in `data` (BAD_DATA / unknown-id ones counted in `bad` and left out)."""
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
        header = mavlink2.MAVLink_header
        while n - i >= 12 and data[i] == 253 and data[i + 2] == 0:  # unsigned MAVLink 2
            mlen = data[i + 1]
            end = i + 12 + mlen
            if end > n:
                break  # cut by the datagram end: pymavlink counts it
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            w = fast.get(msg_id)
            crc = data[end - 2] | data[end - 1] << 8
            if w is None or _crc(data[i + 1 : end - 2], w.extra) != crc:
                self._slow(data[i:end], out)  # other type or bad CRC: pymavlink decides
                i = end
                continue
            payload = data[i + 10 : end - 2]
            if mlen < w.size:
                payload += bytes(w.size - mlen)  # MAVLink 2 trailing-zero truncation
            elif mlen > w.size:
                payload = payload[: w.size]
            t = w.payload.unpack(payload)
            if w.fields is None:
                m = w.cls(*t)
            else:
                m = w.cls(*[t[a] if k == 1 else list(t[a : a + k]) for a, k in w.fields])
            # what MAVLink.decode sets (including its _payload offset)
            pkt = bytearray(data[i:end])
            m._signed = False
            m._msgbuf = pkt
            m._payload = pkt[6:-2]
            m._crc = crc
            m._header = header(msg_id, 0, data[i + 3], mlen, data[i + 4], data[i + 5], data[i + 6])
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
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        for m in msgs:
            if m is None or isinstance(m, mavlink2.MAVLink_bad_data | mavlink2.MAVLink_unknown):
                self.bad += 1
            else:
                out.append(m)


class LinkStats:
    """Counts received messages and sequence-number gaps (losses) per (sysid, compid)."""

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.duplicates = 0
        self._last_seq: dict[tuple[int, int], int] = {}

    def on_message(self, msg) -> None:
        self.received += 1
        h = msg.get_header()
        key = (h.srcSystem, h.srcComponent)
        last = self._last_seq.get(key)
        if last is not None:
            if h.seq == last:
                self.duplicates += 1  # a resent datagram
                return
            self.lost += (h.seq - last - 1) & 0xFF
        self._last_seq[key] = h.seq

    def as_dict(self) -> dict:
        return {"received": self.received, "lost": self.lost, "duplicates": self.duplicates}


def stats_ms(x) -> dict:
    """n, mean, std, p50, p99, max of a sequence of durations already in ms."""
    import numpy as np

    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"n": 0}
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)),
        "std": float(np.std(x)),
        "p50": float(np.percentile(x, 50)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
    }


# ---------------------------------------------------------------- tlog


class TlogWriter:
    """The standard .tlog: per message an 8-byte big-endian unix time (us) + the raw packet.

    `write` takes the timestamp from the caller (the shell owns the clock). Buffered; call
    `flush` periodically and `close` at exit so an interrupted run still leaves a readable log.
    """

    _ts = struct.Struct(">Q")

    def __init__(self, path) -> None:
        self._f = open(path, "wb", buffering=1 << 16)  # noqa: SIM115 - closed in close()
        self.records = 0

    def write(self, time_unix_us: int, packet: bytes) -> None:
        self._f.write(self._ts.pack(time_unix_us) + bytes(packet))
        self.records += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


# ---------------------------------------------------------------- UDP


def parse_udp_url(url: str) -> tuple[str, int]:
    """'udp:HOST:PORT' (or 'udpout:', or 'HOST:PORT') -> (host, port); IPv4 literals only."""
    s = url
    for prefix in ("udpout:", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix) :]
    host, sep, port = s.rpartition(":")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        socket.inet_aton(host)
        p = int(port)
    except (OSError, ValueError):
        raise ValueError(f"ground-station URL {url!r}: want udp:A.B.C.D:PORT") from None
    if not sep or not 0 < p < 65536:
        raise ValueError(f"ground-station URL {url!r}: port out of range")
    return host, p


def udp_socket(port: int, host: str = "127.0.0.1") -> socket.socket:
    """A non-blocking UDP socket bound to host:port (0 = ephemeral)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind((host, port))
    s.setblocking(False)
    return s


def recv_all(sock: socket.socket, limit: int = 1000) -> list[tuple[bytes, tuple]]:
    """Every datagram waiting on a non-blocking socket (at most `limit`)."""
    out = []
    for _ in range(limit):
        try:
            out.append(sock.recvfrom(65535))
        except (BlockingIOError, InterruptedError):
            break
        except ConnectionRefusedError:  # ICMP from an earlier send to a closed port
            continue
    return out


def free_port_base(n: int = 3, start: int = 20000, stop: int = 60000, seed=None) -> int:
    """A base port N with N..N+n-1 bindable on 127.0.0.1 now (random start, for tests)."""
    import random

    rnd = random.Random(seed)
    for _ in range(200):
        base = rnd.randrange(start, stop - n)
        socks = []
        try:
            for k in range(n):
                socks.append(udp_socket(base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range found on 127.0.0.1")


def run_node(node) -> int:
    """Run a shell's `node.run()` with SIGINT/SIGTERM setting `node.stop` (a clean stop that
    still writes logs and stats), `node.close()` always, the old handlers restored."""

    def _stop(signum, frame):  # noqa: ARG001
        node.stop = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return node.run()
    finally:
        node.close()
        for s, h in old.items():
            signal.signal(s, h)
