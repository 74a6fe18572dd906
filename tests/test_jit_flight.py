"""Whole in-process flights with every kernel compiled against every kernel in CPython.

The component tests (test_jit_*.py) compare one kernel at a time; here the closed loop
(plant, sensors, navigation filter, IMU vote, estimator, allocator, attitude and position
loops) flies the same scenario twice, built once with `jit.ENABLED` False and once True, and
every column of the trace must be the same bit for bit: one differing last bit anywhere would
grow into a different trajectory. A hexacopter (the paper's flight through its first fault) and
an octorotor X (rotor count 8: other buffer sizes) with a rotor failure and a position step.
Skipped when numba is not installed or HEXFTC_JIT=0.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from hexftc import sim
from hexftc.model import jit
from hexftc.scenario import load_scenario, parse_scenario

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")

ROOT = Path(__file__).resolve().parent.parent
TIMINGS = {"controller_step_us", "learn_step_us", "command_step_us"}  # the machine, not the flight


def _octo_with_a_failure():
    data = tomllib.loads((ROOT / "sitl/scenarios/octo_hover.toml").read_text())
    data["commands"].append({"t_s": 4.0, "position_ned_m": [1.5, -1.0, -11.0]})
    data["faults"] = [{"t_s": 2.0, "rotor": 3, "effectiveness": 0.0}]
    return parse_scenario(data, name="octo_failure")


def _fly(monkeypatch, scenario, duration_s, compiled):
    monkeypatch.setattr(jit, "ENABLED", compiled)
    tr, summary = sim.run(scenario, duration_s=duration_s, progress=False, warm=False)
    return tr, summary


@pytest.mark.parametrize(
    "make, duration_s",
    [(lambda: load_scenario(ROOT / "sitl/scenarios/paper.toml"), 9.0), (_octo_with_a_failure, 8.0)],
    ids=["paper_hexa", "octo_x_failure"],
)
@pytest.mark.slow
def test_whole_flight_compiled_equals_pure(monkeypatch, make, duration_s):
    scenario = make()
    pure, s_pure = _fly(monkeypatch, scenario, duration_s, compiled=False)
    comp, s_comp = _fly(monkeypatch, scenario, duration_s, compiled=True)
    assert sorted(pure) == sorted(comp)
    assert len(pure["t_s"]) >= int(duration_s / 0.003)
    differ = []
    for k in sorted(set(pure) - TIMINGS):
        a, b = np.asarray(pure[k]), np.asarray(comp[k])
        same = a.shape == b.shape and a.dtype == b.dtype
        if same and a.dtype.kind == "f":
            same = np.array_equal(a.view(np.uint8), b.view(np.uint8))  # NaN, -0.0 too
        elif same:
            same = np.array_equal(a, b)
        if not same:
            differ.append(k)
    assert not differ, differ
    assert not s_comp["crashed"] and s_pure["events"] == s_comp["events"]
    # the flight did something the kernels had to get right: the failed rotor was learnt
    lam = [k for k in comp if k.startswith("lam_hat")]
    assert lam and min(float(np.min(comp[k])) for k in lam) < 0.6
