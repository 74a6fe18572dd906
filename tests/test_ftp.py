"""MAVLink FTP of the plant as a functional core (sitl/autopilot/ftp.py), without sockets: the
packed parameter file against MAVProxy's own decoder and an independent scan, every opcode,
every error path, sessions, retransmissions, bounds, and random payloads (never a raise).
The same server over real UDP, with pymavlink and MAVProxy: tests/test_mavlink_ftp.py."""

from __future__ import annotations

import random
import struct

import pytest

from sitl.autopilot import ftp

CLIENT = (255, 190)
PARAMS = [(f"SIM_MOT{i}_EFF", 1.0, ftp.AP_PARAM_FLOAT) for i in range(1, 7)] + [
    ("SIM_ENGINE_FAIL", 0.0, ftp.AP_PARAM_FLOAT), ("SIM_ENGINE_MUL", 1.0, ftp.AP_PARAM_FLOAT),
    ("MIS_TAKEOFF_ALT", 2.5, ftp.AP_PARAM_FLOAT), ("MPC_XY_CRUISE", 2.0, ftp.AP_PARAM_FLOAT),
    ("RTL_RETURN_ALT", 10.0, ftp.AP_PARAM_FLOAT), ("COM_DISARM_LAND", 2.0, ftp.AP_PARAM_FLOAT),
]  # fmt: skip


def req(op, seq=0, session=1, data=b"", offset=0, size=None, burst=0, req_op=0) -> bytes:
    """A request payload as a client packs it (MAVProxy's FTP_OP.pack, zero-filled to 251)."""
    size = len(data) if size is None else size
    hdr = struct.pack("<HBBBBBBI", seq, session, op, size, req_op, burst, 0, offset)
    return (hdr + data).ljust(251, b"\0")


def hdr(payload: bytes) -> dict:
    seq, session, op, size, req_op, burst, _, offset = struct.unpack_from("<HBBBBBBI", payload)
    return {"seq": seq, "session": session, "op": op, "size": size, "req_op": req_op,
            "burst": burst, "offset": offset, "data": bytes(payload[12 : 12 + size])}  # fmt: skip


class Params:
    """Parameters that can change under the server (as the plant's do)."""

    def __init__(self):
        self.rows = list(PARAMS)

    def __call__(self):
        return list(self.rows)

    def set(self, name, value):
        self.rows = [(n, value if n == name else v, t) for n, v, t in self.rows]


@pytest.fixture
def params():
    return Params()


@pytest.fixture
def server(params):
    return ftp.FtpServer(ftp.ParamFiles(params, {n: v for n, v, _ in PARAMS}))


def one(server, payload, client=CLIENT, now_s=0.0) -> dict:
    out = server.handle(payload, client, now_s)
    assert len(out) == 1, [hdr(p) for p in out]
    return hdr(out[0])


def nak_code(h: dict) -> int:
    assert h["op"] == ftp.NAK, h
    return h["data"][0]


def open_param(server, session=1, name=b"@PARAM/param.pck", seq=0, now_s=0.0) -> int:
    h = one(server, req(ftp.OPEN_FILE_RO, seq, session, name), now_s=now_s)
    assert h["op"] == ftp.ACK and h["size"] == 4, h
    return struct.unpack("<I", h["data"])[0]


def burst_all(server, session=1, size=0, seq=10) -> tuple[bytes, list[dict]]:
    """Burst reads from 0 to the end as MAVProxy does (a new burst after burst_complete)."""
    data, replies, ofs = b"", [], 0
    for _ in range(100):
        p = req(ftp.BURST_READ_FILE, seq, session, size=size, offset=ofs)
        out = [hdr(x) for x in server.handle(p, CLIENT, 0.0)]
        assert [h["seq"] for h in out] == [(seq + k + 1) & 0xFFFF for k in range(len(out))]
        replies += out
        for h in out:
            if h["op"] == ftp.ACK:
                assert h["offset"] == len(data)
                data += h["data"]
        last = out[-1]
        if last["op"] == ftp.NAK or 0 < last["size"] < (size or 239):
            return data, replies
        assert last["burst"] == 1
        ofs, seq = len(data), seq + len(out) + 1
    raise AssertionError("no end of file")


# -- the packed parameter file ------------------------------------------------------------------
def _scan(data: bytes) -> list[tuple[bytes, int, int]]:
    """Independent reading of ArduPilot's format: (name, value offset, value size) per entry."""
    sizes = {1: 1, 2: 2, 3: 4, 4: 4}
    out, last, i = [], b"", 6
    while i < len(data):
        if data[i] == 0:
            i += 1
            continue
        t, flags = data[i] & 15, data[i] >> 4
        common, n = data[i + 1] & 15, (data[i + 1] >> 4) + 1
        name = last[:common] + data[i + 2 : i + 2 + n]
        k = sizes[t]
        for j in range(2 if flags & 1 else 1):
            out.append((name, i + 2 + n + j * k, k))
        last, i = name, i + 2 + n + k * (2 if flags & 1 else 1)
    return out


def _random_params(rng, n):
    """n parameters of random AP types and names sharing prefixes, sorted by name."""
    names = set()
    while len(names) < n:
        stem = rng.choice(["SIM_MOT", "SIM_ENGINE_", "MPC_", "MPC_XY_", "NAV_", "A"])
        names.add(
            (stem + "".join(rng.choice("ABCDEFGHIJ_0123") for _ in range(rng.randint(0, 9))))[:16]
        )
    out = []
    for name in sorted(names):
        t = rng.choice([1, 2, 3, 4])
        lim = {1: 127, 2: 32767, 3: 2**31 - 1}.get(t)
        if lim:
            v = rng.randint(-lim - 1, lim)
        else:  # a float32 value, as the file holds it
            v = struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]
        out.append((name, v, t))
    return out


def test_param_file_is_what_mavproxy_decodes_with_and_without_defaults():
    param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp")
    data = ftp.pack_params(PARAMS)
    assert struct.unpack_from("<HHH", data) == (0x671B, len(PARAMS), len(PARAMS))
    got = param_ftp.ftp_param_decode(data)
    assert [(n.decode(), v, t) for n, v, t in got.params] == PARAMS and got.defaults is None
    defaults = {n: v for n, v, _ in PARAMS} | {"SIM_MOT3_EFF": 0.25, "MPC_XY_CRUISE": 5.0}
    got = param_ftp.ftp_param_decode(ftp.pack_params(PARAMS, defaults))
    assert [(n.decode(), v) for n, v, _ in got.params] == [(n, v) for n, v, _ in PARAMS]
    assert {n.decode(): v for n, v, _ in got.defaults} == defaults
    rng = random.Random(3)
    for _ in range(20):
        ps = _random_params(rng, rng.randint(1, 60))
        got = param_ftp.ftp_param_decode(ftp.pack_params(ps))
        assert [(n.decode(), v, t) for n, v, t in got.params] == ps
        assert ftp.unpack_params(ftp.pack_params(ps)) == (ps, None)


@pytest.mark.parametrize("block", [7, 16, 80, 239])
def test_no_value_spans_two_reads(block):
    rng = random.Random(block)
    ps = _random_params(rng, 80)
    defaults = {
        n: (v + 1 if v < 1 else v - 1) if i % 3 == 0 else v for i, (n, v, _) in enumerate(ps)
    }
    for d in (None, defaults):
        data = ftp.pack_params(ps, d, block=block)
        fields = _scan(data)
        assert len(fields) == len(ps) + (0 if d is None else sum(i % 3 == 0 for i in range(80)))
        for _name, at, k in fields:
            assert at // block == (at + k - 1) // block, (at, k)
        assert [p[:2] for p in ftp.unpack_params(data)[0]] == [p[:2] for p in ps]


def test_param_file_start_count_and_bad_names():
    data = ftp.pack_params(PARAMS, start=3, count=4)
    assert struct.unpack_from("<HHH", data)[1:] == (4, len(PARAMS))
    assert [n for n, _, _ in ftp.unpack_params(data)[0]] == [n for n, _, _ in PARAMS[3:7]]
    for bad in [("", 1.0, 4), ("X" * 17, 1.0, 4), ("OK", 1.0, 9)]:
        with pytest.raises(ValueError):
            ftp.pack_params([bad])
    for bad in [
        b"",
        b"\x1bg\x01",
        b"\x00\x00\x01\x00\x01\x00\x04\x00A",
        b"\x1bg\x01\x00\x01\x00\x04",
    ]:
        with pytest.raises(ValueError):
            ftp.unpack_params(bad)


# -- opcodes ------------------------------------------------------------------------------------
def test_none_list_directory_and_its_errors(server):
    h = one(server, req(ftp.NONE, seq=41))
    assert h["op"] == ftp.ACK and h["seq"] == 42 and h["req_op"] == ftp.NONE
    for root in (b"/", b"", b"."):
        h = one(server, req(ftp.LIST_DIRECTORY, data=root or b"/"))
        assert h["op"] == ftp.ACK and h["data"] == b"D@PARAM\0"
    h = one(server, req(ftp.LIST_DIRECTORY, seq=7, session=9, data=b"/@PARAM/"))
    assert h["data"] == f"Fparam.pck\t{len(ftp.pack_params(PARAMS))}\0".encode()
    assert (h["seq"], h["session"], h["req_op"]) == (8, 9, ftp.LIST_DIRECTORY)
    h = one(server, req(ftp.LIST_DIRECTORY, data=b"@PARAM", offset=1))
    assert nak_code(h) == ftp.ERR_EOF and h["offset"] == 1
    for missing in (b"/fs/microsd", b"@MAV_COMP_METADATA", b"@PARAM/param.pck"):
        assert (
            nak_code(one(server, req(ftp.LIST_DIRECTORY, data=missing))) == ftp.ERR_FILE_NOT_FOUND
        )
    assert nak_code(one(server, req(ftp.LIST_DIRECTORY, size=0))) == ftp.ERR_INVALID_DATA_SIZE
    assert nak_code(one(server, req(ftp.LIST_DIRECTORY, data=b"/\0x"))) == ftp.ERR_INVALID_DATA_SIZE
    assert nak_code(one(server, req(ftp.LIST_DIRECTORY, size=240))) == ftp.ERR_INVALID_DATA_SIZE


@pytest.mark.parametrize(
    "name",
    [b"@MAV_COMP_METADATA/general.json", b"/general.json", b"general.json.xz", b"@PARAM",
     b"@PARAM/param.pckx", b"/fs/microsd/params", b"@SYS/uarts.txt", b"\xff\xfe"],
)  # fmt: skip
def test_missing_files_are_file_not_found_at_once(server, name):
    assert nak_code(one(server, req(ftp.OPEN_FILE_RO, data=name))) == ftp.ERR_FILE_NOT_FOUND
    assert nak_code(one(server, req(ftp.CALC_FILE_CRC32, data=name))) == ftp.ERR_FILE_NOT_FOUND


def test_open_read_burst_terminate(server, params):
    want = ftp.pack_params(PARAMS)
    assert open_param(server, name=b"/@PARAM/param.pck\0") == len(want)  # NUL-terminated too
    got = b""
    for ofs in range(0, len(want), 50):
        h = one(server, req(ftp.READ_FILE, seq=ofs + 1, size=50, offset=ofs))
        assert h["op"] == ftp.ACK and h["offset"] == ofs
        got += h["data"]
    assert got == want
    h = one(server, req(ftp.READ_FILE, size=50, offset=len(want)))
    assert nak_code(h) == ftp.ERR_EOF
    assert nak_code(one(server, req(ftp.READ_FILE, size=0))) == ftp.ERR_INVALID_DATA_SIZE
    assert nak_code(one(server, req(ftp.READ_FILE, size=240))) == ftp.ERR_INVALID_DATA_SIZE
    for size in (0, 239, 80, 7, len(want)):
        data, replies = burst_all(server, size=size)
        assert data == want, size
        assert all(h["req_op"] == ftp.BURST_READ_FILE and h["session"] == 1 for h in replies)
    # a file that ends on a packet: the last packet is full, then NAK EOF at the end
    data, replies = burst_all(server, size=len(want))
    assert replies[-1]["op"] == ftp.NAK and replies[-1]["offset"] == len(want)
    # the snapshot: a parameter changed after the open is not in this session's file
    params.set("SIM_MOT2_EFF", 0.5)
    assert burst_all(server)[0] == want
    h = one(server, req(ftp.TERMINATE_SESSION, seq=90))
    assert h["op"] == ftp.ACK and h["req_op"] == ftp.TERMINATE_SESSION
    assert nak_code(one(server, req(ftp.READ_FILE, size=10))) == ftp.ERR_INVALID_SESSION
    assert nak_code(one(server, req(ftp.BURST_READ_FILE))) == ftp.ERR_INVALID_SESSION
    assert one(server, req(ftp.TERMINATE_SESSION, seq=91))["op"] == ftp.ACK  # closed: no error
    open_param(server, seq=92)  # a new open: the file as it is now
    rows = ftp.unpack_params(burst_all(server, seq=93)[0])[0]
    assert {n: v for n, v, _ in rows}["SIM_MOT2_EFF"] == 0.5


def test_with_defaults_start_count_and_bad_queries(server, params):
    params.set("SIM_MOT2_EFF", 0.5)
    open_param(server, name=b"@PARAM/param.pck?withdefaults=1")
    rows, defaults = ftp.unpack_params(burst_all(server)[0])
    assert dict((n, v) for n, v, _ in rows)["SIM_MOT2_EFF"] == 0.5
    assert defaults["SIM_MOT2_EFF"] == 1.0 and defaults["RTL_RETURN_ALT"] == 10.0
    one(server, req(ftp.TERMINATE_SESSION, seq=5))
    open_param(server, name=b"@PARAM/param.pck?start=2&count=3", seq=6)
    names = [n for n, _, _ in ftp.unpack_params(burst_all(server)[0])[0]]
    assert names == ["SIM_MOT3_EFF", "SIM_MOT4_EFF", "SIM_MOT5_EFF"]
    for q in (b"?start=99", b"?foo=1", b"?withdefaults=2", b"?start=x", b"?count=123456"):
        h = one(server, req(ftp.OPEN_FILE_RO, session=7, data=b"@PARAM/param.pck" + q))
        assert nak_code(h) == ftp.ERR_FAIL_ERRNO and h["data"][1] == ftp.EINVAL, q


def test_crc32_is_ardupilots(server):
    def crc_reference(data: bytes) -> int:  # bitwise, reflected 0xEDB88320, seed 0, no xor
        crc = 0
        for b in data:
            crc ^= b
            for _ in range(8):
                crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
        return crc

    h = one(server, req(ftp.CALC_FILE_CRC32, data=b"@PARAM/param.pck"))
    assert h["op"] == ftp.ACK and h["size"] == 4
    assert struct.unpack("<I", h["data"])[0] == crc_reference(ftp.pack_params(PARAMS))
    assert ftp.crc32(b"123456789") == crc_reference(b"123456789")


@pytest.mark.parametrize("op", sorted(ftp.WRITE_OPS))
def test_write_opcodes_are_file_protected(server, op):
    h = one(server, req(op, seq=3, data=b"@PARAM/param.pck"))
    assert nak_code(h) == ftp.ERR_FILE_PROTECTED and h["seq"] == 4 and h["req_op"] == op


@pytest.mark.parametrize("op", [16, 17, 50, 127, 130, 200, 255])
def test_unknown_opcodes_are_unknown_command(server, op):
    h = one(server, req(op, seq=65535))
    assert nak_code(h) == ftp.ERR_UNKNOWN_COMMAND and h["seq"] == 0 and h["req_op"] == op


def test_ack_and_nak_sent_to_the_server_are_not_answered(server):
    assert server.handle(req(ftp.ACK), CLIENT, 0.0) == []
    assert server.handle(req(ftp.NAK, data=b"\x01"), CLIENT, 0.0) == []
    assert server.counts["ignored"] == 2


# -- sessions, retransmission, bounds -----------------------------------------------------------
def test_sessions_belong_to_clients_and_reset_closes_only_the_callers(server):
    open_param(server, session=1)
    open_param(server, session=2)
    other = (200, 1)
    h = one(server, req(ftp.OPEN_FILE_RO, session=1, data=b"@PARAM/param.pck"), client=other)
    assert h["op"] == ftp.ACK
    # the same session id of another client is another session
    assert one(server, req(ftp.TERMINATE_SESSION, seq=8, session=1), client=other)["op"] == ftp.ACK
    assert one(server, req(ftp.READ_FILE, seq=9, size=4))["op"] == ftp.ACK
    h = one(server, req(ftp.OPEN_FILE_RO, session=3, data=b"@PARAM/param.pck"), client=other)
    assert one(server, req(ftp.RESET_SESSIONS, seq=20, session=0))["op"] == ftp.ACK
    for s in (1, 2):
        assert nak_code(one(server, req(ftp.READ_FILE, seq=21 + s, session=s, size=4))) == 4
    h = one(server, req(ftp.READ_FILE, seq=30, session=3, size=4), client=other)
    assert h["op"] == ftp.ACK  # another client's session survives


def test_one_file_per_session_and_a_reopen_of_the_same_file(server):
    n = open_param(server)
    assert open_param(server, seq=2) == n  # the same file again: the same snapshot
    h = one(server, req(ftp.OPEN_FILE_RO, seq=4, data=b"@PARAM/param.pck?withdefaults=1"))
    assert nak_code(h) == ftp.ERR_FAIL
    # idle longer than SESSION_TIMEOUT_S: the session's file may be replaced
    t = ftp.SESSION_TIMEOUT_S + 0.1
    h = one(server, req(ftp.OPEN_FILE_RO, seq=6, data=b"@PARAM/param.pck?withdefaults=1"), now_s=t)
    assert h["op"] == ftp.ACK


def test_session_table_is_bounded_and_idle_sessions_expire(server):
    for s in range(ftp.MAX_SESSIONS):
        open_param(server, session=s, now_s=0.0)
    h = one(server, req(ftp.OPEN_FILE_RO, session=99, data=b"@PARAM/param.pck"), now_s=1.0)
    assert nak_code(h) == ftp.ERR_NO_SESSIONS_AVAILABLE
    one(server, req(ftp.READ_FILE, seq=1, session=1, size=4), now_s=2.5)  # session 1 active
    # 3.1 s later the oldest idle one (session 0) gives its slot; session 1 is still open
    open_param(server, session=99, seq=2, now_s=3.1)
    assert nak_code(one(server, req(ftp.READ_FILE, seq=3, session=0, size=4), now_s=3.2)) == 4
    assert one(server, req(ftp.READ_FILE, seq=4, session=1, size=4), now_s=3.3)["op"] == ftp.ACK
    # nothing for SESSION_KILL_S: every session closed
    t = 3.3 + ftp.SESSION_KILL_S + 0.1
    assert nak_code(one(server, req(ftp.READ_FILE, seq=5, session=99, size=4), now_s=t)) == 4
    assert len(server.sessions) == 0


def test_a_retransmitted_request_gets_the_same_reply_without_running_again(server, params):
    p = req(ftp.OPEN_FILE_RO, seq=5, data=b"@PARAM/param.pck")
    first = server.handle(p, CLIENT, 0.0)
    params.set("SIM_MOT1_EFF", 0.123)  # would change the file (and its size, maybe)
    assert server.handle(p, CLIENT, 0.1) == first  # the reply lost: the same ACK again
    b = req(ftp.BURST_READ_FILE, seq=6, size=80)
    burst = server.handle(b, CLIENT, 0.2)
    assert server.handle(b, CLIENT, 0.3) == burst and len(burst) >= 2
    assert server.counts["duplicates"] == 2
    # the same bytes after a terminate are a new request: a new open of the new file
    one(server, req(ftp.TERMINATE_SESSION, seq=9))
    assert hdr(server.handle(p, CLIENT, 0.5)[0])["op"] == ftp.ACK
    rows = ftp.unpack_params(burst_all(server, seq=12)[0])[0]
    assert {n: v for n, v, _ in rows}["SIM_MOT1_EFF"] == struct.unpack(
        "<f", struct.pack("<f", 0.123)
    )[0]
    # a duplicate terminate is answered as the first was
    t = req(ftp.TERMINATE_SESSION, seq=11)
    assert server.handle(t, CLIENT, 0.6) == server.handle(t, CLIENT, 0.7)


def test_memory_is_bounded_with_many_clients(server):
    for c in range(500):
        for s in range(3):
            server.handle(req(ftp.OPEN_FILE_RO, seq=s, session=s, data=b"@PARAM/param.pck"),
                          (c % 255 + 1, c // 255), c * 10.0)  # fmt: skip
    assert len(server.sessions) <= ftp.MAX_SESSIONS and len(server.cache) <= ftp.MAX_CACHED


def test_malformed_and_random_payloads_are_answered_never_raised(server):
    h = one(server, b"")  # all zeros: opcode None
    assert h["op"] == ftp.ACK and h["seq"] == 1
    assert one(server, b"\x05\x00\x01\x04")["op"] == ftp.NAK  # open, size 0: InvalidDataSize
    rng = random.Random(11)
    open_param(server, session=3)
    for k in range(3000):
        n = rng.choice([0, 1, 5, 12, 13, 100, 251, 300])
        p = bytes(rng.randrange(256) for _ in range(n))
        if k % 3 == 0 and n >= 12:  # keep some valid-looking opcodes and sizes
            p = (
                p[:3]
                + bytes([rng.choice([1, 3, 4, 5, 14, 15, 6, 60])])
                + bytes([rng.randrange(240)])
                + p[5:]
            )
        q = ftp.Request.parse(p)
        out = server.handle(p, CLIENT, k * 0.01)
        assert all(len(x) == 251 for x in out)
        if q.opcode in (ftp.ACK, ftp.NAK):
            assert out == []
            continue
        assert out, q
        h = hdr(out[0])
        assert h["seq"] == (q.seq + 1) & 0xFFFF and h["session"] == q.session
        assert h["req_op"] == q.opcode and h["op"] in (ftp.ACK, ftp.NAK)
        assert len(out) <= ftp.MAX_BURST_PACKETS + 1
    assert server.counts["errors"] == 0
    assert len(server.sessions) <= ftp.MAX_SESSIONS and len(server.cache) <= ftp.MAX_CACHED
