"""kill -9 of a process of the MAVLink pair (real processes, real plant and controller, UDP on
127.0.0.1): its trace reaches within 1 s of the kill, the tlog is readable by mavlogdump.py,
and `hexftc launch` still writes summary.json and trace.npz, marked incomplete, with a non-zero
exit code. The time of the kill is read from the plant's ground-station telemetry (ATTITUDE
time_boot_ms, every 40 ms of simulation time) or, for the companion, from its last answer in
the tlog."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import helpers
import numpy as np
import pytest

from hexftc.link import transport, wire
from hexftc.outputs.trace import load_trace
from sitl.autopilot.telemetry import DEFAULT_INTERVAL_US

ROOT = Path(__file__).resolve().parent.parent
from bench.longrun import launch_children  # noqa: E402 - the bench's /proc scan

pytestmark = [pytest.mark.pair]

HOVER = ROOT / "sitl" / "scenarios" / "hover.toml"
PY = sys.executable
MAVLOGDUMP = Path(PY).parent / "mavlogdump.py"
ATTITUDE_PERIOD_S = DEFAULT_INTERVAL_US[30] * 1e-6  # ATTITUDE to the ground stations


class Gcs:
    """The plant's ground-station telemetry on a socket of ours: its simulation time."""

    def __init__(self) -> None:
        self.port = transport.free_port_base(n=1)
        self.sock = transport.udp_socket(self.port)
        self.parser = wire.DatagramParser()
        self.t_s = -1.0

    def poll(self) -> float:
        for data, _ in transport.recv_all(self.sock):
            for m in self.parser.parse(data):
                if m.get_type() == "ATTITUDE":
                    self.t_s = max(self.t_s, m.time_boot_ms * 1e-3)
        return self.t_s

    def wait_sim_time(self, t_s: float, proc, timeout_s: float = 180.0) -> None:
        t_end = time.time() + timeout_s
        while self.poll() < t_s:
            assert proc.poll() is None and time.time() < t_end, f"no t = {t_s} s telemetry"
            time.sleep(0.01)


def _launch(out: Path, gcs: Gcs, *extra: str) -> subprocess.Popen:
    return helpers.launch_bg(out, HOVER, *extra, gcs=f"udp:127.0.0.1:{gcs.port}")


def _kill(proc: subprocess.Popen, who: str) -> None:
    t_end = time.time() + 30
    while who not in (kids := launch_children(proc.pid)):
        assert time.time() < t_end, f"no {who} process"
        time.sleep(0.05)
    os.kill(kids[who], signal.SIGKILL)


def _mavlogdump(tlog: Path, msg_type: str) -> list[str]:
    r = subprocess.run(
        [PY, str(MAVLOGDUMP), "--types", msg_type, str(tlog)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return [x for x in r.stdout.splitlines() if msg_type in x]


def test_plant_kill9_leaves_its_trace_to_within_1s_a_readable_tlog_and_a_marked_summary(
    tmp_path,
):
    gcs = Gcs()
    proc = _launch(tmp_path, gcs, "--duration", "600")  # lockstep
    gcs.wait_sim_time(6.0, proc)
    _kill(proc, "plant")
    time.sleep(0.5)
    t_kill_max = gcs.poll() + ATTITUDE_PERIOD_S  # its last telemetry + one period
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err[-2000:]  # a process died (docs/failsafes.md)
    assert "plant died (killed by SIGKILL)" in err
    tp = load_trace(tmp_path / "plant_trace.npy")
    assert t_kill_max - 1.0 <= tp["t_s"][-1] < t_kill_max, (tp["t_s"][-1], t_kill_max)
    np.testing.assert_allclose(np.diff(tp["t_s"]), 0.003, atol=1e-9)  # no row lost before
    # the tlog (written by the plant): readable, its records reach within 1 s of the kill
    imu = _mavlogdump(tmp_path / "telemetry.tlog", "HIGHRES_IMU")
    last_us = max(int(x.split("time_usec :")[1].split(",")[0]) for x in imu)
    assert last_us * 1e-6 >= t_kill_max - 1.0
    # launch: summary.json + trace.npz from what was left, marked incomplete
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["incomplete"]["reason"] == "plant killed by signal 9"
    with np.load(tmp_path / "trace.npz") as z:
        t = z["t_s"]
        assert "lam_hat" in z.files and "pos_true_ned_m" in z.files
    assert s["incomplete"]["last_t_s"] == t[-1] and t[-1] >= t_kill_max - 1.0
    assert s["duration_s"] == t[-1] - t[0] and not s["crashed"]  # summarised as far as it got


@pytest.mark.realtime
@pytest.mark.slow
def test_companion_kill9_launch_writes_summary_and_trace_marked_incomplete(tmp_path):
    gcs = Gcs()
    proc = _launch(tmp_path, gcs, "--realtime", "--duration", "6")
    gcs.wait_sim_time(3.0, proc)
    _kill(proc, "companion")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, err[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["incomplete"]["reason"] == "companion killed by signal 9", s["incomplete"]
    assert s["link"]["plant"]["exit_reason"] in ("completed", "crashed")
    # the companion's last answer in the plant's tlog = its simulation time at the kill
    assert _mavlogdump(tmp_path / "telemetry.tlog", "ACTUATOR_OUTPUT_STATUS")
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "telemetry.tlog"))
    t_kill = 0.0
    while (m := log.recv_match(type="ACTUATOR_OUTPUT_STATUS")) is not None:
        if m.get_srcComponent() == wire.COMPID_COMPANION:
            t_kill = max(t_kill, m.time_usec * 1e-6)
    assert t_kill >= 3.0
    tc = load_trace(tmp_path / "companion_trace.npy")
    assert t_kill - 1.0 <= tc["t_s"][-1] <= t_kill
    # trace.npz: the merged rows (both sides) up to the companion's last flushed row
    with np.load(tmp_path / "trace.npz") as z:
        t = z["t_s"]
        assert {"lam_hat", "pos_true_ned_m", "u_bar_applied"} <= set(z.files)
    assert s["incomplete"]["last_t_s"] == t[-1] == tc["t_s"][-1]
    assert s["duration_s"] == t[-1] - t[0]
