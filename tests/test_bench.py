"""tools/bench (the package; `python tools/bench.py` launches it): `--smoke` (`--quick`, smaller)
runs and writes the issue-6 JSON schema; its pieces measure what they claim (replay reproduces
the closed loop, the timers see the components, the quality ratios are the ones defined in
docs/benchmarks.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

from bench import allocation, controller, report, suite  # noqa: E402

from hexftc.control.allocation import Problem  # noqa: E402
from hexftc.control.controller import build_controller  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402
from hexftc.outputs import provenance  # noqa: E402


def _num(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x)


@pytest.fixture(scope="module")
def smoke_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    p = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "bench.py"), "--smoke", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "controller step" in p.stdout and "allocation" in p.stdout
    return json.loads(out.read_text())


@pytest.mark.slow
def test_smoke_json_schema(smoke_json):
    d = smoke_json
    for key in suite.SCHEMA_KEYS:
        assert key in d, key
    assert isinstance(d["machine"], str) and "cores" in d["machine"] and "numpy" in d["machine"]
    st = d["controller_step_us"]
    assert _num(st["median"]) and _num(st["p99"]) and 0 < st["median"] <= st["p99"]
    assert set(d["allocation"]) >= {"paper", "paper(i_max=10)", "newton", "wls", "pinv"}
    for name, a in d["allocation"].items():
        for k in ("cost_ratio_p99", "residual_ratio_p99", "step_us_median"):
            assert k in a and k in a["cold"], (name, k)
            assert a[k] is None or _num(a[k]), (name, k, a[k])
        assert _num(a["step_us_median"]) and a["step_us_median"] > 0
        assert 0.0 <= a["cost_boundary_fraction"] <= 1.0
    assert _num(d["sim_realtime_factor"]) and d["sim_realtime_factor"] > 0
    lk = d["lockstep_realtime_factor"]
    assert (lk is None and "reason" in d["lockstep"]) or (_num(lk) and lk > 0)
    rt = d["realtime"]
    for k in ("overrun_fraction", "jitter_p99_ms", "latency_p99_ms"):
        assert k in rt
    if rt["overrun_fraction"] is None:
        assert isinstance(rt.get("reason"), str)
    else:
        assert 0.0 <= rt["overrun_fraction"] <= 1.0 and rt["latency_p99_ms"] > 0
    assert len(d["load_start"]) == 3
    for sec in ("controller", "allocation", "sim", "lockstep", "realtime"):
        share = d["cpu_share"][sec]["process"]
        assert 0.0 < share <= os.cpu_count() + 0.05, (sec, share)  # BLAS may add threads
        busy = d["cpu_share"][sec].get("machine_busy", 0.5)
        assert 0.0 < busy <= 1.0, (sec, busy)  # fraction of all CPUs
    k = d["allocation_detail"]["compatibility"]
    assert k["cases_from"] == "warm" and k["cases"] == len(range(0, k["of_cases"], k["stride"]))
    assert set(k["by_kind"]) == {"nominal", "rotor_at_0", "rotor_at_0.3", "rotor_at_0.7"}
    for part in (k, *k["by_kind"].values()):  # a fraction of no cases is null
        for key, of in (("incompatible_fraction", "cases"),
                        ("implied_min_residual_fail_fraction", "unattainable")):  # fmt: skip
            assert (part[key] is None) == (part[of] == 0), (key, part)
            assert part[key] is None or 0.0 <= part[key] <= 1.0, key
        assert isinstance(part["can_meet_both"], bool)
    prov = d["provenance"]  # the run's provenance (hexftc.outputs.provenance), as sim's
    assert prov["code"]["version"] == "0.1.0" and prov["packages"]["numpy"] == np.__version__
    assert d["git_commit"] == provenance.commit_label(prov["code"])
    assert (
        prov["machine"]["cpu"] in d["machine"]
        and f"{prov['machine']['cores']} cores" in d["machine"]
    )
    md = report.markdown(d)
    assert "| controller step p99 (worst phase) | <= 60 us |" in md and d["machine"] in md
    assert "(a) with (b), any allocator" in md


@pytest.mark.slow
def test_smoke_json_consistent(smoke_json):
    """Known facts the numbers must reproduce: newton is the minimiser of eq. (17) that the
    reference is (ratio 1), wls reaches the lsq_linear optimum, pinv is never worse than pinv,
    the worst phase is the one reported, and the components fit inside the total."""
    a = smoke_json["allocation"]
    for mode in (a["newton"], a["newton"]["cold"]):
        assert 1.0 - 1e-9 <= mode["cost_ratio_p99"] < 1.01
        assert mode["cost_within_5pct_fraction"] == 1.0
    assert a["wls"]["residual_ratio_p99"] == pytest.approx(1.0, abs=1e-6)
    assert a["wls"]["residual_pass_fraction"] == 1.0
    assert a["pinv"]["worse_than_pinv_fraction"] == 0.0
    # wls lands on the box boundary under failures: J = inf there, so p99 is null, not a number
    assert a["wls"]["cost_boundary_fraction"] > 0.01 and a["wls"]["cost_ratio_p99"] is None
    ref = smoke_json["allocation_detail"]["cases"]["reference_check"]
    assert ref["max_relative_improvement_by_scipy"] < 1e-9
    # (a) and (b) cannot hold together (docs/benchmarks.md), and the per-case solver is exact:
    # dual bound and SLSQP agree with it, every answer meets the cost constraint
    k = smoke_json["allocation_detail"]["compatibility"]
    assert not k["can_meet_both"] and k["implied_min_residual_fail_fraction"] > 0.5
    sv = k["solver"]
    assert sv["max_relative_duality_gap"] < 1e-8 and sv["undecided_cases"] == 0
    assert sv["infeasible_outputs"] == 0 and sv["slsqp"]["cases"] >= 10
    assert sv["slsqp"]["max_relative_disagreement"] < 1e-7
    # the pinned replay (tools/bench/budget.py): one CPU, the command inside the period, the
    # quotas as the equivalent slowdown of the same numbers
    b = smoke_json["budget"]
    assert b["affinity"] == [b["cpu"]] and b["steps"] > 1000
    assert 0 < b["command_us"]["median"] <= b["period_us"]["median"]
    assert b["command_us"]["p99"] <= b["period_us"]["p99"] <= b["period_us"]["max"]
    for q, d in b["quotas"].items():
        assert d["period_p99_ms"] == pytest.approx(b["period_us"]["p99"] / float(q) / 1e3)
        assert d["margin_max_ms"] == pytest.approx(3.0 - b["period_us"]["max"] / float(q) / 1e3)
    assert set(b["quotas"]) == {"1", "0.25", "0.1"}
    c = smoke_json["controller"]
    phases = c["phases"]
    assert c["p99"] == max(p["total"]["p99"] for p in phases.values())
    assert c["median"] == max(p["total"]["median"] for p in phases.values())
    for p in phases.values():
        parts = sum(p[k]["median"] for k in controller.COMPONENTS)
        # The components are timed inside the instrumented replay's step (nested timers, the
        # component-by-component path, not the fast path that `total` times): what is left
        # ("other": the glue and the timers themselves, about as much as the parts) is never
        # negative, and a component not measured would move its time there. No ratio to
        # `total`: another replay, another path, and a busy machine scales both.
        assert all(p[k]["median"] > 0 for k in controller.COMPONENTS if k != "position")
        assert p["other"]["median"] >= 0 and parts > p["other"]["median"] / 3


def test_replay_reproduces_closed_loop_and_times_components():
    scn = controller.failure_scenario(0.6, 1.2)
    rec = controller.record(scn)
    n = len(rec["samples"])
    assert n == 400 and len(rec["u"]) == n
    total, comp = controller.replay(scn, rec, components=True)  # raises if the outputs diverge
    assert total.shape == (n,) and np.all(total > 0)
    for (
        name
    ) in controller.COMPONENTS:  # every component runs every step (position: once navigating)
        assert np.all(comp[name][200:] > 0), name
    assert np.all(comp["navigation"] > 0) and np.any(comp["position"] == 0)
    assert np.all(sum(comp.values()) < total)
    # the instrumentation lives in this process only: a fresh controller has the plain classes
    fresh = build_controller(scn, {"shadow_estimator": False})
    assert not type(fresh.allocator).__name__.startswith("Timed")
    # a corrupted recording is detected
    rec["u"] = rec["u"].copy()
    rec["u"][97] += 1e-3
    with pytest.raises(RuntimeError, match="diverged"):
        controller.replay(scn, rec, components=False)


def test_step_stats_per_step_median_removes_outliers():
    rng = np.random.default_rng(0)
    base = np.repeat(rng.uniform(50e3, 60e3, size=(1, 1000)), 5, axis=0)  # ns
    noisy = base.copy()
    noisy[rng.integers(0, 5, 1000), np.arange(1000)] += 5e6  # one preempted repeat per step
    s = controller.step_stats(noisy)
    assert s["p99"] < 60.0  # us: the per-step median ignores the single outlier
    assert s["raw_p99"] > 1000.0  # the pooled statistic does not
    assert s["median"] == pytest.approx(np.median(base) / 1e3)


def test_quality_definitions():
    """cost ratio: boundary outputs are +inf and make p99 null; residual ratio only over
    unattainable demands; worse-than-pinv against the per-case pinv residual."""
    n = 200
    m = {
        "J_ratio": np.r_[np.full(n - 10, 1.01), np.full(10, np.inf)],
        "r": np.r_[np.full(n - 2, 2.0), 1e-13, 1e-13],
        "unattainable": np.r_[np.ones(n - 2, bool), False, False],
        "res_pass": np.ones(n, bool),
    }
    r_opt = np.r_[np.full(n - 2, 1.0), 0.0, 0.0]
    r_pinv = np.r_[np.full(n - 1, 3.0), 1.0]
    ev = {"t_ns": np.full(n, 1e4), "accepted": 0}
    d = allocation.quality(m, r_opt, r_pinv, ev, "wls")
    assert d["cost_ratio_p99"] is None and d["cost_ratio_p99_finite"] == pytest.approx(1.01)
    assert d["cost_boundary_fraction"] == pytest.approx(10 / n)
    assert d["cost_within_5pct_fraction"] == pytest.approx((n - 10) / n)
    assert d["residual_ratio_p99"] == pytest.approx(2.0)
    assert d["worse_than_pinv_fraction"] == 0.0
    m["r"][0] = 4.0  # now worse than pinv's 3.0 there
    assert allocation.quality(m, r_opt, r_pinv, ev, "wls")["worse_than_pinv_fraction"] == 1 / n
    m["J_ratio"][-10:] = 1.0
    assert allocation.quality(m, r_opt, r_pinv, ev, "wls")["cost_ratio_p99"] == pytest.approx(1.01)


def test_compatibility_per_case_bounds():
    """r_both lies between the lsq_linear optimum and the eq. (17) minimiser's r'Wr, meets the cost
    constraint, sits on it where active, and SLSQP from the eq. (17) minimiser finds the same."""
    import alloc_quality as aq

    v = Vehicle()
    P = Problem(v)
    _, warm = aq.case_set(3, 1, 1, 6, v)
    cases = [(lam, nu) for lam, seq in warm[::3] for nu in seq[::2]]  # 7 configurations x 3
    ref = aq.reference_allocator(v)
    J_min, r_opt = aq.references(P, ref, cases)
    sol = aq.min_residual_meeting_cost(P, cases, J_min)
    r17 = []
    for lam, nu in cases:
        ref.reset()
        r17.append(P.weighted_residual(ref.allocate(nu, lam), nu, lam))
    rb, rl = sol["r_both"], sol["r_lower"]
    assert np.all(sol["feasible"]) and np.all(rl <= rb)
    assert np.all(rb >= r_opt * (1 - 1e-9) - 1e-15) and np.all(rb <= np.array(r17) * (1 + 1e-12))
    on = sol["t"] > 0
    J = np.array([P.cost(u, nu, lam) for u, (lam, nu) in zip(sol["u"], cases, strict=True)])
    assert np.allclose(J[on], 1.05 * J_min[on], rtol=1e-10)
    assert np.all((rb - rl)[on] <= 1e-8 * rb[on])
    i = np.flatnonzero(on)[:4]
    chk = aq.slsqp_check(P, [cases[j] for j in i], J_min[i], rb[i], rl[i], ref)
    assert chk["max_relative_disagreement"] < 1e-7


def test_can_meet_both_counting():
    """The counting argument: 1 % cost misses may go to the worst cases, no more."""
    import alloc_quality as aq

    n = 200
    r_opt = np.r_[np.ones(n - 20), np.zeros(20)]  # 180 unattainable, 20 attainable
    r_pinv = np.full(n, 10.0)
    r_both = r_opt.copy()
    r_both[:2] = 3.0  # two incompatible cases: the two misses allowed (1 % of 200) cover them
    d = aq.can_meet_both(r_both, r_opt, r_pinv)
    assert d["cost_misses_allowed"] == 2 and d["can_meet_both"]
    assert d["best_residual_ratio_p99"] == 1.0 and d["implied_min_residual_fail_fraction"] == 0
    r_both[:5] = 3.0  # five: three of 180 unattainable must fail (1.7 % > 1 %)
    d = aq.can_meet_both(r_both, r_opt, r_pinv)
    assert d["implied_min_residual_fail_fraction"] == pytest.approx(3 / 180)
    assert not d["can_meet_residual_ratio"] and not d["can_meet_both"]
    assert d["incompatible_fraction"] == pytest.approx(5 / n)
    r_both = r_opt.copy()
    r_both[-3:] = 20.0  # attainable, no ratio; but worse than pinv on 3 > 2 cases
    d = aq.can_meet_both(r_both, r_opt, r_pinv)
    assert d["can_meet_residual_ratio"] and not d["can_meet_not_worse_than_pinv"]
    assert not d["can_meet_both"] and d["implied_min_residual_fail_fraction"] == 0


@pytest.mark.pair
def test_launchers_run_the_same_command_line():
    """`python tools/bench.py` (the launcher) and `python -m tools.bench` parse the same flags."""
    for how in ([str(ROOT / "tools" / "bench.py")], ["-m", "tools.bench"]):
        p = subprocess.run(
            [sys.executable, *how, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
        )
        assert p.returncode == 0, p.stderr[-1000:]
        for flag in ("--quick", "--smoke", "--json", "--markdown", "--skip-mavlink"):
            assert flag in p.stdout, (how, flag)
