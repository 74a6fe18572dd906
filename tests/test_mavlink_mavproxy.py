"""A real ground station: headless MAVProxy on the plant's GCS port, real-time launch.

MAVProxy detects the vehicle and both components, injects `long INJECT_FAILURE 101 1 3`
(motor 3 off), restores it, sets SIM_MOT2_EFF = 0.5; the plant applies each, and the companion's
lam_hat follows (seen in the merged trace and in MAVProxy's own tlog). With its `ftp` module,
`param fetch` downloads the parameters by MAVLink FTP (@PARAM/param.pck) in well under 2 s.
"""

from __future__ import annotations

import json
import os
import queue
import re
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

from hexftc.link import transport
from hexftc.outputs.trace import load_trace, row_sources

pytestmark = [pytest.mark.pair, pytest.mark.realtime, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
needs_mavproxy = pytest.mark.skipif(
    not MAVPROXY.exists() and not shutil.which("mavproxy.py"), reason="MAVProxy not installed"
)
pytestmark = [pytest.mark.pair, pytest.mark.realtime, pytest.mark.slow]


class Console:
    """MAVProxy's stdout as a queue of lines; `wait_for(text)` blocks until it appears."""

    def __init__(self, proc):
        self.proc, self.lines, self.times, self.q = proc, [], [], queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.q.put((time.monotonic(), line))  # when MAVProxy printed it

    def _take(self, timeout_s: float) -> None:
        try:
            t, line = self.q.get(timeout=timeout_s)
        except queue.Empty:
            return
        self.times.append(t)
        self.lines.append(line)

    def wait_for(self, text: str, timeout_s: float, also: str = "", after: float = -1.0) -> bool:
        """A line printed after monotonic time `after` holds `text` (and `also` after it)."""
        return self.first(text, timeout_s, also, after) is not None

    def first(self, text: str, timeout_s: float, also: str = "", after: float = -1.0):
        """(monotonic time, line) of the first such line, or None after timeout_s."""
        t_end = time.time() + timeout_s
        while True:
            for t, x in zip(self.times, self.lines, strict=True):
                if t >= after and text in x and also in x.split(text, 1)[1]:
                    return t, x
            if time.time() >= t_end:
                return None
            self._take(0.2)

    def send(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()


def _mavproxy(tmp_path, gcs_port: int, env: dict, modules: str) -> subprocess.Popen:
    """MAVProxy listening on the ground-station port, fed commands on stdin (interactive mode:
    --non-interactive / --daemon ignore stdin)."""
    return subprocess.Popen(
        [str(MAVPROXY), f"--master=udpin:127.0.0.1:{gcs_port}", f"--state-basedir={tmp_path}",
         f"--default-modules={modules}"],
        cwd=tmp_path, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, bufsize=1,
    )  # fmt: skip


def _stop(launch: subprocess.Popen, con: Console, mp: subprocess.Popen) -> None:
    """The launch terminated if still running; MAVProxy told to exit (its interactive shell
    ignores SIGTERM for a while), killed if it does not within 10 s."""
    if launch.poll() is None:
        launch.terminate()
        launch.wait(30)
    try:
        con.send("exit")
        mp.stdin.close()
        mp.wait(10)
    except (OSError, subprocess.TimeoutExpired):
        mp.kill()
        mp.wait()


@needs_mavproxy
def test_mavproxy_detects_injects_and_sets_params(tmp_path):
    gcs_port = transport.free_port_base(n=1)
    env = helpers.env()
    out = tmp_path / "run"
    launch = helpers.launch_realtime_bg(
        tmp_path, ROOT / "sitl/scenarios/hover.toml", gcs_port, "--duration", "14", figures=True
    )
    mp = _mavproxy(tmp_path, gcs_port, env, "link,param,cmdlong")
    con = Console(mp)
    try:
        assert con.wait_for("Detected vehicle 1:1 ", 90), con.lines[-20:]
        assert con.wait_for("plant: start", 60), (tmp_path / "launch.err").read_text()[-3000:]
        assert con.wait_for("Detected vehicle 1:191", 10), con.lines[-20:]
        time.sleep(3.0)
        con.send("long INJECT_FAILURE 101 1 3")
        assert con.wait_for("INJECT_FAILURE: ACCEPTED", 10), con.lines[-20:]
        time.sleep(4.0)
        con.send("long INJECT_FAILURE 101 0 3")
        time.sleep(1.0)
        con.send("param set SIM_MOT2_EFF 0.5")
        assert con.wait_for("rotor 2 effectiveness 0.500", 10), con.lines[-20:]
        time.sleep(0.5)
        con.send("param show SIM_MOT2_EFF")
        assert con.wait_for("SIM_MOT2_EFF", 10, also="0.5"), "".join(con.lines[-30:])
        launch.wait(timeout=120)
        assert launch.returncode == 0, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        _stop(launch, con, mp)
    acks = [x for x in con.lines if "INJECT_FAILURE: ACCEPTED" in x]
    assert len(acks) == 2, acks  # OFF and OK both acknowledged

    tr = load_trace(out / "trace.npz")
    t, lam, lam_hat, u = tr["t_s"], tr["lambda_true"], tr["lam_hat"], tr["u_bar_applied"]
    ctrl = row_sources(tr)[1]  # real time: a sample the companion skipped is a NaN row
    assert np.all(np.isfinite(u)) and u.min() >= 0 and u.max() <= 1
    off = lam[:, 2] == 0.0
    assert off.any() and lam[-1, 2] == 1.0  # injected, then restored
    assert 3.0 < t[off].max() - t[off].min() < 6.0
    assert lam_hat[off & ctrl, 2].min() < 0.3  # the estimator found motor 3 off
    assert lam[-1, 1] == 0.5  # SIM_MOT2_EFF applied
    assert lam_hat[ctrl][-1, 1] < 0.7  # and lam_hat_2 followed it down from 1

    # MAVProxy's own tlog: telemetry from both components.
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    seen = set()
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    while (m := log.recv_match()) is not None:
        seen.add((m.get_srcComponent(), m.get_type()))
    for want in [(1, "HEARTBEAT"), (1, "ATTITUDE"), (1, "GLOBAL_POSITION_INT"),
                 (1, "LOCAL_POSITION_NED"), (1, "VFR_HUD"), (1, "SYS_STATUS"),
                 (1, "GPS_RAW_INT"), (1, "ACTUATOR_OUTPUT_STATUS"), (1, "PARAM_VALUE"),
                 (191, "HEARTBEAT"), (191, "NAMED_VALUE_FLOAT"),
                 (191, "POSITION_TARGET_LOCAL_NED"), (191, "STATUSTEXT")]:  # fmt: skip
        assert want in seen, want


GROUND = """
name = "mavproxy_ground"
duration_s = 45.0
seed = 4
initial_position_ned_m = [0.0, 0.0, 0.0]
armed = false

[[mission]]
command = "takeoff"
position_ned_m = [0.0, 0.0, -5.0]

[[mission]]
command = "waypoint"
position_ned_m = [5.0, 0.0, -5.0]

[[mission]]
command = "land"
position_ned_m = [5.0, 0.0, 0.0]
"""


@needs_mavproxy
def test_mavproxy_wp_list_mode_arm_takeoff_land(tmp_path):
    """`wp list` downloads the scenario's mission; `mode LOITER` (MAVProxy's ArduCopter names
    for a generic hexarotor: docs/mavlink.md), `arm throttle`, `takeoff 4`, `mode LAND`."""
    gcs_port = transport.free_port_base(n=1)
    scen = tmp_path / "ground.toml"
    scen.write_text(GROUND)
    env = helpers.env()
    out = tmp_path / "run"
    launch = helpers.launch_realtime_bg(tmp_path, scen, gcs_port)
    mp = _mavproxy(tmp_path, gcs_port, env, "link,param,cmdlong,wp,mode,arm")
    con = Console(mp)
    try:
        assert con.wait_for("Detected vehicle 1:1 ", 90), con.lines[-20:]
        assert con.wait_for("plant: start", 60), (tmp_path / "launch.err").read_text()[-3000:]
        con.send("wp list")
        assert con.wait_for("Saved 3 waypoints", 20), "".join(con.lines[-30:])
        con.send("mode LOITER")
        assert con.wait_for("DO_SET_MODE: ACCEPTED", 10), "".join(con.lines[-30:])
        time.sleep(2.0)  # a GPS fix and healthy sensors before arming
        con.send("arm throttle")
        assert con.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 10), "".join(con.lines[-30:])
        con.send("takeoff 4")
        assert con.wait_for("NAV_TAKEOFF: ACCEPTED", 10), "".join(con.lines[-30:])
        time.sleep(8.0)  # the climb to 4 m at the takeoff speed, then hover
        con.send("mode LAND")
        assert con.wait_for("plant: landed", 30), "".join(con.lines[-30:])
        assert con.wait_for("plant: disarmed", 10), "".join(con.lines[-30:])
        launch.send_signal(signal.SIGINT)  # on the ground, disarmed: the rest is idle
        launch.wait(timeout=120)
        assert launch.returncode == 130, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        _stop(launch, con, mp)
    with np.load(out / "trace.npz") as z:
        p = z["pos_true_ned_m"]
    assert -4.0 - 1.5 < p[:, 2].min() < -4.0 + 1.5  # climbed to about 4 m
    assert abs(p[-1, 2]) < 0.05  # back on the ground
    s = json.loads((out / "summary.json").read_text())
    cmds = [e["detail"] for e in s["event_log"] if e["kind"] == "command"]
    assert any("ARM_DISARM" in c for c in cmds) and any("NAV_TAKEOFF" in c for c in cmds), cmds


@needs_mavproxy
def test_mavproxy_param_fetch_by_ftp_within_2_s_then_param_set(tmp_path):
    """MAVProxy with its `ftp` module (loaded by default) fetches the parameters by MAVLink FTP
    (@PARAM/param.pck?withdefaults=1) from the flying real-time pair: `param fetch` is answered
    within 2 s, no FTP timeout, and `param set SIM_MOT2_EFF 0.5` right after it is applied."""
    gcs_port = transport.free_port_base(n=1)
    env = helpers.env()
    out = tmp_path / "run"
    launch = helpers.launch_realtime_bg(
        tmp_path, ROOT / "sitl/scenarios/hover.toml", gcs_port, "--duration", "7"
    )
    mp = _mavproxy(tmp_path, gcs_port, env, "link,param,cmdlong,ftp")
    con = Console(mp)
    try:
        assert con.wait_for("Detected vehicle 1:1 ", 90), con.lines[-20:]
        assert con.wait_for("plant: start", 60), (tmp_path / "launch.err").read_text()[-3000:]
        time.sleep(1.0)  # flying in real time (MAVProxy's own first download is done by now)
        t_req = time.monotonic()
        con.send("param fetch")
        got = con.first("parameters (ftp)", 10, after=t_req)
        assert got is not None, "".join(con.lines[-30:])
        fetch_s = got[0] - t_req
        n = int(re.search(r"Received (\d+) parameters \(ftp\)", got[1]).group(1))
        con.send("param set SIM_MOT2_EFF 0.5")
        t_set = time.monotonic()
        applied = con.first("rotor 2 effectiveness 0.500", 10, after=t_set)
        assert applied is not None, "".join(con.lines[-30:])
        print(f"param fetch (ftp): {n} parameters {fetch_s * 1e3:.0f} ms after the request; "
              f"param set applied {(applied[0] - t_set) * 1e3:.0f} ms after it")  # fmt: skip
        launch.wait(timeout=120)
        assert launch.returncode == 0, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        _stop(launch, con, mp)
    con.wait_for("\0never", 0.5)  # take the last lines
    text = "".join(con.lines)
    assert fetch_s <= 2.0
    assert n >= 15 and "Requested parameter list (ftp)" in text
    assert "timed out" not in text and "Unable to find parameter" not in text, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    ev = [e for e in s["events"] if e.get("source") == "gcs" and e.get("rotor") == 2]
    assert ev and ev[0]["effectiveness"] == 0.5, s["events"]
    with np.load(out / "trace.npz") as z:
        assert z["lambda_true"][-1, 1] == 0.5
    assert s["link"]["plant"]["ftp"]["errors"] == 0
    assert s["link"]["plant"]["ftp"]["naks"].get("file_not_found", 0) == 0
