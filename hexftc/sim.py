"""`hexftc sim`: the in-process closed loop: plant + sensors + controller, no sockets.

The MAVLink pair builds its objects with the same `build_*` functions, so both paths fly the
same vehicle, sensors and controller. With an output directory the trace rows are streamed to
DIR/plant_trace.npy and DIR/controller_trace.npy during the flight (memory bounded, readable
after a kill: `hexftc.outputs.trace`), merged into DIR/trace.npz at the end and then removed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hexftc import args as cli_args
from hexftc.analysis.metrics import MetricsRecorder, format_summary, summarize
from hexftc.companion.warmup import warm_up_controller
from hexftc.control.config import ALLOCATOR_NAMES
from hexftc.control.controller import build_controller
from hexftc.link.gcpacer import GcPacer
from hexftc.outputs import provenance
from hexftc.outputs.files import jsonable, write_json_atomic
from hexftc.outputs.trace import (
    TraceRecorder,
    controller_layout,
    controller_writer,
    plant_layout,
    plant_writer,
    save_trace,
)
from hexftc.scenario.timeline import TIME_EPS_S, CrashClock, Timeline
from sitl.build import build_plant, warm_up_plant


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


def warm_up(scenario) -> float:
    """Load (or compile) the controller's and the plant's kernels before a run's first step;
    seconds taken (0.0 on the pure path)."""
    return warm_up_controller(scenario) + warm_up_plant(scenario)


@dataclass(frozen=True, slots=True)
class RunOptions:
    """How `run` flies a scenario (every field optional; None: the scenario's own value).

    seed, duration_s: override the scenario's. allocator, nss, shadow_estimator: controller
    settings that win over `controller_overrides` (the `[controller]` table's keys), except
    where None. progress: a progress bar on stderr (None: when stderr is a terminal).
    warm: run `warm_up` first (kernel loading outside the run's wall time; no effect on the
    flight); off only for profiles of an already warm process.
    trace=False (campaigns): record only the columns `summarize` reads (`MetricsRecorder`),
    returned as the trace; the flight and the summary's numbers are the same.
    stream (default: when out_dir is given, with the full trace): rows go to out_dir during
    the flight instead of memory (same arrays returned, read back at the end).
    provenance_base: `provenance.base()` (code, packages, machine) collected once by a
    caller that flies many runs in one process (a campaign worker: git takes 30-150 ms a run).
    """

    seed: int | None = None
    allocator: str | None = None
    nss: bool | None = None
    shadow_estimator: bool = True
    duration_s: float | None = None
    progress: bool | None = None
    controller_overrides: dict | None = None
    warm: bool = True
    trace: bool = True
    stream: bool | None = None
    provenance_base: dict | None = None

    def controller(self) -> dict:
        """The controller overrides: the table's keys, then the options that are given."""
        overrides = dict(self.controller_overrides or {})
        given = {"allocator": self.allocator, "nss": self.nss,
                 "shadow_estimator": self.shadow_estimator}  # fmt: skip
        overrides.update({k: v for k, v in given.items() if v is not None})
        return overrides


class _Recorder:
    """The rows of a run: the full trace (plant + controller rows, in memory or streamed to
    out_dir) or only what `summarize` reads."""

    def __init__(self, opts: RunOptions, out_dir, plant, sensors, ctrl) -> None:
        self.plant, self.sensors, self.ctrl = plant, sensors, ctrl
        stream = opts.trace and (out_dir is not None if opts.stream is None else bool(opts.stream))
        if stream and out_dir is None:
            raise ValueError("sim.run(stream=True) needs out_dir")
        self.parts = stream_parts(out_dir) if stream else (None, None)
        self.streaming = stream
        self.full = opts.trace
        if self.full:
            lays = plant_layout(plant.n_rotors), controller_layout(ctrl.n_rotors)
            parts = zip(self.parts, lays, strict=True)
            self.rec = tuple(TraceRecorder(p, layout=lay) for p, lay in parts)
            # compiled row writers (plant_values / controller_values where there are none)
            self._write_p = plant_writer(plant, sensors)
            self._write_c = controller_writer(ctrl)
        else:
            self.rec_m = MetricsRecorder(plant.n_rotors)
            self.rec = ()

    def append(self, t_s: float, u) -> None:
        if self.full:
            self._write_p(self.rec[0].next_row(), t_s, u)
            self._write_c(self.rec[1].next_row(), t_s)
        else:
            self.rec_m.append(self.plant, self.ctrl, t_s, self.sensors)

    def tick(self) -> None:  # streaming: one chunk write per step at most
        if self.streaming:
            for rec in self.rec:
                rec.tick()

    def arrays(self) -> dict:
        if not self.full:
            return self.rec_m.arrays()
        for rec in self.rec:
            rec.close()
        tr = self.rec[0].arrays()
        tr.update({k: v for k, v in self.rec[1].arrays().items() if k != "t_s"})
        return tr

    def remove_parts(self) -> None:  # merged into trace.npz: the streamed copies go
        for part in self.parts:
            if part is not None:
                part.unlink(missing_ok=True)


def run(scenario, out_dir: str | Path | None = None, opts: RunOptions | None = None, **kw):
    """Fly `scenario` in process. Returns (trace arrays, summary dict); writes them if out_dir.
    `opts` (a `RunOptions`) or its fields as keywords (`run(sc, duration_s=5.0)`).
    With `[controller] estimator_mode = "oracle"` the loop gives the controller the scenario's
    true effectiveness at each fault (`set_effectiveness_oracle`)."""
    opts = dataclasses.replace(opts or RunOptions(), **kw)
    seed = scenario.seed if opts.seed is None else int(opts.seed)
    ctrl = build_controller(scenario, opts.controller())
    plant, sensors = build_plant(scenario, seed)
    duration = scenario.duration_s if opts.duration_s is None else float(opts.duration_s)
    rec = _Recorder(opts, out_dir, plant, sensors, ctrl)
    prog = _Progress(duration, sys.stderr.isatty() if opts.progress is None else opts.progress)
    first_use_s = warm_up(scenario) if opts.warm else 0.0  # kernel loading: not in the wall time
    if opts.provenance_base is None:  # git, versions: not in the wall time
        prov = provenance.collect(scenario, seed, ctrl.cfg)
    else:
        mine = provenance.plant_part(scenario, seed), provenance.controller_part(ctrl.cfg)
        prov = provenance.merge(opts.provenance_base, *mine)
    wall0 = time.perf_counter()
    _fly(scenario, plant, sensors, ctrl, rec, duration, prog)
    wall = time.perf_counter() - wall0
    tr = rec.arrays()
    sim_time = float(tr["t_s"][-1])
    meta = {
        "scenario": scenario.name,
        "seed": seed,
        "allocator": ctrl.cfg.allocator,
        "nss": ctrl.cfg.nss,
        "estimator_mode": ctrl.cfg.estimator_mode,
        "crashed": bool(plant.crashed),
        "wall_time_s": wall,
        "warm_up_s": first_use_s,
        "realtime_factor": sim_time / wall if wall > 0 else None,
        "allocator_stats": dict(getattr(ctrl.allocator, "stats", {}) or {}),
    }
    if plant.crashed:
        meta["crash"] = [e for e in plant.events if e.get("kind") == "crash"][:1]
    # sensor-fault windows (the sensors') and the controller's answers, as the pair's stats carry
    meta["events"] = sorted([*sensors.events, *ctrl.events], key=lambda e: e["t_s"])
    summary = summarize(tr, scenario, meta)
    summary["provenance"] = prov
    if out_dir is not None:
        write_run(out_dir, tr, summary)
    rec.remove_parts()
    return tr, summary


def _fly(scenario, plant, sensors, ctrl, rec: _Recorder, duration_s: float, prog) -> None:
    """The closed loop: the timeline's events, sensors -> controller -> plant every dt, until
    duration_s or CRASH_GRACE_S after a crash."""
    dt = ctrl.cfg.dt_s
    n_steps = int(round(duration_s / dt))
    timeline = Timeline(scenario)
    crash = CrashClock()
    oracle = ctrl.cfg.estimator_mode == "oracle"
    pacer = GcPacer()  # no cyclic-GC pass inside a step (the trace lists grow all run)
    sample, step, append, plant_step = sensors.sample, ctrl.step, rec.append, plant.step
    for k in range(n_steps + 1):
        t_s = k * dt
        due = timeline.due(t_s)
        if due:
            for f in due.faults:
                plant.set_effectiveness(f.rotor, f.effectiveness)
            if oracle and due.faults:  # perfect fault detection: the truth from the onset on
                ctrl.set_effectiveness_oracle(scenario.effectiveness_at(t_s + TIME_EPS_S))
            for c in due.commands:
                ctrl.set_position_command(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
        imu, att, gps = sample(plant, int(round(t_s * 1e6)))
        u = step(imu, att, gps, getattr(sensors, "imu1", None))  # both IMUs: the vote
        append(t_s, u)
        if k == n_steps:
            break
        plant_step(u, dt)
        pacer.tick()
        rec.tick()
        if crash.ended(t_s, plant.crashed):
            break
        prog.update(t_s)
    prog.close()
    pacer.close()


def stream_parts(out_dir) -> tuple[Path, Path]:
    """DIR/plant_trace.npy, DIR/controller_trace.npy (DIR created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return out / "plant_trace.npy", out / "controller_trace.npy"


def write_run(out_dir, trace: dict, summary: dict) -> None:
    """DIR/trace.npz and DIR/summary.json (each atomically); the summary's provenance goes
    into both."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if "provenance" in summary:
        trace = {**trace, provenance.TRACE_KEY: provenance.trace_entry(summary["provenance"])}
    save_trace(out / "trace.npz", trace)
    write_json_atomic(out / "summary.json", jsonable(summary))


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p, optional=False)
    p.add_argument("--out", required=True, help="output directory (trace.npz, summary.json)")
    cli_args.add_controller_overrides(p, ALLOCATOR_NAMES)
    cli_args.add_run_overrides(p)
    p.add_argument("--no-figures", action="store_true", help="do not draw figures and report")


def run_cli(args) -> int:
    """`hexftc sim`: 0, or 2 with one line on a bad scenario or controller setting."""
    from hexftc.control.config import ControllerConfigError, controller_config
    from hexftc.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except (OSError, ScenarioError) as exc:
        print(f"hexftc sim: {exc}", file=sys.stderr)
        return 2
    try:  # the [controller] table, before the warm-up and the flight
        controller_config(scenario, {"allocator": args.allocator, "nss": args.nss})
    except ControllerConfigError as exc:
        print(f"hexftc sim: {scenario.source}: {exc}", file=sys.stderr)
        return 2
    try:
        _, summary = run(
            scenario,
            out_dir=args.out,
            seed=args.seed,
            allocator=args.allocator,
            nss=args.nss,
            duration_s=args.duration,
        )
    except ValueError as exc:  # invalid controller settings in the scenario
        print(f"hexftc sim: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    if not args.no_figures:
        from hexftc.analysis.make import make_all

        make_all(args.out, vehicle=scenario.vehicle)
    return 0
