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
Ctrl-C (SIGINT) and SIGTERM stop both processes; each writes what it has, so the tlog stays
readable, and launch writes summary.json and trace.npz from it ("interrupted": true). The
children die with launch (Linux: PR_SET_PDEATHSIG -> SIGTERM, a clean stop), so they are never
orphaned, and launch stops them on its own errors too. Files of an earlier run in --out are
removed first; the last line names only the files this run wrote.

Exit code: 0 the scenario ran to its end (crashed or not: see summary.json); 2 bad input (one
line, nothing started: scenario, [controller], a port in use, a ground-station URL, --out);
130 / 143 stopped by SIGINT / SIGTERM; 1 a process died (killed, or exited on its own with
an error; named on stderr and in summary.json "processes"); else the plant's code (3 no
companion, 4 lockstep link timeout).
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import json
import os
import signal
import socket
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


OUTPUT_FILES = (
    "telemetry.tlog",
    "plant_trace.npz",
    "plant_stats.json",
    "companion_trace.npz",
    "companion_stats.json",
    "trace.npz",
    "summary.json",
)
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent():
    """A Popen preexec_fn: the child gets SIGTERM when launch dies (Linux), and exits at once
    if launch is already gone. None where prctl is not available."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the child
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def setup() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # launch died between fork and prctl
            os._exit(1)

    return setup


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
    """The two processes: started with `_die_with_parent`, supervised, always stopped on the
    way out (normal end, SIGINT/SIGTERM to launch, or launch's own error). While it is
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
        self.procs[name] = subprocess.Popen(cmd, env=env, preexec_fn=_die_with_parent())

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
    except OSError as exc:
        return f"--out {out}: {exc.strerror or exc}"
    if not os.access(out, os.W_OK | os.X_OK):
        return f"--out {out}: not writable"
    return None


def _failsafes(*stats: dict) -> list[dict]:
    """Failsafe activations / recoveries (event kinds "failsafe_*") of the processes, by time."""
    evs = [e for st in stats for e in st.get("events", []) or [] if isinstance(e, dict)]
    fs = [e for e in evs if str(e.get("kind", "")).startswith("failsafe_")]
    return sorted(fs, key=lambda e: e.get("t_s") or 0.0)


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
    """Run the pair; the exit code of the module docstring (0 scenario ran to its end, 2 bad
    input before anything starts, 130 / 143 SIGINT / SIGTERM, 1 a process died)."""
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
        "crashed": bool(ps.get("crashed", False)),
        "wall_time_s": wall,
        "realtime_factor": ps.get("realtime_factor"),
        "interrupted": interrupted,
        "signal": signal.Signals(kids.signum).name if interrupted else None,
    }
    summary = merge_outputs(out, factory, scenario, meta, prov)
    summary["transport"] = {
        k: meta[k]
        for k in ("transport", "mode", "wall_time_s", "realtime_factor", "interrupted", "signal")
    }
    summary["link"] = link_summary(ps, cs)
    summary.setdefault("failsafes", []).extend(_failsafes(ps, cs))
    summary["failsafes"].sort(key=lambda e: e.get("t_s") or 0.0)
    summary["processes"] = kids.report()
    summary["provenance"] = prov
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    kids.restore()  # a signal while merging and writing only stopped the figures
    if kids.signum is not None and not interrupted:
        interrupted, rc = True, 128 + kids.signum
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
    if args.factory is None and (out / "trace.npz").exists() and not interrupted:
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
