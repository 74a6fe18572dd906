"""Are two runs the same flight? Compares two trace.npz files (or run directories) key by key,
bit for bit (NaN equal to NaN), leaving out what measures the machine rather than the flight
(step timings, provenance). Exit 0 when identical, 1 with the differing keys listed.

    python tools/same_flight.py runs/a runs/b [--ignore KEY ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

MACHINE_KEYS = {"provenance_json", "controller_step_us", "learn_step_us", "command_step_us"}


def _load(path: Path) -> dict:
    p = path / "trace.npz" if path.is_dir() else path
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def differences(a: dict, b: dict, ignore=()) -> list[str]:
    """Lines naming each key that is missing on one side, of another shape, or differing (how
    many values)."""
    skip = MACHINE_KEYS | set(ignore)
    out = [f"{k}: only in {'first' if k in a else 'second'}" for k in sorted(set(a) ^ set(b))]
    for k in sorted((set(a) & set(b)) - skip):
        x, y = a[k], b[k]
        if x.shape != y.shape:
            out.append(f"{k}: shape {x.shape} != {y.shape}")
        elif not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            same = (x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y
            n = int(np.size(same) - np.count_nonzero(same))
            out.append(f"{k}: {n} of {np.size(same)} values differ")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--ignore", nargs="*", default=(), help="more keys to leave out")
    args = p.parse_args(argv)
    try:
        diff = differences(_load(args.a), _load(args.b), args.ignore)
    except (OSError, ValueError) as exc:
        print(f"same_flight: {exc}", file=sys.stderr)
        return 2
    for line in diff:
        print(line)
    print("same flight" if not diff else f"{len(diff)} keys differ")
    return 1 if diff else 0


if __name__ == "__main__":
    raise SystemExit(main())
