"""The controller's fast path (`hexftc.control.fastpath`: the usual period in one kernel call)
against the component calls it replaces, in closed loop.

Each flight is flown twice in process, once as it is and once with `Controller._fast_ok`
refusing every period (so every period takes the component-by-component path, the code
before the fast path), and every column of the trace, the events and the allocator's counters
must be the same bit for bit; the fast path must also have flown most periods (an oracle that
never ran would pass). Flights that reach its stops and branches: the paper's hexacopter
through its first fault, an octorotor X with a failed rotor, an IMU 0 fault (the vote raises
flags: the period goes on in Python), a GPS glitch (fixes rejected, a reset offset slewed out),
the fixes of every outcome (fused and rejected inside the kernel; a glitch's start and end, a
re-initialisation, a reset after an IMU switch handed back to Python), a GPS outage's end,
a barometer glitch and loss (readings rejected inside the fast path, events from its bits),
the nominal estimator with the shadow estimator, the vote off, and the MAVLink node's split
period (`command`, then `learn`). Runs on the compiled path and on the pure one.
"""

from __future__ import annotations

import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hexftc import sim
from hexftc.control import fastpath
from hexftc.control.controller import Controller
from hexftc.control.navigation import GPS_FUSED, GPS_REINITIALISED, GPS_REJECTED
from hexftc.model import jit
from hexftc.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sitl/scenarios"
TIMINGS = {"controller_step_us", "learn_step_us", "command_step_us"}  # the machine, not the flight


def _toml(name: str) -> dict:
    return tomllib.loads((SCEN / f"{name}.toml").read_text())


def _octo_failure():
    data = _toml("octo_hover")
    data["commands"].append({"t_s": 4.0, "position_ned_m": [1.5, -1.0, -11.0]})
    data["faults"] = [{"t_s": 2.0, "rotor": 3, "effectiveness": 0.0}]
    return parse_scenario(data, name="octo_failure"), 8.0


def _imu0_fault():
    data = _toml("hover")
    data["sensor_faults"] = [
        {"t_s": 3.003, "duration_s": 3.0, "sensor": "imu", "kind": "glitch",
         "gyro_offset_frd_rad_s": [0.5, 0.0, 0.5]}
    ]  # fmt: skip
    return parse_scenario(data, name="imu0_fault"), 9.0


def _baro_faults():
    data = _toml("hover")
    data["sensor_faults"] = [  # rejected readings (a glitch), then none (lost), then back
        {"t_s": 3.0, "duration_s": 2.0, "sensor": "baro", "kind": "glitch", "offset_m": 8.0},
        {"t_s": 6.0, "duration_s": 1.5, "sensor": "baro", "kind": "off"},
    ]
    return parse_scenario(data, name="baro_faults"), 10.0


def _imu0_accel_fault():
    data = _toml("hover")  # IMU 1 flown from ~0.5 s after: the estimate re-initialised
    data["sensor_faults"] = [
        {"t_s": 3.0, "duration_s": 4.0, "sensor": "imu", "kind": "glitch",
         "accel_offset_frd_m_s2": [0.0, 2.0, 0.0]}
    ]  # fmt: skip
    return parse_scenario(data, name="imu0_accel_fault"), 10.0


def _gps_glitches(**navigation):
    def make():
        data = _toml("hover")  # shorter than the GPS timeout: fixes rejected, then fused again
        data["sensor_faults"] = [
            {"t_s": 3.0, "duration_s": 0.35, "sensor": "gps", "kind": "glitch",
             "offset_ned_m": [10.0, 0.0, 0.0]},
            {"t_s": 5.0, "duration_s": 1.2, "sensor": "gps", "kind": "glitch",
             "offset_ned_m": [0.0, -8.0, 0.0]},
        ]  # fmt: skip
        data.setdefault("controller", {})["navigation"] = navigation
        return parse_scenario(data, name="gps_glitches"), 8.0

    return make


def _paper(**controller):
    def make():
        data = _toml("paper")
        data.setdefault("controller", {}).update(controller)
        return parse_scenario(data, name="paper"), 9.0

    return make


FLIGHTS = {
    "paper_hexa": _paper(),
    "octo_x_failure": _octo_failure,
    "imu0_gyro_fault": _imu0_fault,
    "gps_glitch": lambda: (load_scenario(SCEN / "gps_glitch.toml"), 25.0),
    "gps_short_glitches": _gps_glitches(),
    "gps_reinit": _gps_glitches(
        gps_timeout_s=2.0, max_consecutive_rejections=3, reinit_after_s=0.25
    ),  # fmt: skip
    "gps_off": lambda: (load_scenario(SCEN / "gps_off.toml"), 30.0),
    "imu0_accel_fault": _imu0_accel_fault,
    "baro_glitch_and_loss": _baro_faults,
    "nominal_with_shadow": _paper(estimator_mode="nominal"),
    "vote_off": _paper(imu_vote={"enabled": False}),
}


def _fly(monkeypatch, scenario, duration_s, fast: bool, split: bool = False, shadow=False):
    calls = {"fast": 0, "steps": 0, "vote_stop": 0, "gps": Counter()}
    orig_fast, orig_ok = Controller._fast_command, Controller._fast_ok
    orig_after = Controller._after_nav
    handed = []

    def counted(self, *a):
        handed.clear()
        u = orig_fast(self, *a)
        calls["fast"] += type(u) is list
        calls["vote_stop"] += type(u) is int  # the vote's flags: Python goes on
        if a[7] is not None and type(u) is list:  # a fix the kernel took: (outcome, handed)
            calls["gps"][(self.nav.gps_outcome, bool(handed))] += 1
        return u

    def after_nav(self, *a):
        handed.append(1)
        return orig_after(self, *a)

    def ok(self, imu):
        calls["steps"] += 1
        return fast and orig_ok(self, imu)

    with monkeypatch.context() as m:
        m.setattr(Controller, "_fast_command", counted)
        m.setattr(Controller, "_fast_ok", ok)
        m.setattr(Controller, "_after_nav", after_nav)
        if split:  # as the MAVLink node: the command sent, then the estimator

            def step(self, imu, att, gps=None, imu1=None):
                u = self.command(imu, att, gps, imu1)
                self.learn()
                return np.array(u)

            m.setattr(Controller, "step", step)
        tr, summary = sim.run(scenario, duration_s=duration_s, progress=False, warm=False,
                              shadow_estimator=shadow)  # fmt: skip
    return tr, summary, calls


def _differing(a: dict, b: dict) -> list:
    out = sorted(set(a) ^ set(b))
    for k in sorted((set(a) & set(b)) - TIMINGS):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        same = x.shape == y.shape and x.dtype == y.dtype
        if same and x.dtype.kind == "f":
            same = np.array_equal(x.view(np.uint8), y.view(np.uint8))
        elif same:
            same = np.array_equal(x, y)
        if not same:
            out.append(k)
    return out


def _compare(monkeypatch, name, split=False):
    scenario, duration_s = FLIGHTS[name]()
    shadow = name == "nominal_with_shadow"
    ref, s_ref, c_ref = _fly(monkeypatch, scenario, duration_s, False, split, shadow)
    new, s_new, c_new = _fly(monkeypatch, scenario, duration_s, True, split, shadow)
    assert c_ref["fast"] == 0
    # most periods took the fast path (the vote decides in Python from an IMU fault on, the
    # controller without GPS)
    share = {"imu0_gyro_fault": 0.25, "imu0_accel_fault": 0.25, "gps_off": 0.3,
             "gps_glitch": 0.35, "gps_reinit": 0.35}.get(name, 0.6)  # fmt: skip
    assert c_new["fast"] >= share * c_new["steps"], c_new
    assert not _differing(ref, new), _differing(ref, new)
    assert s_ref["events"] == s_new["events"]
    assert s_ref["allocator_stats"] == s_new["allocator_stats"]
    return s_new, c_new


@pytest.mark.parametrize("name", list(FLIGHTS))
@pytest.mark.slow
def test_the_fast_path_flies_the_component_calls_flight(monkeypatch, name):
    s, calls = _compare(monkeypatch, name)
    kinds = {e.get("kind") for e in [*s["events"], *s.get("failsafes", [])]}
    if name == "imu0_gyro_fault":
        assert any(str(k).startswith("imu") for k in kinds), kinds
        assert calls["vote_stop"] >= 1  # (the fault's first flags on a fast period)
    if name == "gps_glitch":
        assert "gps_glitch" in kinds, kinds
    # the fixes the kernel took: (GPS_* outcome, handed back to Python)
    gps = calls["gps"]
    assert gps[(GPS_FUSED, False)] > 0.5 * sum(gps.values()), gps
    if name in ("gps_glitch", "gps_short_glitches", "gps_reinit"):
        assert gps[(GPS_REJECTED, True)] >= 1 and gps[(GPS_REJECTED, False)] >= 1, gps
    if name == "gps_short_glitches":  # fused again within the timeout: the glitch's end
        assert gps[(GPS_FUSED, True)] >= 1 and "gps_glitch_end" in kinds, (gps, kinds)
    if name == "gps_reinit":
        assert gps[(GPS_REINITIALISED, True)] >= 1, gps
    if name == "gps_off":
        assert "gps_regained" in kinds, kinds
    if name == "imu0_accel_fault":  # (the reset's fix in Python: the vote is busy then)
        assert "imu_nav_reset" in kinds, kinds
    if name == "baro_glitch_and_loss":
        assert {"baro_glitch", "baro_glitch_end", "baro_lost", "baro_regained"} <= kinds, kinds


@pytest.mark.slow
def test_the_split_period_of_the_mavlink_node_too(monkeypatch):
    _compare(monkeypatch, "paper_hexa", split=True)


@pytest.mark.slow
def test_the_pure_fast_path_flies_the_same(monkeypatch):
    monkeypatch.setattr(jit, "ENABLED", False)
    ctrl = Controller()
    assert ctrl._fast is fastpath.FAST_PURE and type(ctrl._fast_out) is list
    _compare(monkeypatch, "imu0_gyro_fault")


@pytest.mark.pair
@pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")
def test_the_companion_warm_up_loads_the_fast_kernel(tmp_path):
    # In a fresh process: the companion's warm-up loads the fast path's kernel (and the
    # kernels it calls) with the types of the real calls: flying adds no signature.
    code = """
import json
from hexftc import sim
from hexftc.companion.warmup import warm_up_controller
from hexftc.control import attitude, estimation, fastpath, imu_vote, navigation, position
from hexftc.control.allocation import wls
from hexftc.scenario import load_scenario
scn = load_scenario("sitl/scenarios/paper.toml")
warm_up_controller(scn)
ks = (fastpath.FAST_COMPILED, navigation._PREDICT_COMPILED, position._STEP_COMPILED,
      attitude._STEP_COMPILED, imu_vote._STEP_COMPILED, wls._ALLOCATE_COMPILED,
      estimation._STEP_KERNEL)
before = [sorted(map(str, k.signatures)) for k in ks]
sim.run(scn, duration_s=3.0, warm=False, shadow_estimator=False, progress=False)
print(json.dumps([before, [sorted(map(str, k.signatures)) for k in ks]]))
"""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, check=True).stdout  # fmt: skip
    before, after = json.loads(out.strip().splitlines()[-1])
    assert all(len(b) == 1 for b in before), before
    assert after == before


def _samples(duration_s: float):
    """The controller's inputs (imu, att, gps, imu1) of an in-process paper hover."""
    rows = []
    orig = Controller.step

    def recording(self, imu, att, gps=None, imu1=None):
        rows.append((imu, att, gps, imu1))
        return orig(self, imu, att, gps, imu1)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(Controller, "step", recording)
        sim.run(load_scenario(SCEN / "paper.toml"), duration_s=duration_s, progress=False,
                warm=False, shadow_estimator=False)  # fmt: skip
    return rows


def test_a_refused_prediction_raises_alike_on_both_paths():
    # A gap of 20 ms between samples with the prediction's limit at 10 ms: the navigation
    # filter refuses it. On the fast path the kernel stops there (BAIL_PREDICT) and Python
    # raises NavFilter.predict's error; the component path raises it from predict itself.
    import dataclasses

    rows = _samples(3.0)
    scn = load_scenario(SCEN / "paper.toml")
    over = {"shadow_estimator": False, "navigation": {"max_dt_s": 0.01}}
    from hexftc.control.controller import build_controller

    fast, slow = build_controller(scn, over), build_controller(scn, over)
    slow._fast = None
    i = max(k for k, r in enumerate(rows) if r[2] is None and r[0].baro is None)
    for r in rows[:i]:
        assert np.array_equal(fast.step(*r), slow.step(*r))
    imu, att, gps, imu1 = rows[i]
    assert fast._fast_ok(imu)  # a fast period
    late = 20_000
    imu = dataclasses.replace(imu, time_us=imu.time_us + late)
    att = dataclasses.replace(att, time_us=att.time_us + late)
    imu1 = dataclasses.replace(imu1, time_us=imu1.time_us + late)
    assert fast._fast_ok(imu)  # still: the refusal comes from inside the kernel
    errors = []
    for ctrl in (fast, slow):
        with pytest.raises(ValueError, match=r"dt_s = 0.023 outside \(0, 0.01\]") as e:
            ctrl.step(imu, att, None, imu1)
        errors.append(str(e.value))
    assert errors[0] == errors[1]
    assert fast.R_IB == slow.R_IB and fast.gyro == slow.gyro and fast._u == slow._u
