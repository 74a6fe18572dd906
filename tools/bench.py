"""Benchmark suite (issue 6): controller step time, allocation quality, simulation and link speed.

Usage: .venv/bin/python tools/bench.py [--json FILE] [--quick] [--skip-mavlink]

Measures in one run (definitions in docs/benchmarks.md):
1. controller step time, total and per component (navigation, estimation, position, attitude,
   allocation, other = the rest of Controller.step), in three phases of a hover with rotor 3 failing
   (healthy; failed transient, the 3 s after the failure; failed steady). Sensor samples are
   recorded once from the closed loop, then replayed `repeats` times into fresh controllers
   (same inputs -> same computation, checked bit for bit). Per step index the median over the
   repeats removes OS preemption but keeps the controller's own variation (GPS steps, allocator
   iterations); median and p99 are then taken over the steps. Component times come from a
   separate replay in which the component classes are swapped, in this process only, for
   subclasses whose methods are wrapped with timers (no instrumentation in the product code).
2. allocation quality on the seeded case set of tools/alloc_quality.py (cold and warm):
   J (17) over its true minimum, r'Wr over the lsq_linear optimum, fraction not worse than pinv,
   per-call time; and whether any allocator can meet the cost and residual targets together
   (per warm case, the least r'Wr with J <= 1.05 J_min: `compatibility`).
3. in-process simulation speed on the paper scenario (hexftc.sim.run).
4. the MAVLink pair (`hexftc launch`): lockstep speed, real time overruns, jitter, latency.

Prints a table and writes JSON (--json). --quick: smaller everything, < 60 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

import alloc_quality as aq  # noqa: E402  (tools/alloc_quality.py: case set and references)

from hexftc import sim  # noqa: E402
from hexftc.control.allocation import Problem, make_allocator  # noqa: E402
from hexftc.link.gcpacer import GcPacer  # noqa: E402
from hexftc.model import jit  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402
from hexftc.outputs.metrics import jsonable  # noqa: E402
from sitl.scenario import FaultEvent, PositionCommand, load_scenario  # noqa: E402

PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"
FAILED_ROTOR = 3  # paper numbering (1..6); the paper's failed rotor
TRANSIENT_S = 3.0  # the "failed transient" phase: this long after the failure
PERIOD_MS = 3.0  # control period (ControllerConfig.dt_s)
COMPONENTS = ("navigation", "estimation", "position", "attitude", "allocation")
SCHEMA_KEYS = (
    "controller_step_us",
    "allocation",
    "sim_realtime_factor",
    "lockstep_realtime_factor",
    "realtime",
    "machine",
)


# ------------------------------------------------------------------------------- helpers
def pct(x, q: float) -> float | None:
    """q-th percentile (linear; nearest rank above when x holds +inf, which cannot interpolate)."""
    x = np.asarray(x, dtype=float)
    if not x.size:
        return None
    return float(np.percentile(x, q, method="higher" if np.isinf(x).any() else "linear"))


def finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def git_commit() -> str | None:
    """HEAD commit of the checkout, "+dirty" if hexftc/ or sitl/ have uncommitted changes."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "hexftc", "sitl"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return None
    return (head + ("+dirty" if dirty else "")) or None


def machine() -> str:
    """CPU model, cores, OS, Python and numpy versions, as one string."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, numpy {np.__version__}, "
        f"compiled path: {jit.describe()}"
    )


# ------------------------------------------------------------------------------- 1. controller
def failure_scenario(t_fail_s: float, duration_s: float):
    """The paper scenario's vehicle, sensors, home and hover, with only rotor 3 -> 0 at t_fail_s."""
    base = load_scenario(PAPER)
    hold = PositionCommand(0.0, tuple(base.initial_position_ned_m), 0.0)
    return dataclasses.replace(
        base,
        name="bench_rotor3_fail",
        duration_s=duration_s,
        commands=(hold,),
        faults=(FaultEvent(t_fail_s, FAILED_ROTOR, 0.0),),
    )


def record(scenario) -> dict:
    """Fly `scenario` in process (shadow estimator off) and record the controller's inputs.

    Returns {"samples": [(imu, att, gps)], "commands": {step: (pos, yaw_rate)}, "u": (n, 6)}.
    """
    ctrl = sim.build_controller(scenario, {"shadow_estimator": False})
    plant, sensors = sim.build_plant(scenario)
    dt = ctrl.cfg.dt_s
    n = int(round(scenario.duration_s / dt))
    faults = sorted(scenario.faults, key=lambda f: f.t_s)
    cmds = sorted(scenario.commands, key=lambda c: c.t_s)
    fi = ci = 0
    samples, commands, us = [], {}, []
    for k in range(n):
        t_s = k * dt
        while fi < len(faults) and faults[fi].t_s <= t_s + 1e-9:
            plant.set_effectiveness(faults[fi].rotor, faults[fi].effectiveness)
            fi += 1
        while ci < len(cmds) and cmds[ci].t_s <= t_s + 1e-9:
            c = cmds[ci]
            commands[k] = (c.position_ned_m, math.radians(c.yaw_rate_deg_s))
            ctrl.set_position_command(*commands[k])
            ci += 1
        s = sensors.sample(plant, int(round(t_s * 1e6)))
        u = ctrl.step(*s)
        samples.append(s)
        us.append(u)
        plant.step(u, dt)
    if plant.crashed:
        raise RuntimeError(f"{scenario.name}: the vehicle crashed while recording")
    return {"samples": samples, "commands": commands, "u": np.array(us)}


def _timed_subclass(obj, methods: dict, acc: dict) -> None:
    """Swap obj's class for a subclass whose `methods` {method: component} add their wall time
    (ns) to acc[component]. Works with __slots__ classes (the subclass adds no slots)."""
    base = type(obj)
    ns = {"__slots__": ()}
    for meth, comp in methods.items():
        orig = getattr(base, meth)

        def wrapper(self, *a, _orig=orig, _comp=comp, **kw):
            t0 = time.perf_counter_ns()
            out = _orig(self, *a, **kw)
            acc[_comp] += time.perf_counter_ns() - t0
            return out

        ns[meth] = wrapper
    obj.__class__ = type("Timed" + base.__name__, (base,), ns)


def replay(scenario, rec: dict, components: bool) -> tuple[np.ndarray, dict]:
    """Feed the recorded inputs into a fresh controller; (total_ns (n,), {component: (n,)}).

    Checks that the outputs equal the recorded closed-loop commands bit for bit.
    """
    ctrl = sim.build_controller(scenario, {"shadow_estimator": False})
    acc = dict.fromkeys(COMPONENTS, 0)
    if components:
        _timed_subclass(ctrl.nav, {"predict": "navigation", "update_gps": "navigation"}, acc)
        _timed_subclass(ctrl.estimator, {"update": "estimation", "update_fast": "estimation"}, acc)
        _timed_subclass(ctrl.position, {"step": "position"}, acc)
        _timed_subclass(ctrl.attitude, {"step": "attitude"}, acc)
        _timed_subclass(
            ctrl.allocator,
            {"allocate": "allocation", "allocate_fast": "allocation", "nu_achieved": "allocation"},
            acc,
        )
    samples, commands, u_rec = rec["samples"], rec["commands"], rec["u"]
    n = len(samples)
    # As in the companion and the simulator (GcPacer): no cyclic-GC pass inside a timed step;
    # the bench's own large heap (recordings, results) would otherwise be scanned mid-step.
    pacer = GcPacer()
    try:
        return _replay_loop(ctrl, samples, commands, u_rec, n, components, acc, pacer)
    finally:
        pacer.close()
        gc.unfreeze()


def _replay_loop(ctrl, samples, commands, u_rec, n, components, acc, pacer):
    total = np.empty(n)
    comp = {c: np.empty(n) for c in COMPONENTS}
    step = ctrl.step
    clock = time.perf_counter_ns
    for k in range(n):
        if k in commands:
            ctrl.set_position_command(*commands[k])
        if components:
            for c in COMPONENTS:
                acc[c] = 0
        imu, att, gps = samples[k]
        t0 = clock()
        u = step(imu, att, gps)
        total[k] = clock() - t0
        if components:
            for c in COMPONENTS:
                comp[c][k] = acc[c]
        if not np.array_equal(u, u_rec[k]):
            raise RuntimeError(f"replay diverged from the closed loop at step {k}")
        pacer.tick()
    return total, comp


def step_stats(ns_by_repeat: np.ndarray) -> dict:
    """ns_by_repeat (repeats, n): per-step median over repeats, then median/p99/max over steps
    (us); "raw_*" pool all repeats (includes OS noise)."""
    us = np.asarray(ns_by_repeat, dtype=float) / 1e3
    per_step = np.median(us, axis=0)
    return {
        "median": pct(per_step, 50),
        "p99": pct(per_step, 99),
        "max": float(per_step.max()),
        "raw_median": pct(us, 50),
        "raw_p99": pct(us, 99),
        "steps": int(us.shape[1]),
        "repeats": int(us.shape[0]),
    }


def bench_controller(quick: bool, repeats: int) -> dict:
    t_fail, duration = (3.0, 8.0) if quick else (10.0, 25.0)
    scn = failure_scenario(t_fail, duration)
    rec = record(scn)
    n = len(rec["samples"])
    k_fail = int(round(t_fail / 0.003))
    k_steady = int(round((t_fail + TRANSIENT_S) / 0.003))
    k_start = int(round(1.0 / 0.003))  # skip the first second (navigation start-up)
    phases = {
        "healthy": slice(k_start, k_fail),
        "failed_transient": slice(k_fail, k_steady),
        "failed_steady": slice(k_steady, n),
    }
    tot, comp = [], {c: [] for c in COMPONENTS}
    for _ in range(repeats):  # interleave the plain and the instrumented replays
        t, _c = replay(scn, rec, components=False)
        tot.append(t)
        _t, c = replay(scn, rec, components=True)
        for name in COMPONENTS:
            comp[name].append(c[name])
        comp.setdefault("_instrumented_total", []).append(_t)
    tot = np.array(tot)
    out = {"scenario": f"paper hover, rotor {FAILED_ROTOR} -> 0 at {t_fail} s", "phases": {}}
    for ph, sl in phases.items():
        d = {"total": step_stats(tot[:, sl])}
        comp_sum = np.zeros_like(tot[:, sl])
        for name in COMPONENTS:
            arr = np.array(comp[name])[:, sl]
            comp_sum += arr
            d[name] = step_stats(arr)
        other = np.array(comp["_instrumented_total"])[:, sl] - comp_sum
        d["other"] = step_stats(other)
        out["phases"][ph] = d
    worst_med = max(out["phases"].items(), key=lambda kv: kv[1]["total"]["median"])
    worst_p99 = max(out["phases"].items(), key=lambda kv: kv[1]["total"]["p99"])
    out["median"] = worst_med[1]["total"]["median"]
    out["p99"] = worst_p99[1]["total"]["p99"]
    out["median_phase"], out["p99_phase"] = worst_med[0], worst_p99[0]
    out["hot_spots"] = profile(scn, rec, phases["failed_transient"])
    return out


def top_functions(pr, n_steps: int, top: int) -> list:
    """The `top` functions of a cProfile.Profile by own time, per step (us) and calls per step."""
    import pstats

    rows = []
    for (file, line, func), (_cc, ncalls, tt, _ct, _callers) in pstats.Stats(pr).stats.items():
        rel = os.path.relpath(file, ROOT) if file.startswith(str(ROOT)) else file
        rows.append(
            {
                "function": f"{rel}:{line}({func})",
                "calls_per_step": ncalls / n_steps,
                "own_us_per_step": tt / n_steps * 1e6,
            }
        )
    rows.sort(key=lambda r: -r["own_us_per_step"])
    return rows[:top]


def profile(scenario, rec: dict, sl: slice, top: int = 20) -> list:
    """cProfile of one replay; the `top` functions by own time over the steps in `sl`."""
    import cProfile

    ctrl = sim.build_controller(scenario, {"shadow_estimator": False})
    samples, commands = rec["samples"], rec["commands"]
    for k in range(sl.start):  # bring the controller to the phase, unprofiled
        if k in commands:
            ctrl.set_position_command(*commands[k])
        ctrl.step(*samples[k])
    n = sl.stop - sl.start
    pr = cProfile.Profile()
    pr.enable()
    for k in range(sl.start, sl.stop):
        if k in commands:
            ctrl.set_position_command(*commands[k])
        ctrl.step(*samples[k])
    pr.disable()
    return top_functions(pr, n, top)


# ------------------------------------------------------------------------------- 2. allocation
def bench_allocation(quick: bool, seed: int = 1) -> dict:
    v = Vehicle()
    P = Problem(v)
    n_cold, n_seq, seq_len = (4, 1, 40) if quick else (40, 4, 100)
    cold, warm = aq.case_set(seed, n_cold, n_seq, seq_len, v)
    flat_warm = [(lam, nu) for lam, seq in warm for nu in seq]
    ref = aq.reference_allocator(v)
    refs = {"cold": aq.references(P, ref, cold), "warm": aq.references(P, ref, flat_warm)}
    cases = {"cold": cold, "warm": flat_warm}
    check = reference_check(P, cold[:: 4 if quick else 8], refs["cold"][0][:: 4 if quick else 8])
    # pinv per case, the "never worse than pinv" baseline (same mode)
    r_pinv = {}
    for mode in ("cold", "warm"):
        ev = aq.evaluate(make_allocator("pinv", v), mode, cold, warm, repeats=1)
        r_pinv[mode] = aq.metrics(P, ev["u"], cases[mode], *refs[mode])["r"]
    out = {}
    for label, name, opts in aq.VARIANTS:
        entry = {"allocator": name, "options": opts}
        for mode in ("warm", "cold"):
            ev = aq.evaluate(make_allocator(name, v, **opts), mode, cold, warm)
            m = aq.metrics(P, ev["u"], cases[mode], *refs[mode])
            d = quality(m, refs[mode][1], r_pinv[mode], ev, name)
            if mode == "warm":
                entry.update(d)
            else:
                entry["cold"] = d
        out[label] = entry
    att = int(np.sum(refs["cold"][1] < aq.ATTAINABLE))
    # can any allocator meet (a) and (b) together? On the warm demands (the targets' set)
    compat = aq.compatibility(P, flat_warm, *refs["warm"], ref, n_check=24 if quick else 100)
    meta = {
        "cases_cold": len(cold),
        "cases_warm": len(flat_warm),
        "warm_sequences": len(warm),
        "attainable_cold": att,
        "reference_check": check,
    }
    return {"cases": meta, "allocators": out, "compatibility": compat}


def quality(m: dict, r_opt, r_pinv, ev: dict, name: str) -> dict:
    """The allocation keys of the JSON from per-case metrics (definitions: docs/benchmarks.md)."""
    jr, una, r = m["J_ratio"], m["unattainable"], m["r"]
    fin = np.isfinite(jr)
    rr = r[una] / r_opt[una]
    t_us = ev["t_ns"] / 1e3
    d = {
        # J/J_min over all cases (boundary outputs count as +inf): p99 null when > 1 % are inf.
        "cost_ratio_p99": finite_or_none(pct(jr, 99)),
        "cost_ratio_p50": finite_or_none(pct(jr, 50)),
        "cost_ratio_p99_finite": pct(jr[fin], 99) if fin.any() else None,
        "cost_boundary_fraction": float(1.0 - fin.mean()),
        "cost_within_5pct_fraction": float(np.mean(jr <= 1.05)),
        "residual_ratio_p99": pct(rr, 99),
        "residual_ratio_p50": pct(rr, 50),
        "residual_attainable_p99": pct(r[~una], 99),
        "residual_pass_fraction": float(m["res_pass"].mean()),
        "worse_than_pinv_fraction": float(np.mean(r > r_pinv + aq.RES_TOL_ABS)),
        "step_us_median": pct(t_us, 50),
        "step_us_p99": pct(t_us, 99),
    }
    if name == "paper":
        d["accepted_step_fraction"] = ev["accepted"] / len(t_us)
    return d


def reference_check(P: Problem, cases, J_ref) -> dict:
    """Is the newton reference the true minimum of (17)? scipy minimize (L-BFGS-B, tight) from
    hover and from the reference on a subset; reports the largest relative improvement found."""
    from scipy.optimize import minimize

    eps = 1e-9
    worst = 0.0
    for (lam, nu), J0 in zip(cases, J_ref, strict=True):
        for x0 in (np.full(6, P.vehicle.u_bar_hover), None):
            if x0 is None:
                ref = aq.reference_allocator(P.vehicle)
                x0 = np.clip(ref.allocate(nu, lam), eps, 1 - eps)
            res = minimize(
                P.cost,
                x0,
                args=(nu, lam),
                jac=P.gradient,
                method="L-BFGS-B",
                bounds=[(eps, 1 - eps)] * 6,
                options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000},
            )
            J = P.cost(res.x, nu, lam)
            if math.isfinite(J):
                worst = max(worst, (J0 - J) / J0)
    return {"cases": len(cases), "max_relative_improvement_by_scipy": worst}


def _forced_by_kind(k: dict) -> str:
    """'nominal 95 %, rotor at 0 63 %, ...': residual fails forced by (a), per kind."""
    out = []
    for name, d in k["by_kind"].items():
        f = d["implied_min_residual_fail_fraction"]
        if f is not None:
            out.append(f"{name.replace('rotor_at_', 'rotor at ')} {100 * f:.0f} %")
    return ", ".join(out)


def compat_lines(k: dict) -> list[str]:
    """Table lines: can (a) and (b) hold together (tools/alloc_quality.py `compatibility`)."""
    sv, f = k["solver"], k["implied_min_residual_fail_fraction"]
    f = None if f is None else 100 * f
    return [
        f"  (a) and (b) together possible: {'yes' if k['can_meet_both'] else 'no'} (warm demands, "
        f"{k['cases']} of {k['of_cases']}, stride {k['stride']}; {k['seconds']:.1f} s)",
        f"    any allocator meeting (a): r'Wr > 1.25 r_opt on >= {g3(f)} % of unattainable "
        f"cases [b: <= 1 %] ({_forced_by_kind(k)}); best p99 ratio "
        f"{g3(k['best_residual_ratio_p99'])}; worse than pinv on >= "
        f"{100 * k['pinv_forced_fraction']:.1f} % of cases [0]",
        f"    incompatible cases {100 * k['incompatible_fraction']:.1f} % of all; solver: "
        f"duality gap {sv['max_relative_duality_gap']:.1e}, undecided {sv['undecided_cases']}, "
        f"SLSQP disagreement {sv['slsqp']['max_relative_disagreement']:.1e} "
        f"({sv['slsqp']['cases']} cases)",
    ]


def g3(x) -> str:
    """3 significant digits, or null."""
    return "null" if x is None else f"{x:.3g}"


# ------------------------------------------------------------------------------- 3. in process
def bench_sim(quick: bool) -> dict:
    scn = load_scenario(PAPER)
    duration = 15.0 if quick else None
    # First use in a process loads the compiled kernels from numba's disk cache (~1-2 s; a
    # compile after a source change ~20 s): timed apart, so the factors below are steady state.
    t0 = time.perf_counter()
    sim.run(scn, shadow_estimator=True, duration_s=0.03, progress=False)
    out = {"first_use_s": time.perf_counter() - t0, "compiled_path": jit.describe()}
    for label, shadow in (("default", True), ("no_shadow", False)):
        _, summ = sim.run(scn, shadow_estimator=shadow, duration_s=duration, progress=False)
        out[label] = {
            "realtime_factor": summ.get("realtime_factor")
            or summ.get("meta", {}).get("realtime_factor"),
            "crashed": summ.get("crashed", summ.get("meta", {}).get("crashed")),
        }
    out["sim_s"] = duration if duration is not None else scn.duration_s
    out["hot_spots"] = profile_sim(scn, 3.0 if quick else 10.0)
    return out


def profile_sim(scn, duration_s: float, top: int = 20) -> list:
    """cProfile of `sim.run` (shadow on) over duration_s; per control step (3 ms of sim)."""
    import cProfile

    sim.warm_up(scn)
    pr = cProfile.Profile()
    pr.enable()
    sim.run(scn, shadow_estimator=True, duration_s=duration_s, progress=False, warm=False)
    pr.disable()
    return top_functions(pr, int(round(duration_s / 0.003)), top)


# ------------------------------------------------------------------------------- 4. MAVLink
def _launch_help() -> str:
    p = subprocess.run(
        [sys.executable, "-m", "hexftc.cli", "launch", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    return p.stdout


def launch(mode: str, duration_s: float | None, timeout_s: float) -> dict:
    """Run `hexftc launch` (lockstep or realtime) on the paper scenario; its summary.json."""
    from hexftc.link import mavlink_io as mio

    with tempfile.TemporaryDirectory(prefix="hexftc_bench_") as tmp:
        cmd = [sys.executable, "-m", "hexftc.cli", "launch", str(PAPER), "--out", tmp]
        cmd += ["--gcs", "none", "--port-base", str(mio.free_port_base()), f"--{mode}"]
        if "--no-figures" in _launch_help():
            cmd.append("--no-figures")  # figures are drawn after the run; not measured here
        if duration_s is not None:
            cmd += ["--duration", str(duration_s)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
        wall = time.perf_counter() - t0
        path = Path(tmp) / "summary.json"
        if p.returncode != 0 or not path.exists():
            raise RuntimeError(f"hexftc launch --{mode} failed ({p.returncode}): {p.stderr[-500:]}")
        summ = json.loads(path.read_text())
    summ["_wall_incl_startup_s"] = wall
    return summ


def bench_lockstep(quick: bool) -> dict:
    try:
        s = launch("lockstep", 6.0 if quick else None, 120.0 if quick else 900.0)
    except Exception as exc:  # noqa: BLE001 - keep the schema, say why
        return {"realtime_factor": None, "reason": f"{exc}"}
    ps = s.get("link", {}).get("plant", {})
    return {
        "realtime_factor": ps.get("realtime_factor"),
        "sim_s": ps.get("sim_time_s"),
        "wall_s": ps.get("wall_time_s"),
        "wall_incl_startup_s": s["_wall_incl_startup_s"],
        "exit_reason": ps.get("exit_reason"),
        "round_trip_ms": ps.get("round_trip_ms"),
    }


def bench_realtime(quick: bool) -> dict:
    null = {"overrun_fraction": None, "jitter_p99_ms": None, "latency_p99_ms": None}
    try:
        s = launch("realtime", 4.0 if quick else 30.0, 120.0)
    except Exception as exc:  # noqa: BLE001
        return {**null, "reason": f"{exc}"}
    link = s.get("link", {})
    ps, cs = link.get("plant", {}), link.get("companion", {})
    steps = cs.get("steps") or 0
    per = cs.get("period_ms", {})
    rtt = ps.get("round_trip_ms", {})
    if not steps or "p99" not in per or "p99" not in rtt:
        return {**null, "reason": f"no real-time statistics in summary.json: {sorted(link)}"}
    return {
        # answers later than one period after the sample's arrival, over steps
        "overrun_fraction": cs.get("overruns", 0) / steps,
        "skipped_fraction": cs.get("skipped_samples", 0) / steps,
        # late side of the step-start period: p99 of the period minus the nominal 3 ms
        "jitter_p99_ms": per["p99"] - PERIOD_MS,
        "period_ms": per,
        "period_std_ms": cs.get("period_jitter_ms"),
        "sensor_tick_lateness_ms": ps.get("sensor_tick_lateness_ms"),
        # sensor datagram sent by the plant -> its command received back (wall)
        "latency_p50_ms": rtt["p50"],
        "latency_p99_ms": rtt["p99"],
        "companion_step_ms": cs.get("step_time_ms"),
        "steps": steps,
        "sim_s": ps.get("sim_time_s"),
    }


# ------------------------------------------------------------------------------- table, main
def table(res: dict) -> str:
    f = "{:.3g}".format

    def g(x):
        return "null" if x is None else f(x)

    c = res["controller"]
    lines = [f"machine: {res['machine']}; commit {res['git_commit']}"]
    lines.append(f"load (1, 5, 15 min): {[round(x, 2) for x in res['load_start']]}")
    lines.append(
        f"speed probe (attitude step, lower is a faster machine): "
        f"{res['speed_probe_us']:.1f} us at start, {res['speed_probe_end_us']:.1f} us at end"
    )
    lines.append("controller step [us]  (per-step median over repeats; median / p99 / max)")
    hdr = f"  {'phase':<18}" + "".join(f"{k:>12}" for k in ("total", *COMPONENTS, "other"))
    lines.append(hdr)
    for ph, d in c["phases"].items():
        for stat in ("median", "p99"):
            row = f"  {ph + ' ' + stat:<18}"
            row += "".join(f"{d[k][stat]:12.1f}" for k in ("total", *COMPONENTS, "other"))
            lines.append(row)
    lines.append(
        f"  worst phase: median {c['median']:.1f} us ({c['median_phase']}), "
        f"p99 {c['p99']:.1f} us ({c['p99_phase']})   [target 100 / 300]"
    )
    lines.append("hot spots (cProfile, failed transient, own time per step):")
    for r in c["hot_spots"][:12]:
        lines.append(
            f"  {r['own_us_per_step']:7.1f} us  {r['calls_per_step']:5.1f} calls  {r['function']}"
        )
    a = res["allocation_detail"]
    lines.append(
        f"allocation: cold {a['cases']['cases_cold']} cases, warm {a['cases']['cases_warm']}; "
        f"reference check {a['cases']['reference_check']}"
    )
    if "compatibility" in a:  # JSON from before the check has none
        lines += compat_lines(a["compatibility"])
    cols = (
        ("J/Jmin p99", "cost_ratio_p99"),
        ("fin p99", "cost_ratio_p99_finite"),
        ("bound%", "cost_boundary_fraction"),
        ("J<=1.05%", "cost_within_5pct_fraction"),
        ("r/ropt p99", "residual_ratio_p99"),
        ("att r p99", "residual_attainable_p99"),
        ("r pass%", "residual_pass_fraction"),
        (">pinv%", "worse_than_pinv_fraction"),
        ("t p50 us", "step_us_median"),
        ("t p99 us", "step_us_p99"),
    )
    lines.append(f"  {'allocator':<20}{'mode':<5}" + "".join(f"{h:>11}" for h, _ in cols))
    for label, e in a["allocators"].items():
        for mode, d in (("warm", e), ("cold", e["cold"])):
            row = f"  {label:<20}{mode:<5}"
            for _, k in cols:
                x = d[k]
                if k.endswith("fraction"):
                    row += f"{'null' if x is None else f'{100 * x:.1f}':>11}"
                else:
                    row += f"{g(x):>11}"
            lines.append(row)
    s = res["sim"]
    lines.append(
        f"in-process paper scenario ({s['sim_s']} s): {g(s['default']['realtime_factor'])}x "
        f"(shadow estimator on, as `hexftc sim`), {g(s['no_shadow']['realtime_factor'])}x "
        f"without   [target 20x]; first use (kernel load) {s['first_use_s']:.2f} s, "
        f"{s['compiled_path']}"
    )
    lines.append("  hot spots (cProfile, own time per 3 ms step):")
    for r in s["hot_spots"][:10]:
        lines.append(
            f"  {r['own_us_per_step']:7.1f} us  {r['calls_per_step']:5.1f} calls  {r['function']}"
        )
    lk = res["lockstep"]
    lines.append(
        f"lockstep MAVLink pair: {g(lk.get('realtime_factor'))}x   [target 5x]"
        + (f"  ({lk['reason']})" if "reason" in lk else "")
    )
    rt = res["realtime"]
    if rt.get("overrun_fraction") is None:
        lines.append(f"real time: null ({rt.get('reason')})")
    else:
        lines.append(
            f"real time ({rt['sim_s']} s): overruns {100 * rt['overrun_fraction']:.2f} % "
            f"[<0.5], jitter p99 {rt['jitter_p99_ms']:.3f} ms [<0.5], latency p50 "
            f"{rt['latency_p50_ms']:.3f} / p99 {rt['latency_p99_ms']:.3f} ms [<1]"
        )
    share = ", ".join(
        f"{k} {v['process']:.2f}"
        + (f"+{v['children']:.2f}" if v["children"] else "")
        + (f" (machine {100 * v['machine_busy']:.0f} %)" if "machine_busy" in v else "")
        for k, v in res.get("cpu_share", {}).items()
    )
    lines.append(f"CPU share per wall s (process+children; machine busy): {share}")
    lines.append(
        f"load at end: {[round(x, 2) for x in res['load_end']]}; wall {res['wall_s']:.1f} s"
    )
    return "\n".join(lines)


def compat_row(k: dict) -> tuple[str, str, str]:
    """Markdown row: the residual-fail fraction (a) forces on any allocator, per kind."""
    f = k["implied_min_residual_fail_fraction"]
    f = None if f is None else 100 * f
    return (
        "(a) with (b), any allocator: unattainable warm cases with r'Wr > 1.25 r_opt forced by "
        "(a); best reachable p99 ratio",
        "<= 1 % (both met)",
        f"{'compatible' if k['can_meet_both'] else 'incompatible'}: >= {g3(f)} % "
        f"({_forced_by_kind(k)}); {g3(k['best_residual_ratio_p99'])}",
    )


def markdown(res: dict) -> str:
    """The targets table of docs/benchmarks.md (issue 6) from a results dict."""

    def g(x, fmt="{:.3g}", unit=""):
        return "null" if x is None else fmt.format(x) + unit

    def pc(x):
        return "null" if x is None else f"{100 * x:.1f} %"

    c, a, rt = res["controller"], res["allocation"], res["realtime"]
    w = a["wls"]
    p10 = a["paper(i_max=10)"]
    ph = c["phases"]
    comp = ", ".join(
        f"{k} {max(p[k]['median'] for p in ph.values()):.0f}" for k in (*COMPONENTS, "other")
    )
    rows = [
        ("controller step median (worst phase)", "<= 100 us", f"{c['median']:.0f} us"),
        ("controller step p99 (worst phase)", "<= 300 us", f"{c['p99']:.0f} us"),
        ("  per component, median (worst phase)", "", comp + " us"),
        ("wls warm: J (17) <= 1.05 J_min", ">= 99 % of cases", pc(w["cost_within_5pct_fraction"])),
        (
            "wls warm: J (17) on the box boundary (J = inf)",
            "",
            pc(w["cost_boundary_fraction"]),
        ),
        ("wls warm: r'Wr / lsq_linear optimum p99", "<= 1.25", g(w["residual_ratio_p99"])),
        ("wls warm: cases worse than pinv", "0", pc(w["worse_than_pinv_fraction"])),
        (
            "newton warm: J <= 1.05 J_min; r'Wr ratio p99",
            "",
            f"{pc(a['newton']['cost_within_5pct_fraction'])}; "
            f"{g(a['newton']['residual_ratio_p99'])}",
        ),
        (
            "paper (i_max 30) warm / cold: J <= 1.05 J_min; r'Wr ratio p99",
            "",
            f"{pc(a['paper']['cost_within_5pct_fraction'])} / "
            f"{pc(a['paper']['cold']['cost_within_5pct_fraction'])}; "
            f"{g(a['paper']['residual_ratio_p99'])} / "
            f"{g(a['paper']['cold']['residual_ratio_p99'])}",
        ),
        (
            "paper 5 x 10 warm / cold: J <= 1.05 J_min",
            "",
            f"{pc(p10['cost_within_5pct_fraction'])} / "
            f"{pc(p10['cold']['cost_within_5pct_fraction'])}",
        ),
        (
            "paper 5 x 10 warm / cold: r'Wr ratio p99",
            "",
            f"{g(p10['residual_ratio_p99'])} / {g(p10['cold']['residual_ratio_p99'])}",
        ),
        *(
            [compat_row(res["allocation_detail"]["compatibility"])]
            if "compatibility" in res.get("allocation_detail", {})
            else []
        ),
        ("wls warm per call, median", "", g(w["step_us_median"], "{:.0f}", " us")),
        ("in-process paper scenario", ">= 20x", g(res["sim_realtime_factor"], unit="x")),
        (
            "lockstep MAVLink pair, paper scenario",
            ">= 5x",
            g(res["lockstep_realtime_factor"], unit="x"),
        ),
        ("real time: overruns", "< 0.5 %", pc(rt.get("overrun_fraction"))),
        ("real time: period jitter p99", "< 0.5 ms", g(rt.get("jitter_p99_ms"), unit=" ms")),
        (
            "real time: latency p50 / p99",
            "p99 < 1 ms",
            f"{g(rt.get('latency_p50_ms'))} / {g(rt.get('latency_p99_ms'), unit=' ms')}",
        ),
    ]
    load = [round(x, 1) for x in res["load_start"]]
    head = (
        f"Machine: {res['machine']}. Commit {res['git_commit']}, "
        f"{'--quick' if res['quick'] else 'full'} run, load average at start {load}, "
        f"speed probe {res['speed_probe_us']:.1f} / {res['speed_probe_end_us']:.1f} us "
        "(start / end; attitude step, lower = faster machine)"
    )
    cs = res.get("cpu_share", {})
    if "controller" in cs and "sim" in cs:
        head += (
            f", CPU share (process CPU s per wall s) controller {cs['controller']['process']:.2f}, "
            f"sim {cs['sim']['process']:.2f}"
        )
        if "machine_busy" in cs["controller"]:
            head += (
                f"; whole machine busy {100 * cs['controller']['machine_busy']:.0f} % of "
                f"{os.cpu_count()} CPUs during the controller part"
            )
    head += ".\n\n"
    lines = ["| what | target | measured |", "|---|---|---|"]
    lines += [f"| {w_} | {t} | {m} |" for w_, t, m in rows]
    return head + "\n".join(lines) + "\n"


class CpuShare:
    """CPU time this process (and its finished children) got per wall second of a section:
    ~1 on an idle core for in-process work; well below 1 means other jobs took the CPU and
    wall-clock timings of that section are inflated. Also the whole machine's busy and steal
    fractions (/proc/stat): a busy sibling CPU slows this one down even at share 1.0."""

    @staticmethod
    def _stat():
        """(busy, steal, total) jiffies over all CPUs from /proc/stat, or None."""
        try:
            f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        except (OSError, ValueError):
            return None
        idle = f[3] + (f[4] if len(f) > 4 else 0)
        steal = f[7] if len(f) > 7 else 0
        total = sum(f[:8])
        return total - idle - steal, steal, total

    def __enter__(self):
        self.s0 = self._stat()
        self.w0, self.p0 = time.perf_counter(), time.process_time()
        self.c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.w0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        child = (c1.ru_utime + c1.ru_stime) - (self.c0.ru_utime + self.c0.ru_stime)
        self.value = {
            "wall_s": wall,
            "process": (time.process_time() - self.p0) / wall if wall > 0 else None,
            "children": child / wall if wall > 0 else None,
            "load_end": list(os.getloadavg()),
        }
        s1 = self._stat()
        if self.s0 is not None and s1 is not None and s1[2] > self.s0[2]:
            dt = s1[2] - self.s0[2]
            # whole machine, all CPUs: busy (user+system+irq) and hypervisor steal, of capacity
            self.value["machine_busy"] = (s1[0] - self.s0[0]) / dt
            self.value["machine_steal"] = (s1[1] - self.s0[1]) / dt
        return False


def speed_probe(n: int = 20000, repeats: int = 5) -> float:
    """A fixed pure-Python workload (one attitude-loop step on fixed inputs), min over repeats, us.

    The VM's speed drifts by tens of percent over minutes (same code, same load: this probe
    read 21.7 us and 28.0 us 20 minutes apart); quote it beside the timings to compare runs.
    """
    from hexftc.control.attitude import AttitudeLoop
    from hexftc.model.rotation import euler_to_rot

    enabled, jit.ENABLED = jit.ENABLED, False  # always the pure path: a measure of the machine
    try:
        loop = AttitudeLoop(Vehicle().J)
    finally:
        jit.ENABLED = enabled
    R = euler_to_rot(0.1, -0.05, 0.3)
    args = ((0.5, -0.3, -9.7), R, (0.1, -0.2, 0.3), 0.1, 0.003)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            loop.step(*args)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return best


def run(quick: bool, mavlink: bool = True) -> dict:
    wall0 = time.perf_counter()
    res = {"machine": machine(), "git_commit": git_commit(), "quick": quick}
    res["speed_probe_us"] = speed_probe(5000 if quick else 20000)
    res["load_start"] = list(os.getloadavg())
    cpu = res["cpu_share"] = {}
    with CpuShare() as c:
        res["controller"] = bench_controller(quick, repeats=3 if quick else 7)
    cpu["controller"] = c.value
    res["load_after_controller"] = list(os.getloadavg())
    with CpuShare() as c:
        res["allocation_detail"] = bench_allocation(quick)
    cpu["allocation"] = c.value
    with CpuShare() as c:
        res["sim"] = bench_sim(quick)
    cpu["sim"] = c.value
    if mavlink:
        with CpuShare() as c:
            res["lockstep"] = bench_lockstep(quick)
        cpu["lockstep"] = c.value
        with CpuShare() as c:
            res["realtime"] = bench_realtime(quick)
        cpu["realtime"] = c.value
    else:
        res["lockstep"] = {"realtime_factor": None, "reason": "skipped (--skip-mavlink)"}
        res["realtime"] = {
            "overrun_fraction": None,
            "jitter_p99_ms": None,
            "latency_p99_ms": None,
            "reason": "skipped (--skip-mavlink)",
        }
    res["load_end"] = list(os.getloadavg())
    res["speed_probe_end_us"] = speed_probe(5000 if quick else 20000)
    res["wall_s"] = time.perf_counter() - wall0
    # The keys issue 6 requires, at the top level.
    res["controller_step_us"] = {
        "median": res["controller"]["median"],
        "p99": res["controller"]["p99"],
    }
    res["allocation"] = res["allocation_detail"]["allocators"]
    res["sim_realtime_factor"] = res["sim"]["default"]["realtime_factor"]
    res["lockstep_realtime_factor"] = res["lockstep"].get("realtime_factor")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="smaller everything (< 60 s)")
    ap.add_argument("--skip-mavlink", action="store_true", help="no `hexftc launch` runs")
    ap.add_argument("--markdown", help="write the targets table (docs/benchmarks.md) here")
    a = ap.parse_args(argv)
    res = jsonable(run(a.quick, mavlink=not a.skip_mavlink))
    print(table(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    if a.markdown:
        Path(a.markdown).write_text(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
