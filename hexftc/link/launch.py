"""`hexftc launch`: run the MAVLink SITL pair (plant + companion) through a scenario.

Starts `sitl.autopilot.node` and `hexftc.link.companion` as subprocesses (`sys.executable -m ...`),
waits for the plant to finish the scenario, stops the companion, then writes into --out:
  telemetry.tlog   every MAVLink message both ways (written by the plant, the hub of the link)
  trace.npz        plant rows and controller rows merged by time (same keys as `hexftc sim`)
  summary.json     `hexftc.outputs.metrics.summarize` of the trace (as `hexftc sim`) plus "link":
                   message counts, losses, resends, overruns, round-trip latency, jitter; and
                   "provenance" (`hexftc.outputs.provenance`: the plant's scenario and seed, the
                   companion's controller configuration, both compiled-path flags, code,
                   packages, machine), also in trace.npz as `provenance_json`.
Ctrl-C stops both processes; each writes what it has, so the tlog stays readable.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hexftc import args as cli_args
from hexftc.control.allocation import ALLOCATORS
from hexftc.link import transport
from hexftc.link.factory import load as load_factory
from hexftc.outputs import provenance
from hexftc.outputs.metrics import format_summary, jsonable


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p)
    p.add_argument("--out", required=True, help="output directory")
    cli_args.add_mode(p)
    cli_args.add_gcs(p, transport.DEFAULT_GCS_URL)
    cli_args.add_run_overrides(p)
    cli_args.add_port_base(p)
    cli_args.add_failsafe(p)
    cli_args.add_controller_overrides(p, ALLOCATORS)
    p.add_argument("--no-figures", action="store_true", help="do not draw figures and report")
    cli_args.add_factory(p)


def _commands(args, out: Path) -> tuple[list[str], list[str]]:
    py = sys.executable
    common = ["--port-base", str(args.port_base)]
    if args.factory is not None:
        common += ["--factory", args.factory]
    common.append("--lockstep" if args.lockstep else "--realtime")
    if args.scenario is not None:
        common.insert(0, str(args.scenario))
    plant = [py, "-m", "sitl.autopilot.node", *common]
    plant += ["--tlog", str(out / "telemetry.tlog"), "--trace", str(out / "plant_trace.npz")]
    plant += ["--stats", str(out / "plant_stats.json")]
    for url in args.gcs or [transport.DEFAULT_GCS_URL]:
        plant += ["--gcs", url]
    if args.duration is not None:
        plant += ["--duration", repr(float(args.duration))]
    if args.seed is not None:
        plant += ["--seed", str(args.seed)]
    if args.link_loss_timeout is not None:
        plant += ["--link-loss-timeout", repr(float(args.link_loss_timeout))]
    comp = [py, "-m", "hexftc.link.companion", *common]
    comp += ["--trace", str(out / "companion_trace.npz")]
    comp += ["--stats", str(out / "companion_stats.json")]
    if args.allocator is not None:
        comp += ["--allocator", args.allocator]
    if args.nss is False:
        comp.append("--no-nss")
    return plant, comp


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def link_summary(plant_stats: dict, comp_stats: dict) -> dict:
    """The "link" block of summary.json from the two processes' statistics files."""
    return {"plant": plant_stats, "companion": comp_stats}


def run_provenance(scenario, seed, plant_part: dict | None, companion_part: dict | None) -> dict:
    """This process's code, packages and machine, then what the plant (scenario, seed, its
    compiled path) and the companion (controller configuration, its compiled path) reported;
    launch's own parse of the scenario stands in if the plant wrote none (interrupted)."""
    own = {"scenario": provenance.as_data(scenario), "seed": seed}
    return provenance.merge(provenance.base(), own, plant_part, companion_part)


def merge_outputs(out: Path, factory, scenario, meta: dict, prov: dict | None = None) -> dict:
    """Merge DIR/plant_trace.npz + DIR/companion_trace.npz -> DIR/trace.npz (with `prov` as
    its provenance entry); summary dict."""
    summary: dict = {}
    try:
        with np.load(out / "plant_trace.npz") as zp, np.load(out / "companion_trace.npz") as zc:
            tp = {k: zp[k] for k in zp.files}
            tc = {k: zc[k] for k in zc.files}
        tr = factory.merge_by_time(tp, tc)
        extra = {} if prov is None else {provenance.TRACE_KEY: provenance.trace_entry(prov)}
        np.savez_compressed(out / "trace.npz", **tr, **extra)
        if len(tr.get("t_s", ())) > 0:
            summary = factory.summarize(tr, scenario, meta)
        else:
            summary = {"error": "empty trace"}
    except Exception as exc:  # noqa: BLE001 - an interrupted run still gets a summary
        summary = {"error": f"no merged trace: {exc!r}"}
    return summary


def _checked_scenario(factory, args):
    """The scenario, its `[controller]` table validated with the CLI overrides (the
    factory's `controller_config`, as the companion will build it), before any process
    starts; None after printing one line on a bad file or setting."""
    try:
        scenario = factory.load_scenario(args.scenario)
    except (ValueError, OSError) as exc:  # ScenarioError: one line naming the file and field
        print(f"hexftc launch: {exc}", file=sys.stderr)
        return None
    check = getattr(factory, "controller_config", None)
    if check is not None:
        try:
            check(scenario, {"allocator": args.allocator, "nss": args.nss})
        except ValueError as exc:  # ControllerConfigError: `controller.x = v: why`
            where = getattr(scenario, "source", None)
            print(f"hexftc launch: {where + ': ' if where else ''}{exc}", file=sys.stderr)
            return None
    return scenario


def run_cli(args) -> int:
    """Run the pair; 0 if the scenario completed, else the plant's code (130 on Ctrl-C); 2
    with one line, before anything starts, on a bad scenario or controller setting."""
    factory = load_factory(args.factory)
    scenario = _checked_scenario(factory, args)
    if scenario is None:
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seed = scenario.seed if args.seed is None else int(args.seed)
    plant_cmd, comp_cmd = _commands(args, out)
    env = dict(os.environ)
    interrupted = False
    wall0 = time.perf_counter()
    comp = subprocess.Popen(comp_cmd, env=env)
    plant = subprocess.Popen(plant_cmd, env=env)
    rc = 0
    try:
        rc = plant.wait()
    except KeyboardInterrupt:
        interrupted = True
        _stop(plant, signal.SIGINT)
        rc = 130
    finally:
        _stop(plant, signal.SIGINT)
        _stop(comp, signal.SIGTERM)
    wall = time.perf_counter() - wall0
    ps = _read_json(out / "plant_stats.json")
    cs = _read_json(out / "companion_stats.json")
    prov = run_provenance(scenario, seed, ps.pop("provenance", None), cs.pop("provenance", None))
    meta = {
        "scenario": getattr(scenario, "name", None),
        "seed": seed,
        "allocator": cs.get("allocator"),
        "nss": cs.get("nss"),
        "transport": "mavlink",
        "mode": "lockstep" if args.lockstep else "realtime",
        "crashed": bool(ps.get("crashed", False)),
        "wall_time_s": wall,
        "realtime_factor": ps.get("realtime_factor"),
        "interrupted": interrupted,
    }
    summary = merge_outputs(out, factory, scenario, meta, prov)
    summary["transport"] = {
        k: meta[k] for k in ("transport", "mode", "wall_time_s", "realtime_factor", "interrupted")
    }
    summary["link"] = link_summary(ps, cs)
    summary["provenance"] = prov
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    if not interrupted:
        print(
            f"launch: {ps.get('exit_reason', '?')}, sim {ps.get('sim_time_s', 0):.2f} s in "
            f"{wall:.1f} s wall; {out}/summary.json, trace.npz, telemetry.tlog",
            file=sys.stderr,
        )
    if args.factory is None and (out / "trace.npz").exists():
        print(format_summary(summary))
        if not args.no_figures:
            from hexftc.outputs.make import make_all

            make_all(out, vehicle=getattr(scenario, "vehicle", None))
            print(f"launch: figures and report in {out}/figures, report.html", file=sys.stderr)
    return rc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc launch", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
