"""Compile (or load) every cached kernel once, before a test run or a campaign starts many
processes at once: each process that finds numba's cache cold compiles the kernels itself
(~40 s of CPU each on this machine), so a cold `make test` would compile them in both pytest
workers and in every early `hexftc launch` process.

    .venv/bin/python tools/warm_kernels.py     # prints the seconds it took (0.5 s when warm)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.model import jit  # noqa: E402
from hexftc.scenario import load_scenario  # noqa: E402
from hexftc.sim import warm_up  # noqa: E402


def main() -> int:
    t0 = time.perf_counter()
    for name in ("paper.toml", "octo_hover.toml"):  # the Firefly and an N = 8 vehicle
        warm_up(load_scenario(ROOT / "sitl" / "scenarios" / name))
    dt = time.perf_counter() - t0
    print(f"warm_kernels: {dt:.1f} s ({jit.describe()}, cache {jit.cache_dir()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
