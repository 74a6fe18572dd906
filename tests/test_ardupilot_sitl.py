"""ArduCopter SITL (the real binary) flying our plant: `hexftc ardupilot` end to end.

The binary: $HEXFTC_ARDUCOPTER, else ../shared/ardupilot/arducopter beside the repository (CI),
else /work/shared/ardupilot/arducopter; without one these tests skip. Each run starts
arducopter (boot, EKF, take-off: ~50 s of simulated time, 10-40 s of wall time on a loaded
2-core box), so they are few and short: a hover, a rotor failure, and stopping the driver.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CANDIDATES = (
    os.environ.get("HEXFTC_ARDUCOPTER"),
    str(ROOT.parent / "shared" / "ardupilot" / "arducopter"),
    "/work/shared/ardupilot/arducopter",
)
BIN = next((c for c in CANDIDATES if c and os.path.isfile(c) and os.access(c, os.X_OK)), None)
pytestmark = [
    pytest.mark.pair,
    pytest.mark.slow,
    pytest.mark.skipif(
        BIN is None,
        reason="no ArduCopter SITL binary: set HEXFTC_ARDUCOPTER or put it at "
        "../shared/ardupilot/arducopter (README: building ArduCopter SITL)",
    ),
]


def _free(port: int, host: str = "127.0.0.1") -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instance() -> int:
    """An ArduPilot instance N whose ports (physics 9002 + 10 N, ground station 14570 + 10 N,
    ArduPilot's RC input 5501 + 10 N on every interface) are free now."""
    for _ in range(100):
        n = random.randrange(20, 100)
        if _free(9002 + 10 * n) and _free(14570 + 10 * n) and _free(5501 + 10 * n, "0.0.0.0"):
            return n
    raise RuntimeError("no free ArduPilot instance")


def arducopters(instance: int) -> list[int]:
    """pids of arducopter processes of this instance (`-I N` on their command line)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if argv and argv[0].endswith(b"arducopter") and b"-I" in argv:
            if argv[argv.index(b"-I") + 1] == str(instance).encode():
                out.append(int(d.name))
    return out


def scenario(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


HOVER = """
name = "ap_hover"
duration_s = 6.0
initial_position_ned_m = [0.0, 0.0, -5.0]
[[commands]]
t_s = 0.0
position_ned_m = [0.0, 0.0, -5.0]
"""
FAULT = """
name = "ap_rotor1"
duration_s = 7.0
initial_position_ned_m = [0.0, 0.0, -10.0]
[[commands]]
t_s = 0.0
position_ned_m = [0.0, 0.0, -10.0]
[[faults]]
t_s = 2.0
rotor = 1
effectiveness = 0.0
"""


def drive(scen: Path, out: Path, instance: int, *extra: str, timeout_s: float = 400.0):
    cmd = [sys.executable, "-m", "hexftc.cli", "ardupilot", str(scen), "--out", str(out)]
    cmd += ["--arducopter", BIN, "--instance", str(instance), *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    return r


def test_arducopter_hovers_on_our_plant_and_leaves_nothing_behind(tmp_path):
    n = free_instance()
    out = tmp_path / "run"
    r = drive(scenario(tmp_path, HOVER), out, n)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert not s["crashed"]
    assert s["max_position_error_m"] < 0.5  # GPS-noise-free SITL GPS: within 0.5 m of x_d
    assert s["position_rmse_m"] < 0.2
    kinds = {e["kind"] for e in s["event_log"]}
    assert {"version", "ekf_ready", "armed", "scenario_start", "position_target"} <= kinds
    assert any(e["kind"] == "mode" and e["detail"] == "GUIDED" for e in s["event_log"])
    ap = s["arducopter"]
    assert ap["frame"]["FRAME_CLASS"] == 2 and ap["frame"]["rotor_of_motor"] == [1, 4, 5, 2, 6, 3]
    assert ap["parameters"]["MOT_THST_EXPO"] == pytest.approx(0.7495)
    assert ap["physics"]["frame_rate_hz"] == 1200 and ap["physics"]["foreign"] == 0
    with np.load(out / "trace.npz") as z:
        keys = set(z.files)
        t = z["t_s"]
    from hexftc.analysis.metrics import metric_keys

    assert {k for k, _ in metric_keys(6)} - {"gps_error_ned_m"} <= keys
    assert t[0] == 0.0 and t[-1] == pytest.approx(6.0, abs=0.01)
    assert (out / "figures" / "fig07_position.png").is_file()
    assert (out / "arducopter.log").is_file()
    assert arducopters(n) == []
    assert _free(9002 + 10 * n) and _free(14570 + 10 * n) and _free(5501 + 10 * n, "0.0.0.0")


def test_a_rotor_failure_arducopter_is_not_told_of(tmp_path):
    """Flown in a network namespace of its own where the machine allows one (--netns)."""
    from hexftc.ardupilot.binary import netns_problem

    n = free_instance()
    out = tmp_path / "run"
    netns = ["--netns"] if netns_problem() is None else []
    r = drive(scenario(tmp_path, FAULT), out, n, "--no-figures", *netns)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    (ev,) = s["events"]
    assert (ev["t_s"], ev["rotor"], ev["effectiveness"]) == (2.0, 1, 0.0)
    with np.load(out / "trace.npz") as z:
        t, lam = z["t_s"], z["lambda_true"]
    assert np.all(lam[t < 2.0 - 1e-6, 0] == 1.0) and np.all(lam[t >= 2.0 + 0.004, 0] == 0.0)
    # ArduCopter finds out by itself: its thrust-loss check names the motor of rotor 1
    assert ev["thrust_loss_rotor"] == 1 and ev["thrust_loss_motor"] == 1
    assert 0.5 < ev["thrust_loss_after_s"] < 5.0
    assert ev["max_altitude_loss_m"] > 1.0  # a total failure it does not handle in time
    assert any(f["kind"] == "thrust_loss" for f in s["failsafes"])
    assert arducopters(n) == []


@pytest.mark.parametrize("sig, rc", [(signal.SIGTERM, 143), (signal.SIGKILL, -9)])
def test_stopping_the_driver_stops_arducopter(tmp_path, sig, rc):
    n = free_instance()
    cmd = [sys.executable, "-m", "hexftc.cli", "ardupilot", str(scenario(tmp_path, HOVER))]
    cmd += ["--out", str(tmp_path / "run"), "--arducopter", BIN, "--instance", str(n)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 120
        while not arducopters(n) and time.monotonic() < end and p.poll() is None:
            time.sleep(0.2)
        assert arducopters(n), "arducopter did not start"
        time.sleep(3.0)  # flying its boot in lockstep with our physics
        p.send_signal(sig)
        assert p.wait(60) == rc
        end = time.monotonic() + 5.0  # PDEATHSIG: at once; SIGTERM: stopped before the exit
        while arducopters(n) and time.monotonic() < end:
            time.sleep(0.1)
        assert arducopters(n) == []
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for pid in arducopters(n):  # only ours: this instance's
            os.kill(pid, signal.SIGKILL)
