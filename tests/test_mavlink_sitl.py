"""The MAVLink SITL pair over real UDP sockets on 127.0.0.1 (random free ports per test).

Each test launches `hexftc launch` (which starts the plant and companion processes) with the real
plant, sensors and controller, except the Ctrl-C test, which uses the transport stand-ins.
"""

from __future__ import annotations

import json
import math
import os
import socket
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
from hexftc.outputs import provenance

pytestmark = [pytest.mark.pair]

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sitl" / "scenarios"
PY = sys.executable
TIMING_KEYS = {"controller_step_us"}  # wall-clock measurements, not flight data
m2 = wire.mavlink2


def assert_same_flight(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        if k not in TIMING_KEYS:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def assert_safe_commands(tr: dict) -> None:
    u = tr["u_bar_applied"]
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    """Lockstep, rotor 1 fails at 5 s; 7 s of the rotor_fail scenario."""
    out = tmp_path_factory.mktemp("clean")
    s, _ = helpers.launch(out, SCEN / "rotor_fail.toml", "--duration", "7")
    return out, s, load(out)


@pytest.mark.slow
def test_lockstep_is_deterministic(clean_run, tmp_path):
    out, s1, tr1 = clean_run
    s2, _ = helpers.launch(tmp_path, SCEN / "rotor_fail.toml", "--duration", "7")
    assert_same_flight(tr1, load(tmp_path))
    assert len(tr1["t_s"]) == round(7 / 0.003) + 1
    assert s1["link"]["plant"]["lockstep_resends"] == 0
    assert s1["link"]["plant"]["from_companion"]["lost"] == 0
    assert s2["max_position_error_m"] == s1["max_position_error_m"]
    assert_safe_commands(tr1)
    # the fault reached the plant but never the companion (unknown-failure premise)
    assert tr1["lambda_true"][-1, 0] == 0.0
    assert tr1["lam_hat"][-1, 0] < 0.3  # ... which found it through its estimator


def test_lockstep_matches_in_process_sim(clean_run):
    """Same seed: the MAVLink run is the in-process flight up to float32 u_bar on the wire."""
    from hexftc import sim
    from hexftc.scenario import load_scenario

    out, s_mav, tr_mav = clean_run
    tr, s_sim = sim.run(load_scenario(SCEN / "rotor_fail.toml"), duration_s=7.0, progress=False)
    assert set(tr) | {provenance.TRACE_KEY} == set(tr_mav)  # the file adds the provenance
    assert len(tr["t_s"]) == len(tr_mav["t_s"])
    d = np.max(np.abs(tr["pos_true_ned_m"] - tr_mav["pos_true_ned_m"]))
    assert d < 1e-3, d  # measured ~1e-6 m over 7 s incl. the rotor failure
    assert np.max(np.abs(tr["lam_hat"] - tr_mav["lam_hat"])) < 1e-3
    for k in ("position_rmse_m", "max_position_error_m", "max_yaw_rate_deg_s"):
        assert s_mav[k] == pytest.approx(s_sim[k], rel=1e-3, abs=1e-4), k
    assert s_mav["lambda_hat_final"] == pytest.approx(s_sim["lambda_hat_final"], abs=1e-3)
    assert s_mav["crashed"] == s_sim["crashed"]


def test_launch_records_provenance(clean_run):
    """Each process's part reaches summary.json and trace.npz: the plant's scenario and seed,
    the companion's controller configuration (it rebuilds the flown one), both jit flags."""
    from hexftc.control.controller import build_controller
    from hexftc.model import jit
    from hexftc.scenario import load_scenario

    out, s, tr = clean_run
    prov = s["provenance"]
    assert provenance.from_trace(tr) == prov
    assert prov["code"]["version"] == "0.1.0" and "numpy" in prov["packages"]
    if prov["code"]["source"] == "git":
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True)
        assert prov["code"]["commit"] == head.stdout.decode().strip()
    assert prov["scenario"]["name"] == "rotor_fail" and prov["seed"] == s["seed"]
    assert prov["scenario"]["faults"][0]["rotor"] == 1
    flags = prov["jit"]
    assert flags["controller"]["compiled"] == jit.use_jit() == flags["plant"]["compiled"]
    sc = load_scenario(SCEN / "rotor_fail.toml")
    flown = build_controller(sc, {"shadow_estimator": True}).cfg
    assert build_controller(sc, prov["controller"]).cfg == flown
    assert "provenance" not in s["link"]["plant"] and "provenance" not in s["link"]["companion"]


def test_mavlogdump_reads_tlog(clean_run):
    out, _, _ = clean_run
    r = subprocess.run(
        [str(Path(PY).parent / "mavlogdump.py"), "--show-types", str(out / "telemetry.tlog")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    types = set(r.stdout.split())
    want = {
        "HEARTBEAT", "HIGHRES_IMU", "ATTITUDE", "GLOBAL_POSITION_INT", "ACTUATOR_OUTPUT_STATUS",
        "SET_POSITION_TARGET_LOCAL_NED", "NAMED_VALUE_FLOAT", "POSITION_TARGET_LOCAL_NED",
        "STATUSTEXT",
    }  # fmt: skip
    assert want <= types, want - types
    # and every 3 ms sample both ways is in it
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"))
    n = {"HIGHRES_IMU": 0, "HIGHRES_IMU[1]": 0, "ACTUATOR_OUTPUT_STATUS": 0}
    while (m := log.recv_match(type=["HIGHRES_IMU", "ACTUATOR_OUTPUT_STATUS"])) is not None:
        if m.get_srcComponent() in (1, 191):
            t = m.get_type()
            n[t + "[1]" if t == "HIGHRES_IMU" and m.id == 1 else t] += 1  # the second IMU
    assert n["HIGHRES_IMU"] == n["HIGHRES_IMU[1]"] == round(7 / 0.003) + 1
    assert n["ACTUATOR_OUTPUT_STATUS"] >= n["HIGHRES_IMU"]  # + the plant's 10 Hz GCS copy


def _malformed_traffic(base: int, stop: threading.Event, counts: dict) -> None:
    """Garbage, bad CRC, truncation, NaN/out-of-range fields, unknown targets, spoofed motors."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = wire.make_mav(255, 190)
    spoof = wire.make_mav(1, 191)
    rng = np.random.default_rng(5)
    valid_pt = wire.pack(gcs, wire.position_target_to_msg(gcs, 0, (0.0, 0.0, -10.0), 0.0, 191))
    bad_pt = gcs.set_position_target_local_ned_encode(
        0, 1, 191, 1, wire.POS_YAWRATE_TYPE_MASK, math.nan, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
    )
    far_pt = gcs.set_position_target_local_ned_encode(
        0, 7, 191, 1, wire.POS_YAWRATE_TYPE_MASK, 5.0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
    )  # system 7 does not exist
    wrong_comp = gcs.set_position_target_local_ned_encode(
        0, 1, 42, 1, wire.POS_YAWRATE_TYPE_MASK, 5.0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
    )
    while not stop.is_set():
        good = wire.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))
        crc = bytearray(wire.pack(gcs, bad_pt))
        crc[-2] ^= 0x55
        pk = [
            rng.bytes(int(rng.integers(1, 280))),
            bytes(crc),
            wire.pack(gcs, bad_pt)[:-5],
            wire.pack(gcs, bad_pt),
            wire.pack(gcs, far_pt),
            wire.pack(gcs, wrong_comp),
            wire.pack(gcs, gcs.param_set_encode(1, 1, b"SIM_MOT1_EFF", math.nan, 9)),
            wire.pack(gcs, gcs.param_set_encode(1, 1, b"SIM_MOT1_EFF", 7.0, 9)),
            wire.pack(gcs, gcs.command_long_encode(1, 1, 420, 0, 101, 1, math.nan, 0, 0, 0, 0)),
            wire.pack(gcs, gcs.actuator_output_status_encode(0, 63, [0.0] * 32)),
            good[:3] + b"\xff" * 40,  # length field lies
        ]
        for p in pk:
            s.sendto(p, ("127.0.0.1", base + 2))  # plant's ground-station port
        for p in (valid_pt[:-1], wire.pack(gcs, bad_pt), rng.bytes(50)):
            s.sendto(p, ("127.0.0.1", base + 1))  # companion directly
        nan_imu = spoof.highres_imu_encode(0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63)
        s.sendto(wire.pack(spoof, nan_imu), ("127.0.0.1", base + 1))
        act = [math.nan] * 6 + [0.0] * 26
        for p in (
            wire.pack(spoof, spoof.actuator_output_status_encode(0, 63, act)),
            wire.pack(spoof, spoof.actuator_output_status_encode(0, 63, [2.0] * 32)),
            rng.bytes(30),
        ):
            s.sendto(p, ("127.0.0.1", base))  # plant's companion port
        counts["rounds"] = counts.get("rounds", 0) + 1
        time.sleep(0.02)
    s.close()


@pytest.mark.slow
def test_malformed_traffic_is_dropped_and_changes_nothing(clean_run, tmp_path):
    _, _, tr_clean = clean_run
    base = transport.free_port_base()
    stop, counts = threading.Event(), {}
    th = threading.Thread(target=_malformed_traffic, args=(base, stop, counts), daemon=True)
    cmd = [PY, "-m", "hexftc.launch", str(SCEN / "rotor_fail.toml"), "--duration", "7"]
    cmd += ["--out", str(tmp_path), "--port-base", str(base), "--gcs", "none"]
    th.start()
    try:
        r = subprocess.run(cmd, env=env(), timeout=240, capture_output=True, text=True)
    finally:
        stop.set()
        th.join()
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert counts["rounds"] > 20
    tr = load(tmp_path)
    assert_same_flight(tr_clean, tr)  # deterministic despite the noise
    assert_safe_commands(tr)
    p, c = s["link"]["plant"], s["link"]["companion"]
    assert p["bad_packets"] > 0
    for k in ("unknown_target_system", "unknown_target_component", "bad_param_value",
              "bad_command_param", "gcs_actuator_output"):  # fmt: skip
        assert p["dropped"].get(k, 0) > 0, (k, p["dropped"])
    assert c["dropped"].get("bad_set_position_target_local_ned", 0) > 0, c["dropped"]
    # sent to the internal ports from another socket: dropped unread (hexftc.link.security)
    assert p["security"]["companion_link"]["dropped"]["foreign_address"] > 0
    assert c["security"]["plant_link"]["dropped"]["foreign_address"] > 0
    assert c["guarded_commands"] == 0 and c["step_errors"] == 0


@pytest.mark.slow
def test_set_position_target_from_pymavlink_client_moves_vehicle(tmp_path):
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    gcs_port = transport.free_port_base(n=1)
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190
    )
    target = (3.0, -2.0, -11.0)
    res = {}

    def client():
        t_end = time.time() + 200
        while time.time() < t_end and "sent" not in res:
            m = conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=1)
            if m is not None and m.get_srcComponent() == 191:  # the companion is flying
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 191, 1, wire.POS_YAWRATE_TYPE_MASK, *target, 0, 0, 0, 0, 0, 0, 0, 0
                )
                res["sent"] = time.time()
        while time.time() < t_end and "seen" not in res:
            m = conn.recv_match(type="POSITION_TARGET_LOCAL_NED", blocking=True, timeout=1)
            if m is not None and abs(m.x - target[0]) < 0.05:
                res["seen"] = (m.x, m.y, m.z)

    th = threading.Thread(target=client, daemon=True)
    th.start()
    try:
        s, _ = helpers.launch(tmp_path, SCEN / "hover.toml", "--duration", "12", "--gcs",
                   f"udp:127.0.0.1:{gcs_port}")  # fmt: skip
    finally:
        th.join(5)
        conn.close()
    assert "sent" in res and "seen" in res, res
    tr = load(tmp_path)
    np.testing.assert_allclose(tr["pos_cmd_ned_m"][-1], target)
    err = np.linalg.norm(tr["pos_true_ned_m"][-1] - np.asarray(target))
    assert err < 0.5, (err, tr["pos_true_ned_m"][-1])
    assert np.linalg.norm(tr["pos_true_ned_m"][0] - np.array([0.0, 0.0, -10.0])) < 0.01
    assert s["link"]["plant"]["from_gcs"]["received"] > 0


@pytest.mark.realtime
def test_realtime_hover_reports_overruns_jitter_latency(tmp_path):
    s, _ = helpers.launch(
        tmp_path, SCEN / "hover.toml", "--realtime", "--duration", "6", timeout_s=120
    )
    p, c = s["link"]["plant"], s["link"]["companion"]
    n = 6_000 // 3 + 1  # sensor ticks at 0, 3, ..., 6000 ms
    rtt = p["round_trip_ms"]
    print(json.dumps({"plant": p, "companion": c}, indent=1))
    # What is reported must be consistent; the timing numbers themselves are benchmarks
    # (tools/bench.py), so the bounds here only catch a broken loop, not a busy machine.
    assert rtt["n"] > 0.5 * n and 0.0 < rtt["p50"] < 10.0
    assert c["steps"] + c["skipped_samples"] <= n
    assert c["steps"] > 0.5 * n
    assert isinstance(c["overruns"], int) and 0 <= c["overruns"] <= c["steps"]
    assert 2.0 < c["period_ms"]["p50"] < 6.0  # driven by the 3 ms sensor clock
    assert c["period_jitter_ms"] is not None and c["period_jitter_ms"] >= 0.0
    assert 0.8 < p["realtime_factor"] < 1.05  # on the wall clock, never faster
    assert p["sensor_tick_lateness_ms"]["n"] == n
    assert not s["crashed"] and s["max_position_error_m"] < 3.0
    assert_safe_commands(load(tmp_path))


@pytest.mark.realtime
def test_ctrl_c_leaves_readable_tlog_and_summary(tmp_path):
    base = transport.free_port_base()
    cmd = [PY, "-m", "hexftc.launch", "--factory", "mavlink_standins", "--duration", "600"]
    cmd += ["--out", str(tmp_path), "--port-base", str(base), "--gcs", "none", "--realtime"]
    proc = subprocess.Popen(cmd, env=env(), stderr=subprocess.PIPE, text=True)
    tlog = tmp_path / "telemetry.tlog"
    t_end = time.time() + 60
    while time.time() < t_end and (not tlog.exists() or tlog.stat().st_size < 100_000):
        time.sleep(0.2)
    proc.send_signal(2)  # SIGINT, as Ctrl-C
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    n = 0
    while log.recv_match() is not None:
        n += 1
    assert n > 1000
    raw = tlog.read_bytes()
    k, records = 0, 0
    while k < len(raw):  # whole records only: 8-byte stamp + a complete MAVLink 2 packet
        assert raw[k + 8] == 0xFD
        k += 8 + 12 + raw[k + 9] + (13 if raw[k + 10] & 1 else 0)
        records += 1
    assert k == len(raw) and records >= n
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["transport"]["interrupted"] is True
    assert s["link"]["plant"]["exit_reason"] == "interrupted"
    assert s["n_rows"] > 100  # the partial trace was merged and summarised


@pytest.mark.slow
def test_paper_scenario_lockstep_summary_equals_sim(tmp_path, shipped_flight):
    """Full paper scenario (140 s) in lockstep and in process (the run's shared flight)."""
    s_mav, _ = helpers.launch(tmp_path, None, timeout_s=600)  # default scenario: the paper's
    _, s_sim = shipped_flight("paper.toml")
    assert s_mav["crashed"] is s_sim["crashed"] is False
    # measured: rmse 0.94493 vs 0.94474 m, max error equal to 2e-6 m, max yaw rate 95.509 vs
    # 95.511 deg/s; after the total failure the spin amplifies float32 differences to ~mm.
    for k in ("position_rmse_m", "max_position_error_m", "max_yaw_rate_deg_s"):
        assert s_mav[k] == pytest.approx(s_sim[k], rel=0.01), k
    assert len(s_mav["events"]) == len(s_sim["events"])
    for ea, eb in zip(s_mav["events"], s_sim["events"], strict=True):
        assert ea["max_horizontal_drift_m"] == pytest.approx(eb["max_horizontal_drift_m"], abs=5e-3)
        assert ea["max_true_altitude_error_m"] == pytest.approx(
            eb["max_true_altitude_error_m"], abs=5e-3
        )
    assert s_mav["lambda_hat_final"] == pytest.approx(s_sim["lambda_hat_final"], abs=1e-2)
    assert s_mav["link"]["plant"]["realtime_factor"] > 1.0  # faster than real time
