"""Link security with real processes on 127.0.0.1 (random free ports per test).

- The forged-traffic cases of issue 11 from another local socket, each during a lockstep
  flight: the flight equals the clean one flown in process (within 1 cm; measured ~1e-6 m,
  float32 on the wire).
- The same forgeries from the peer's own socket (a test harness in the peer's place), so the
  sample-time checks of the real processes are what stops them.
- Signing: a pymavlink ground station (unsigned / signed / replayed / corrupted PARAM_SET,
  INJECT_FAILURE, position targets), and MAVProxy's `signing key`; the key in no output.
- tools/fuzz_link.py: 10,000+ datagrams during a signed lockstep flight.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import helpers
import numpy as np
import pytest
from helpers import env
from helpers import load_npz as load

from hexftc.link import transport, wire

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sitl" / "scenarios"
PY = sys.executable
import fuzz_link  # noqa: E402

pytestmark = [pytest.mark.pair]

m2 = wire.mavlink2
PASS = "pair-test-passphrase-7f3a"
SECRET = hashlib.sha256(PASS.encode()).digest()
FLIGHT_S = 10.0  # lockstep hover of the forged-traffic cases


def launch(out: Path, base: int, gcs_port: int, *extra: str, timeout_s=240.0, scen="hover"):
    return helpers.launch(out, SCEN / f"{scen}.toml", *extra, timeout_s=timeout_s,
                          port_base=base, gcs=f"udp:127.0.0.1:{gcs_port}")  # fmt: skip


def key_file(tmp_path) -> Path:
    p = tmp_path / "signing.key"
    p.write_text(PASS + "\n")
    p.chmod(0o600)
    return p


def max_position_difference_m(a: dict, b: dict) -> float:
    assert a["pos_true_ned_m"].shape == b["pos_true_ned_m"].shape
    return float(np.max(np.abs(a["pos_true_ned_m"] - b["pos_true_ned_m"])))


def assert_safe_commands(tr: dict) -> None:
    u = tr["u_bar_applied"]
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0


@pytest.fixture(scope="module")
def clean_hover():
    """The hover in process (`hexftc sim`): an unforged lockstep pair flies it to within float32
    on the wire (~1e-6 m), far inside the cases' 1 cm."""
    from hexftc import sim
    from hexftc.scenario import load_scenario

    tr, _ = sim.run(load_scenario(SCEN / "hover.toml"), duration_s=FLIGHT_S, progress=False)
    return tr


# ---------------------------------------------------------------- forged, from another socket


class Forger(threading.Thread):
    """Sends one forged-traffic case from other local sockets while the pair flies, tracking
    the simulation time and fix from the plant's ground-station telemetry on `fz.listen`."""

    def __init__(self, fz: fuzz_link.Fuzzer, case: str):
        super().__init__(daemon=True)
        self.fz, self.case = fz, case
        self.stop = threading.Event()
        self.in_flight = 0
        self.sent = 0

    def run(self):
        fz, t_next = self.fz, 0.0
        while not self.stop.is_set():
            fz.drain()
            t = fz.sim_time_us
            now = time.monotonic()
            if t is None or now < t_next:
                time.sleep(0.0003)
                continue
            for data, port, period_s in self._craft(t):
                fz._send("forged", data, port)
                self.sent += 1
                if t < (FLIGHT_S - 0.1) * 1e6:
                    self.in_flight += 1
                t_next = now + period_s

    def _craft(self, t):
        seq = self.fz._next_seq()
        if self.case == "act_2_63":  # ACTUATOR_OUTPUT_STATUS 1:191, time 2^63, u = 0
            return [(fuzz_link.forged_act(2**63, 0.0, seq), "plant", 0.02)]
        if self.case == "imu_2_62":  # HIGHRES_IMU to the companion, time 2^62
            return [(fuzz_link.forged_imu(2**62, seq), "companion", 0.02)]
        if self.case == "lockstep_ahead":  # an IMU 30 ms ahead, a command 1 us ahead
            p = wire.PERIOD_US
            return [
                (fuzz_link.forged_imu(t + 30_000, seq), "companion", 0.002),
                (fuzz_link.forged_act(t + 1, 0.0, seq), "plant", 0.002),
                (fuzz_link.forged_act(t + p, 0.0, seq), "plant", 0.002),
            ]
        if self.case == "gps_north":  # +5 m north, faster than 333 Hz of simulation time
            fix = self.fz.fix or (0, 0, 0, 0)
            return [(fuzz_link.forged_fix(fix, 5.0, t // 1000, seq), "companion", 0.0002)]
        raise ValueError(self.case)


# measured on main (03473c2 shells) with these forgers: act_2_63 -> free fall, crash;
# imu_2_62 -> companion dies (struct.error); lockstep_ahead -> link timeout; gps_north ->
# pushed metres north. Each needs at least this many forged datagrams during the flight:
CASES = {"act_2_63": 5, "imu_2_62": 5, "lockstep_ahead": 50, "gps_north": 1333}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_forged_traffic_from_another_socket_changes_nothing(clean_hover, tmp_path, case):
    base, gcs_port = transport.free_port_base(), transport.free_port_base(n=1)
    fz = fuzz_link.Fuzzer(base, seed=1, listen_port=gcs_port)
    forger = Forger(fz, case)
    forger.start()
    try:
        s, _ = launch(tmp_path, base, gcs_port, "--duration", str(FLIGHT_S))
    finally:
        forger.stop.set()
        forger.join(10)
        fz.close()
    assert forger.in_flight >= CASES[case], (forger.in_flight, forger.sent)
    tr = load(tmp_path)
    d = max_position_difference_m(tr, clean_hover)
    print(f"{case}: {forger.sent} forged ({forger.in_flight} in flight), max |dx| {d:.3g} m")
    assert d <= 0.01, d
    assert_safe_commands(tr)
    p, c = s["link"]["plant"], s["link"]["companion"]
    assert p["exit_reason"] == "completed"  # (a resend after a 0.2 s stall is no failure)
    target = p["security"]["companion_link"] if case.startswith("act") else (
        c["security"]["plant_link"])  # fmt: skip
    if case == "lockstep_ahead":
        assert p["security"]["companion_link"]["dropped"]["foreign_address"] >= 10
        target = c["security"]["plant_link"]
    assert target["dropped"]["foreign_address"] >= min(CASES[case], 10), target


# ---------------------------------------------------------------- forged, from the peer's socket


def _start(module: str, base: int, tmp_path: Path, *extra: str) -> subprocess.Popen:
    who = "companion" if module.startswith("hexftc.companion") else module.rsplit(".", 1)[-1]
    stats = tmp_path / f"{who}_stats.json"
    cmd = [PY, "-m", module, "--port-base", str(base), "--factory", "mavlink_standins",
           "--stats", str(stats), *extra]  # fmt: skip
    err = (tmp_path / f"{module}.err").open("w")
    return subprocess.Popen(cmd, env=env(), stdout=subprocess.DEVNULL, stderr=err)


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _fake_plant_run(base: int, forge: bool, n_steps: int = 400, secret=None) -> list:
    """Play the plant on port N for the real companion: sensor datagrams as the plant sends
    them (a GPS fix every 33 periods), lockstep; with `forge`, before some samples, forgeries
    from the same socket (with `secret`: the datagrams signed, and the forgeries an unsigned
    and a wrongly signed copy with another IMU value, and a replay of the last datagram).
    Returns the answers' (time_usec, u) in order (signed answers checked)."""
    from hexftc.link import security
    from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample

    sock = transport.udp_socket(base)
    mav, gcs = wire.make_mav(1, 1), wire.make_mav(255, 190)
    security.sign_outgoing(mav, secret, security.LINK_ID_PLANT_COMPANION)
    check = security.plant_companion_gate(base, secret) if secret else None
    parser = wire.DatagramParser()
    last_datagram = b""
    comp = ("127.0.0.1", base + 1)
    answers = []
    last_fix_us = 0
    try:
        for k in range(n_steps):
            t = k * wire.PERIOD_US
            pk = []
            if k == 0:
                pk.append(wire.pack(mav, wire.position_target_to_msg(mav, 0, (0, 0, -2), 0, 191)))
            z = -2.0 + 0.001 * k
            fix = GpsSample(t, 47.0, 8.0, 500.0 - z, (0.0, 0.0, 0.0))
            if k % 33 == 0:
                pk.append(wire.pack(mav, wire.gps_to_msg(mav, fix)))
            pk.append(wire.pack_attitude(mav, AttitudeSample(t, 0.0, 0.0, 0.0)))
            pk.append(wire.pack_imu(mav, ImuSample(t, (0.0, 0.0, -9.7), (0.0, 0.0, 0.0))))
            if k % 33 == 0:
                last_fix_us = t
            if forge and secret and k % 20 == 10:
                plain = wire.make_mav(1, 1)
                other = ImuSample(t, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))  # would change u
                unsigned = wire.pack_imu(plain, other)
                corrupt = bytearray(wire.pack_imu(mav, other))
                corrupt[-1] ^= 0x01
                for b in (unsigned, bytes(corrupt), last_datagram):
                    sock.sendto(b, comp)
            elif forge and k % 20 == 10 and last_fix_us > 0:

                def imu(t_us):
                    return wire.pack_imu(mav, ImuSample(t_us, (0.0, 0.0, -9.8), (0.0,) * 3))

                def north(t_us, m=mav, fix=fix):  # a fix 5.6 m north
                    g = dataclasses.replace(fix, time_us=t_us, lat_deg=47.00005)
                    return wire.pack(m, wire.gps_to_msg(m, g))

                bad = [
                    imu(2**62),
                    imu(t + 30_000),
                    north(t + 30_000),  # ahead
                    north(last_fix_us - 1000),  # older than the last fix
                    north(t, gcs),  # from a ground station
                    wire.pack(wire.make_mav(1, 191), gcs.heartbeat_encode(6, 8, 0, 0, 4)),
                ]
                for b in bad:
                    sock.sendto(b, comp)
            last_datagram = b"".join(pk)
            sock.sendto(last_datagram, comp)
            deadline = time.monotonic() + 30.0
            resend = time.monotonic() + 0.2
            got = None
            while got is None and time.monotonic() < deadline:
                for data, _ in transport.recv_all(sock):
                    for m in parser.parse(data):
                        if check is not None and not check.accept(m, comp):
                            continue  # not signed with the key (none should be)
                        if m.get_type() == "ACTUATOR_OUTPUT_STATUS" and m.time_usec == t:
                            got = (m.time_usec, tuple(m.actuator[:6]))
                if got is None:
                    time.sleep(0.0005)
                    if time.monotonic() > resend:  # lost, or the companion still starting
                        sock.sendto(b"".join(security.fresh(mav, pk)), comp)
                        resend = time.monotonic() + 0.2
            assert got is not None, f"no answer to t = {t} us"
            answers.append(got)
    finally:
        sock.close()
    if check is not None:
        assert check.dropped == {} and check.accepted > n_steps, check.as_dict()
    return answers


def test_companion_drops_implausible_samples_from_the_plants_own_socket(tmp_path):
    """HIGHRES_IMU 2^62 and 30 ms ahead, fixes ahead / backwards / from a ground station, a
    1:191 message: from the plant's port. The companion answers every real sample exactly as
    without them (same commands) and counts each drop."""
    runs = {}
    for forge in (False, True):
        base = transport.free_port_base()
        d = tmp_path / str(forge)
        d.mkdir()
        proc = _start("hexftc.companion.process", base, d)
        try:
            runs[forge] = _fake_plant_run(base, forge)
        finally:
            rc = _stop(proc)  # SIGTERM: a clean stop, 128 + 15 (docs/failsafes.md)
            assert rc == 143, (d / "hexftc.companion.process.err").read_text()[-2000:]
        runs[f"stats{forge}"] = json.loads((d / "companion_stats.json").read_text())
    assert runs[True] == runs[False]  # the same answers to the same real samples
    g = runs["statsTrue"]["security"]["plant_link"]["dropped"]
    for why in ("time_out_of_range", "time_ahead", "time_backwards", "sample_from_foreign_ids",
                "foreign_ids"):  # fmt: skip
        assert g.get(why, 0) >= 10, (why, g)
    assert runs["statsFalse"]["security"]["plant_link"]["dropped_total"] == 0


def test_companion_with_signing_takes_only_signed_fresh_samples_from_the_plants_socket(tmp_path):
    """Signing on the internal link, from the plant's own port: an unsigned and a wrongly
    signed HIGHRES_IMU (another value) and a replayed datagram are dropped; the answers are
    signed and equal the unsigned run's."""
    runs = {}
    key = key_file(tmp_path)
    for secret in (None, SECRET):
        base = transport.free_port_base()
        d = tmp_path / ("signed" if secret else "plain")
        d.mkdir()
        extra = ("--signing-key", str(key)) if secret else ()
        proc = _start("hexftc.companion.process", base, d, *extra)
        try:
            runs[secret] = _fake_plant_run(base, forge=secret is not None, secret=secret)
        finally:
            rc = _stop(proc)  # SIGTERM: a clean stop, 128 + 15 (docs/failsafes.md)
            assert rc == 143, (d / "hexftc.companion.process.err").read_text()[-2000:]
    assert runs[SECRET] == runs[None]
    s = json.loads((tmp_path / "signed" / "companion_stats.json").read_text())
    g = s["security"]["plant_link"]
    assert g["signing"] and g["dropped"]["unsigned"] == g["dropped"]["bad_signature"] == 20, g
    assert g["dropped"]["replayed_signature"] >= 20, g  # a datagram holds 2-4 messages


def test_plant_drops_commands_that_answer_no_sample_from_the_companions_socket(tmp_path):
    """ACTUATOR_OUTPUT_STATUS with time_usec 2^63, 1 us ahead and one period ahead (u = 0)
    from the companion's own port and ids before each real answer (u = hover): the lockstep
    run completes, every applied command is the real one."""
    base = transport.free_port_base()
    sock = transport.udp_socket(base + 1)
    plant = _start("sitl.autopilot.node", base, tmp_path, "--duration", "3", "--gcs", "none",
                   "--trace", str(tmp_path / "plant.npy"), "--link-timeout", "5")  # fmt: skip
    mav, parser = wire.make_mav(1, 191), wire.DatagramParser()
    n = 0
    try:
        hb = wire.pack(mav, mav.heartbeat_encode(18, 8, 0, 0, 4))
        t_end = time.monotonic() + 60
        next_hb = 0.0
        while plant.poll() is None and time.monotonic() < t_end:
            if time.monotonic() > next_hb:
                sock.sendto(hb, ("127.0.0.1", base))
                next_hb = time.monotonic() + 0.5
            for data, _ in transport.recv_all(sock):
                for m in parser.parse(data):
                    if m.get_type() != "HIGHRES_IMU":
                        continue
                    t = int(m.time_usec)
                    for forged in (2**63, t + 1, t + wire.PERIOD_US):
                        sock.sendto(wire.pack_u_bar(mav, forged, [0.0] * 6), ("127.0.0.1", base))
                    sock.sendto(wire.pack_u_bar(mav, t, [0.5] * 6), ("127.0.0.1", base))
                    n += 1
            time.sleep(0.0002)
    finally:
        rc = _stop(plant)
        sock.close()
    err = (tmp_path / "sitl.autopilot.node.err").read_text()
    assert rc == 0, err[-2000:]
    s = json.loads((tmp_path / "node_stats.json").read_text())
    assert s["exit_reason"] == "completed", (s["exit_reason"], err[-2000:])
    from hexftc.outputs.trace import load_trace

    u = load_trace(tmp_path / "plant.npy", keys=["u_bar_applied"])["u_bar_applied"]
    assert len(u) == round(3 / 0.003) + 1 and np.all(u == 0.5)  # never a forged zero
    g = s["security"]["companion_link"]["dropped"]
    assert g["actuator_output_time_ahead"] >= 3 * (len(u) - 5), g
    assert n >= len(u)


# ---------------------------------------------------------------- signing


def _gcs_client(port: int):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190)  # fmt: skip


def _param(conn, want: float | None, timeout_s=3.0):
    """The SIM_MOT2_EFF value the plant answers within timeout_s (None if none arrives)."""
    t_end = time.time() + timeout_s
    last = None
    while time.time() < t_end:
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None and m.param_id == "SIM_MOT2_EFF":
            last = round(m.param_value, 4)
            if want is None or last == want:
                return last
    return last


def test_signing_pymavlink_ground_station(tmp_path):
    """The plant (waiting for its companion, it serves its ground-station link) with a key:
    unsigned PARAM_SET / INJECT_FAILURE / position target refused, signed ones accepted and
    logged, a replayed or corrupted signed PARAM_SET refused; the key in no output."""
    base, gcs_port = transport.free_port_base(), transport.free_port_base(n=1)
    conn = _gcs_client(gcs_port)
    key = key_file(tmp_path)
    plant = _start("sitl.autopilot.node", base, tmp_path, "--gcs", f"udp:127.0.0.1:{gcs_port}",
                   "--signing-key", str(key), "--tlog", str(tmp_path / "t.tlog"),
                   "--start-timeout", "60")  # fmt: skip
    acks = []
    try:
        assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=60) is not None
        # after the first packet: mavutil imported without MAVLINK20 (by an earlier test)
        # replaces conn.mav on the first MAVLink 2 packet, and its signing state with it
        conn.setup_signing(SECRET, sign_outgoing=True)
        sig = conn.mav.signing
        cmdline = Path(f"/proc/{plant.pid}/cmdline").read_bytes()
        assert PASS.encode() not in cmdline and str(key).encode() in cmdline

        def param_set(v):
            conn.mav.param_set_send(1, 1, b"SIM_MOT2_EFF", v, m2.MAV_PARAM_TYPE_REAL32)

        sig.sign_outgoing = False
        param_set(0.3)  # unsigned: refused, no answer
        conn.mav.command_long_send(1, 1, m2.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 3, 0, 0, 0, 0)
        conn.mav.set_position_target_local_ned_send(0, 1, 191, 1, wire.POS_YAWRATE_TYPE_MASK,
                                                    5, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        assert _param(conn, None, 1.5) is None
        sig.sign_outgoing = True
        param_set(0.5)
        assert _param(conn, 0.5) == 0.5  # signed: applied and answered (signed, verified)
        replay = conn.mav.param_set_encode(1, 1, b"SIM_MOT2_EFF", 0.25, 9).pack(conn.mav)
        conn.write(replay)
        assert _param(conn, 0.25) == 0.25
        param_set(0.75)
        assert _param(conn, 0.75) == 0.75
        conn.write(replay)  # the 0.25 packet again: a replay
        corrupt = bytearray(conn.mav.param_set_encode(1, 1, b"SIM_MOT2_EFF", 0.1, 9).pack(conn.mav))
        corrupt[-2] ^= 0x10
        conn.write(bytes(corrupt))
        time.sleep(0.5)
        conn.mav.param_request_read_send(1, 1, b"SIM_MOT2_EFF", -1)
        assert _param(conn, None) == 0.75  # neither took effect
        conn.mav.command_long_send(1, 1, m2.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 3, 0, 0, 0, 0)
        t_end = time.time() + 5
        while time.time() < t_end and not acks:
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if m is not None:
                acks.append(m.result)
    finally:
        rc = _stop(plant)
        conn.close()
    assert rc == 143 and acks == [m2.MAV_RESULT_ACCEPTED]  # stopped by SIGTERM: 128 + 15
    s = json.loads((tmp_path / "node_stats.json").read_text())
    g = s["security"]["gcs_link"]
    assert g["signing"] is True
    assert g["dropped"]["unsigned_command"] == 3, g
    assert g["dropped"]["replayed_signature"] == 1 and g["dropped"]["bad_signature"] == 1, g
    assert g["commands_accepted"] == 4  # PARAM_SET 0.5, 0.25, 0.75 and the INJECT_FAILURE
    err = (tmp_path / "sitl.autopilot.node.err").read_text()
    assert err.count("plant: accepted PARAM_SET from 255:190") == 3, err
    assert "accepted COMMAND_LONG" in err and "(signed)" in err and "(unsigned)" not in err
    tlog = (tmp_path / "t.tlog").read_bytes()
    for blob in (tlog, err.encode(), (tmp_path / "node_stats.json").read_bytes()):
        for secret in (PASS.encode(), SECRET, SECRET.hex().encode()):
            assert secret not in blob
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    sets = []
    while (m := log.recv_match(type=["PARAM_SET", "COMMAND_LONG"])) is not None:
        sets.append(m.get_type())
    assert sets.count("PARAM_SET") == 3 and sets.count("COMMAND_LONG") == 1  # accepted only


MAVPROXY = Path(PY).parent / "mavproxy.py"


@pytest.mark.realtime
@pytest.mark.skipif(not MAVPROXY.exists() and not shutil.which("mavproxy.py"), reason="MAVProxy")
def test_signing_mavproxy_signing_key_sets_a_param(tmp_path):
    from test_mavlink_mavproxy import Console

    base, gcs_port = transport.free_port_base(), transport.free_port_base(n=1)
    out = tmp_path / "run"
    key = key_file(tmp_path)
    launch_p = subprocess.Popen(
        [PY, "-m", "hexftc.launch", "--factory", "mavlink_standins", "--realtime",
         "--duration", "40", "--out", str(out), "--port-base", str(base),
         "--gcs", f"udp:127.0.0.1:{gcs_port}", "--signing-key", str(key)],
        env=env(), stdout=subprocess.DEVNULL, stderr=(tmp_path / "launch.err").open("w"),
    )  # fmt: skip
    mp = subprocess.Popen(
        [str(MAVPROXY), f"--master=udpin:127.0.0.1:{gcs_port}", f"--state-basedir={tmp_path}",
         "--default-modules=link,param,cmdlong,signing"],
        cwd=tmp_path, env=env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, bufsize=1,
    )  # fmt: skip
    con = Console(mp)
    try:
        assert con.wait_for("Detected vehicle 1:1 ", 90), con.lines[-20:]
        con.send("param fetch")  # unsigned: refused
        time.sleep(2.0)
        con.send(f"signing key {PASS}")
        assert con.wait_for("Setup signing key", 10), con.lines[-20:]
        con.send("param fetch")
        ok = False
        for _ in range(10):
            time.sleep(1.0)
            con.send("param show SIM_MOT2_EFF")
            if con.wait_for("SIM_MOT2_EFF", 2, also="1"):
                ok = True
                break
        assert ok, con.lines[-20:]
        con.send("param set SIM_MOT2_EFF 0.5")
        assert con.wait_for("rotor 2 effectiveness 0.500", 10), con.lines[-20:]
    finally:
        if launch_p.poll() is None:
            launch_p.send_signal(signal.SIGINT)
            launch_p.wait(60)
        try:
            con.send("exit")
            mp.stdin.close()
            mp.wait(10)
        except (OSError, subprocess.TimeoutExpired):
            mp.kill()
            mp.wait()
    s = json.loads((out / "summary.json").read_text())
    g = s["link"]["plant"]["security"]["gcs_link"]
    assert g["signing"] and g["dropped"].get("unsigned", 0) > 0, g  # MAVProxy before the key
    assert g["commands_accepted"] >= 1 and g["dropped"].get("bad_signature", 0) == 0, g
    assert s["link"]["companion"]["security"]["plant_link"]["dropped_total"] == 0
    err = (tmp_path / "launch.err").read_text()
    assert "accepted PARAM_SET from 255:" in err and PASS not in err


# ---------------------------------------------------------------- the fuzzer


@pytest.mark.slow
def test_fuzzer_during_a_signed_lockstep_flight(tmp_path):
    """>= 10,000 datagrams of every category during a signed lockstep hover: no crash, every
    motor command finite in [0, 1], the flight within 1 m of the clean one (the same hover in
    process, `hexftc sim`, which an unfuzzed pair flies to within float32 on the wire:
    measured 1e-6 m), every forgery counted by reason."""
    from hexftc import sim
    from hexftc.scenario import load_scenario

    duration = "30"  # the fuzzer takes >= 1.6 s; lockstep flies up to ~10x real time
    clean, _ = sim.run(load_scenario(SCEN / "hover.toml"), duration_s=float(duration),
                       progress=False)  # fmt: skip
    base, gcs_port = transport.free_port_base(), transport.free_port_base(n=1)
    out, key = tmp_path / "fuzzed", key_file(tmp_path)
    rep = tmp_path / "fuzz.json"
    fuzz = subprocess.Popen(
        [PY, str(ROOT / "tools" / "fuzz_link.py"), "--port-base", str(base), "--seed", "7",
         "--count", "10000", "--rate", "6000", "--listen-port", str(gcs_port),
         "--stats-dir", str(out), "--json", str(rep)],
        env=env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    s, r = launch(out, base, gcs_port, "--duration", duration, "--signing-key", str(key))
    text, _ = fuzz.communicate(timeout=180)
    print(text)
    assert fuzz.returncode == 0, text
    f = json.loads(rep.read_text())
    assert f["total"] >= 10_000 and f["signing_seen"] and f["commands_sent"]
    assert f["sim_time_start_s"] < 2.0 and f["sim_time_end_s"] < float(duration) - 0.5, f
    for cat in fuzz_link.CATEGORIES:
        assert sum(f["sent"][cat].values()) > 100, (cat, f["sent"])
    tr = load(out)
    assert_safe_commands(tr)
    d = max_position_difference_m(tr, clean)
    print(f"fuzzed vs clean: max |dx| {d:.3g} m")
    assert d < 1.0
    p, c = s["link"]["plant"], s["link"]["companion"]
    assert p["exit_reason"] == "completed" and not s["crashed"]
    gp, gg, gc = (p["security"]["companion_link"], p["security"]["gcs_link"],
                  c["security"]["plant_link"])  # fmt: skip
    assert gp["dropped"]["foreign_address"] > 1000 and gc["dropped"]["foreign_address"] > 1000
    assert gg["dropped"]["unsigned"] > 100 and gg["dropped"]["bad_signature"] > 10, gg
    assert gg["dropped"]["unsigned_command"] > 10 and gg["commands_accepted"] == 0, gg
    assert "what the processes dropped" in text and "foreign_address" in text
    for blob in (r.stderr, r.stdout, (out / "summary.json").read_text(), text):
        assert PASS not in blob and SECRET.hex() not in blob
    assert SECRET not in (out / "telemetry.tlog").read_bytes()
