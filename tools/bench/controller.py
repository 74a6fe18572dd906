"""1. Controller step time: a recorded closed loop replayed into fresh controllers, total and
per component, per phase of a rotor-3 failure; cProfile hot spots of the failed transient.
The totals are the controller as it flies (its fast path, `hexftc.control.fastpath`, on the
usual periods); the per-component times are of a replay without it (every component called
from Python, so that each can be timed)."""

from __future__ import annotations

import dataclasses
import gc
import math
import time

import numpy as np

from hexftc.control.controller import build_controller
from hexftc.link.gcpacer import GcPacer
from hexftc.model.vehicle import Vehicle
from hexftc.scenario import FaultEvent, PositionCommand, load_scenario
from sitl.build import build_plant

from .common import PAPER, Size, pct, top_functions

FAILED_ROTOR = 3  # paper numbering (1..6); the paper's failed rotor
TRANSIENT_S = 3.0  # the "failed transient" phase: this long after the failure
COMPONENTS = ("navigation", "estimation", "position", "attitude", "allocation", "imu_vote")


def failure_scenario(t_fail_s: float, duration_s: float, airframe: str | None = None):
    """The paper scenario's vehicle (or `airframe`), sensors, home and hover, with only rotor 3
    -> 0 at t_fail_s."""
    base = load_scenario(PAPER)
    hold = PositionCommand(0.0, tuple(base.initial_position_ned_m), 0.0)
    extra = {} if airframe is None else {"vehicle": Vehicle(airframe=airframe)}
    return dataclasses.replace(
        base,
        name="bench_rotor3_fail" + ("" if airframe is None else f"_{airframe}"),
        duration_s=duration_s,
        commands=(hold,),
        faults=(FaultEvent(t_fail_s, FAILED_ROTOR, 0.0),),
        **extra,
    )


def record(scenario) -> dict:
    """Fly `scenario` in process (shadow estimator off) and record the controller's inputs.

    Returns {"samples": [(imu, att, gps, imu1)], "commands": {step: (pos, yaw_rate)},
    "u": (n, 6)}: both IMUs' samples (imu1 None with one IMU), as the loop hands them over.
    """
    ctrl = build_controller(scenario, {"shadow_estimator": False})
    plant, sensors = build_plant(scenario)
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
        s = (*sensors.sample(plant, int(round(t_s * 1e6))), getattr(sensors, "imu1", None))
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
    ctrl = build_controller(scenario, {"shadow_estimator": False})
    acc = dict.fromkeys(COMPONENTS, 0)
    if components:  # per component: the component-by-component period (no fast path)
        ctrl._fast = None
        nav = dict.fromkeys(("predict", "update_baro", "update_gps"), "navigation")
        _timed_subclass(ctrl.nav, nav, acc)
        _timed_subclass(ctrl.estimator, {"update": "estimation", "update_fast": "estimation"}, acc)
        _timed_subclass(ctrl.position, {"step": "position"}, acc)
        _timed_subclass(ctrl.attitude, {"step": "attitude"}, acc)
        _timed_subclass(
            ctrl.allocator,
            {"allocate": "allocation", "allocate_fast": "allocation", "nu_achieved": "allocation"},
            acc,
        )
        if ctrl.vote is not None:
            _timed_subclass(ctrl.vote, {"update": "imu_vote", "gps_fix": "imu_vote"}, acc)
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
        imu, att, gps, imu1 = samples[k]
        t0 = clock()
        u = step(imu, att, gps, imu1)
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


def bench_controller(size: Size) -> dict:
    t_fail, duration, repeats = size.t_fail_s, size.duration_s, size.repeats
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


ROTOR_COUNT_AIRFRAMES = {6: None, 8: "octo_x"}  # the Firefly, the octorotor X
ROTOR_COUNT_TARGET = 1.3  # controller step for N = 8 within 1.3x of N = 6 (issue 16)


def bench_rotor_count(size: Size) -> dict:
    """Controller step for N = 6 (the Firefly) and N = 8 (octo_x): the same hover with rotor 3
    failing, recorded then replayed (plain, no instrumentation), the two interleaved in every
    repeat so that both see the same machine. Per N the per-step median over repeats, then
    median / p99 over the steps after the first second; the ratio N = 8 / N = 6 of the medians
    (target <= ROTOR_COUNT_TARGET)."""
    t_fail, duration, repeats = size.t_fail_s, size.duration_s, size.repeats
    scns = {n: failure_scenario(t_fail, duration, af) for n, af in ROTOR_COUNT_AIRFRAMES.items()}
    recs = {n: record(s) for n, s in scns.items()}
    times = {n: [] for n in scns}
    k0 = int(round(1.0 / 0.003))
    for _ in range(repeats):
        for n, s in scns.items():
            t, _c = replay(s, recs[n], components=False)
            times[n].append(t[k0:])
    out = {"scenario": f"paper hover, rotor {FAILED_ROTOR} -> 0 at {t_fail} s", "per_n": {}}
    for n, ts in times.items():
        out["per_n"][n] = {"airframe": ROTOR_COUNT_AIRFRAMES[n] or "firefly",
                           **step_stats(np.array(ts))}  # fmt: skip
    m6, m8 = out["per_n"][6]["median"], out["per_n"][8]["median"]
    out["ratio_median"] = m8 / m6
    out["ratio_p99"] = out["per_n"][8]["p99"] / out["per_n"][6]["p99"]
    out["target"] = ROTOR_COUNT_TARGET
    return out


def profile(scenario, rec: dict, sl: slice, top: int = 20) -> list:
    """cProfile of one replay; the `top` functions by own time over the steps in `sl`."""
    import cProfile

    ctrl = build_controller(scenario, {"shadow_estimator": False})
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
