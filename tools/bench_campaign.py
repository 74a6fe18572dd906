"""Campaign benchmark (issue 12): flights per second on the local pool, 1 and 2 workers.

Usage: .venv/bin/python tools/bench_campaign.py [--spec FILE] [--sample N] [--full DIR]
                                                [--workers 1 2] [--json FILE]

1. speed-up: an even sample of N cases of the spec (every k-th case, so the mix of faults,
   crashes, estimators is the spec's) is flown with each --workers count on the local pool,
   results kept in memory; wall time from the first submission to the last result (pool start
   and the workers' kernel loading included: what a user waits for). From the workers'
   timelines (each result's pid, start and wall_s): the start-up (pool start and kernel
   loading, until a worker's first case starts), the workers' busy fraction, the mean gap
   between two cases of a worker (result hand-over and the parent's handling), the tail (the
   first idle worker to the end), the parent's CPU time; and the CPU time per case (what other
   jobs on the machine do not inflate much), from which the wall time on otherwise idle cores
   is projected: start-up + sum(cpu_s) / workers.
2. --full DIR: the whole spec with `hexftc campaign SPEC --out DIR` (the user's command,
   report included); DIR must not hold results of it (or the cases are skipped).

Targets (issue 12): the shipped envelope (>= 1,000 flights of 30 s) in <= 5 min on this 2-core
machine (>= 100x real time aggregated) and >= 1.8x from 1 to 2 workers. The load average is
printed before and after each measurement: other processes on the machine slow it down.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.campaign.cases import generate_cases  # noqa: E402
from hexftc.campaign.engine import Stopper, run_local  # noqa: E402
from hexftc.campaign.spec import load_spec  # noqa: E402

ENVELOPE = ROOT / "sitl" / "campaigns" / "envelope.toml"


class _Collect:
    def __init__(self) -> None:
        self.results, self.errors = [], []

    def result(self, case, result) -> None:
        self.results.append((case, result))

    def error(self, case, text) -> None:
        self.errors.append((case.case_id, text))


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        return "?"


def sample_speed(spec_path: Path, n: int, workers: list[int]) -> dict:
    spec = load_spec(spec_path)
    cases = generate_cases(spec)
    k = max(1, len(cases) // n)
    sample = cases[::k][:n]
    out = {"spec": str(spec_path), "cases_in_spec": len(cases), "sample": len(sample), "runs": []}
    out["forkserver_s"] = _start_forkserver()
    print(
        f"  forkserver started, kernels loaded in it: {out['forkserver_s']:.2f} s (once per "
        "campaign process; not in the runs below, which fork their workers from it)",
        flush=True,
    )
    for w in workers:
        load0 = _load()
        sink = _Collect()
        t0, m0, p0 = time.perf_counter(), time.monotonic(), time.process_time()
        with Stopper() as stop:
            run_local(sample, w, sink, stop)
        wall = time.perf_counter() - t0
        parent_cpu = time.process_time() - p0
        sim_s = sum(r["summary"]["duration_s"] for _, r in sink.results)
        case_s = sum(r["wall_s"] for _, r in sink.results)
        cpu_s = sum(r["cpu_s"] for _, r in sink.results)
        tl = _timeline([r for _, r in sink.results], m0, wall)
        run = {
            "workers": w,
            "wall_s": wall,
            "flights": len(sink.results),
            "errors": len(sink.errors),
            "flights_per_s": len(sink.results) / wall,
            "sim_s": sim_s,
            "realtime_factor": sim_s / wall,
            "mean_case_wall_s": case_s / max(1, len(sink.results)),
            "mean_case_cpu_s": cpu_s / max(1, len(sink.results)),
            "median_case_cpu_s": _median([r["cpu_s"] for _, r in sink.results]),
            "parent_cpu_s": parent_cpu,
            **tl,
            "idle_projection_s": tl["startup_s"] + cpu_s / w,
            "load_before": load0,
            "load_after": _load(),
        }
        out["runs"].append(run)
        print(
            f"  {w} worker(s): {run['flights']} flights ({sim_s:.0f} s flown) in {wall:.1f} s: "
            f"{run['flights_per_s']:.2f} flights/s, {run['realtime_factor']:.0f}x real time, "
            f"{run['mean_case_wall_s']:.2f} s per case in a worker "
            f"({run['mean_case_cpu_s']:.3f} s CPU, median {run['median_case_cpu_s']:.3f}); "
            f"load {load0} -> {run['load_after']}\n"
            f"    start-up {tl['startup_s']:.2f} s, workers busy {100 * tl['busy']:.0f} %, gap "
            f"between cases {1e3 * tl['mean_gap_s']:.1f} ms, tail {tl['tail_s']:.2f} s, parent "
            f"CPU {parent_cpu:.2f} s; on idle cores: {run['idle_projection_s']:.1f} s",
            flush=True,
        )
    if len(out["runs"]) >= 2:
        a, b = out["runs"][0], out["runs"][-1]
        out["speedup"] = a["wall_s"] / b["wall_s"]
        out["speedup_idle_projection"] = a["idle_projection_s"] / b["idle_projection_s"]
        print(
            f"  speed-up {a['workers']} -> {b['workers']} workers: {out['speedup']:.2f}x wall "
            f"(at the loads above); {out['speedup_idle_projection']:.2f}x projected on idle "
            "cores (start-up + CPU time / workers)"
        )
        full = out["cases_in_spec"] / b["flights_per_s"]
        out["projected_full_s"] = full
        print(f"  projected whole spec with {b['workers']} workers: {full:.0f} s")
        cpu = out["cases_in_spec"] * b["mean_case_cpu_s"] / b["workers"]
        out["projected_full_cpu_bound_s"] = cpu
        print(
            f"  ... on an otherwise idle machine (CPU time per case, {b['workers']} cores): "
            f"{cpu:.0f} s (+ {b['startup_s']:.1f} s start-up)"
        )
    return out


def _start_forkserver() -> float:
    """Start the local pool's forkserver with its preload (as `run_local` does) and wait until a
    worker can fork from it; seconds taken. So every measured run starts from the same state."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["hexftc.campaign.preload"])
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        ex.submit(os.getpid).result()
    return time.perf_counter() - t0


def _median(xs: list) -> float:
    xs = sorted(xs)
    n = len(xs)
    return 0.0 if not n else (xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2]))


def _timeline(results: list[dict], m0: float, wall: float) -> dict:
    """Start-up, busy fraction, gaps and tail from the results' (pid, t0, wall_s)."""
    by_pid: dict = {}
    for r in results:
        by_pid.setdefault(r["pid"], []).append((r["t0"] - m0, r["wall_s"]))
    if not by_pid:
        return {"startup_s": 0.0, "busy": 0.0, "mean_gap_s": 0.0, "tail_s": 0.0, "pids": 0}
    gaps, ends = [], []
    for cases in by_pid.values():
        cases.sort()
        gaps += [b[0] - (a[0] + a[1]) for a, b in zip(cases, cases[1:], strict=False)]
        ends.append(cases[-1][0] + cases[-1][1])
    busy = sum(w for cases in by_pid.values() for _, w in cases)
    return {
        "startup_s": min(c[0][0] for c in by_pid.values()),
        "busy": busy / (len(by_pid) * wall),
        "mean_gap_s": sum(gaps) / len(gaps) if gaps else 0.0,
        "tail_s": max(ends) - min(ends),
        "pids": len(by_pid),
    }


def full_run(spec_path: Path, out_dir: Path, workers: int) -> dict:
    load0 = _load()
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "hexftc.cli", "campaign", str(spec_path), "--out", str(out_dir)]
    r = subprocess.run(cmd + ["--workers", str(workers)], cwd=ROOT)
    wall = time.perf_counter() - t0
    res = {"returncode": r.returncode, "wall_s": wall, "load_before": load0, "load_after": _load()}
    csv = out_dir / "results.csv"
    if csv.exists():
        from hexftc.campaign.results import read_csv

        rows = read_csv(csv)
        spec = load_spec(spec_path)
        res["flights"] = len(rows)
        res["realtime_factor"] = len(rows) * spec.duration_s / wall
        res["worker_s"] = sum(x["wall_s"] for x in rows)
    print(f"  full: {json.dumps(res)}")
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", type=Path, default=ENVELOPE)
    p.add_argument("--sample", type=int, default=60, help="cases per speed-up run")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--full", type=Path, default=None, help="also run the whole spec into DIR")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    res = {
        "machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
        "commit": _commit(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    print(f"campaign bench at {res['commit']}, {res['machine']}, load {_load()}")
    if args.sample > 0:
        res["sample"] = sample_speed(args.spec, args.sample, args.workers)
    if args.full is not None:
        res["full"] = full_run(args.spec, args.full, max(args.workers))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
