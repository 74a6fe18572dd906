"""Link loss, dead processes and bad input, with real processes on 127.0.0.1 (docs/failsafes.md).

- real time, the real plant and controller: the companion killed with SIGKILL -> a CRITICAL
  STATUSTEXT at a pymavlink ground station within 0.5 s, HEARTBEAT CRITICAL, the plant's
  fallback lands (no crash) and cuts the motors; a companion restarted mid-flight rejoins and
  the pair flies on to the scenario's setpoint;
- lockstep, the transport stand-ins: a STATUSTEXT every 2 s while the plant waits, the target
  in force resent to a restarted companion;
- launch: SIGTERM -> complete files, no orphan; SIGKILL to launch -> the children stop cleanly;
  a dead companion is named and the exit code is 1;
- every entry point: bad input -> one line on stderr, exit code 2, no traceback.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import helpers
import numpy as np
import pytest
from helpers import env

from hexftc.link import transport
from hexftc.outputs.trace import load_trace, merge_files, missing_spans, row_sources

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402 - after MAVLINK20

pytestmark = [pytest.mark.pair]

m2 = mavutil.mavlink


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (/proc, no psutil)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


class Pair:
    """A plant and a companion started as `hexftc plant` / `hexftc companion` (real time unless
    told), with a pymavlink ground station on the plant's GCS link."""

    def __init__(self, tmp: Path, scenario: Path, mode: str = "--realtime", factory=None):
        self.tmp, self.scenario, self.mode = tmp, scenario, mode
        self.base = transport.free_port_base()
        gport = transport.free_port_base(n=1)
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255)
        self.common = [str(scenario), "--port-base", str(self.base), mode]
        if factory:
            self.common += ["--factory", factory]
        cmd = [PY, "-m", "sitl.autopilot.node", *self.common, "--gcs", f"udp:127.0.0.1:{gport}"]
        cmd += ["--trace", str(tmp / "plant_trace.npy"), "--stats", str(tmp / "plant_stats.json")]
        self.plant_cmd = cmd
        self.plant = None
        self.companions: list[subprocess.Popen] = []
        self.texts: list[tuple[float, int, str]] = []  # (monotonic, severity, text)
        self.heartbeats: list[tuple[float, int]] = []  # plant's (monotonic, system_status)

    def start(self, *plant_extra: str) -> None:
        self.plant = subprocess.Popen(
            self.plant_cmd + list(plant_extra), env=env(), stderr=subprocess.PIPE, text=True
        )
        self.start_companion()

    def start_companion(self) -> None:
        k = len(self.companions)
        cmd = [PY, "-m", "hexftc.companion.process", *self.common]
        cmd += ["--trace", str(self.tmp / f"companion{k}_trace.npy")]
        cmd += ["--stats", str(self.tmp / f"companion{k}_stats.json")]
        self.companions.append(subprocess.Popen(cmd, env=env(), stderr=subprocess.DEVNULL))

    def listen(self, until, timeout_s: float) -> bool:
        """Collect STATUSTEXT and plant HEARTBEATs until `until()` or the plant ends."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = self.gcs.recv_match(blocking=True, timeout=0.005)
            now = time.monotonic()
            if m is not None and m.get_type() == "STATUSTEXT":
                self.texts.append((now, m.severity, m.text))
            elif m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.heartbeats.append((now, m.system_status))
            if until():
                return True
            if self.plant.poll() is not None:
                return False
        return False

    def text_time(self, part: str, after: float = 0.0) -> float | None:
        return next((t for t, _, x in self.texts if part in x and t >= after), None)

    def stop(self) -> None:
        for p in [self.plant, *self.companions]:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in [self.plant, *self.companions]:
            if p is not None:
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
        self.gcs.close()

    def stats(self) -> dict:
        return json.loads((self.tmp / "plant_stats.json").read_text())

    def plant_trace(self) -> dict:
        return load_trace(self.tmp / "plant_trace.npy")


def _link_events(stats: dict) -> list[dict]:
    """The link supervisor's events of a plant's stats (not the navigator's or sensors')."""
    link = ("failsafe_", "companion_", "lockstep_")
    return [e for e in stats["events"] if e["kind"].startswith(link)]


LOW_HOVER = """name = "low_hover"
duration_s = 30.0
initial_position_ned_m = [0.0, 0.0, -2.0]
[[commands]]
t_s = 0.0
position_ned_m = [0.0, 0.0, -2.0]
"""


@pytest.mark.realtime
@pytest.mark.slow
def test_companion_killed_in_real_time_statustext_within_half_a_second_and_fallback_lands(
    tmp_path,
):
    pair = Pair(tmp_path, _write(tmp_path / "low.toml", LOW_HOVER))
    try:
        pair.start()
        assert pair.listen(lambda: pair.text_time("plant: start") is not None, 120)
        t_start = pair.text_time("plant: start")
        pair.listen(lambda: time.monotonic() > t_start + 1.5, 10)  # flying on the companion
        os.kill(pair.companions[0].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        pair.companions[0].wait()
        pair.listen(lambda: False, 30)  # until the plant ends (1 s after the motors are cut)
        rc = pair.plant.wait(30)
    finally:
        pair.stop()
    assert rc == 0, pair.plant.stderr.read()[-2000:]
    t_lost = pair.text_time("companion lost", after=t_kill)
    assert t_lost is not None, pair.texts
    detection_s = t_lost - t_kill
    print(f"kill -9 -> STATUSTEXT at the ground station after {detection_s:.3f} s", end="; ")
    assert detection_s < 0.5
    sev = next(s for t, s, x in pair.texts if t == t_lost)
    assert sev == m2.MAV_SEVERITY_CRITICAL
    assert any(s == m2.MAV_STATE_CRITICAL and t >= t_lost for t, s in pair.heartbeats)
    assert all(s == m2.MAV_STATE_ACTIVE for t, s in pair.heartbeats if t < t_kill)
    assert pair.text_time("fallback landed", after=t_lost) is not None
    st = pair.stats()
    print(f"plant declared the loss after {st['events'][0]['silence_s']:.3f} s of silence")
    assert st["exit_reason"] == "failsafe landed" and not st["crashed"]
    assert "disarmed" in [e["kind"] for e in st["events"]]  # the navigator: landed, disarmed
    st["events"] = _link_events(st)
    st["events"] = _link_events(st)
    kinds = [e["kind"] for e in st["events"]]
    assert kinds == ["failsafe_link_loss", "failsafe_landed"], st["events"]
    assert all(e["source"] == "plant" and e["t_s"] > 0 for e in st["events"])
    landed = st["events"][1]
    print(f"touchdown at {landed['touchdown_speed_m_s']:.2f} m/s; events {st['events']}")
    assert 0.3 < landed["touchdown_speed_m_s"] < 1.0  # the descent rate (0.7 m/s), no crash
    assert st["failsafe"]["active"] and st["failsafe"]["motors_cut"]
    tr = pair.plant_trace()
    u = tr["u_bar_applied"]
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0
    assert np.all(u[-100:] == 0.0)  # motors cut on the ground
    pos = tr["pos_true_ned_m"]
    assert abs(pos[-1, 2]) < 1e-9  # on the ground
    assert np.hypot(*pos[-1, :2]) < 1.5  # landed near where it hovered


MOVE = """name = "move"
duration_s = 16.0
initial_position_ned_m = [0.0, 0.0, -6.0]
[sensors]
noise = false
[[commands]]
t_s = 0.0
position_ned_m = [0.0, 0.0, -6.0]
[[commands]]
t_s = 1.0
position_ned_m = [2.0, 0.0, -5.0]
"""
SETPOINT = np.array([2.0, 0.0, -5.0])


@pytest.mark.realtime
@pytest.mark.slow
def test_companion_restarted_in_real_time_rejoins_and_flies_to_the_scenario_setpoint(tmp_path):
    pair = Pair(tmp_path, _write(tmp_path / "move.toml", MOVE))
    try:
        pair.start()
        assert pair.listen(lambda: pair.text_time("plant: start") is not None, 120)
        t_start = pair.text_time("plant: start")
        pair.listen(lambda: time.monotonic() > t_start + 3.0, 10)  # after the second command
        os.kill(pair.companions[0].pid, signal.SIGKILL)
        pair.companions[0].wait()
        pair.start_companion()  # a new process: no lam_hat, no target, no position yet
        pair.listen(lambda: False, 60)
        rc = pair.plant.wait(30)
    finally:
        pair.stop()
    assert rc == 0, pair.plant.stderr.read()[-2000:]
    st = pair.stats()
    st["events"] = _link_events(st)
    kinds = [e["kind"] for e in st["events"]]
    assert kinds == ["failsafe_link_loss", "companion_rejoined", "failsafe_recovered"], kinds
    assert st["exit_reason"] == "completed" and not st["crashed"]
    assert st["failsafe"]["rejoins"] == 1 and st["failsafe"]["recoveries"] == 1
    t_back = st["events"][2]["t_s"]
    # the restarted companion was given the scenario's command in force, not its first fix
    z = load_trace(tmp_path / "companion1_trace.npy")
    x_c, t_c = z["pos_cmd_ned_m"], z["t_s"]
    lam = z["lam_hat"]
    assert np.allclose(x_c[t_c >= t_back], SETPOINT)
    tr = pair.plant_trace()
    err = np.linalg.norm(tr["pos_true_ned_m"] - SETPOINT, axis=1)
    print(f"events {st['events']}; final error {err[-1]:.3f} m; lam_hat end {lam[-1]}")
    assert err[-1] < 0.3  # noise-free sensors: the pair is on the setpoint at the end
    assert np.all(np.abs(lam[-1] - 1.0) < 0.1)  # healthy rotors: lam_hat back at 1
    assert tr["pos_true_ned_m"][:, 2].max() < -2.0  # the fallback's descent was short
    # the record of the whole flight (launch's merge): both companions' rows join the plant's,
    # the span between them without controller rows
    parts = [tmp_path / "companion0_trace.npy", tmp_path / "companion1_trace.npy"]
    m = merge_files(tmp_path / "plant_trace.npy", parts)
    has_p, has_c = row_sources(m)
    t0 = load_trace(parts[0], keys=("t_s",))["t_s"]
    assert m["t_s"][-1] == max(tr["t_s"][-1], t_c[-1]) and has_p.sum() == len(tr["t_s"])
    assert has_c.sum() == len(t0) + len(t_c)
    i = np.searchsorted(m["t_s"], t_c[-1])
    np.testing.assert_array_equal(m["lam_hat"][i], lam[-1])  # the new companion's own row
    gap = missing_spans(m["t_s"], has_c)[-1]
    assert gap[0] > t0[-1] and gap[1] < t_c[0], (gap, t0[-1], t_c[0])
    print(
        f"merged record: companion 0 to {t0[-1]:.2f} s, none {gap[0]:.2f}-{gap[1]:.2f} s, "
        f"companion 1 from {t_c[0]:.2f} s"
    )


@pytest.mark.slow
def test_lockstep_wait_is_reported_and_a_restarted_companion_gets_the_target(tmp_path):
    """Stand-in plant and controller (fast); the companion is restarted 3 s after its death."""
    scen = _write(
        tmp_path / "standin.toml",
        "duration_s = 100000.0\ninitial_position_ned_m = [0.0, 0.0, -2.0]\n"
        "[[commands]]\nt_s = 0.0\nposition_ned_m = [1.0, 0.0, -2.0]\n",
    )
    pair = Pair(tmp_path, scen, mode="--lockstep", factory="mavlink_standins")
    try:
        pair.start("--link-timeout", "30")
        assert pair.listen(lambda: pair.text_time("plant: start") is not None, 60)
        time.sleep(0.3)
        os.kill(pair.companions[0].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        pair.companions[0].wait()
        pair.listen(lambda: time.monotonic() > t_kill + 3.0, 10)
        pair.start_companion()
        assert pair.listen(lambda: pair.text_time("companion answered") is not None, 60)
        pair.listen(lambda: time.monotonic() > pair.text_time("companion answered") + 1.0, 5)
        pair.plant.send_signal(signal.SIGINT)  # flying again on the new companion: stop
        rc = pair.plant.wait(30)
    finally:
        pair.stop()
    assert rc == 130  # 128 + SIGINT: a clean stop
    waiting = [x for t, s, x in pair.texts if "no answer for" in x]
    assert waiting and waiting[0].startswith("plant: no answer for 2 s, link timeout in 28 s")
    assert pair.text_time("companion heard again", after=t_kill) is not None
    st = pair.stats()
    assert st["exit_reason"] == "interrupted" and st["failsafe"]["rejoins"] == 1
    st["events"] = _link_events(st)
    kinds = [e["kind"] for e in st["events"]]
    assert kinds == ["lockstep_wait", "companion_rejoined", "lockstep_resumed"], kinds
    assert st["sim_time_s"] > st["events"][0]["t_s"] + 1.0  # it flew on after the restart
    z = load_trace(tmp_path / "companion1_trace.npy")
    assert np.allclose(z["pos_cmd_ned_m"][0], [1.0, 0.0, -2.0])  # before its first step


def _launch(tmp_path, *extra, factory="mavlink_standins"):
    return helpers.launch_bg(tmp_path, None, "--factory", factory, *extra)


def _wait_for_flight(proc, tmp_path, size=50_000, timeout_s=60):
    tlog = tmp_path / "telemetry.tlog"
    t_end = time.time() + timeout_s
    while time.time() < t_end and (not tlog.exists() or tlog.stat().st_size < size):
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)


@pytest.mark.realtime
@pytest.mark.slow
def test_sigterm_to_launch_leaves_complete_files_and_no_orphans(tmp_path):
    proc = _launch(tmp_path, "--realtime", "--duration", "600")
    _wait_for_flight(proc, tmp_path)
    kids = _children(proc.pid)
    assert len(kids) == 2 and all(_alive(k) for k in kids)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert not any(_alive(k) for k in kids)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["transport"]["interrupted"] is True and s["transport"]["signal"] == "SIGTERM"
    assert s["link"]["plant"]["exit_reason"] == "interrupted"
    assert {p["died"] for p in s["processes"].values()} == {False}
    with np.load(tmp_path / "trace.npz") as z:
        assert len(z["t_s"]) == s["n_rows"] > 100
    assert "stopped by SIGTERM" in err and "(exit code 143)" in err


@pytest.mark.realtime
@pytest.mark.slow
def test_launch_killed_leaves_no_orphans_and_the_children_write_their_files(tmp_path):
    proc = _launch(tmp_path, "--realtime", "--duration", "600")
    _wait_for_flight(proc, tmp_path)
    kids = _children(proc.pid)
    assert len(kids) == 2
    proc.kill()  # SIGKILL: launch cannot stop them; PR_SET_PDEATHSIG does
    proc.wait()
    t_end = time.time() + 30
    while time.time() < t_end and any(_alive(k) for k in kids):
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)
    st = json.loads((tmp_path / "plant_stats.json").read_text())
    assert st["exit_reason"] == "interrupted"  # a clean stop: stats, trace and tlog closed
    assert json.loads((tmp_path / "companion_stats.json").read_text())["steps"] > 100


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["--lockstep", "--realtime"])
def test_launch_names_a_dead_companion_and_exits_1(tmp_path, mode):
    proc = _launch(tmp_path, mode, "--duration", "600" if mode == "--realtime" else "100000")
    _wait_for_flight(proc, tmp_path)
    comp = next(
        k for k in _children(proc.pid) if "companion" in Path(f"/proc/{k}/cmdline").read_text()
    )
    os.kill(comp, signal.SIGKILL)
    if mode == "--realtime":  # the plant flies on (stand-in plant: report, hold): stop it
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "launch: companion died (killed by SIGKILL)" in err, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["processes"]["companion"] == {
        "returncode": -9,
        "ended": "killed by SIGKILL",
        "died": True,
    }
    if mode == "--lockstep":
        assert proc.returncode == 1  # the run ended at once, the plant stopped cleanly
        assert s["link"]["plant"]["exit_reason"] == "interrupted"
    else:
        assert proc.returncode == 130
        assert [e["kind"] for e in s["failsafes"]] == ["failsafe_link_loss"]


# ---------------------------------------------------------------- bad input

BAD_FILES = {
    "not_utf8.toml": b'name = "x"\nduration_s = 1.0\n\xff\xfe\n',
    "not_toml.toml": b"duration_s = = 1\n",
    "controller.toml": b"duration_s = 1.0\n[controller]\nfoo = 1\n",
    "duration.toml": b"duration_s = 1e300\n",
    "target.toml": b"duration_s = 5.0\n[[commands]]\nt_s = 0.0\nposition_ned_m = [1e6, 0, -5.0]\n",
    "failsafe.toml": b"duration_s = 5.0\n[failsafe]\nland_speed_m_s = 0.0\n",
    "underground.toml": b"duration_s = 5.0\ninitial_position_ned_m = [0.0, 0.0, 5.0]\n",
}
EXPECT = {
    "not_utf8.toml": "not UTF-8 text",
    "not_toml.toml": "not valid TOML",
    "controller.toml": "controller.foo = 1: unknown key",
    "duration.toml": "duration_s = 1e+300: must be <= 1000000 s",
    "target.toml": "commands[0].position_ned_m[0] = 1000000.0: must be within -10000..10000 m",
    "failsafe.toml": "failsafe.land_speed_m_s = 0.0: must be within 0.1..3 m/s",
    "underground.toml": "initial_position_ned_m[2] = 5.0: must be <= 0",
}


def _run(args, timeout_s=120):
    r = subprocess.run(
        [PY, "-m", "hexftc.cli", *args], env=env(), capture_output=True, text=True,
        timeout=timeout_s,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    return r.returncode, lines, r.stderr


def _one_line_2(rc, lines, err, want: str, prog: str):
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"hexftc {prog}: ") and want in lines[0], lines[0]


# every file through launch; through the other shells the ones that reach different code (the
# loader, the plant builder, the controller's schema: the plant never reads [controller])
CASES = [("launch", n) for n in sorted(BAD_FILES)] + [
    (prog, n)
    for prog in ("sim", "plant", "companion")
    for n in ("not_utf8.toml", "underground.toml", "controller.toml")
    if (prog, n) != ("plant", "controller.toml")
]


@pytest.mark.parametrize("prog, name", CASES)
def test_bad_scenario_one_line_exit_2_in_every_entry_point(tmp_path, prog, name):
    path = tmp_path / name
    path.write_bytes(BAD_FILES[name])
    args = [prog, str(path), "--port-base", str(transport.free_port_base())]
    if prog in ("sim", "launch"):
        args = [prog, str(path), "--out", str(tmp_path / "out")]
    rc, lines, err = _run(args)
    _one_line_2(rc, lines, err, EXPECT[name], prog)
    assert not (tmp_path / "out" / "summary.json").exists()


@pytest.mark.parametrize("prog", ["launch", "plant", "companion"])
def test_busy_port_is_named_exit_2(tmp_path, prog):
    base = transport.free_port_base()
    port = {"launch": base + 1, "plant": base, "companion": base + 1}[prog]
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", port))
    try:
        args = [prog, "--port-base", str(base), "--factory", "mavlink_standins"]
        if prog == "launch":
            args += ["--out", str(tmp_path / "out")]
        rc, lines, err = _run(args)
    finally:
        holder.close()
    _one_line_2(rc, lines, err, f"port {port} is in use", prog)


@pytest.mark.parametrize(
    "args, want",
    [
        (["launch", "--out", "OUT", "--gcs", "udp:nowhere:14550"], "want udp:A.B.C.D:PORT"),
        (["launch", "--out", "FILE"], "--out"),
        (["plant", "--trace", "NODIR/t.npz"], "cannot write"),
        (["companion", "--stats", "NODIR/s.json"], "cannot write"),
        (["figures", "NODIR"], "no trace.npz"),
        (["figures", "CORRUPT"], "not a readable trace"),
    ],
)
def test_bad_arguments_one_line_exit_2(tmp_path, args, want):
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "CORRUPT").mkdir()
    (tmp_path / "CORRUPT" / "trace.npz").write_bytes(b"PK\x03\x04 not a zip")
    (tmp_path / "CORRUPT" / "summary.json").write_text("{}")
    sub = {"OUT": tmp_path / "out", "FILE": tmp_path / "FILE", "NODIR": tmp_path / "nodir"}
    sub["CORRUPT"] = tmp_path / "CORRUPT"
    args = [str(sub[a]) if a in sub else a for a in args]
    args = [a.replace("NODIR", str(tmp_path / "nodir")) for a in args]
    if args[0] != "figures":
        args += ["--port-base", str(transport.free_port_base()), "--factory", "mavlink_standins"]
    rc, lines, err = _run(args)
    _one_line_2(rc, lines, err, want, args[0])
