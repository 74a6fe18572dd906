"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, https://mavlink.io/en/services/ftp.html), vehicle side:
the parameter file ArduPilot serves (`@PARAM/param.pck`) and a NAK with the error code for
everything else, at once, so no ground station waits for a timeout.

Functional core: `FtpServer.handle(payload, client, now_s)` takes the 251-byte FTP payload of
one request (sender (system, component), wall-clock seconds) and returns the reply payloads;
no sockets. `ParamFiles` is the read-only file system it serves; `pack_params` writes
ArduPilot's packed parameter format (AP_Filesystem_Param: what MAVProxy's `param fetch` and
QGroundControl read). `PlantFtp` at the end is the plant's thin shell around them.

Semantics (ArduPilot's GCS_FTP, with PX4's error codes where ArduPilot answers only "Fail"):
- sessions are chosen by the client (the id in the request, echoed in every reply) and belong
  to its (system, component); at most `MAX_SESSIONS`, an idle one's slot is taken after
  `SESSION_TIMEOUT_S`, an idle one is closed after `SESSION_KILL_S`;
- a reply's seq is the request's + 1 (a burst counts on per packet); a request equal to the
  last one of its (client, session) is answered with the same replies, not executed again;
- a file is a snapshot taken at OpenFileRO: every read of the session sees the same bytes and
  the size in the open ACK is exact (QGroundControl checks it);
- `@PARAM/param.pck[?withdefaults=1][&start=N][&count=C]`: header (magic 0x671b, or 0x671c
  with defaults; number of entries; total parameters), then per parameter: type | flags << 4,
  common prefix length | (name length - 1) << 4, the rest of the name, the little-endian value
  (and the default when it differs). Zero pad bytes keep every value inside one 239-byte read.
"""

from __future__ import annotations

import struct
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

# Opcodes (MAVLink FTP).
NONE, TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 0, 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 11, 12, 13, 14, 15
ACK, NAK = 128, 129
WRITE_OPS = frozenset(range(CREATE_FILE, RENAME + 1))  # a read-only file system
# Error codes (MAV_FTP_ERR), in data[0] of a NAK.
ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION = 1, 2, 3, 4
ERR_NO_SESSIONS_AVAILABLE, ERR_EOF, ERR_UNKNOWN_COMMAND = 5, 6, 7
ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 8, 9, 10
ERROR_NAMES = {
    ERR_FAIL: "fail", ERR_FAIL_ERRNO: "fail_errno", ERR_INVALID_DATA_SIZE: "invalid_data_size",
    ERR_INVALID_SESSION: "invalid_session", ERR_NO_SESSIONS_AVAILABLE: "no_sessions_available",
    ERR_EOF: "eof", ERR_UNKNOWN_COMMAND: "unknown_command", ERR_FILE_EXISTS: "file_exists",
    ERR_FILE_PROTECTED: "file_protected", ERR_FILE_NOT_FOUND: "file_not_found",
}  # fmt: skip
EINVAL = 22  # errno in data[1] of a FAIL_ERRNO NAK (a bad query in a file name)

PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload
HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
DATA_LEN = PAYLOAD_LEN - HEADER.size  # 239
MAX_SESSIONS = 5  # ArduPilot's session table (MAVProxy's default concurrency is 5 too)
SESSION_TIMEOUT_S = 3.0  # an idle session's slot may go to a new session after this
SESSION_KILL_S = 20.0  # an idle session is closed after this
MAX_BURST_PACKETS = 64  # per BurstReadFile request (then burst_complete; the client goes on)
MAX_CACHED = 16  # (client, session) pairs whose last reply is kept for a retransmission
MAX_FILE_BYTES = 65535  # a snapshot larger than this is refused (ArduPilot's uint16 limit)

# ArduPilot's packed parameter file (AP_Filesystem_Param.cpp).
PARAM_MAGIC, PARAM_MAGIC_DEFAULTS = 0x671B, 0x671C
AP_PARAM_INT8, AP_PARAM_INT16, AP_PARAM_INT32, AP_PARAM_FLOAT = 1, 2, 3, 4
_AP_FORMAT = {AP_PARAM_INT8: "<b", AP_PARAM_INT16: "<h", AP_PARAM_INT32: "<i", AP_PARAM_FLOAT: "<f"}
PARAM_DIR, PARAM_FILE = "@PARAM", "param.pck"


class FtpError(Exception):
    """A request that fails: answered with a NAK carrying `code` (and `errno` for FAIL_ERRNO)."""

    def __init__(self, code: int, errno: int | None = None) -> None:
        super().__init__(ERROR_NAMES.get(code, str(code)))
        self.code, self.errno = code, errno


@dataclass(frozen=True)
class Request:
    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes  # DATA_LEN bytes (zero-filled)

    @classmethod
    def parse(cls, payload: bytes) -> Request:
        """Any byte string: MAVLink 2 cuts trailing zeros, so a short payload is zero-filled."""
        p = bytes(payload[:PAYLOAD_LEN]).ljust(PAYLOAD_LEN, b"\0")
        seq, session, op, size, req_op, burst, _pad, offset = HEADER.unpack_from(p)
        return cls(seq, session, op, size, req_op, burst, offset, p[HEADER.size :])

    def name(self) -> str:
        """The path in data[:size] (one trailing NUL allowed); InvalidDataSize if it is empty,
        longer than the data or holds a NUL; FileNotFound if it is not ASCII."""
        if not 0 < self.size <= DATA_LEN:
            raise FtpError(ERR_INVALID_DATA_SIZE)
        raw = self.data[: self.size]
        if raw.endswith(b"\0"):
            raw = raw[:-1]
        if not raw or b"\0" in raw:
            raise FtpError(ERR_INVALID_DATA_SIZE)
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            raise FtpError(ERR_FILE_NOT_FOUND) from None


def reply(req: Request, opcode: int, data: bytes = b"", offset: int = 0, seq_add: int = 1,
          burst_complete: int = 0) -> bytes:  # fmt: skip
    """A 251-byte reply payload to `req` (seq + seq_add, same session, req_opcode = its op)."""
    hdr = HEADER.pack((req.seq + seq_add) & 0xFFFF, req.session, opcode, len(data), req.opcode,
                      burst_complete, 0, offset & 0xFFFFFFFF)  # fmt: skip
    return (hdr + data).ljust(PAYLOAD_LEN, b"\0")


def nak(req: Request, err: FtpError, offset: int = 0) -> bytes:
    data = bytes([err.code]) if err.errno is None else bytes([err.code, err.errno & 0xFF])
    return reply(req, NAK, data, offset)


def crc32(data: bytes) -> int:
    """CalcFileCRC32 as ArduPilot (crc_crc32) and PX4 (crc32part) compute it: the reflected
    CRC-32 table from a zero seed without the final inversion (zlib's, with both cancelled)."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


# ------------------------------------------------------------------ the parameter file


def pack_params(params: Sequence[tuple[str, float, int]], defaults: dict[str, float] | None = None,
                start: int = 0, count: int = 0, block: int = DATA_LEN) -> bytes:  # fmt: skip
    """ArduPilot's packed parameter file of `params` ((name, value, AP type) in index order);
    `defaults` (name -> default) gives the with-defaults form (a default stored only where it
    differs from the value); `start` / `count` select entries (count 0: all to the end).
    Pad bytes (zeros, skipped by readers) keep every value inside one `block`-byte read."""
    total = len(params)
    sel = params[start : start + count if count else None]
    magic = PARAM_MAGIC if defaults is None else PARAM_MAGIC_DEFAULTS
    out = bytearray(struct.pack("<HHH", magic, len(sel), total))
    last = b""
    for name, value, ptype in sel:
        nb = name.encode("ascii")
        if not 1 <= len(nb) <= 16 or ptype not in _AP_FORMAT:
            raise ValueError(f"parameter {name!r}: name of 1..16 characters and an AP type")
        fmt = _AP_FORMAT[ptype]
        v = _packed_value(fmt, value)
        common = 0  # shared with the previous name, at most 15 (4 bits), one byte left
        while common < min(len(nb) - 1, len(last), 15) and nb[common] == last[common]:
            common += 1
        rest = nb[common:]
        d = None
        if defaults is not None and name in defaults:
            d = _packed_value(fmt, defaults[name])
            d = None if d == v else d
        entry = bytes([ptype | (1 << 4 if d else 0), common | (len(rest) - 1) << 4]) + rest + v
        entry += d or b""
        size = struct.calcsize(fmt)
        fields = [2 + len(rest) + k * size for k in range(2 if d else 1)]
        pad = 0
        while size > 1 and pad < block and _crosses(len(out) + pad, fields, size, block):
            pad += 1
        out += bytes(pad) + entry
        last = nb
    return bytes(out)


def _crosses(at: int, fields: list[int], size: int, block: int) -> bool:
    """Would a value of `size` bytes at at + f (f in fields) span two `block`-byte reads?"""
    return any((at + f) // block != (at + f + size - 1) // block for f in fields)


def _packed_value(fmt: str, value: float) -> bytes:
    return struct.pack(fmt, float(value) if fmt == "<f" else int(value))


def unpack_params(data: bytes) -> tuple[list[tuple[str, float, int]], dict[str, float] | None]:
    """The inverse of `pack_params` (used by the tests and the docs' example): (entries,
    defaults or None). Raises ValueError on a malformed file."""
    if len(data) < 6:
        raise ValueError("param.pck: shorter than its header")
    magic, n, total = struct.unpack_from("<HHH", data)
    if magic not in (PARAM_MAGIC, PARAM_MAGIC_DEFAULTS):
        raise ValueError(f"param.pck: bad magic {magic:#x}")
    with_defaults = magic == PARAM_MAGIC_DEFAULTS
    out, defaults, last, i = [], {} if with_defaults else None, b"", 6
    try:
        while i < len(data):
            i, last = _unpack_entry(data, i, last, out, defaults)
    except (IndexError, struct.error, UnicodeDecodeError) as e:
        raise ValueError(f"param.pck: truncated or corrupt entry at {i}") from e
    if len(out) != n:
        raise ValueError(f"param.pck: {len(out)} entries, header says {n} (of {total})")
    return out, defaults


def _unpack_entry(data: bytes, i: int, last: bytes, out: list, defaults) -> tuple[int, bytes]:
    """One entry (or pad byte) at data[i]: appended to `out`; -> (next index, its name)."""
    if data[i] == 0:
        return i + 1, last  # a pad byte
    ptype, flags = data[i] & 0x0F, data[i] >> 4
    common, name_len = data[i + 1] & 0x0F, (data[i + 1] >> 4) + 1
    if ptype not in _AP_FORMAT:
        raise ValueError(f"param.pck: bad type {ptype} at {i}")
    fmt = _AP_FORMAT[ptype]
    name = last[:common] + data[i + 2 : i + 2 + name_len]
    j = i + 2 + name_len
    (v,) = struct.unpack_from(fmt, data, j)
    j += struct.calcsize(fmt)
    if defaults is not None:
        dv = v
        if flags & 1:
            (dv,) = struct.unpack_from(fmt, data, j)
            j += struct.calcsize(fmt)
        defaults[name.decode()] = dv
    out.append((name.decode(), v, ptype))
    return j, name


def _query(q: str) -> dict[str, int]:
    """`withdefaults=1&start=N&count=C` -> ints; FAIL_ERRNO EINVAL for anything else."""
    out: dict[str, int] = {}
    for part in q.split("&") if q else ():
        key, _, val = part.partition("=")
        if key not in ("withdefaults", "start", "count") or not val.isdigit() or len(val) > 5:
            raise FtpError(ERR_FAIL_ERRNO, EINVAL)
        out[key] = int(val)
    if out.get("withdefaults", 0) > 1:
        raise FtpError(ERR_FAIL_ERRNO, EINVAL)
    return out


class ParamFiles:
    """The read-only file system: `/` holds the directory `@PARAM`, which holds `param.pck`.
    `params()` gives (name, value, AP type) in PARAM index order, at the time of the call."""

    def __init__(self, params: Callable[[], Sequence[tuple[str, float, int]]],
                 defaults: dict[str, float] | None = None) -> None:  # fmt: skip
        self.params = params
        self.defaults = dict(defaults or {})

    @staticmethod
    def _split(path: str) -> list[str]:
        return [p for p in path.split("/") if p not in ("", ".")]

    def listdir(self, path: str) -> list[str]:
        """Entries as ListDirectory sends them: `D<name>` or `F<name>\\t<size>`."""
        parts = self._split(path)
        if not parts:
            return [f"D{PARAM_DIR}"]
        if parts == [PARAM_DIR]:
            return [f"F{PARAM_FILE}\t{len(pack_params(self.params()))}"]
        raise FtpError(ERR_FILE_NOT_FOUND)

    def read(self, path: str) -> bytes:
        """The whole file now (a snapshot); FileNotFound for every other path."""
        name, _, q = path.partition("?")
        if self._split(name) != [PARAM_DIR, PARAM_FILE]:
            raise FtpError(ERR_FILE_NOT_FOUND)
        opts = _query(q)
        params = list(self.params())
        start, count = opts.get("start", 0), opts.get("count", 0)
        if start >= len(params) and params:
            raise FtpError(ERR_FAIL_ERRNO, EINVAL)
        defaults = self.defaults if opts.get("withdefaults") else None
        return pack_params(params, defaults, start, count)


# ------------------------------------------------------------------ the server


@dataclass
class _Session:
    path: str
    data: bytes
    last_s: float


class FtpServer:
    """MAVLink FTP server over a read-only file system (`listdir(path)`, `read(path)`, both
    raising FtpError). Bounded: `MAX_SESSIONS` open files, `MAX_CACHED` remembered replies,
    `MAX_BURST_PACKETS` per burst; a malformed request is answered with a NAK, never raised."""

    def __init__(self, fs, max_sessions: int = MAX_SESSIONS) -> None:
        self.fs = fs
        self.max_sessions = int(max_sessions)
        self.sessions: OrderedDict[tuple, _Session] = OrderedDict()  # (sys, comp, id), LRU
        self.cache: OrderedDict[tuple, tuple[bytes, list[bytes]]] = OrderedDict()
        self.counts: dict = {"requests": 0, "replies": 0, "duplicates": 0, "ignored": 0,
                             "errors": 0, "naks": {}}  # fmt: skip

    def handle(self, payload: bytes, client: tuple[int, int] = (0, 0), now_s: float = 0.0
               ) -> list[bytes]:  # fmt: skip
        """The reply payloads (251 bytes each) to one request payload from `client`."""
        req = Request.parse(payload)
        self.counts["requests"] += 1
        if req.opcode in (ACK, NAK):
            self.counts["ignored"] += 1  # an answer sent to the server: never answered
            return []
        key = (int(client[0]), int(client[1]), req.session)
        raw = bytes(payload[:PAYLOAD_LEN]).ljust(PAYLOAD_LEN, b"\0")
        hit = self.cache.get(key)
        if hit is not None and hit[0] == raw:  # a retransmission: the same answer again
            self.counts["duplicates"] += 1
            self.cache.move_to_end(key)
            self._touch(key, now_s)
            return list(hit[1])
        self._expire(now_s)
        try:
            out = self._dispatch(req, key, now_s)
        except FtpError as e:
            out = [nak(req, e, req.offset)]
        except Exception:  # a bug must not take the vehicle down: answered, counted
            self.counts["errors"] += 1
            out = [nak(req, FtpError(ERR_FAIL))]
        for p in out:
            if p[3] == NAK:
                name = ERROR_NAMES.get(p[HEADER.size], str(p[HEADER.size]))
                self.counts["naks"][name] = self.counts["naks"].get(name, 0) + 1
        self.counts["replies"] += len(out)
        if req.opcode == RESET_SESSIONS:
            for k in [k for k in self.cache if k[:2] == key[:2]]:
                del self.cache[k]
        self.cache[key] = (raw, out)
        self.cache.move_to_end(key)
        while len(self.cache) > MAX_CACHED:
            self.cache.popitem(last=False)
        return out

    # -- sessions ----------------------------------------------------------------------------
    def _touch(self, key: tuple, now_s: float) -> None:
        s = self.sessions.get(key)
        if s is not None:
            s.last_s = now_s
            self.sessions.move_to_end(key)

    def _expire(self, now_s: float) -> None:
        for k in [k for k, s in self.sessions.items() if now_s - s.last_s > SESSION_KILL_S]:
            del self.sessions[k]

    def _session(self, key: tuple, now_s: float) -> _Session:
        s = self.sessions.get(key)
        if s is None:
            raise FtpError(ERR_INVALID_SESSION)
        self._touch(key, now_s)
        return s

    # -- opcodes -----------------------------------------------------------------------------
    def _dispatch(self, req: Request, key: tuple, now_s: float) -> list[bytes]:
        op = req.opcode
        if req.size > DATA_LEN:
            raise FtpError(ERR_INVALID_DATA_SIZE)
        if op == NONE:
            return [reply(req, ACK)]
        if op == TERMINATE_SESSION:
            self.sessions.pop(key, None)  # closing a closed session is no error (ArduPilot)
            return [reply(req, ACK)]
        if op == RESET_SESSIONS:
            for k in [k for k in self.sessions if k[:2] == key[:2]]:
                del self.sessions[k]
            return [reply(req, ACK)]
        if op == LIST_DIRECTORY:
            return [self._list(req)]
        if op == OPEN_FILE_RO:
            return [self._open(req, key, now_s)]
        if op == READ_FILE:
            return [self._read(req, self._session(key, now_s))]
        if op == BURST_READ_FILE:
            return self._burst(req, self._session(key, now_s))
        if op == CALC_FILE_CRC32:
            return [reply(req, ACK, struct.pack("<I", crc32(self.fs.read(req.name()))))]
        if op in WRITE_OPS:
            raise FtpError(ERR_FILE_PROTECTED)
        raise FtpError(ERR_UNKNOWN_COMMAND)

    def _list(self, req: Request) -> bytes:
        entries = self.fs.listdir(req.name())
        data = b""
        for e in entries[req.offset :]:
            b = e.encode("ascii", "replace") + b"\0"
            if len(data) + len(b) > DATA_LEN:
                break
            data += b
        if not data:
            raise FtpError(ERR_EOF)
        return reply(req, ACK, data, req.offset)

    def _open(self, req: Request, key: tuple, now_s: float) -> bytes:
        path = req.name()
        s = self.sessions.get(key)
        if s is not None and s.path != path and now_s - s.last_s <= SESSION_TIMEOUT_S:
            raise FtpError(ERR_FAIL)  # one file per session (ArduPilot)
        data = s.data if s is not None and s.path == path else self.fs.read(path)
        if len(data) > MAX_FILE_BYTES:
            raise FtpError(ERR_FAIL)
        if s is None and len(self.sessions) >= self.max_sessions:
            oldest_key, oldest = next(iter(self.sessions.items()))
            if now_s - oldest.last_s <= SESSION_TIMEOUT_S:
                raise FtpError(ERR_NO_SESSIONS_AVAILABLE)
            del self.sessions[oldest_key]
        self.sessions[key] = _Session(path, data, now_s)
        self.sessions.move_to_end(key)
        return reply(req, ACK, struct.pack("<I", len(data)))

    def _read(self, req: Request, s: _Session) -> bytes:
        if req.size == 0:
            raise FtpError(ERR_INVALID_DATA_SIZE)
        if req.offset >= len(s.data):
            raise FtpError(ERR_EOF)
        return reply(req, ACK, s.data[req.offset : req.offset + req.size], req.offset)

    def _burst(self, req: Request, s: _Session) -> list[bytes]:
        """Packets of `size` bytes (0: 239) from `offset` to the end of the file: the last one
        short with burst_complete, or a NAK EOF at the end when the file ends on a packet."""
        n = req.size or DATA_LEN
        out, ofs = [], req.offset
        for k in range(MAX_BURST_PACKETS):
            chunk = s.data[ofs : ofs + n]
            if not chunk:
                out.append(reply(req, NAK, bytes([ERR_EOF]), ofs, seq_add=k + 1))
                return out
            last = len(chunk) < n or k == MAX_BURST_PACKETS - 1
            out.append(reply(req, ACK, chunk, ofs, seq_add=k + 1, burst_complete=int(last)))
            ofs += len(chunk)
            if last:
                break
        return out


# ------------------------------------------------------------------ the plant's shell


class PlantFtp:
    """FILE_TRANSFER_PROTOCOL of a `PlantNode` (component 1): its PARAM table as param.pck
    (values as PARAM_VALUE sends them, REAL32 = AP FLOAT; defaults = the values at start)."""

    def __init__(self, node) -> None:
        self.node = node
        table = node.params.table  # (name, get, set, lo, hi)

        def params():
            return [(row[0], float(row[1]()), AP_PARAM_FLOAT) for row in table]

        self.server = FtpServer(ParamFiles(params, {n: v for n, v, _ in params()}))

    @property
    def counts(self) -> dict:
        return self.server.counts

    def handle(self, msg) -> None:
        node = self.node
        h = msg.get_header()
        src = (h.srcSystem, h.srcComponent)
        out = self.server.handle(bytes(msg.payload), src, time.monotonic())
        enc = node.mav.file_transfer_protocol_encode
        node.send_gcs([node.pack(enc(0, src[0], src[1], list(p))) for p in out])
