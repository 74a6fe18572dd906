"""Closed loop in process: the paper's flight test and a total failure of each rotor.

Bounds from issue 3: the paper flew ~2 m height loss and ~2 m drift; in simulation we must do
better (1 m, 1.5 m), position commands tracked within 0.5 m plus the GPS error, lam_hat_3
settles within 10 s of each change.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hexftc import sim
from hexftc.scenario import FaultEvent, load_scenario

SCEN = Path(__file__).resolve().parent.parent / "sitl" / "scenarios"


@pytest.fixture(scope="module")
def paper_scenario():
    return load_scenario(SCEN / "paper.toml")


@pytest.fixture(scope="module")
def paper_run(paper_scenario):
    return sim.run(paper_scenario, allocator="paper", nss=True, progress=False)


@pytest.fixture(scope="module")
def pinv_run(paper_scenario):
    return sim.run(paper_scenario, allocator="pinv", nss=True, progress=False, duration_s=90.0)


def _events(summary, effectiveness):
    return [e for e in summary["events"] if e["effectiveness"] == effectiveness]


@pytest.mark.slow
def test_paper_scenario_paper_allocator_meets_the_bounds(paper_run):
    tr, s = paper_run
    assert not s["crashed"]
    (deg,) = _events(s, 0.3)
    (fail,) = _events(s, 0.0)
    assert deg["max_altitude_loss_m"] <= 1.0
    assert fail["max_altitude_loss_m"] <= 1.0
    assert fail["max_horizontal_drift_m"] <= 1.5
    for e in s["events"]:
        assert e["lambda_hat_settle_time_s"] is not None, e
        assert e["lambda_hat_settle_time_s"] <= 10.0, e
    # Every position command tracked: true position within 0.5 m of x_c plus the GPS error the
    # sensor model had at that time (which no GPS-based controller can see).
    for c in s["commands"]:
        assert c["final_error_m"] is not None
        assert c["final_error_m"] <= 0.5 + c["gps_error_m"], c
    # Yaw is sacrificed during the total failure: a steady spin, reported.
    assert fail["mean_yaw_rate_deg_s"] > 30.0
    assert np.all(np.isfinite(tr["u_bar_cmd"]))
    assert np.all((tr["u_bar_cmd"] >= 0.0) & (tr["u_bar_cmd"] <= 1.0))


@pytest.mark.slow
def test_paper_allocator_accepts_a_step_in_most_calls(paper_run):
    _, s = paper_run
    st = s["allocator_stats"]
    assert st["calls"] > 40000
    assert st["calls_with_an_accepted_step"] / st["calls"] >= 0.95


@pytest.mark.slow
def test_controller_runs_on_measurements_only(paper_run):
    # The navigation estimate differs from the truth (GPS noise is on), yet tracks it.
    tr, _ = paper_run
    d = np.linalg.norm(tr["pos_est_ned_m"] - tr["pos_true_ned_m"], axis=1)
    assert np.median(d) > 0.01
    assert np.percentile(d, 99) < 2.0


@pytest.mark.slow
def test_optimal_allocation_keeps_thrust_roll_pitch_where_pinv_cannot(paper_run, pinv_run):
    # During the total failure the demands lie outside the AVCS; the weighted optimum gives up
    # yaw first, pinv loses all four (the paper's Fig. 10). Compare achieved vs desired under
    # the estimate over the first seconds after the failure.
    results = {}
    for name, (tr, _) in (("paper", paper_run), ("pinv", pinv_run)):
        t = tr["t_s"]
        m = (t > 71.0) & (t < 75.0)
        err = np.abs(tr["nu_d"][m, :3] - tr["nu_alloc"][m, :3])
        results[name] = np.mean(err, axis=0)
    assert np.all(results["paper"] < results["pinv"]), results


@pytest.mark.slow
@pytest.mark.parametrize("rotor", [1, 2, 3, 4, 5, 6])
def test_total_failure_of_each_rotor_in_hover(rotor):
    base = load_scenario(SCEN / "hover.toml")
    sc = dataclasses.replace(
        base, name=f"fail{rotor}", duration_s=20.0, faults=[FaultEvent(5.0, rotor, 0.0)]
    )
    tr, s = sim.run(sc, progress=False, shadow_estimator=False)
    assert not s["crashed"]
    (ev,) = s["events"]
    t = tr["t_s"]
    late = t > t[-1] - 3.0
    err = np.linalg.norm(tr["pos_true_ned_m"][late] - tr["pos_ref_ned_m"][late], axis=1)
    assert np.max(err) < 1.0, (rotor, ev)
    assert tr["lam_hat"][-1, rotor - 1] < 0.2
