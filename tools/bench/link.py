"""4. The MAVLink pair (`hexftc launch` on the paper scenario): lockstep speed; real time
overruns, period jitter and round-trip latency."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import PAPER, PERIOD_MS, ROOT, Size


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
    from hexftc.link import transport

    with tempfile.TemporaryDirectory(prefix="hexftc_bench_") as tmp:
        cmd = [sys.executable, "-m", "hexftc.cli", "launch", str(PAPER), "--out", tmp]
        cmd += ["--gcs", "none", "--port-base", str(transport.free_port_base()), f"--{mode}"]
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


def bench_lockstep(size: Size) -> dict:
    try:
        s = launch("lockstep", size.lockstep_s, size.lockstep_timeout_s)
    except Exception as exc:  # noqa: BLE001 - keep the schema, say why
        return {"realtime_factor": None, "reason": f"{exc}"}
    ps = s.get("link", {}).get("plant", {})
    cs = s.get("link", {}).get("companion", {})
    steps = cs.get("steps") or 0
    cpu_p, cpu_c = ps.get("cpu_time_s"), cs.get("cpu_time_s")
    return {
        "realtime_factor": ps.get("realtime_factor"),
        # CPU of each process per period, the flight proper: steadier than wall on a shared machine
        "plant_cpu_us_per_step": cpu_p / steps * 1e6 if cpu_p is not None and steps else None,
        "companion_cpu_us_per_step": cpu_c / steps * 1e6 if cpu_c is not None and steps else None,
        "sim_s": ps.get("sim_time_s"),
        "wall_s": ps.get("wall_time_s"),
        "wall_incl_startup_s": s["_wall_incl_startup_s"],
        "exit_reason": ps.get("exit_reason"),
        "round_trip_ms": ps.get("round_trip_ms"),
    }


def bench_realtime(size: Size) -> dict:
    null = {"overrun_fraction": None, "jitter_p99_ms": None, "latency_p99_ms": None}
    try:
        s = launch("realtime", size.realtime_s, 120.0)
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
