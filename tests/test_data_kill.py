"""kill -9 of a process of the MAVLink pair (real processes, real plant and controller, UDP on
127.0.0.1): its trace reaches within 1 s of the kill, the tlog is readable by mavlogdump.py,
and `hexftc launch` still writes summary.json and trace.npz, marked incomplete, with a non-zero
exit code; they hold every row either process wrote (the plant's fallback landing after the
companion's death to its touchdown, with the controller's columns NaN), and the figures and the
report show that landing. The time of the kill is read from the plant's ground-station
telemetry (ATTITUDE time_boot_ms, every 40 ms of simulation time) or, for the companion, from
its last answer in the tlog."""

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
from hexftc.outputs.trace import load_trace, row_sources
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
    tr = load_trace(tmp_path / "trace.npz")
    t = tr["t_s"]
    assert "lam_hat" in tr and "pos_true_ned_m" in tr
    tc = load_trace(tmp_path / "companion_trace.npy", keys=("t_s",))["t_s"]
    # every row of either: the companion's rows past the plant's last flushed one stay
    assert t[-1] == max(tp["t_s"][-1], tc[-1]) and len(t) == len(np.union1d(tp["t_s"], tc))
    has_p, has_c = row_sources(tr)
    assert has_p.sum() == len(tp["t_s"]) and has_c.sum() == len(tc)
    assert np.all(np.isnan(tr["pos_true_ned_m"][~has_p]))
    assert s["incomplete"]["last_t_s"] == t[-1] and t[-1] >= t_kill_max - 1.0
    assert s["duration_s"] == t[-1] - t[0] and not s["crashed"]  # summarised as far as it got
    assert s["record"]["plant_t_s"][1] == tp["t_s"][-1]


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
    # trace.npz: every row of either process, to the plant's last (the scenario's end)
    tp = load_trace(tmp_path / "plant_trace.npy", keys=("t_s",))["t_s"]
    tr = load_trace(tmp_path / "trace.npz")
    t = tr["t_s"]
    assert {"lam_hat", "pos_true_ned_m", "u_bar_applied"} <= set(tr)
    assert s["incomplete"]["last_t_s"] == t[-1] == tp[-1] == pytest.approx(6.0, abs=0.01)
    assert s["duration_s"] == t[-1] - t[0]
    has_p, has_c = row_sources(tr)
    after = t > tc["t_s"][-1]
    assert has_p.all() and after.any() and not has_c[after].any()
    assert np.all(np.isnan(tr["lam_hat"][after]))
    # before: the companion's rows, but for the real-time samples it skipped (machine load)
    assert np.all(np.isfinite(tr["lam_hat"][has_c])) and np.mean(has_c[~after]) > 0.5
    assert s["record"]["without_controller"][-1] == [t[after][0], t[-1]]


LOW_HOVER = """name = "low_hover"
duration_s = 60.0
initial_position_ned_m = [0.0, 0.0, -3.0]
[[commands]]
t_s = 0.0
position_ned_m = [0.0, 0.0, -3.0]
"""


@pytest.mark.pair
@pytest.mark.realtime
@pytest.mark.slow
def test_companion_kill9_in_real_time_the_record_holds_the_fallback_landing(tmp_path):
    """Companion killed 4 s into a real-time 3 m hover: the plant's fallback lands and cuts the
    motors; trace.npz and summary.json reach the plant's last row (on the ground), `crashed`
    and the truth's numbers cover the whole flight, the figures and the report mark the span
    the plant flew alone and the failsafe's events."""
    scen = tmp_path / "low.toml"
    scen.write_text(LOW_HOVER)
    out = tmp_path / "run"
    gcs = Gcs()
    t0 = time.monotonic()
    proc = helpers.launch_bg(out, scen, "--realtime", gcs=f"udp:127.0.0.1:{gcs.port}", figures=True)
    gcs.wait_sim_time(4.0, proc)
    _kill(proc, "companion")
    _, err = proc.communicate(timeout=180)
    wall = time.monotonic() - t0
    assert proc.returncode == 1, err[-2000:]  # a process died: incomplete (docs/failsafes.md)
    assert "Traceback" not in err, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    ps = s["link"]["plant"]
    assert ps["exit_reason"] == "failsafe landed" and not ps["crashed"]
    tp = load_trace(out / "plant_trace.npy")
    tc = load_trace(out / "companion_trace.npy", keys=("t_s",))["t_s"]
    tr = load_trace(out / "trace.npz")
    t = tr["t_s"]
    # the record reaches the plant's last row: on the ground, motors cut, 1 s after the landing
    assert t[-1] == tp["t_s"][-1] and len(t) == len(tp["t_s"]) and t[-1] > tc[-1] + 3.0
    assert s["duration_s"] == t[-1] - t[0] and s["incomplete"]["last_t_s"] == t[-1]
    assert abs(tr["pos_true_ned_m"][-1, 2]) < 0.05 and np.all(tr["u_bar_applied"][-1] == 0.0)
    has_p, has_c = row_sources(tr)
    alone = t > tc[-1]
    assert has_p.all() and not has_c[alone].any()
    assert np.mean(has_c[~alone]) > 0.5  # before: but for real-time samples skipped (load)
    for k in ("lam_hat", "nu_d", "u_bar_cmd", "pos_ref_ned_m"):  # the controller's columns
        assert np.all(np.isnan(tr[k][alone])), k
    assert np.all(np.isfinite(tr["pos_true_ned_m"])) and np.all(np.isfinite(tr["u_bar_applied"]))
    # summary: crashed is the plant's over its whole run; the record and the failsafe's events
    assert s["crashed"] is False
    rec = s["record"]
    assert rec["plant_t_s"] == [0.0, t[-1]] and rec["controller_t_s"][1] == tc[-1]
    gap = rec["without_controller"][-1]  # (a skipped real-time sample is no span: < 0.1 s)
    assert gap[0] == pytest.approx(tc[-1] + 0.003, abs=1e-9) and gap[1] == t[-1]
    kinds = [e["kind"] for e in s["failsafes"]]
    assert kinds == ["failsafe_link_loss", "failsafe_landed"], s["failsafes"]
    landed = next(e for e in s["event_log"] if e["kind"] == "failsafe_landed")
    assert gap[0] < s["failsafes"][0]["t_s"] < landed["t_s"] < t[-1]
    assert 0.3 < landed["touchdown_speed_m_s"] < 1.0  # the fallback's descent, no crash
    assert s["lambda_hat_final"] is not None and all(np.isfinite(s["lambda_hat_final"]))
    # figures and report: drawn by launch from the whole record, the landing marked
    from hexftc.analysis.run import load_run

    run = load_run(out)
    assert run.no_controller[-1] == tuple(gap)
    assert [e["kind"] for e in run.link_events] == kinds
    for f in ("fig07_position.png", "fig08_velocity.png", "ground_track.png"):
        assert (out / "figures" / f).stat().st_size > 10_000, f
    report = (out / "report.md").read_text()
    assert "the plant flew alone" in report and "fallback landed" in report
    print(f"kill at 4 s: companion rows to {tc[-1]:.2f} s, link loss at "
          f"{s['failsafes'][0]['t_s']:.2f} s, fallback landed {landed['t_s']:.2f} s "
          f"({landed['touchdown_speed_m_s']:.2f} m/s), record to {t[-1]:.2f} s; "
          f"test wall {wall:.1f} s")  # fmt: skip
