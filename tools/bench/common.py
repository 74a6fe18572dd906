"""What the bench's parts share: paths, constants, percentiles, the cProfile summary."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"
PERIOD_MS = 3.0  # control period (ControllerConfig.dt_s)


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
