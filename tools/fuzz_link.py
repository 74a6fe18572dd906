"""Seeded, bounded fuzzer of a running SITL pair's three UDP ports, on 127.0.0.1 only.

    python tools/fuzz_link.py --port-base N [--seed S] [--count 10000] [--rate 4000]
        [--listen-port P] [--tlog FILE] [--stats-dir DIR] [--json FILE] [--allow-commands]

Sends, from its own sockets (never the peers' ports), to the plant's companion port N, the
companion's port N+1 and the plant's ground-station port N+2:
  random      random bytes, 1-280 long;
  bitflip     captured frames with 1-4 bits flipped;
  truncate    captured frames cut short;
  forged      valid-CRC forgeries of the cases of issue 11: ACTUATOR_OUTPUT_STATUS as 1:191
              with time_usec 2^63 / 1 us ahead / one period ahead and u = 0 (to N), HIGHRES_IMU
              with time_usec 2^62 / 30 ms ahead (to N+1), GLOBAL_POSITION_INT 5 m north of the
              last fix (to N+1), packets with a corrupted or random-key signature; and, if the
              pair signs (or with --allow-commands), unsigned and wrongly signed PARAM_SET
              SIM_MOT1_EFF 0, INJECT_FAILURE motor 1 off, a position target 50 m away (to N+2);
  every_type  a random message of every id of the common dialect, random payload, good CRC;
  replay      captured frames resent verbatim;
  flood       bursts of forged HIGHRES_IMU / ACTUATOR_OUTPUT_STATUS / GLOBAL_POSITION_INT at
              10x the link's 333 Hz.
"Captured" frames: what the plant sends its ground stations (the fuzzer says HEARTBEAT to N+2
so the plant adds it, or listens on --listen-port P for a pair started with --gcs
udp:127.0.0.1:P) and, with --tlog, the frames of a tlog (the running pair's own, for frames of
the internal link). The telemetry also gives the fuzzer the pair's simulation time and fix.
Without signing on the pair, the valid commands are left out unless --allow-commands: any
process on 127.0.0.1 may command an unsigned vehicle (by design, as PX4 SITL), so they would
change the flight.

At the end it prints what it sent (category x port) and, with --stats-dir (launch's --out) or
--plant-stats / --companion-stats, what each process dropped by reason, from their statistics
files (written when they exit); the plant's and companion's "dropped ..." STATUSTEXT reports
seen meanwhile are printed as they came. Bounded: --count <= 1e6, --rate <= 50 kHz, --seconds
<= 3600, datagrams <= 300 bytes. Exit 0; 2 on bad arguments (e.g. a non-loopback --host).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import random
import struct
import sys
import time
from pathlib import Path

from hexftc.link import mavlink_compat, security, transport, wire

m2 = wire.mavlink2
LOOPBACK = "127.0.0.1"
MAX_COUNT = 1_000_000
MAX_RATE_HZ = 50_000.0
MAX_SECONDS = 3600.0
MAX_DATAGRAM = 300
LINK_RATE_HZ = 1e6 / wire.PERIOD_US  # 333 Hz
FLOOD_FACTOR = 10
CATEGORIES = ("random", "bitflip", "truncate", "forged", "every_type", "replay", "flood")
WEIGHTS = {"random": 2, "bitflip": 2, "truncate": 2, "forged": 3, "every_type": 3, "replay": 2}
GCS_IDS = (255, 190)
_HDR = struct.Struct("<BBBBBBBHB")
_MSG_IDS = sorted(m2.mavlink_map)


# ---------------------------------------------------------------- frames


def frame(msg_id: int, payload: bytes, src=(1, 1), seq: int = 0, signature: bytes = b"") -> bytes:
    """A MAVLink 2 packet of `msg_id` with raw `payload` (trailing zeros cut) and a good CRC;
    `signature` (13 bytes: link id, timestamp, signature) marks it signed."""
    cls = m2.mavlink_map[msg_id]
    p = payload.rstrip(b"\x00") or payload[:1] or b"\x00"
    flags = 1 if signature else 0
    hdr = _HDR.pack(
        253, len(p), flags, 0, seq & 0xFF, src[0], src[1], msg_id & 0xFFFF, msg_id >> 16
    )
    body = hdr[1:] + p
    crc = mavlink_compat.crc16(body, bytes((cls.crc_extra,)))
    return b"\xfd" + body + struct.pack("<H", crc) + signature


def split_packets(data: bytes) -> list[bytes]:
    """The whole MAVLink 2 packets at the start of `data` (a datagram or tlog record)."""
    out, i = [], 0
    while i + 12 <= len(data) and data[i] == 253:
        end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if end > len(data):
            break
        out.append(data[i:end])
        i = end
    return out


def packet_ids(pkt: bytes) -> tuple[int, int, int]:
    """(sysid, compid, msg id) of a MAVLink 2 packet."""
    return pkt[5], pkt[6], pkt[7] | pkt[8] << 8 | pkt[9] << 16


def tlog_packets(path, limit: int = 5000) -> list[bytes]:
    """Up to `limit` packets of a .tlog (8-byte time stamp + packet per record)."""
    raw = Path(path).read_bytes()
    out, k = [], 0
    while k + 20 <= len(raw) and len(out) < limit:
        pk = split_packets(raw[k + 8 : k + 8 + 280])
        if not pk:
            break
        out.append(pk[0])
        k += 8 + len(pk[0])
    return out


def random_message(rng: random.Random, src, msg_id: int | None = None) -> bytes:
    """A message of `msg_id` (random if None) with a random payload and a good CRC."""
    if msg_id is None:
        msg_id = rng.choice(_MSG_IDS)
    size = m2.mavlink_map[msg_id].unpacker.size
    kind = rng.random()
    if kind < 0.1:
        payload = b"\xff" * size  # NaN floats, max integers
    elif kind < 0.15:
        payload = bytes(size)
    else:
        payload = rng.randbytes(size)
    return frame(msg_id, payload, src, rng.randrange(256))


def forged_act(t_us: int, u: float = 0.0, seq: int = 0) -> bytes:
    """ACTUATOR_OUTPUT_STATUS as the companion (1, 191): time_usec `t_us`, all six u = `u`."""
    cls = m2.MAVLink_actuator_output_status_message
    payload = cls.unpacker.pack(t_us & (2**64 - 1), wire.active_mask(6), *([u] * 6), *([0.0] * 26))
    return frame(cls.id, payload, (wire.SYSID, wire.COMPID_COMPANION), seq)


def forged_imu(t_us: int, seq: int = 0) -> bytes:
    """HIGHRES_IMU as the plant (1, 1) at `t_us`: a hovering accelerometer."""
    cls = m2.MAVLink_highres_imu_message
    vals = (t_us & (2**64 - 1), 0.0, 0.0, -9.81, 0.0, 0.0, 0.0) + (0.0,) * 7 + (0x3F, 0)
    return frame(cls.id, cls.unpacker.pack(*vals), (wire.SYSID, wire.COMPID_PLANT), seq)


def forged_fix(fix, north_m: float, time_ms: int, seq: int = 0) -> bytes:
    """GLOBAL_POSITION_INT as the plant (1, 1): fix `fix` (lat, lon, alt, rel_alt in MAVLink
    units) moved `north_m` north, stamped `time_ms`."""
    lat, lon, alt, rel = fix
    lat = max(-900_000_000, min(900_000_000, lat + round(north_m / 111_320.0 * 1e7)))
    cls = m2.MAVLink_global_position_int_message
    payload = cls.unpacker.pack(time_ms & 0xFFFFFFFF, lat, lon, alt, rel, 0, 0, 0, 0)
    return frame(cls.id, payload, (wire.SYSID, wire.COMPID_PLANT), seq)


def forged_commands(rng: random.Random, seq: int = 0) -> list[bytes]:
    """Valid PARAM_SET SIM_MOT1_EFF 0, INJECT_FAILURE motor 1 off, a 50 m position target,
    from a ground station (255, 190): unsigned, and with a random signature."""
    mav = wire.make_mav(*GCS_IDS)
    mav.seq = seq & 0xFF
    msgs = [
        mav.param_set_encode(1, 1, b"SIM_MOT1_EFF", 0.0, m2.MAV_PARAM_TYPE_REAL32),
        mav.command_long_encode(1, 1, m2.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 1, 0, 0, 0, 0),
        wire.position_target_to_msg(mav, 0, (50.0, 0.0, -10.0), 0.0, wire.COMPID_COMPANION),
    ]
    out = []
    for msg in msgs:
        pkt = wire.pack(mav, msg)
        out.append(pkt)
        out.append(resigned_randomly(rng, pkt))
    return out


def resigned_randomly(rng: random.Random, pkt: bytes) -> bytes:
    """`pkt` as a signed packet whose signature is random (signed flag, CRC recomputed)."""
    sysid, compid, msg_id = packet_ids(pkt)
    end = 10 + pkt[1]
    sig = bytes((rng.randrange(256),)) + rng.randbytes(12)
    return frame(msg_id, pkt[10:end], (sysid, compid), pkt[4], sig)


def corrupted_signature(rng: random.Random, pkt: bytes) -> bytes:
    """A signed `pkt` with one signature byte changed."""
    b = bytearray(pkt)
    b[-1 - rng.randrange(6)] ^= 1 + rng.randrange(255)
    return bytes(b)


# ---------------------------------------------------------------- the fuzzer


def _loopback(host: str) -> str:
    h = "127.0.0.1" if host == "localhost" else host
    try:
        ok = ipaddress.ip_address(h) == ipaddress.ip_address(LOOPBACK)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"refusing to fuzz {host!r}: loopback (127.0.0.1) only")
    return LOOPBACK


class Fuzzer:
    """One fuzzing session against the pair on ports N, N+1, N+2 of 127.0.0.1."""

    def __init__(self, port_base: int, seed: int = 0, listen_port: int = 0,
                 allow_commands: bool = False, host: str = LOOPBACK) -> None:  # fmt: skip
        host = _loopback(host)
        base = int(port_base)
        self.ports = {"plant": base, "companion": base + 1, "gcs": base + 2}
        self.host = host
        self.rng = random.Random(seed)
        self.seed = seed
        self.allow_commands = bool(allow_commands)
        self.listen = transport.udp_socket(int(listen_port))  # telemetry in, GCS-port traffic
        self.socks = [transport.udp_socket(0) for _ in range(3)]  # other source ports
        self.frames: list[bytes] = []
        self.signed_frames: list[bytes] = []
        self.sim_time_us: int | None = None
        self.sim_time_first_us: int | None = None
        self.fix = None
        self.signing_seen = False
        self.reports: list[str] = []
        self.sent: dict[str, dict[str, int]] = {c: dict.fromkeys(self.ports, 0) for c in CATEGORIES}
        self.seq = 0
        self.gcs_mav = wire.make_mav(*GCS_IDS)

    # -- telemetry ------------------------------------------------------------------------------
    def hello(self) -> None:
        """HEARTBEAT to the plant's GCS port: an unsigned pair then sends us its telemetry."""
        hb = self.gcs_mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        self.listen.sendto(wire.pack(self.gcs_mav, hb), (self.host, self.ports["gcs"]))

    def drain(self) -> int:
        """Read the telemetry waiting on the listening socket; number of packets."""
        n = 0
        for data, _addr in transport.recv_all(self.listen, 2000):
            for pkt in split_packets(data):
                n += 1
                self._telemetry(pkt)
        return n

    def _telemetry(self, pkt: bytes) -> None:
        if len(self.frames) < 2000:
            self.frames.append(pkt)
        elif self.rng.random() < 0.01:
            self.frames[self.rng.randrange(len(self.frames))] = pkt
        if pkt[2] & 1:
            self.signing_seen = True
            if len(self.signed_frames) < 500:
                self.signed_frames.append(pkt)
        sysid, compid, msg_id = packet_ids(pkt)
        if sysid != wire.SYSID:
            return
        body = pkt[10 : 10 + pkt[1]]
        try:
            if msg_id == m2.MAVLINK_MSG_ID_ATTITUDE and compid == wire.COMPID_PLANT:
                (t_ms,) = struct.unpack_from("<I", body.ljust(4, b"\x00"))
                self._time(t_ms * 1000)
            elif msg_id == m2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and compid == wire.COMPID_PLANT:
                t_ms, lat, lon, alt, rel = struct.unpack_from("<Iiiii", body.ljust(20, b"\x00"))
                self._time(t_ms * 1000)
                self.fix = (lat, lon, alt, rel)
            elif msg_id == m2.MAVLINK_MSG_ID_STATUSTEXT:
                text = body[1:51].split(b"\x00")[0].decode("ascii", errors="replace")
                if "dropped" in text and len(self.reports) < 100:
                    self.reports.append(text)
        except struct.error:
            pass

    def _time(self, t_us: int) -> None:
        if self.sim_time_first_us is None:
            self.sim_time_first_us = t_us
        self.sim_time_us = max(t_us, self.sim_time_us or 0)

    def capture(self, seconds: float, tlog=None, until_flying: bool = True) -> None:
        """Listen `seconds` (at most), saying hello each 0.5 s, for frames and the sim time;
        returns early once flying (sim time seen) if `until_flying`. `tlog`: more frames."""
        if tlog is not None:
            for pkt in tlog_packets(tlog):
                self._telemetry(pkt)
        t_end = time.monotonic() + seconds
        next_hello = 0.0
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_hello:
                self.hello()
                next_hello = now + 0.5
            self.drain()
            if until_flying and self.sim_time_us is not None and len(self.frames) >= 20:
                return
            time.sleep(0.01)

    # -- crafting -------------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFF
        return self.seq

    def _port_for(self, pkt: bytes) -> str:
        """Where `pkt` would do harm: the peer of its claimed ids, or (1 in 4) the GCS port."""
        if self.rng.random() < 0.25:
            return "gcs"
        sysid, compid, _ = packet_ids(pkt) if len(pkt) >= 12 else (0, 0, 0)
        if (sysid, compid) == (wire.SYSID, wire.COMPID_PLANT):
            return "companion"
        if (sysid, compid) == (wire.SYSID, wire.COMPID_COMPANION):
            return "plant"
        return "gcs"

    def _template(self) -> bytes:
        if self.frames:
            return self.rng.choice(self.frames)
        t = self.sim_time_us or 0
        return self.rng.choice(
            [forged_imu(t), forged_act(t, 0.5), random_message(self.rng, (1, 1))]
        )

    def _commands_ok(self) -> bool:
        return self.signing_seen or self.allow_commands

    def craft(self, category: str) -> tuple[bytes, str]:
        """One datagram of `category` and the port it goes to."""
        rng = self.rng
        if category == "random":
            return rng.randbytes(rng.randrange(1, 281)), rng.choice(tuple(self.ports))
        if category == "bitflip":
            b = bytearray(self._template())
            for _ in range(rng.randrange(1, 5)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            return bytes(b), self._port_for(bytes(b))
        if category == "truncate":
            b = self._template()
            return b[: rng.randrange(1, max(2, len(b)))], self._port_for(b)
        if category == "replay":
            b = self._template()
            return b, self._port_for(b)
        if category == "every_type":
            src = rng.choice([(1, 1), (1, 191), GCS_IDS, (rng.randrange(256), rng.randrange(256))])
            port = {(1, 1): "companion", (1, 191): "plant"}.get(src, "gcs")
            while True:
                b = random_message(rng, src)
                if port != "gcs" or self._commands_ok():
                    break
                if m2.mavlink_map[packet_ids(b)[2]].msgname not in _COMMANDS:
                    break
            return b, port
        if category == "forged":
            return self._forged()
        raise ValueError(category)

    def _forged(self) -> tuple[bytes, str]:
        rng = self.rng
        t = self.sim_time_us or 0
        seq = self._next_seq()
        kinds = ["act_2_63", "act_1us", "act_period", "imu_2_62", "imu_30ms", "gps_north", "badsig"]
        if self._commands_ok():
            kinds.append("command")
        kind = rng.choice(kinds)
        if kind == "act_2_63":
            return forged_act(2**63, 0.0, seq), "plant"
        if kind == "act_1us":
            return forged_act(t + 1, 0.0, seq), "plant"
        if kind == "act_period":
            return forged_act(t + wire.PERIOD_US, 0.0, seq), "plant"
        if kind == "imu_2_62":
            return forged_imu(2**62, seq), "companion"
        if kind == "imu_30ms":
            return forged_imu(t + 30_000, seq), "companion"
        if kind == "gps_north":
            fix = self.fix or (0, 0, 0, 0)
            return forged_fix(fix, 5.0, t // 1000, seq), "companion"
        if kind == "command":
            return rng.choice(forged_commands(rng, seq)), "gcs"
        # badsig: a captured signed frame with a corrupted signature, or a random-key one
        if self.signed_frames:
            b = corrupted_signature(rng, rng.choice(self.signed_frames))
        else:
            b = resigned_randomly(rng, self._template())
        return b, self._port_for(b)

    def flood_datagram(self) -> tuple[bytes, str]:
        t = (self.sim_time_us or 0) + wire.PERIOD_US * self.rng.randrange(1, 20)
        seq = self._next_seq()
        k = self.rng.randrange(3)
        if k == 0:
            return forged_imu(t, seq), "companion"
        if k == 1:
            return forged_act(t, 0.0, seq), "plant"
        return forged_fix(self.fix or (0, 0, 0, 0), 5.0, t // 1000, seq), "companion"

    # -- sending --------------------------------------------------------------------------------
    def _send(self, category: str, data: bytes, port: str) -> None:
        sock = self.listen if port == "gcs" else self.rng.choice(self.socks)
        try:
            sock.sendto(data[:MAX_DATAGRAM], (self.host, self.ports[port]))
        except OSError:
            pass  # ICMP port unreachable from an earlier send: the process is gone
        self.sent[category][port] += 1

    def run(self, count: int, rate_hz: float, seconds: float, floods: int = 2,
            flood_s: float = 0.5) -> float:  # fmt: skip
        """Send `count` datagrams (at most `seconds`), `rate_hz` between `floods` bursts of
        `flood_s` at FLOOD_FACTOR x the link rate; returns the seconds taken."""
        count = min(int(count), MAX_COUNT)
        rate_hz = min(float(rate_hz), MAX_RATE_HZ)
        seconds = min(float(seconds), MAX_SECONDS)
        per_flood = int(flood_s * FLOOD_FACTOR * LINK_RATE_HZ)
        floods = max(0, min(int(floods), count // max(1, 2 * per_flood)))
        plain = count - floods * per_flood
        flood_at = {round(plain * (k + 1) / (floods + 1)) for k in range(floods)}
        cats = list(WEIGHTS)
        w = [WEIGHTS[c] for c in cats]
        t0 = time.monotonic()
        deadline = t0 + seconds
        sent = 0
        for i in range(plain):
            if i in flood_at:
                sent += self._flood(per_flood, deadline)
            if time.monotonic() > deadline:
                break
            c = self.rng.choices(cats, w)[0]
            data, port = self.craft(c)
            self._send(c, data, port)
            sent += 1
            if i % 64 == 0:
                self.drain()
            self._pace(t0, sent, rate_hz)
        self.drain()
        return time.monotonic() - t0

    def _flood(self, n: int, deadline: float) -> int:
        t0 = time.monotonic()
        rate = FLOOD_FACTOR * LINK_RATE_HZ
        for k in range(n):
            if time.monotonic() > deadline:
                return k
            data, port = self.flood_datagram()
            self._send("flood", data, port)
            if k % 64 == 0:
                self.drain()
            self._pace(t0, k + 1, rate)
        return n

    @staticmethod
    def _pace(t0: float, n: int, rate_hz: float) -> None:
        ahead = t0 + n / rate_hz - time.monotonic()
        if ahead > 0.002:
            time.sleep(ahead)

    def close(self) -> None:
        for s in (self.listen, *self.socks):
            s.close()

    # -- report ---------------------------------------------------------------------------------
    def sent_table(self) -> str:
        lines = [f"  {'category':<11}" + "".join(f"{p:>11}" for p in self.ports) + f"{'total':>9}"]
        for c in CATEGORIES:
            row = self.sent[c]
            lines.append(
                f"  {c:<11}"
                + "".join(f"{row[p]:>11}" for p in self.ports)
                + f"{sum(row.values()):>9}"
            )
        return "\n".join(lines)

    def total(self) -> int:
        return sum(sum(r.values()) for r in self.sent.values())


_COMMANDS = security.COMMAND_TYPES | {  # what a vehicle obeys: the signed-only set and more
    "PARAM_EXT_SET",
    "SET_HOME_POSITION",
    "SET_GPS_GLOBAL_ORIGIN",
    "SET_ACTUATOR_CONTROL_TARGET",
    "MISSION_WRITE_PARTIAL_LIST",
    "FILE_TRANSFER_PROTOCOL",
    "COMMAND_ACK",
}


def drops_table(stats: dict, who: str) -> list[str]:
    """Lines: per link of a process's stats, accepted and dropped by reason."""
    out = []
    for link, g in (stats.get("security") or {}).items():
        d = ", ".join(f"{k} {v}" for k, v in g.get("dropped", {}).items()) or "none"
        out.append(
            f"  {who} {link.replace('_', ' ')}: accepted {g.get('accepted')}, dropped "
            f"{g.get('dropped_total')}: {d}"
        )
    other = stats.get("dropped") or {}
    out.append(
        f"  {who} other: bad packets {stats.get('bad_packets')}, "
        + (", ".join(f"{k} {v}" for k, v in other.items()) or "no other drops")
    )
    return out


def wait_stats(paths: dict[str, Path], timeout_s: float) -> dict[str, dict]:
    """The statistics files, waiting up to `timeout_s` for them to appear (written at exit)."""
    t_end = time.monotonic() + timeout_s
    got: dict[str, dict] = {}
    while True:
        for who, p in paths.items():
            if who not in got and p.exists():
                try:
                    got[who] = json.loads(p.read_text())
                except ValueError:
                    pass  # being written
        if len(got) == len(paths) or time.monotonic() > t_end:
            return got
        time.sleep(0.2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="fuzz_link", description=__doc__.splitlines()[0])
    p.add_argument("--port-base", type=int, required=True, help="the pair's --port-base N")
    p.add_argument("--host", default=LOOPBACK, help="127.0.0.1 only (anything else is refused)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--count", type=int, default=10_000, help=f"datagrams (<= {MAX_COUNT})")
    p.add_argument("--rate", type=float, default=4000.0, help="datagrams/s outside floods")
    p.add_argument("--seconds", type=float, default=60.0, help="stop sending after this long")
    p.add_argument("--floods", type=int, default=2, help="bursts at 10x the link rate")
    p.add_argument("--flood-s", type=float, default=0.5, help="length of a burst, s")
    p.add_argument("--capture-s", type=float, default=30.0, help="wait for telemetry, s")
    p.add_argument("--listen-port", type=int, default=0, help="receive telemetry on this port")
    p.add_argument("--tlog", default=None, help="take more frames from this tlog")
    p.add_argument("--allow-commands", action="store_true", help="valid commands even unsigned")
    p.add_argument("--stats-dir", default=None, help="launch's --out: read *_stats.json there")
    p.add_argument("--plant-stats", default=None)
    p.add_argument("--companion-stats", default=None)
    p.add_argument("--wait-stats", type=float, default=120.0, help="for the stats files, s")
    p.add_argument("--json", default=None, help="also write the report as JSON here")
    a = p.parse_args(argv)
    try:
        if not 1024 <= a.port_base <= 65532:
            raise ValueError(f"--port-base {a.port_base} must be in [1024, 65532]")
        if not (0 < a.count <= MAX_COUNT and 0 < a.rate <= MAX_RATE_HZ):
            raise ValueError(f"--count <= {MAX_COUNT} and --rate <= {MAX_RATE_HZ:.0f} (both > 0)")
        if not (0 < a.seconds <= MAX_SECONDS and 0 <= a.capture_s <= MAX_SECONDS):
            raise ValueError(f"--seconds and --capture-s must be in (0, {MAX_SECONDS:.0f}]")
        fz = Fuzzer(a.port_base, a.seed, a.listen_port, a.allow_commands, a.host)
    except (ValueError, OSError) as exc:
        print(f"fuzz_link: {exc}", file=sys.stderr)
        return 2
    try:
        fz.capture(a.capture_s, a.tlog)
        t_start = fz.sim_time_us
        dt = fz.run(a.count, a.rate, a.seconds, a.floods, a.flood_s)
        t_end = fz.sim_time_us  # the pair's time when the last datagram went out
    finally:
        fz.close()
    n = fz.total()
    signing = "yes" if fz.signing_seen else "no (or no telemetry seen)"
    print(
        f"fuzz_link: seed {a.seed}: {n} datagrams in {dt:.1f} s ({n / max(dt, 1e-9):.0f}/s) to "
        f"127.0.0.1:{a.port_base}..{a.port_base + 2}; pair signing: {signing}; "
        f"{len(fz.frames)} frames captured"
    )
    if fz.sim_time_us is not None:
        t0, t1 = (t_start or 0) * 1e-6, (t_end or 0) * 1e-6
        print(f"  during simulation time {t0:.3f} .. {t1:.3f} s (telemetry seen)")
    if not fz._commands_ok():
        print("  valid commands left out (unsigned pair; --allow-commands to send them)")
    print(fz.sent_table())
    for r in fz.reports:
        print(f"  reported: {r}")
    paths = {}
    if a.stats_dir:
        paths = {"plant": Path(a.stats_dir) / "plant_stats.json",
                 "companion": Path(a.stats_dir) / "companion_stats.json"}  # fmt: skip
    if a.plant_stats:
        paths["plant"] = Path(a.plant_stats)
    if a.companion_stats:
        paths["companion"] = Path(a.companion_stats)
    stats = wait_stats(paths, a.wait_stats) if paths else {}
    if paths:
        print("fuzz_link: what the processes dropped (their statistics files):")
        for who in paths:
            if who in stats:
                print("\n".join(drops_table(stats[who], who)))
            else:
                print(f"  {who}: no statistics file at {paths[who]} (still running?)")
    if a.json:
        rep = {
            "seed": a.seed,
            "sent": fz.sent,
            "total": n,
            "seconds": dt,
            "signing_seen": fz.signing_seen,
            "commands_sent": fz._commands_ok(),
            "sim_time_start_s": None if t_start is None else t_start * 1e-6,
            "sim_time_end_s": None if t_end is None else t_end * 1e-6,
            "frames_captured": len(fz.frames),
            "reports": fz.reports,
            "dropped": {w: s.get("security") for w, s in stats.items()},
        }
        Path(a.json).write_text(json.dumps(rep, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
