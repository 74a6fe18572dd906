"""hexftc airframe: which total rotor failures an airframe survives, in theory (Du et al.'s ACAI).

hexftc airframe AIRFRAME [--failures K] [--json FILE]

AIRFRAME is a shipped airframe (`firefly`, `quad_x`, ...) or an airframe file. Prints, for the
healthy airframe and every set of up to K (1 or 2, default 2) totally failed rotors, the ACAI in
(T, L, M, N) and in (T, L, M) (yaw given up), the verdict ("full", "yaw_free", "none"), the
smallest yaw moment left at T = m g, L = M = 0 and the steady spin it drives against the plant's
yaw damping (docs/airframes.md). --json writes the same as JSON. Bad input: one line, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from hexftc.analysis.acai import analyse
from hexftc.model import airframe as af
from hexftc.model.config import ConfigError
from hexftc.model.vehicle import Vehicle
from hexftc.outputs.files import write_json_atomic


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "airframe",
        help=f"a shipped airframe ({', '.join(af.shipped_airframes())}) or an airframe .toml file",
    )
    p.add_argument(
        "--failures",
        type=int,
        choices=(1, 2),
        default=2,
        metavar="K",
        help="rotors failed at once: every set of 1 (K = 1) or of 1 and 2 (K = 2, default)",
    )
    p.add_argument("--json", metavar="FILE", help="also write the report as JSON")


def load(airframe: str) -> tuple[Vehicle, str]:
    """(vehicle, name) of a shipped name or a file; ConfigError (one line) otherwise."""
    v = Vehicle(airframe=airframe)
    return v, airframe if af.is_name(airframe) else Path(airframe).stem


def _num(x, width: int, spec: str) -> str:
    return format("-" if x is None else format(x, spec), f">{width}")


def text(report: dict, description: str = "") -> str:
    """The report as a table (one row per failure set) and a per-size summary."""
    n = report["nominal"]
    lines = [
        f"airframe {report['airframe']}: {report['n_rotors']} rotors, hover thrust "
        f"{report['hover_thrust_N']:.3f} N" + (f" ({description})" if description else ""),
        f"healthy: acai_full {n['acai_full']:+.4f}  acai_yaw_free {n['acai_yaw_free']:+.4f}",
        "",
        f"{'failed':>8} {'acai_full':>10} {'acai_yaw_free':>13}  {'verdict':<8} "
        f"{'min |N| N m':>11} {'spin deg/s':>10}",
    ]
    for f in report["failures"]:
        n_min, spin = f["min_yaw_moment_N_m"], f["steady_yaw_rate_deg_s"]
        lines.append(
            f"{'+'.join(map(str, f['rotors'])):>8} {f['acai_full']:>+10.4f} "
            f"{f['acai_yaw_free']:>+13.4f}  {f['verdict']:<8} "
            f"{_num(n_min, 11, '.4g')} {_num(spin, 10, '.0f')}"
        )
    lines.append("")
    for k in sorted({len(f["rotors"]) for f in report["failures"]}):
        c = Counter(f["verdict"] for f in report["failures"] if len(f["rotors"]) == k)
        total = sum(c.values())
        parts = ", ".join(f"{c.get(v, 0)} {v}" for v in ("full", "yaw_free", "none"))
        lines.append(f"{k} failed: {total} sets: {parts}")
    return "\n".join(lines) + "\n"


def run_cli(args) -> int:
    try:
        vehicle, name = load(args.airframe)
    except ConfigError as e:
        print(f"hexftc airframe: {e}", file=sys.stderr)
        return 2
    report = analyse(vehicle, name, args.failures)
    sys.stdout.write(text(report, vehicle.description))
    if args.json:
        try:
            write_json_atomic(args.json, report)
        except OSError as e:
            print(f"hexftc airframe: {args.json}: cannot write: {e.strerror or e}", file=sys.stderr)
            return 2
    return 0
