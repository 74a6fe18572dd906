"""What the bench's parts share: paths, constants, percentiles, the cProfile summary."""

from __future__ import annotations

import json
import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"
PERIOD_MS = 3.0  # control period (ControllerConfig.dt_s)


@dataclass(frozen=True)
class Size:
    """How much each section measures: the full run, `--quick` (< 60 s) or `--smoke` (the
    tests: every figure computed the same way, on so little that the numbers mean nothing)."""

    name: str
    t_fail_s: float  # controller replays: rotor 3 fails at (s)
    duration_s: float  # ... and the flight ends at (s)
    repeats: int  # interleaved replays
    sim_s: float | None  # in-process paper scenario (None: the whole 140 s)
    profile_s: float  # its cProfile
    lockstep_s: float | None  # the MAVLink pair in lockstep (None: the whole scenario)
    lockstep_timeout_s: float
    realtime_s: float  # the pair in real time
    alloc_cases: tuple[int, int, int]  # allocation: cold cases, warm sequences, their length
    alloc_check_stride: int  # every k-th cold case against the reference solver
    compat_checks: int  # compatibility checks of warm demands
    probe_n: int  # speed probe iterations


SIZES = {
    "full": Size("full", 10.0, 25.0, 7, None, 10.0, None, 900.0, 30.0, (40, 4, 100), 8, 100,
                 20000),
    "quick": Size("quick", 3.0, 8.0, 3, 15.0, 3.0, 6.0, 120.0, 4.0, (4, 1, 40), 4, 24, 5000),
    "smoke": Size("smoke", 1.5, 5.5, 1, 2.0, 0.5, 1.0, 120.0, 1.5, (2, 1, 20), 2, 12, 1000),
}  # fmt: skip


def pct(x, q: float) -> float | None:
    """q-th percentile (linear; nearest rank above when x holds +inf, which cannot interpolate)."""
    x = np.asarray(x, dtype=float)
    if not x.size:
        return None
    return float(np.percentile(x, q, method="higher" if np.isinf(x).any() else "linear"))


def finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def top_functions(pr, n_steps: int, top: int) -> list:
    """The `top` functions of a cProfile.Profile by own time, per step (us) and calls per step."""
    import pstats

    rows = []
    for (file, line, func), (_cc, ncalls, tt, _ct, _callers) in pstats.Stats(pr).stats.items():
        rel = os.path.relpath(file, ROOT) if file.startswith(str(ROOT)) else file
        rows.append(
            {
                "function": f"{rel}:{line}({func})",
                "calls_per_step": ncalls / n_steps,
                "own_us_per_step": tt / n_steps * 1e6,
            }
        )
    rows.sort(key=lambda r: -r["own_us_per_step"])
    return rows[:top]


def fly_pair(comp: list, plant: list, out: Path, duration_s: float, tree: Path) -> tuple:
    """Fly a lockstep pair to the plant's end: `comp` and `plant` are the two processes'
    commands (without their output arguments), run in `tree` with it on PYTHONPATH; stats,
    traces and the tlog go to `out`. (plant stats, companion stats), the dicts of their files."""
    comp = [*comp, "--stats", str(out / "companion_stats.json"), "--trace", str(out / "c.npy")]
    plant = [*plant, "--stats", str(out / "plant_stats.json"), "--trace", str(out / "p.npy"),
             "--tlog", str(out / "t.tlog"), "--duration", str(duration_s)]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(tree))
    c = subprocess.Popen(comp, cwd=tree, env=env, stderr=subprocess.DEVNULL)
    try:
        subprocess.run(plant, cwd=tree, env=env, stderr=subprocess.DEVNULL, check=True)
    finally:
        c.terminate()
        c.wait(30)
    read = lambda name: json.loads((out / f"{name}_stats.json").read_text())  # noqa: E731
    return read("plant"), read("companion")
