"""5. The companion's 3 ms budget on a slower computer: the controller pinned to one core.

A child process pins itself to one CPU (`os.sched_setaffinity`, as `taskset -c 0`), records the
hover with rotor 3 failing (the controller bench's flight) and replays it as the companion
flies it: `command` (sensor samples -> motor command, the part the MAVLink node answers with)
then `learn` (the estimator, after the command is sent), timed apart. Per step the median over
the repeats (OS preemption out, the controller's own variation kept: GPS steps, the estimator's
recording rule), then median / p99 / max over the steps after the first second.

A CPU quota (a cgroup `cpu.max` of 25 % or 10 % of that core, as a companion computer that is
4x or 10x slower) is modelled as the equivalent slowdown: every step's CPU time divided by the
share (`QUOTAS`). A real quota is coarser (the CFS scheduler throttles in periods of ~100 ms,
so a step would wait whole periods) and needs the machine's cgroups, which the bench does not
touch; the scaled figure is the best case of such a board. margin = 3 ms - the scaled p99 (and
max) of the whole period: positive, the board keeps the period; the command's p99 scaled is the
sensor-to-motor latency it adds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from .common import PERIOD_MS, ROOT, SIZES, Size, pct

QUOTAS = (1.0, 0.25, 0.10)  # CPU share of the core left to the companion


def _stats(us: np.ndarray) -> dict:
    """us (repeats, steps): per-step median over repeats, then median / p99 / max (us)."""
    per_step = np.median(us, axis=0)
    return {"median": pct(per_step, 50), "p99": pct(per_step, 99), "max": float(per_step.max())}


def child(size_name: str) -> dict:
    """In the pinned process: command / whole-period times of the replayed flight (us)."""
    from hexftc.control.controller import build_controller
    from hexftc.link.gcpacer import GcPacer

    from .controller import failure_scenario, record

    cpus = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpus[0]})
    size = SIZES[size_name]
    t_fail, duration = size.t_fail_s, size.duration_s
    scn = failure_scenario(t_fail, duration)
    rec = record(scn)
    samples, commands = rec["samples"], rec["commands"]
    n, k0 = len(samples), int(round(1.0 / 0.003))
    repeats = size.repeats
    cmd, period = np.empty((repeats, n)), np.empty((repeats, n))
    clock = time.perf_counter_ns
    pacer = GcPacer()
    try:
        for r in range(repeats):
            ctrl = build_controller(scn, {"shadow_estimator": False})
            for k in range(n):
                if k in commands:
                    ctrl.set_position_command(*commands[k])
                t0 = clock()
                u = ctrl.command(*samples[k])
                t1 = clock()
                ctrl.learn()
                t2 = clock()
                cmd[r, k], period[r, k] = t1 - t0, t2 - t0
                if not np.array_equal(u, rec["u"][k]):
                    raise RuntimeError(f"replay diverged from the closed loop at step {k}")
                pacer.tick()
    finally:
        pacer.close()
    return {
        "cpu": cpus[0],
        "affinity": sorted(os.sched_getaffinity(0)),
        "steps": n - k0,
        "repeats": repeats,
        "command_us": _stats(cmd[:, k0:] / 1e3),
        "period_us": _stats(period[:, k0:] / 1e3),
    }


def bench_budget(size: Size) -> dict:
    """The child's times and, per quota, the scaled period and latency against 3 ms."""
    code = (
        "import json, sys; sys.path.insert(0, 'tools'); from tools.bench.budget import child; "
        f"print(json.dumps(child({size.name!r})))"
    )
    try:
        p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                           text=True, timeout=600, check=True)  # fmt: skip
        res = json.loads(p.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError) as exc:
        return {"reason": f"pinned replay failed: {exc}", "quotas": {}}
    per, cmd = res["period_us"], res["command_us"]
    res["quotas"] = {
        f"{q:g}": {
            "period_p99_ms": per["p99"] / q / 1e3,
            "period_max_ms": per["max"] / q / 1e3,
            "latency_p99_ms": cmd["p99"] / q / 1e3,
            "margin_p99_ms": PERIOD_MS - per["p99"] / q / 1e3,
            "margin_max_ms": PERIOD_MS - per["max"] / q / 1e3,
        }
        for q in QUOTAS
    }
    return res
