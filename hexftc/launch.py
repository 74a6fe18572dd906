"""`hexftc launch`: run the MAVLink SITL pair (plant + companion) through a scenario.

Starts `sitl.autopilot.node` and `hexftc.companion.process` as subprocesses
(`sys.executable -m ...`), waits for the plant to finish the scenario, stops the companion,
then writes into --out:
  telemetry.tlog   every MAVLink message both ways (written by the plant, the hub of the link)
  trace.npz        plant rows and controller rows merged by time (same keys as `hexftc sim`):
                   every row either process wrote, the other side's columns NaN where it
                   wrote none (the plant's fallback after the companion's death, ...)
  summary.json     `hexftc.analysis.metrics.summarize` of the trace (as `hexftc sim`) plus "link":
                   message counts, losses, resends, overruns, round-trip latency, jitter; and
                   "provenance" (`hexftc.outputs.provenance`: the plant's scenario and seed, the
                   companion's controller configuration, both compiled-path flags, code,
                   packages, machine), also in trace.npz as `provenance_json`.
Ctrl-C (SIGINT) and SIGTERM stop both processes; each writes what it has, so the tlog stays
readable, and launch writes summary.json and trace.npz from it ("interrupted": true). The
children die with launch (Linux: PR_SET_PDEATHSIG -> SIGTERM, a clean stop), so they are never
orphaned, and launch stops them on its own errors too. Files of an earlier run in --out are
removed first; the last line names only the files this run wrote.
The processes stream their traces (plant_trace.npy, companion_trace.npy: `hexftc.outputs.trace`)
and flush the tlog at least once per simulated and per wall second, so after either dies (kill
-9) launch still merges what they left into trace.npz and summary.json, marked
summary["incomplete"] = {"reason", "last_t_s"} (docs/data.md). Every file launch writes is
written atomically (`hexftc.outputs.files`).

Exit code: 0 the scenario ran to its end (crashed or not: see summary.json); 2 bad input (one
line, nothing started: scenario, [controller], a port in use, a ground-station URL, --out,
--signing-key); 130 / 143 stopped by SIGINT / SIGTERM; 1 a process died (killed, or exited on
its own with an error; named on stderr and in summary.json "processes") or the run is
incomplete; else the plant's code (3 no companion, 4 lockstep link timeout).
"""

from __future__ import annotations

from hexftc.model import startup  # first: this program's start-up runs without GC passes

# isort: split
import argparse
import errno
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hexftc import args as cli_args
from hexftc.analysis.metrics import failsafe_events, format_summary, summarize
from hexftc.companion.factory import load as load_factory
from hexftc.control.config import ALLOCATOR_NAMES
from hexftc.link import security, transport
from hexftc.model.lifetime import die_with_parent
from hexftc.outputs import provenance
from hexftc.outputs.files import jsonable, savez_atomic, write_json_atomic
from hexftc.outputs.trace import load_trace, merge_files

PLANT_TRACE = "plant_trace.npy"  # streamed by the plant process
COMPANION_TRACE = "companion_trace.npy"  # streamed by the companion process
# A companion restarted by hand into the run (`hexftc companion ... --trace DIR/
# companion_trace.1.npy`): its rows join the record too (merge_outputs).
COMPANION_PARTS = "companion_trace.*.npy"
COMPLETE_EXITS = ("completed", "crashed")  # plant exit reasons of a run that reached its end


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p)
    p.add_argument("--out", required=True, help="output directory")
    cli_args.add_mode(p)
    cli_args.add_gcs(p, transport.DEFAULT_GCS_URL)
    cli_args.add_run_overrides(p)
    cli_args.add_port_base(p)
    cli_args.add_failsafe(p)
    cli_args.add_controller_overrides(p, ALLOCATOR_NAMES)
    p.add_argument("--no-figures", action="store_true", help="do not draw figures and report")
    cli_args.add_signing_key(p)
    cli_args.add_factory(p)


def _commands(args, out: Path) -> tuple[list[str], list[str]]:
    py = sys.executable
    common = ["--port-base", str(args.port_base)]
    if args.factory is not None:
        common += ["--factory", args.factory]
    common.append("--lockstep" if args.lockstep else "--realtime")
    if getattr(args, "signing_key", None) is not None:  # the file's path, never the key
        common += ["--signing-key", str(Path(args.signing_key).resolve())]
    if args.scenario is not None:
        common.insert(0, str(args.scenario))
    plant = [py, "-m", "sitl.autopilot.node", *common]
    plant += ["--tlog", str(out / "telemetry.tlog"), "--trace", str(out / PLANT_TRACE)]
    plant += ["--stats", str(out / "plant_stats.json")]
    for url in args.gcs or [transport.DEFAULT_GCS_URL]:
        plant += ["--gcs", url]
    if args.duration is not None:
        plant += ["--duration", repr(float(args.duration))]
    if args.seed is not None:
        plant += ["--seed", str(args.seed)]
    if args.link_loss_timeout is not None:
        plant += ["--link-loss-timeout", repr(float(args.link_loss_timeout))]
    comp = [py, "-m", "hexftc.companion.process", *common]
    comp += ["--trace", str(out / COMPANION_TRACE)]
    comp += ["--stats", str(out / "companion_stats.json")]
    if args.allocator is not None:
        comp += ["--allocator", args.allocator]
    if args.nss is False:
        comp.append("--no-nss")
    return plant, comp


OUTPUT_FILES = (
    "telemetry.tlog",
    PLANT_TRACE,
    "plant_stats.json",
    COMPANION_TRACE,
    "companion_stats.json",
    "trace.npz",
    "summary.json",
)


def _exit_text(rc: int | None) -> str:
    if rc is None:
        return "running"
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


class _Children:
    """The two processes: started with `die_with_parent` (SIGTERM), supervised, always stopped
    on the way out (normal end, SIGINT/SIGTERM to launch, or launch's own error). While it is
    entered, SIGINT and SIGTERM only record the signal (`signum`): the loop stops the
    children, and launch still writes its files."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.exits: dict[str, tuple[int, float]] = {}  # name -> (returncode, wall s) unasked
        self.signum: int | None = None
        self.t0 = time.perf_counter()
        self._old: dict = {}

    def __enter__(self):
        def on_signal(signum, frame):  # noqa: ARG001
            if self.signum is None:
                self.signum = signum

        self._old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        sig = signal.SIGINT if self.signum is None else self.signum
        if "plant" in self.procs:
            _stop(self.procs["plant"], sig)  # the plant first: it owns the tlog
        for name, proc in self.procs.items():
            if name != "plant":
                _stop(proc, signal.SIGTERM)
        if exc[0] is not None:
            self.restore()

    def restore(self) -> None:
        """Back to the signal handlers launch had (call once its files are written)."""
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def start(self, name: str, cmd: list[str], env: dict) -> None:
        self.procs[name] = subprocess.Popen(
            cmd, env=env, preexec_fn=die_with_parent(signal.SIGTERM)
        )

    def wait(self, main: str = "plant", end_on_death: bool = False, poll_s: float = 0.05) -> None:
        """Until `main` exits or a stop signal arrives; says at once when a process dies;
        `end_on_death`: another process's death ends the run (main stopped cleanly)."""
        while self.signum is None:
            for name, proc in self.procs.items():
                rc = proc.poll()
                if rc is not None and name not in self.exits:
                    self.exits[name] = (rc, time.perf_counter() - self.t0)
                    if name != main or rc != 0:
                        how = "died" if name != main or rc < 0 else "exited"
                        print(
                            f"launch: {name} {how} ({_exit_text(rc)}) "
                            f"{self.exits[name][1]:.1f} s after the start",
                            file=sys.stderr,
                        )
            if main in self.exits:
                return
            if end_on_death and self.exits:
                print(f"launch: stopping the {main}", file=sys.stderr)
                return
            time.sleep(poll_s)

    def died(self, main: str = "plant") -> dict[str, str]:
        """name -> how, for every process that ended before launch asked it to: any other
        than `main`, and `main` if killed by a signal (`main` ending with its own code is
        the end of the run: that code is launch's)."""
        return {
            name: _exit_text(rc) for name, (rc, _) in self.exits.items() if name != main or rc < 0
        }

    def report(self) -> dict:
        """summary.json "processes": returncode and how each ended."""
        died = self.died()
        return {
            name: {
                "returncode": proc.returncode,
                "ended": _exit_text(proc.returncode),
                "died": name in died,
            }
            for name, proc in self.procs.items()
        }


def _preflight(args, out: Path) -> str | None:
    """One line on what would make a process fail at once (ports, URLs, --out), else None."""
    for url in args.gcs or []:
        if url.lower() != "none":
            try:
                transport.parse_udp_url(url)
            except ValueError as exc:
                return str(exc)
    base = int(args.port_base)
    for port in (base, base + 1, base + 2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            busy = exc.errno == errno.EADDRINUSE
            return f"port {port} is in use" if busy else f"port {port}: {exc.strerror or exc}"
        finally:
            s.close()
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in OUTPUT_FILES:  # an earlier run's files must not pass for this run's
            (out / name).unlink(missing_ok=True)
        for part in out.glob(COMPANION_PARTS):
            part.unlink(missing_ok=True)
    except OSError as exc:
        return f"--out {out}: {exc.strerror or exc}"
    if not os.access(out, os.W_OK | os.X_OK):
        return f"--out {out}: not writable"
    return None


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _event_time(e) -> float:
    return e.get("t_s", 0.0) if isinstance(e, dict) else 0.0


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def link_summary(plant_stats: dict, comp_stats: dict) -> dict:
    """The "link" block of summary.json from the two processes' statistics files."""
    return {"plant": plant_stats, "companion": comp_stats}


def merged_events(plant_stats: dict, comp_stats: dict) -> list[dict]:
    """The events both processes recorded (key "events" of their stats files), by time."""
    evs = list(plant_stats.pop("events", None) or []) + list(comp_stats.pop("events", None) or [])
    return sorted((e for e in evs if isinstance(e, dict) and "t_s" in e), key=lambda e: e["t_s"])


def run_provenance(scenario, seed, plant_part: dict | None, companion_part: dict | None) -> dict:
    """This process's code, packages and machine, then what the plant (scenario, seed, its
    compiled path) and the companion (controller configuration, its compiled path) reported;
    launch's own parse of the scenario stands in if the plant wrote none (interrupted)."""
    own = {"scenario": provenance.as_data(scenario), "seed": seed}
    return provenance.merge(provenance.base(), own, plant_part, companion_part)


def _part_problem(path: Path) -> str | None:
    """Why a process's streamed trace cannot be merged (None: it can)."""
    try:
        load_trace(path, keys=("t_s",))
    except FileNotFoundError:
        return f"{path.name} missing"
    except (OSError, ValueError, KeyError) as exc:
        return f"{path.name} unreadable: {exc!r}"
    return None


def companion_parts(out: Path) -> list[Path]:
    """The companion's streamed traces in DIR: companion_trace.npy, then those of companions
    restarted into the run (companion_trace.1.npy, ...), in the order of their numbers."""

    def number(p: Path) -> int:
        n = p.name[len("companion_trace.") : -len(".npy")]
        return int(n) if n.isdigit() else 1 << 30

    return [out / COMPANION_TRACE] + sorted(out.glob(COMPANION_PARTS), key=number)


def merge_outputs(out: Path, factory, scenario, meta: dict, prov: dict | None = None) -> dict:
    """Merge DIR/plant_trace.npy + DIR/companion_trace*.npy (every row either process wrote,
    by time: `merge_files`, an outer join) -> DIR/trace.npz (with `prov` as its provenance
    entry); summary dict. With one side only, trace.npz holds that side and the summary an
    "error"; with none, no trace.npz."""
    pp = out / PLANT_TRACE
    why_p = _part_problem(pp)
    parts = companion_parts(out)
    problems = [_part_problem(p) for p in parts]
    pcs = [p for p, why in zip(parts, problems, strict=True) if why is None]
    why_c = None if pcs else problems[0]
    if why_p and why_c:
        return {"error": f"no trace: {why_p}; {why_c}"}
    if why_p or why_c:
        tr = load_trace(pcs[0] if why_p else pp)
    else:
        tr = merge_files(pp, pcs)
    extra = {} if prov is None else {provenance.TRACE_KEY: provenance.trace_entry(prov)}
    try:
        savez_atomic(out / "trace.npz", {**tr, **extra})
    except OSError as exc:
        return {"error": f"trace.npz not written: {exc!r}"}
    if why_p or why_c:
        return {"error": f"partial trace: {why_p or why_c}", "n_rows": len(tr["t_s"])}
    if len(tr["t_s"]) == 0:
        return {"error": "empty trace"}
    try:
        return getattr(factory, "summarize", summarize)(tr, scenario, meta)
    except Exception as exc:  # noqa: BLE001 - an interrupted run still gets a summary
        return {"error": f"no summary of the merged trace: {exc!r}"}


def _last_t_s(path: Path) -> float | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            t = z["t_s"]
            return float(t[-1]) if len(t) else None
    except (OSError, KeyError, ValueError):
        return None


def incomplete_reason(plant_rc: int, comp_rc: int | None, ps: dict, cs: dict) -> str | None:
    """Why the run's outputs do not cover the scenario (None: they do), from the processes'
    exit codes and statistics files (each written at its clean close only)."""
    why = []
    if plant_rc < 0:
        why.append(f"plant killed by signal {-plant_rc}")
    elif not ps:
        why.append(f"plant wrote no statistics (exit code {plant_rc})")
    elif ps.get("exit_reason") not in COMPLETE_EXITS:
        why.append(f"plant: {ps.get('exit_reason')}")
    if comp_rc is not None and comp_rc < 0:
        why.append(f"companion killed by signal {-comp_rc}")
    elif not cs:
        why.append(f"companion wrote no statistics (exit code {comp_rc})")
    return "; ".join(why) or None


def mark_incomplete(out: Path, summary: dict, reason: str | None) -> None:
    """summary["incomplete"] = {"reason", "last_t_s"} (last row of trace.npz) when reason."""
    if reason is None and "error" not in summary:
        return
    last = _last_t_s(out / "trace.npz")
    summary["incomplete"] = {
        "reason": reason or summary["error"],
        "last_t_s": last if last is None or math.isfinite(last) else None,
    }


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
    """Run the pair; the exit code of the module docstring (0 scenario ran to its end, 2 bad
    input before anything starts, 130 / 143 SIGINT / SIGTERM, 1 a process died)."""
    if security.refuse_bad_key(getattr(args, "signing_key", None), "hexftc launch"):
        return 2
    factory = load_factory(args.factory)
    scenario = _checked_scenario(factory, args)
    if scenario is None:
        return 2
    out = Path(args.out)
    problem = _preflight(args, out)
    if problem is not None:
        print(f"hexftc launch: {problem}", file=sys.stderr)
        return 2
    seed = scenario.seed if args.seed is None else int(args.seed)
    plant_cmd, comp_cmd = _commands(args, out)
    env = dict(os.environ)
    wall0 = time.perf_counter()
    with _Children() as kids:  # its signal handlers stay until summary.json is written
        kids.start("companion", comp_cmd, env)
        kids.start("plant", plant_cmd, env)
        # lockstep: nothing moves without the companion; real time: the plant's failsafe lands
        kids.wait("plant", end_on_death=args.lockstep)
    wall = time.perf_counter() - wall0
    refused = [name for name, (code, _) in kids.exits.items() if code == 2]
    if refused and kids.signum is None:  # a process refused its input (its one line above)
        kids.restore()
        print(f"hexftc launch: the {' and the '.join(refused)} refused the input", file=sys.stderr)
        return 2
    interrupted = kids.signum is not None
    died = kids.died()
    if interrupted:
        rc = 128 + kids.signum
    elif died:
        rc = 1
    else:
        rc = kids.procs["plant"].returncode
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
        "crashed": bool(ps.get("crashed", False)),  # the plant's judgement, its whole run
        "wall_time_s": wall,
        "realtime_factor": ps.get("realtime_factor"),
        "interrupted": interrupted,
        "signal": signal.Signals(kids.signum).name if interrupted else None,
        "events": merged_events(ps, cs),
    }
    crash = [e for e in ps.pop("contacts", None) or () if e.get("kind") == "crash"][:1]
    if crash:  # as hexftc sim reports it
        meta["crash"] = crash
    summary = merge_outputs(out, factory, scenario, meta, prov)
    rcs = kids.procs["plant"].returncode, kids.procs["companion"].returncode
    mark_incomplete(out, summary, incomplete_reason(*rcs, ps, cs))
    summary["transport"] = {
        k: meta[k]
        for k in ("transport", "mode", "wall_time_s", "realtime_factor", "interrupted", "signal")
    }
    summary["link"] = link_summary(ps, cs)
    summary.setdefault("failsafes", failsafe_events(meta["events"]))  # any factory's summary
    summary["processes"] = kids.report()
    summary["provenance"] = prov
    write_json_atomic(out / "summary.json", jsonable(summary))
    kids.restore()  # a signal while merging and writing only stopped the figures
    if kids.signum is not None and not interrupted:
        interrupted, rc = True, 128 + kids.signum
    if "incomplete" in summary:
        print(f"launch: incomplete run: {summary['incomplete']}", file=sys.stderr)
        if rc == 0:
            rc = 1
    if rc is not None and rc < 0:  # the plant was killed by a signal: 128 + signal
        rc = 128 - rc
    wrote = [n for n in ("summary.json", "trace.npz", "telemetry.tlog") if (out / n).exists()]
    how = ps.get("exit_reason", "no plant stats")
    if interrupted:
        how = f"stopped by {signal.Signals(kids.signum).name}"
    dead = "".join(f"; {name} died ({why})" for name, why in died.items())
    print(
        f"launch: {how}{dead}, sim {ps.get('sim_time_s', 0):.2f} s in {wall:.1f} s wall; "
        f"wrote {', '.join(f'{out}/{n}' for n in wrote)} (exit code {rc})",
        file=sys.stderr,
    )
    ok = (out / "trace.npz").exists() and "error" not in summary and not interrupted
    if args.factory is None and ok:
        print(format_summary(summary))
        if not args.no_figures:
            from hexftc.analysis.make import make_all

            make_all(out, vehicle=getattr(scenario, "vehicle", None))
            print(f"launch: figures and report in {out}/figures, report.html", file=sys.stderr)
    return rc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc launch", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    startup.done()
    return run_cli(args)


if __name__ == "__main__":
    raise SystemExit(main())
