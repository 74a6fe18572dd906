"""`hexftc figures DIR`: the paper's figures and the report for any run directory."""

from __future__ import annotations

import sys
from pathlib import Path

from hexftc.analysis import report
from hexftc.analysis.figures import make_figures
from hexftc.analysis.run import load_run
from hexftc.model.vehicle import Vehicle


def make_all(out_dir, vehicle: Vehicle | None = None, html: bool = True) -> list[Path]:
    """Figures into DIR/figures/, then DIR/report.md (and report.html). Returns every path."""
    run = load_run(out_dir, vehicle)
    figs = make_figures(run, Path(out_dir) / "figures")
    return list(figs.values()) + report.write_report(run, figs, html=html)


def add_arguments(parser) -> None:
    parser.add_argument("dir", help="run directory holding trace.npz and summary.json")
    parser.add_argument("--no-html", action="store_true", help="write report.md only")


def run_cli(args) -> int:
    try:
        paths = make_all(args.dir, html=not args.no_html)
    except ValueError as e:
        print(f"hexftc figures: {e}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0
