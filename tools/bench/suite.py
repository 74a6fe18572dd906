"""The whole bench in order (controller, allocation, in-process sim, MAVLink pair), each section
timed for its CPU share; the results dict (issue-6 keys at the top level) and the command line."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from hexftc.outputs import provenance
from hexftc.outputs.files import jsonable

from .allocation import bench_allocation
from .budget import bench_budget
from .common import SIZES, Size
from .controller import bench_controller, bench_rotor_count
from .link import bench_lockstep, bench_realtime
from .longrun import long_run, trace_cost, trace_table
from .longrun import table as long_run_table
from .machine import CpuShare, git_commit, machine, speed_probe
from .report import markdown, table
from .sim import bench_sim

DESCRIPTION = (
    "Benchmark suite (issue 6): controller step time, allocation quality, simulation and link "
    "speed."
)
SCHEMA_KEYS = (
    "controller_step_us",
    "allocation",
    "sim_realtime_factor",
    "lockstep_realtime_factor",
    "realtime",
    "machine",
)


def _section(cpu: dict, name: str, fn, *args):
    """fn(*args), with the CPU share it got recorded as cpu[name]."""
    with CpuShare() as c:
        out = fn(*args)
    cpu[name] = c.value
    return out


def run(size: Size | str, mavlink: bool = True) -> dict:
    """The whole bench at `size` (a `Size` or its name: "full", "quick", "smoke")."""
    size = SIZES[size] if isinstance(size, str) else size
    wall0 = time.perf_counter()
    res = {"machine": machine(), "git_commit": git_commit(), "quick": size.name != "full",
           "size": size.name}  # fmt: skip
    res["provenance"] = provenance.collect()  # code, packages, machine, compiled path
    res["speed_probe_us"] = speed_probe(size.probe_n)
    res["load_start"] = list(os.getloadavg())
    cpu = res["cpu_share"] = {}
    res["controller"] = _section(cpu, "controller", bench_controller, size)
    res["load_after_controller"] = list(os.getloadavg())
    res["rotor_count"] = _section(cpu, "rotor_count", bench_rotor_count, size)
    res["budget"] = _section(cpu, "budget", bench_budget, size)
    res["allocation_detail"] = _section(cpu, "allocation", bench_allocation, size)
    res["sim"] = _section(cpu, "sim", bench_sim, size)
    if mavlink:
        res["lockstep"] = _section(cpu, "lockstep", bench_lockstep, size)
        res["realtime"] = _section(cpu, "realtime", bench_realtime, size)
    else:
        why = "skipped (--skip-mavlink)"
        res["lockstep"] = {"realtime_factor": None, "reason": why}
        res["realtime"] = {
            "overrun_fraction": None,
            "jitter_p99_ms": None,
            "latency_p99_ms": None,
            "reason": why,
        }
    res["load_end"] = list(os.getloadavg())
    res["speed_probe_end_us"] = speed_probe(size.probe_n)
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
    ap = argparse.ArgumentParser(prog="tools/bench.py", description=DESCRIPTION)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--quick", action="store_true", help="smaller everything (< 60 s)")
    ap.add_argument(
        "--smoke",
        action="store_true",
        help="tiny everything (the tests: every figure, numbers without meaning)",
    )
    ap.add_argument("--skip-mavlink", action="store_true", help="no `hexftc launch` runs")
    ap.add_argument("--markdown", help="write the targets table (docs/benchmarks.md) here")
    ap.add_argument(
        "--long-run",
        action="store_true",
        help="only the long lockstep hover: RSS growth of each process, output sizes",
    )
    ap.add_argument("--hours", type=float, default=1.0, help="--long-run: simulated hours")
    ap.add_argument("--keep", default=None, help="--long-run: keep the run's outputs in DIR")
    a = ap.parse_args(argv)
    if a.long_run:
        res = jsonable({"trace_cost": trace_cost(), **long_run(a.hours, keep=a.keep)})
        print(trace_table(res["trace_cost"]))
        print(long_run_table(res))
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
        return 0 if res["launch_rc"] == 0 else 1
    size = "smoke" if a.smoke else ("quick" if a.quick else "full")
    res = jsonable(run(size, mavlink=not a.skip_mavlink))
    print(table(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    if a.markdown:
        Path(a.markdown).write_text(markdown(res))
    return 0
