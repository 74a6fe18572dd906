"""In-process closed loop: plant + sensors + controller in one process, no sockets.

The MAVLink pair builds its objects with the same `build_*` functions, so both paths fly the
same vehicle, sensors and controller.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from hexftc.controller import Controller, ControllerConfig
from hexftc.gcpacer import GcPacer
from hexftc.metrics import jsonable, summarize
from hexftc.trace import TraceRecorder, controller_row, plant_row, save_trace

CRASH_GRACE_S = 1.0  # keep simulating this long after a crash, then stop


def build_plant(scenario, seed: int | None = None):
    """Plant (with wind) and sensor suite for a scenario; `seed` overrides the scenario's."""
    from sitl.plant import Plant
    from sitl.sensors import SensorSuite
    from sitl.wind import Wind

    seed = scenario.seed if seed is None else int(seed)
    w = scenario.wind
    wind = None
    if w is not None and (any(x != 0.0 for x in w.mean_ned_m_s) or w.turbulence_sigma_m_s > 0):
        wind = Wind(
            mean_ned_m_s=tuple(w.mean_ned_m_s),
            turbulence_sigma_m_s=w.turbulence_sigma_m_s,
            seed=seed + 7919,
            **({"length_scale_m": w.length_scale_m} if getattr(w, "length_scale_m", None) else {}),
        )
    plant = Plant(
        vehicle=scenario.vehicle,
        seed=seed,
        wind=wind,
        initial_position_ned_m=tuple(scenario.initial_position_ned_m),
        initial_yaw_rad=math.radians(scenario.initial_yaw_deg),
    )
    sensors = SensorSuite(scenario.sensors, home_lla=tuple(scenario.home_lla), seed=seed + 104729)
    return plant, sensors


def controller_config(scenario, overrides: dict | None = None) -> ControllerConfig:
    merged = dict(getattr(scenario, "controller", {}) or {})
    merged.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return ControllerConfig.from_overrides(merged)


def build_controller(scenario, overrides: dict | None = None) -> Controller:
    """The controller for a scenario: scenario `[controller]` table, then `overrides` on top."""
    return Controller(
        vehicle=scenario.vehicle,
        config=controller_config(scenario, overrides),
        home_lla=tuple(scenario.home_lla),
    )


def warm_up(scenario, controller: bool = True, plant: bool = True, duration_s: float = 1.5):
    """Fly throwaway copies of the scenario's objects for duration_s (no faults, no traces) so
    that the compiled kernels of the controller and/or the plant are loaded from numba's disk
    cache, or compiled on a fresh checkout (~10-20 s), before a real run's first step. Returns
    the seconds it took; 0.0 on the pure path.

    Without it the first step of a process takes seconds: a lockstep resend, real-time overruns.
    1.5 s covers the estimator's recording branch and the position loop (first GPS fix). With
    `plant` off the throwaway plant takes the pure path (nothing of it to load); with
    `controller` off the plant holds the hover command.
    """
    from hexftc import jit

    if not jit.use_jit() or not (controller or plant):
        return 0.0
    t0 = time.perf_counter()
    ctrl = build_controller(scenario, {"shadow_estimator": False}) if controller else None
    prev, jit.ENABLED = jit.ENABLED, plant
    try:
        p, sensors = build_plant(scenario)
    finally:
        jit.ENABLED = prev
    dt = 0.003 if ctrl is None else ctrl.cfg.dt_s
    u = [p.vehicle.u_bar_hover] * 6
    for k in range(int(round(duration_s / dt))):
        if ctrl is not None:
            u = ctrl.step(*sensors.sample(p, k * int(round(dt * 1e6))))
        p.step(u, dt)
    return time.perf_counter() - t0


class _Progress:
    def __init__(self, total_s: float, enabled: bool) -> None:
        self.total, self.enabled, self.next = total_s, enabled, 0.0

    def update(self, t_s: float) -> None:
        if self.enabled and t_s >= self.next:
            frac = min(1.0, t_s / self.total) if self.total > 0 else 1.0
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\r  sim [{bar:<30}] {t_s:6.1f}/{self.total:.1f} s")
            sys.stderr.flush()
            self.next = t_s + 1.0

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run(
    scenario,
    out_dir: str | Path | None = None,
    seed: int | None = None,
    allocator: str | None = None,
    nss: bool | None = None,
    shadow_estimator: bool = True,
    duration_s: float | None = None,
    progress: bool | None = None,
    controller_overrides: dict | None = None,
    warm: bool = True,
):
    """Fly `scenario` in process. Returns (trace arrays, summary dict); writes them if out_dir.

    `warm`: run `warm_up` first (kernel loading outside the run's wall time; no effect on the
    flight). Off only for profiles of an already warm process.
    """
    seed = scenario.seed if seed is None else int(seed)
    overrides = dict(controller_overrides or {})
    overrides.update({"allocator": allocator, "nss": nss, "shadow_estimator": shadow_estimator})
    ctrl = build_controller(scenario, overrides)
    plant, sensors = build_plant(scenario, seed)
    dt = ctrl.cfg.dt_s
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    faults = sorted(scenario.faults, key=lambda f: f.t_s)
    commands = sorted(scenario.commands, key=lambda c: c.t_s)
    fi = ci = 0
    rec_p, rec_c = TraceRecorder(), TraceRecorder()
    prog = _Progress(duration, sys.stderr.isatty() if progress is None else progress)
    crash_t = None
    first_use_s = warm_up(scenario) if warm else 0.0  # kernel loading: not in the wall time
    pacer = GcPacer()  # no cyclic-GC pass inside a step (the trace lists grow all run)
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t_s = k * dt
        t_us = int(round(t_s * 1e6))
        while fi < len(faults) and faults[fi].t_s <= t_s + 1e-9:
            plant.set_effectiveness(faults[fi].rotor, faults[fi].effectiveness)
            fi += 1
        while ci < len(commands) and commands[ci].t_s <= t_s + 1e-9:
            c = commands[ci]
            ctrl.set_position_command(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
            ci += 1
        imu, att, gps = sensors.sample(plant, t_us)
        u = ctrl.step(imu, att, gps)
        rec_p.append(plant_row(plant, t_s, u, sensors))
        rec_c.append(controller_row(ctrl, t_s))
        if k == n_steps:
            break
        plant.step(u, dt)
        pacer.tick()
        if plant.crashed and crash_t is None:
            crash_t = t_s
        if crash_t is not None and t_s - crash_t > CRASH_GRACE_S:
            break
        prog.update(t_s)
    prog.close()
    pacer.close()
    wall = time.perf_counter() - wall0
    tr = rec_p.arrays()
    tr.update({k: v for k, v in rec_c.arrays().items() if k != "t_s"})
    sim_time = float(tr["t_s"][-1])
    meta = {
        "scenario": scenario.name,
        "seed": seed,
        "allocator": ctrl.cfg.allocator,
        "nss": ctrl.cfg.nss,
        "crashed": bool(plant.crashed),
        "wall_time_s": wall,
        "warm_up_s": first_use_s,
        "realtime_factor": sim_time / wall if wall > 0 else None,
        "allocator_stats": dict(getattr(ctrl.allocator, "stats", {}) or {}),
    }
    if plant.crashed:
        meta["crash"] = [e for e in plant.events if e.get("kind") == "crash"][:1]
    summary = summarize(tr, scenario, meta)
    if out_dir is not None:
        write_run(out_dir, tr, summary)
    return tr, summary


def write_run(out_dir, trace: dict, summary: dict) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_trace(out / "trace.npz", trace)
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
