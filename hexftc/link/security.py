"""Link security of the SITL pair: who may talk on each link, MAVLink 2 signing, and whether a
sample time is plausible. One `Gate` per receiving socket; the shells call `gate.admit(addr)`
for each datagram (before parsing it) and `gate.accept(msg, addr)` for each message; whatever
fails is dropped and counted by reason (`gate.as_dict()`, in each process's stats file and so in
summary.json's "link").

Checks, in order (docs/mavlink.md, "Security"):
1. address: the internal links take datagrams only from the peer's socket (127.0.0.1 and the
   port fixed by --port-base); the ground-station link from any port of 127.0.0.1;
2. ids: the plant's companion link only (1, 191); the companion's plant link (1, 1) and, for
   messages the plant routes from a ground station, any system but 1 - never a sample type
   (HIGHRES_IMU, ATTITUDE, GLOBAL_POSITION_INT, ACTUATOR_OUTPUT_STATUS); the ground-station
   link anything but system 1 (the vehicle's own id);
3. signing (with --signing-key): every message must carry a good MAVLink 2 signature; replay
   protection per stream (link id, system, component) as the MAVLink signing spec: timestamps
   strictly increasing, a new stream at most 60 s behind our clock. The timestamp of a stream
   is updated only after its signature checked out (pymavlink 2.4.50's `check_signature` sets it
   before, so one forged packet with a huge timestamp would lock a stream out);
4. sample times (`SampleTimes`, the companion's plant link): never backwards except the same
   sample again (a resend), at most `MAX_AHEAD_US` ahead of the last HIGHRES_IMU (plus the wall
   time since it, in real time), never beyond `MAX_SAMPLE_TIME_US`. The plant's counterpart for
   ACTUATOR_OUTPUT_STATUS is `answer_problem`: a command must answer a sample it sent.
Accepted commands (`COMMAND_TYPES`) are logged, one line each on stderr (bursts summarised);
the plant's tlog holds every accepted message.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import sys
import time

from hexftc.link import wire
from hexftc.model.config import MAX_DURATION_S

LOOPBACK = "127.0.0.1"
# Signing link ids (one per sending MAVLink object, so each is its own signed stream).
LINK_ID_PLANT_GCS = 1
LINK_ID_PLANT_COMPANION = 2
LINK_ID_COMPANION = 3
NEW_STREAM_WINDOW = 6_000_000  # 60 s in signing units (10 us): MAVLink spec, as pymavlink
MAX_STREAMS = 64  # signed streams remembered per link (only key holders can add one)
MAX_KEY_FILE_BYTES = 4096
MAX_GCS_PEERS = 8  # ground stations the plant sends telemetry to (configured + learned)
# Sample-time plausibility (the companion's plant link).
MAX_AHEAD_US = 4 * wire.PERIOD_US  # lockstep: the plant advances one period per answer
REALTIME_WALL_FACTOR = 1.5  # real time: + 1.5 x the wall time since the last HIGHRES_IMU
MAX_SAMPLE_TIME_US = int(MAX_DURATION_S * 1e6) + 1_000_000  # the longest run + 1 s
REPORT_PERIOD_S = 5.0  # at most one "dropped ..." report per gate per 5 s (wall)
COMMAND_LOG_BURST = 20  # command log lines per second before they are summarised

SAMPLE_TYPES = frozenset(
    {"HIGHRES_IMU", "ATTITUDE", "GLOBAL_POSITION_INT", "ACTUATOR_OUTPUT_STATUS"}
)
# Messages that change what the vehicle does: accepted only signed when signing is on, and
# logged when accepted.
COMMAND_TYPES = frozenset(
    {
        "PARAM_SET",
        "COMMAND_LONG",
        "COMMAND_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "SET_ATTITUDE_TARGET",
        "SET_MODE",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_COUNT",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
        "MANUAL_CONTROL",
        "RC_CHANNELS_OVERRIDE",
        "SETUP_SIGNING",
    }
)
_IFLAG_SIGNED = 0x01
_SIG_LEN = 13  # link id (1), timestamp (6), signature (6)
_SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC


# ---------------------------------------------------------------- key files


class SigningKeyError(ValueError):
    """A signing key file that must not be used (one line, never the key itself)."""


def secret_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing secret: SHA-256 of the passphrase, as MAVProxy's `signing key`."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path) -> bytes | None:
    """The secret of key file `path` (None: no signing). The file holds a passphrase (leading
    and trailing white space ignored) and must be a regular file readable by its owner only."""
    if path is None:
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"signing key {path}: not a regular file")
        if st.st_mode & 0o077:
            raise SigningKeyError(
                f"signing key {path}: mode {stat.S_IMODE(st.st_mode):04o} lets group or others "
                f"at it; use chmod 600 {path}"
            )
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise SigningKeyError(f"signing key {path}: over {MAX_KEY_FILE_BYTES} bytes")
        raw = os.read(fd, MAX_KEY_FILE_BYTES + 1)
    finally:
        os.close(fd)
    try:
        passphrase = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key {path}: not UTF-8 text") from None
    if not passphrase:
        raise SigningKeyError(f"signing key {path}: empty passphrase")
    return secret_from_passphrase(passphrase)


def refuse_bad_key(path, prog: str) -> bool:
    """True (after one line on stderr) if --signing-key `path` cannot be used."""
    try:
        load_signing_key(path)
    except SigningKeyError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return True
    return False


# ---------------------------------------------------------------- signing


def sign_outgoing(mav, secret: bytes | None, link_id: int) -> None:
    """Make `mav` sign what it packs (pymavlink's signing); no-op without a secret. Its
    timestamp follows the clock (`wire.pack` keeps it there)."""
    if secret is None:
        return
    s = mav.signing
    s.secret_key = secret
    s.link_id = int(link_id)
    s.sign_outgoing = True
    s.timestamp = wire.signing_timestamp_now()


def fresh(mav, packets: list[bytes]) -> list[bytes]:
    """`packets` (each one or more whole MAVLink packets) re-signed with new timestamps, for a
    resend that the peer's replay protection must not take for a replay; unchanged without
    signing. Sequence numbers stay, so the receiver still counts a duplicate."""
    s = mav.signing
    if not s.sign_outgoing:
        return packets
    return [_resign(s, p) for p in packets]


def _resign(s, data: bytes) -> bytes:
    out, i, n = [], 0, len(data)
    while i + 12 <= n and data[i] == 253:
        signed = data[i + 2] & _IFLAG_SIGNED
        end = i + 12 + data[i + 1] + (_SIG_LEN if signed else 0)
        if not signed or end > n:
            break
        body = data[i : end - _SIG_LEN]
        s.timestamp = max(s.timestamp + 1, wire.signing_timestamp_now())
        tail = struct.pack("<BQ", s.link_id, s.timestamp)[:7]
        out.append(body + tail + hashlib.sha256(s.secret_key + body + tail).digest()[:6])
        i = end
    return b"".join(out) + data[i:]


def signature_problem(state: dict, secret: bytes, msgbuf, src: tuple[int, int]) -> str | None:
    """None if `msgbuf` (a whole signed MAVLink 2 packet) carries a good signature that is not
    a replay; else the reason. `state`: {"streams": {(link, sys, comp): ts}, "now": ts} (and
    "hash": SHA-256 of the secret so far, cached)."""
    buf = msgbuf
    if len(buf) < 12 + _SIG_LEN:
        return "bad_signature"
    h = state.get("hash")
    if h is None:
        h = state["hash"] = hashlib.sha256(secret)
    h = h.copy()
    h.update(buf[:-6])
    if not hmac.compare_digest(h.digest()[:6], bytes(buf[-6:])):
        return "bad_signature"
    ts = int.from_bytes(buf[-12:-6], "little")
    key = (buf[-13], src[0], src[1])
    streams = state["streams"]
    now = max(state["now"], wire.signing_timestamp_now())
    last = streams.get(key)
    if last is None:
        if ts + NEW_STREAM_WINDOW < now:
            return "stale_signature"
        if len(streams) >= MAX_STREAMS:
            return "signing_streams_full"
    elif ts <= last:
        return "replayed_signature"
    streams[key] = ts
    state["now"] = max(now, ts)
    return None


def is_signed(msg) -> bool:
    return bool(msg.get_header().incompat_flags & _IFLAG_SIGNED)


# ---------------------------------------------------------------- sample times


class SampleTimes:
    """Plausibility of the sample times the plant sends the companion: HIGHRES_IMU.time_usec,
    ATTITUDE and GLOBAL_POSITION_INT time_boot_ms (us). Each stream never goes backwards (the
    same time again is a resend); none is more than `max_ahead_us` ahead of the last accepted
    HIGHRES_IMU (+ REALTIME_WALL_FACTOR x the wall time since it, in real time: there the
    sample clock runs with the wall clock, so a stretch of lost datagrams is accepted once its
    time has passed); none beyond MAX_SAMPLE_TIME_US. The first HIGHRES_IMU sets the clock (a
    companion restarted mid-flight joins at the current time); what comes before it (the
    ATTITUDE of the same datagram) is taken but sets no time, so it cannot lock a stream."""

    _FIELDS = {"HIGHRES_IMU": ("time_usec", 1), "ATTITUDE": ("time_boot_ms", 1000)}
    _FIELDS["GLOBAL_POSITION_INT"] = ("time_boot_ms", 1000)

    def __init__(self, lockstep: bool, max_ahead_us: int = MAX_AHEAD_US, clock=time.monotonic):
        self.lockstep = bool(lockstep)
        self.max_ahead_us = int(max_ahead_us)
        self.clock = clock
        self.last = dict.fromkeys(self._FIELDS, -1)
        self.imu_wall = 0.0

    def problem(self, msg) -> str | None:
        """None if `msg`'s sample time is plausible (and then it is the stream's new time)."""
        t = msg.get_type()
        spec = self._FIELDS.get(t)
        if spec is None:
            return None
        return self.problem_at(t, int(getattr(msg, spec[0])) * spec[1])

    def problem_at(self, t: str, t_us: int) -> str | None:
        """`problem` of a message of type `t` (one of the sample types) with sample time t_us."""
        if not 0 <= t_us <= MAX_SAMPLE_TIME_US:
            return "time_out_of_range"
        if t_us < self.last[t]:
            return "time_backwards"
        ref = self.last["HIGHRES_IMU"]
        now = 0.0 if self.lockstep else self.clock()  # the wall clock counts in real time only
        if ref >= 0:
            bound = ref + self.max_ahead_us
            if not self.lockstep:
                bound += int((now - self.imu_wall) * 1e6 * REALTIME_WALL_FACTOR)
            if t_us > bound:
                return "time_ahead"
        if t == "HIGHRES_IMU":
            self.imu_wall = now
        elif ref < 0:
            return None  # before the first HIGHRES_IMU: taken, but sets no stream's time
        self.last[t] = t_us
        return None


def answer_problem(time_usec: int, answered_us: int, outstanding) -> str | None:
    """Why an ACTUATOR_OUTPUT_STATUS with `time_usec` is not the answer to a sample the plant
    sent: None if it answers one of `outstanding` (sample times sent and not yet answered, in
    sending order) later than the last answer `answered_us`; "duplicate" if not later (a
    resent answer); "time_ahead" if later than every sample sent; else "time_unknown"."""
    if time_usec <= answered_us:
        return "duplicate"
    if time_usec in outstanding:
        return None
    newest = next(reversed(outstanding), -1) if outstanding else -1
    return "time_ahead" if time_usec > newest else "time_unknown"


# ---------------------------------------------------------------- sources


def _companion_link_sources(sysid: int, compid: int, msg_type: str) -> str | None:
    """The plant's companion link: the companion only."""
    if sysid != wire.SYSID or compid != wire.COMPID_COMPANION:
        return "foreign_ids"
    return None


def _gcs_link_sources(sysid: int, compid: int, msg_type: str) -> str | None:
    """The plant's ground-station link: anyone but this vehicle's system."""
    if sysid == wire.SYSID:
        return "vehicle_ids_from_gcs"
    return None


def _plant_link_sources(sysid: int, compid: int, msg_type: str) -> str | None:
    """The companion's plant link: the plant, and ground stations' messages it routes."""
    if sysid == wire.SYSID:
        return None if compid == wire.COMPID_PLANT else "foreign_ids"
    if msg_type in SAMPLE_TYPES:
        return "sample_from_foreign_ids"
    return None


# ---------------------------------------------------------------- the gate


class CommandLog:
    """One stderr line per accepted command; past COMMAND_LOG_BURST in a second, a summary."""

    def __init__(self, prog: str, out=None, clock=time.monotonic) -> None:
        self.prog, self.out, self.clock = prog, out, clock
        self.window_start = -1e9
        self.in_window = 0
        self.suppressed = 0
        self.count = 0

    def log(self, msg, addr, signed: bool) -> None:
        self.count += 1
        now = self.clock()
        if now - self.window_start >= 1.0:
            if self.suppressed:
                self._line(f"{self.suppressed} more commands accepted (see the tlog)")
            self.window_start, self.in_window, self.suppressed = now, 0, 0
        self.in_window += 1
        if self.in_window > COMMAND_LOG_BURST:
            self.suppressed += 1
            return
        h = msg.get_header()
        how = "signed" if signed else "unsigned"
        where = f"{addr[0]}:{addr[1]}" if addr else "?"
        self._line(
            f"accepted {msg.get_type()} from {h.srcSystem}:{h.srcComponent} at {where} "
            f"({how}): {_brief(msg)}"
        )

    def _line(self, text: str) -> None:
        print(f"{self.prog}: {text}", file=self.out or sys.stderr, flush=True)


def _brief(msg, limit: int = 200) -> str:
    parts = []
    for k in msg.get_fieldnames():
        v = getattr(msg, k, None)
        if isinstance(v, bytes | bytearray):
            v = bytes(v).rstrip(b"\x00").decode("ascii", errors="replace")
        elif isinstance(v, float):
            v = f"{v:.6g}"
        elif isinstance(v, list):
            v = "[...]"
        parts.append(f"{k}={v}")
    s = " ".join(parts)
    return s if len(s) <= limit else s[: limit - 3] + "..."


class Gate:
    """Admission control of one receiving socket (see the module docstring).

    `peer`: the one (host, port) the link takes datagrams from, or None for any port of
    127.0.0.1. `sources(sysid, compid, type) -> reason | None`: which ids may send what.
    `secret`: signing on (every message must be signed). `times`: a `SampleTimes`.
    `report(text)`: called with a summary of new drops, at most every REPORT_PERIOD_S.
    """

    def __init__(
        self,
        name: str,
        *,
        peer: tuple[str, int] | None,
        sources,
        secret: bytes | None = None,
        times: SampleTimes | None = None,
        prog: str = "hexftc",
        report=None,
        clock=time.monotonic,
    ) -> None:
        self.name = name
        self.peer = None if peer is None else (str(peer[0]), int(peer[1]))
        self.sources = sources
        self.secret = secret
        self.sig_state = {"streams": {}, "now": 0}
        self.times = times
        self.commands = CommandLog(prog)
        self.report = report
        self.clock = clock
        self.accepted = 0
        self.dropped: dict[str, int] = {}
        self._unreported: dict[str, int] = {}
        self._next_report = 0.0

    # -- the two calls of the receive paths ----------------------------------------------------
    def admit(self, addr) -> bool:
        """True if a datagram from `addr` may be parsed (the address rule)."""
        why = self._address_problem(addr)
        if why is None:
            return True
        self.drop(why)
        return False

    def accept(self, msg, addr) -> bool:
        """True if `msg`, received from `addr`, may be used; else it is counted by reason."""
        why = self._problem(msg, addr)
        if why is not None:
            self.drop(why)
            return False
        self.accepted += 1
        return True

    def accept_raw(self, item) -> bool:
        """`accept` of a raw sample packet of a datagram `admit` took (`wire.DatagramParser.
        parse(data, raw_ids)`: id, values, ids, seq, flags, packet): the same checks and
        counts, read from the packet's fields instead of a message object (the address was
        checked for the datagram; sample types are never commands)."""
        msg_id, values, sysid, compid, _seq, flags, pkt = item
        t = wire.RAW_NAMES[msg_id]
        why = self.sources(sysid, compid, t)
        if why is None and self.secret is not None:
            if not flags & _IFLAG_SIGNED:
                why = "unsigned"
            else:
                why = signature_problem(self.sig_state, self.secret, pkt, (sysid, compid))
        if why is None and self.times is not None:
            spec = SampleTimes._FIELDS.get(t)
            if spec is not None:  # the time field comes first in each sample type's payload
                why = self.times.problem_at(t, int(values[0]) * spec[1])
        if why is not None:
            self.drop(why)
            return False
        self.accepted += 1
        return True

    # -- the checks -----------------------------------------------------------------------------
    def _address_problem(self, addr) -> str | None:
        try:
            host, port = addr[0], addr[1]
        except (TypeError, IndexError):
            return "foreign_address"
        if self.peer is None:
            return None if host == LOOPBACK else "non_loopback_address"
        return None if (host, port) == self.peer else "foreign_address"

    def _problem(self, msg, addr) -> str | None:
        why = self._address_problem(addr)
        if why is not None:
            return why
        try:
            h = msg.get_header()
            t = msg.get_type()
            why = self.sources(h.srcSystem, h.srcComponent, t)
            if why is not None:
                return why
            signed = False
            if self.secret is not None:
                if not h.incompat_flags & _IFLAG_SIGNED:
                    return "unsigned_command" if t in COMMAND_TYPES else "unsigned"
                why = signature_problem(
                    self.sig_state, self.secret, msg.get_msgbuf(), (h.srcSystem, h.srcComponent)
                )
                if why is not None:
                    return why
                signed = True
            if self.times is not None:
                why = self.times.problem(msg)
                if why is not None:
                    return why
        except Exception:  # noqa: BLE001 - untrusted input must never raise out of the gate
            return "unreadable"
        if t in COMMAND_TYPES and getattr(msg, "target_system", 0) in (0, wire.SYSID):
            h = msg.get_header()
            if (h.srcSystem, h.srcComponent) != (wire.SYSID, wire.COMPID_PLANT):
                self.commands.log(msg, addr, signed)  # not the plant's own targets (scenario,
                # navigator legs, 10 Hz): it logged the ground-station command behind them
        return None

    # -- counting -------------------------------------------------------------------------------
    def drop(self, why: str) -> None:
        """Count one dropped message (or datagram) under `why`."""
        self.dropped[why] = self.dropped.get(why, 0) + 1
        self._unreported[why] = self._unreported.get(why, 0) + 1
        if self.report is not None:
            now = self.clock()
            if now >= self._next_report:
                self._next_report = now + REPORT_PERIOD_S
                n = sum(self._unreported.values())
                top = sorted(self._unreported.items(), key=lambda kv: -kv[1])[:3]
                self._unreported = {}
                detail = ", ".join(f"{k} {v}" for k, v in top)
                self.report(f"{self.name} dropped {n}: {detail}")  # fits a STATUSTEXT

    def as_dict(self) -> dict:
        return {
            "peer": f"{self.peer[0]}:{self.peer[1]}" if self.peer else f"{LOOPBACK}:*",
            "signing": self.secret is not None,
            "accepted": self.accepted,
            "dropped_total": sum(self.dropped.values()),
            "dropped": dict(sorted(self.dropped.items())),
            "commands_accepted": self.commands.count,
        }


# ---------------------------------------------------------------- the three links


def plant_companion_gate(port_base: int, secret=None, report=None) -> Gate:
    """The plant's companion link (port N): the companion's socket (N+1) and ids (1, 191)."""
    return Gate(
        "companion link",
        peer=(LOOPBACK, int(port_base) + 1),
        sources=_companion_link_sources,
        secret=secret,
        prog="plant",
        report=report,
    )


def plant_gcs_gate(secret=None, report=None) -> Gate:
    """The plant's ground-station link (port N+2): any port of 127.0.0.1, not system 1."""
    return Gate(
        "gcs link", peer=None, sources=_gcs_link_sources, secret=secret, prog="plant",
        report=report,
    )  # fmt: skip


def companion_plant_gate(port_base: int, lockstep: bool, secret=None, report=None) -> Gate:
    """The companion's plant link (port N+1): the plant's socket (N), sample times checked."""
    return Gate(
        "plant link",
        peer=(LOOPBACK, int(port_base)),
        sources=_plant_link_sources,
        secret=secret,
        times=SampleTimes(lockstep),
        prog="companion",
        report=report,
    )
