"""MAVLink FTP of a running plant over real UDP on 127.0.0.1, with a pymavlink ground station:
`@PARAM/param.pck` downloaded (burst reads, as MAVProxy and QGroundControl do) and decoded by
MAVProxy's own decoder holds every parameter of PARAM_REQUEST_LIST's answers with its value;
every other request is answered at once with its error code (component metadata included).
The plant runs alone (waiting for its companion, it serves ground stations already).
MAVProxy's `param fetch` on a real-time pair: tests/test_mavlink_mavproxy.py."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import helpers
import pytest

from hexftc.link import transport
from sitl.autopilot import ftp

ROOT = Path(__file__).resolve().parent.parent
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402 - after MAVLINK20

m2 = mavutil.mavlink
pytestmark = pytest.mark.pair


class Client:
    """A pymavlink ground station (255, 190) speaking FTP to (1, 1) (or component 0)."""

    def __init__(self, conn, component: int = 1):
        self.conn, self.component, self.seq = conn, component, 0
        self.latency_s: list[float] = []

    def send(self, op, session=0, data=b"", offset=0, size=None, seq=None) -> bytes:
        size = len(data) if size is None else size
        seq = self.seq if seq is None else seq
        self.seq = (seq + 1) & 0xFFFF
        payload = struct.pack("<HBBBBBBI", seq, session, op, size, 0, 0, 0, offset) + data
        payload = payload.ljust(251, b"\0")
        self.conn.mav.file_transfer_protocol_send(0, 1, self.component, list(payload))
        return payload

    def replies(self, session: int, until, timeout_s: float = 3.0) -> list[dict]:
        out, t0 = [], time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            m = self.conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.1)
            if m is None or m.target_system != 255 or m.target_component != 190:
                continue
            p = bytes(m.payload)
            seq, sess, op, size, req_op, burst, _, offset = struct.unpack_from("<HBBBBBBI", p)
            if sess != session:
                continue
            if not out:
                self.latency_s.append(time.monotonic() - t0)
            out.append({"seq": seq, "op": op, "size": size, "req_op": req_op, "burst": burst,
                        "offset": offset, "data": p[12 : 12 + size], "raw": p,
                        "src": (m.get_srcSystem(), m.get_srcComponent())})  # fmt: skip
            if until(out[-1]):
                return out
        raise AssertionError(f"no complete answer in {timeout_s} s: {out}")

    def call(self, op, session=0, **kw) -> dict:
        self.send(op, session, **kw)
        (r,) = self.replies(session, lambda r: True)
        return r

    def download(self, name: bytes, session: int) -> bytes:
        r = self.call(ftp.OPEN_FILE_RO, session, data=name)
        assert r["op"] == ftp.ACK and r["size"] == 4, r
        (size,) = struct.unpack("<I", r["data"])
        data = b""
        while True:  # bursts from the offset reached, as MAVProxy does
            self.send(ftp.BURST_READ_FILE, session, offset=len(data), size=239)
            out = self.replies(session, lambda r: r["op"] == ftp.NAK or r["burst"])
            for r in out:
                if r["op"] == ftp.ACK:
                    assert r["offset"] == len(data), (r, len(data))
                    data += r["data"]
            last = out[-1]
            if last["op"] == ftp.NAK or last["size"] < 239:
                break
        assert self.call(ftp.TERMINATE_SESSION, session)["op"] == ftp.ACK
        assert len(data) == size  # the size in the open ACK is exact (QGroundControl checks)
        return data


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ftp")
    base = transport.free_port_base()
    gport = transport.free_port_base(n=1)
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{gport}", source_system=255, source_component=190
    )
    stats = tmp / "plant_stats.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.autopilot.node", str(ROOT / "sitl/scenarios/hover.toml"),
         "--port-base", str(base), "--gcs", f"udp:127.0.0.1:{gport}", "--start-timeout", "120",
         "--stats", str(stats)],
        env=helpers.env(), stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=60) is not None
        yield {"conn": conn, "proc": proc, "stats": stats}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        conn.close()


def _param_list(conn) -> list:
    """PARAM_REQUEST_LIST to the plant: its PARAM_VALUEs in index order."""
    conn.mav.param_request_list_send(1, 1)
    got, t_end = {}, time.monotonic() + 10
    while time.monotonic() < t_end:
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 1:
            got[m.param_index] = m
            if len(got) == m.param_count:
                return [got[i] for i in range(m.param_count)]
    raise AssertionError(f"PARAM_REQUEST_LIST: {len(got)} answers")


def test_pymavlink_downloads_param_pck_with_every_parameter_and_value(plant):
    conn = plant["conn"]
    listed = _param_list(conn)
    client = Client(conn)
    assert client.call(ftp.RESET_SESSIONS)["op"] == ftp.ACK
    t0 = time.monotonic()
    data = client.download(b"@PARAM/param.pck", session=3)
    took_s = time.monotonic() - t0
    param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp")
    decoded = param_ftp.ftp_param_decode(data)  # the decoder of MAVProxy's `param fetch`
    assert decoded is not None
    got = [(n.decode(), v, t) for n, v, t in decoded.params]
    want = [(m.param_id, m.param_value, ftp.AP_PARAM_FLOAT) for m in listed]
    assert all(m.param_type == m2.MAV_PARAM_TYPE_REAL32 for m in listed)
    assert got == want  # names, order, float32 values, types (REAL32 = AP FLOAT)
    assert len(got) == 15 and ("SIM_MOT2_EFF", 1.0, 4) in got and ("RTL_RETURN_ALT", 10.0, 4) in got
    assert ftp.unpack_params(data) == (want, None)
    # as MAVProxy asks for it: with the defaults (the values at start: all equal now)
    dd = client.download(b"@PARAM/param.pck?withdefaults=1", session=4)
    decoded = param_ftp.ftp_param_decode(dd)
    assert [(n.decode(), v) for n, v, _ in decoded.defaults] == [(n, v) for n, v, _ in want]
    print(f"param.pck: {len(data)} bytes, {len(got)} parameters in {took_s * 1e3:.1f} ms; "
          f"first replies after {max(client.latency_s) * 1e3:.1f} ms at most")  # fmt: skip
    assert took_s < 2.0


def test_every_other_request_is_answered_at_once_with_its_error(plant):
    conn = plant["conn"]
    client = Client(conn, component=0)  # MAVProxy's default target component
    cases = [  # (opcode, kwargs, expected NAK code or None for an ACK)
        (ftp.OPEN_FILE_RO, {"data": b"@MAV_COMP_METADATA/general.json"}, ftp.ERR_FILE_NOT_FOUND),
        (ftp.OPEN_FILE_RO, {"data": b"/general.json"}, ftp.ERR_FILE_NOT_FOUND),
        (ftp.OPEN_FILE_RO, {"data": b"/fs/microsd/params"}, ftp.ERR_FILE_NOT_FOUND),
        (ftp.CALC_FILE_CRC32, {"data": b"@MAV_COMP_METADATA/general.json"}, ftp.ERR_FILE_NOT_FOUND),
        (ftp.LIST_DIRECTORY, {"data": b"@MAV_COMP_METADATA"}, ftp.ERR_FILE_NOT_FOUND),
        (ftp.LIST_DIRECTORY, {"data": b"/", "offset": 1}, ftp.ERR_EOF),
        (ftp.READ_FILE, {"size": 100}, ftp.ERR_INVALID_SESSION),
        (ftp.BURST_READ_FILE, {}, ftp.ERR_INVALID_SESSION),
        (ftp.OPEN_FILE_RO, {"size": 0}, ftp.ERR_INVALID_DATA_SIZE),
        (ftp.OPEN_FILE_RO, {"data": b"@PARAM/param.pck", "size": 250}, ftp.ERR_INVALID_DATA_SIZE),
        (ftp.CREATE_FILE, {"data": b"/x.txt"}, ftp.ERR_FILE_PROTECTED),
        (ftp.REMOVE_FILE, {"data": b"@PARAM/param.pck"}, ftp.ERR_FILE_PROTECTED),
        (16, {"data": b"/"}, ftp.ERR_UNKNOWN_COMMAND),  # MAVProxy's ListDirectoryWithTime
        (42, {}, ftp.ERR_UNKNOWN_COMMAND),
        (ftp.TERMINATE_SESSION, {}, None),
        (ftp.NONE, {}, None),
    ]  # fmt: skip
    for k, (op, kw, code) in enumerate(cases):
        session = 10 + k
        r = client.call(op, session, **kw)
        assert r["src"] == (1, 1) and r["req_op"] == op and r["seq"] == client.seq, (op, kw, r)
        if code is None:
            assert r["op"] == ftp.ACK, (op, kw, r)
        else:
            assert r["op"] == ftp.NAK and r["data"][0] == code, (op, kw, r)
    r = client.call(ftp.LIST_DIRECTORY, 40, data=b"/")
    assert r["op"] == ftp.ACK and r["data"] == b"D@PARAM\0"
    r = client.call(ftp.LIST_DIRECTORY, 41, data=b"@PARAM")
    assert r["op"] == ftp.ACK and r["data"].startswith(b"Fparam.pck\t")
    # a retransmission (same seq, same bytes): the same reply
    client.send(ftp.OPEN_FILE_RO, 50, data=b"@PARAM/param.pck", seq=500)
    (a,) = client.replies(50, lambda r: True)
    client.send(ftp.OPEN_FILE_RO, 50, data=b"@PARAM/param.pck", seq=500)
    (b,) = client.replies(50, lambda r: True)
    assert a["raw"] == b["raw"] and a["op"] == ftp.ACK and a["seq"] == 501
    print(
        f"{len(client.latency_s)} requests, reply latency max {max(client.latency_s) * 1e3:.1f} ms"
    )
    assert max(client.latency_s) < 0.5  # at once: no client waits for a timeout
    # AUTOPILOT_VERSION says FTP
    conn.mav.command_long_send(1, 1, m2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    av = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
    assert av is not None and av.capabilities & m2.MAV_PROTOCOL_CAPABILITY_FTP


def test_plant_stops_cleanly_and_counts_the_requests(plant):
    """Last in this module: the plant, stopped by SIGINT, reports the FTP traffic above."""
    proc = plant["proc"]
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 130, proc.stderr.read()[-2000:]
    c = json.loads(plant["stats"].read_text())["ftp"]
    print(c)
    assert c["errors"] == 0 and c["requests"] >= 25 and c["duplicates"] >= 1
    assert c["naks"]["file_not_found"] >= 5 and c["naks"]["unknown_command"] == 2
