"""The `hexftc` command line.

hexftc sim SCENARIO.toml --out DIR      in-process closed loop (no sockets)
hexftc launch [SCENARIO] --out DIR      the MAVLink pair (plant + companion), the main job
hexftc plant / hexftc companion         the two MAVLink processes on their own
hexftc figures DIR                      the paper's figures and a report from a run
hexftc campaign SPEC.toml --out DIR     fault campaigns (local processes or a Dask cluster)
hexftc ardupilot SCENARIO --out DIR     ArduCopter SITL flies the scenario on our plant
hexftc ardupilot-physics SCENARIO       the plant as ArduPilot SITL's JSON physics, alone
hexftc airframe AIRFRAME                which total rotor failures an airframe survives (ACAI)
"""

from __future__ import annotations

from hexftc.model import startup  # first: this program's start-up runs without GC passes

# isort: split
import argparse
import importlib
import sys

# name -> module exposing add_arguments(parser) and run_cli(args) -> exit code
SUBCOMMANDS = {
    "sim": "hexftc.sim",
    "launch": "hexftc.launch",
    "plant": "sitl.autopilot.node",
    "companion": "hexftc.companion.process",
    "figures": "hexftc.analysis.make",
    "campaign": "hexftc.campaign.command",
    "ardupilot": "hexftc.ardupilot.driver",
    "ardupilot-physics": "sitl.ardupilot.physics",
    "airframe": "hexftc.analysis.controllability",
}


def _unavailable(name: str, exc: BaseException):
    def run(args) -> int:  # noqa: ARG001
        print(f"hexftc {name}: unavailable: {exc}", file=sys.stderr)
        return 2

    return run


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with `only` (a sub-command's name), only that sub-command's module is
    imported (`hexftc companion` loads neither the simulator nor the analysis)."""
    p = argparse.ArgumentParser(
        prog="hexftc", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    for name, module in SUBCOMMANDS.items():
        if only is not None and name != only:
            continue
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:  # listed anyway, with the reason (e.g. pymavlink missing)
            sp = sub.add_parser(name, help=f"(unavailable: {exc})", add_help=False)
            sp.add_argument("rest", nargs=argparse.REMAINDER)
            sp.set_defaults(func=_unavailable(name, exc))
            continue
        sp = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run_cli)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(first if first in SUBCOMMANDS else None).parse_args(argv)
    args.argv = list(argv)  # the command, to run it again (hexftc ardupilot --netns)
    startup.done()  # the subcommand's modules imported: the collector back on
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("hexftc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
