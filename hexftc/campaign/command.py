"""Fault campaigns: every case of a spec, on local processes or a Dask cluster.

hexftc campaign SPEC.toml --out DIR [--workers N] [--dask tcp://HOST:PORT]

DIR/spec.toml        a copy of the spec            DIR/cases/CASE_ID.toml  one scenario per case
DIR/results/*.json   one per finished case          DIR/results.csv          one row per case
DIR/campaign.md, campaign.html, *_heatmap.png       the report (when every case is done)
DIR/errors/*.txt     cases that failed (retried by the next run)

Rerunning the same command skips the cases already done (docs/campaigns.md).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from hexftc.campaign.spec import SpecError, load_spec

EXIT_INTERRUPTED = 130


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers {text!r} is not an integer") from None
    if not 1 <= n <= 512:
        raise argparse.ArgumentTypeError(f"--workers {text!r} must be in [1, 512]")
    return n


def _address(text: str) -> str:
    scheme, sep, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if not sep or scheme not in ("tcp", "tls", "inproc", "ws", "wss") or not host:
        raise argparse.ArgumentTypeError(f"--dask {text!r}: expected tcp://HOST:PORT")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"--dask {text!r}: bad port")
    return text


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="campaign spec TOML (e.g. sitl/campaigns/envelope.toml)")
    p.add_argument("--out", required=True, help="output directory (resumable)")
    p.add_argument(
        "--workers",
        type=_workers,
        default=None,
        help=f"local worker processes (default: the core count, {os.cpu_count()})",
    )
    p.add_argument(
        "--dask",
        type=_address,
        default=None,
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786) instead",
    )
    p.add_argument("--no-report", action="store_true", help="results only (no md/html/png)")
    p.add_argument(
        "--arducopter",
        default=None,
        metavar="BIN",
        help='ArduCopter SITL binary for the estimator "arducopter" cases (default: '
        "$HEXFTC_ARDUCOPTER, else ../shared/ardupilot/arducopter beside the repository)",
    )


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class Progress:
    """A tqdm bar with ETA on a terminal; otherwise one line per 5 % (and at the end)."""

    def __init__(self, total: int, done: int, tty: bool | None = None) -> None:
        self.total, self.done, self.start = total, done, time.monotonic()
        self.flown = 0
        self.tty = sys.stderr.isatty() if tty is None else tty
        self.next_pct = 5 * (int(100 * done / total) // 5 + 1) if total else 100
        self.bar = None
        if self.tty and total:
            from tqdm import tqdm

            cols = shutil.get_terminal_size((100, 24)).columns  # a pty may report 0 columns
            self.bar = tqdm(
                total=total, initial=done, unit="case", ncols=min(cols, 120), desc="campaign"
            )

    def update(self) -> None:
        self.done += 1
        self.flown += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        pct = 100 * self.done / self.total
        if pct + 1e-9 >= self.next_pct or self.done == self.total:
            el = time.monotonic() - self.start
            left = self.total - self.done
            eta = el / self.flown * left if self.flown else 0.0
            _log(
                f"campaign: {self.done}/{self.total} cases ({pct:.0f} %), {el:.0f} s, "
                f"ETA {eta:.0f} s"
            )
            while self.next_pct <= pct + 1e-9:
                self.next_pct += 5

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _Sink:
    """Writes each finished case's result file as it arrives (the calling process only)."""

    def __init__(self, out: Path, progress: Progress) -> None:
        self.out, self.progress, self.errors = out, progress, 0

    def result(self, case, result: dict) -> None:
        from hexftc.campaign.results import make_row, write_result

        if result.get("case_sha256") != case.sha256:
            self.error(case, "result for another version of the case file")
            return
        row = make_row(case, result)
        write_result(self.out, case, result, row)
        err = self.out / "errors" / f"{case.case_id}.txt"
        if err.exists():
            err.unlink()
        self.progress.update()

    def error(self, case, text: str) -> None:
        self.errors += 1
        (self.out / "errors").mkdir(exist_ok=True)
        (self.out / "errors" / f"{case.case_id}.txt").write_text(text + "\n")
        _log(f"campaign: case {case.case_id} failed: {text}")


def _write_if_changed(path: Path, text: str) -> None:
    try:
        if path.read_text() == text:
            return
    except OSError:
        pass
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _arducopter_ready(cases, binary: str | None) -> str | None:
    """Where ArduCopter flies cases: its binary and parameter files checked before anything
    flies (one line on a problem), and $HEXFTC_ARDUCOPTER set to it for the workers."""
    from hexftc.campaign.spec import ARDUCOPTER

    if not any(c.inputs["estimator"] == ARDUCOPTER for c in cases):
        return None
    from hexftc.ardupilot import binary as apbin

    try:
        path = apbin.find_binary(binary)
        apbin.probe(path)
        apbin.find_params(path)
    except apbin.ArduPilotError as exc:
        return f"estimator {ARDUCOPTER}: {exc}"
    os.environ[apbin.ENV_BINARY] = str(path)  # the workers (forked after this) read it
    return None


def run_campaign(
    spec_path,
    out,
    workers: int | None = None,
    dask: str | None = None,
    report: bool = True,
    progress: bool | None = None,
    arducopter: str | None = None,
) -> int:
    """The whole command: 0 done, 1 some cases failed, 2 bad spec, 130 interrupted."""
    from hexftc.campaign.cases import generate_cases
    from hexftc.campaign.engine import Stopper, run_dask, run_local
    from hexftc.campaign.results import columns, load_result, write_csv
    from hexftc.campaign.spec import ARDUCOPTER

    try:
        spec = load_spec(spec_path)
        cases = generate_cases(spec)
    except SpecError as exc:
        _log(f"hexftc campaign: {exc}")
        return 2
    problem = _arducopter_ready(cases, arducopter)
    if problem is not None:
        _log(f"hexftc campaign: {problem}")
        return 2
    out = Path(out)
    try:
        (out / "cases").mkdir(parents=True, exist_ok=True)
        (out / "results").mkdir(exist_ok=True)
    except OSError as exc:
        _log(f"hexftc campaign: --out {out}: {exc.strerror or exc}")
        return 2
    _write_if_changed(out / "spec.toml", spec.text)
    for c in cases:
        _write_if_changed(out / "cases" / f"{c.case_id}.toml", c.toml)
    todo = [c for c in cases if load_result(out, c) is None]
    workers = workers or os.cpu_count() or 1
    engine = f"dask {dask}" if dask else f"{workers} local worker process(es)"
    _log(
        f"campaign {spec.name}: {len(cases)} cases, {len(cases) - len(todo)} already done, "
        f"{len(todo)} to fly on {engine}"
    )
    prog = Progress(len(cases), len(cases) - len(todo), tty=progress)
    sink = _Sink(out, prog)
    t0 = time.perf_counter()
    with Stopper(_log) as stopper:
        try:
            if dask:
                run_dask(todo, dask, sink, stopper)
            else:
                run_local(todo, workers, sink, stopper)
        except OSError as exc:  # e.g. no scheduler at the address
            prog.close()
            _log(f"hexftc campaign: {engine}: {exc}")
            return 2
        finally:
            prog.close()
    elapsed = time.perf_counter() - t0
    rows = [r for r in (load_result(out, c) for c in cases) if r is not None]
    flies_ap = any(c.inputs["estimator"] == ARDUCOPTER for c in cases)
    write_csv(out / "results.csv", rows, columns(spec.present, flies_ap))
    complete = len(rows) == len(cases)
    _log(
        f"campaign {spec.name}: {len(rows)}/{len(cases)} cases in {out / 'results.csv'} "
        f"({prog.flown} flown in {elapsed:.1f} s)"
    )
    if complete and report:
        from hexftc.campaign.report import write_report
        from hexftc.campaign.results import read_csv

        meta = {
            "name": spec.name,
            "spec": str(spec_path),
            "base": str(spec.model.campaign.base),
            "duration_s": spec.duration_s,
            "engine": engine,
            "elapsed_s": elapsed,
        }
        paths = write_report(out, read_csv(out / "results.csv"), meta)
        _log(f"campaign {spec.name}: report {paths[0]} and {paths[1].name}")
    if stopper.stopping and not complete:
        _log("campaign: interrupted; run the same command again to resume")
        return EXIT_INTERRUPTED
    if sink.errors or not complete:
        _log(f"campaign: {len(cases) - len(rows)} cases without results (see {out / 'errors'})")
        return 1
    return 0


def run_cli(args) -> int:
    if args.dask and args.workers:
        _log("hexftc campaign: --workers is for the local pool; with --dask the cluster decides")
        return 2
    if args.dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            _log("hexftc campaign: --dask needs dask.distributed: pip install 'hexftc[campaign]'")
            return 2
    return run_campaign(
        args.spec,
        args.out,
        args.workers,
        args.dask,
        report=not args.no_report,
        arducopter=args.arducopter,
    )


__all__ = ["add_arguments", "run_campaign", "run_cli"]
