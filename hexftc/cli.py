"""The `hexftc` command line.

hexftc sim SCENARIO.toml --out DIR      in-process closed loop (no sockets)
hexftc launch [SCENARIO] --out DIR      the MAVLink pair (plant + companion), the main job
hexftc plant / hexftc companion         the two MAVLink processes on their own
hexftc figures DIR                      the paper's figures and a report from a run
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

PAPER_SCENARIO = Path(__file__).resolve().parent.parent / "sitl" / "scenarios" / "paper.toml"


def _default_scenario() -> str:
    try:
        from importlib.resources import files

        return str(files("sitl") / "scenarios" / "paper.toml")
    except (ImportError, ModuleNotFoundError):
        return str(PAPER_SCENARIO)


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and x < 1e7):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive duration in seconds")
    return x


def _seed(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed {text!r} is not an integer") from None
    if not 0 <= x < 2**32:
        raise argparse.ArgumentTypeError(f"seed {text!r} must be in [0, 2^32)")
    return x


def _port_base(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port base {text!r} is not an integer") from None
    if not 1024 <= x <= 65532:
        raise argparse.ArgumentTypeError(f"port base {text!r} must be in [1024, 65532]")
    return x


# Argument types shared by every sub-command (untrusted input: a clear error, not a traceback).
arg_duration_s, arg_seed, arg_port_base = _positive_float, _seed, _port_base


def allocator_names() -> list[str]:
    from hexftc.allocation import ALLOCATORS

    return list(ALLOCATORS)


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (e.g. sitl/scenarios/paper.toml)")
    p.add_argument("--out", required=True, help="output directory (trace.npz, summary.json)")
    p.add_argument("--allocator", choices=allocator_names(), help="control allocator")
    p.add_argument("--no-nss", action="store_true", help="estimator without null-space shaping")
    p.add_argument("--seed", type=_seed, help="override the scenario's seed")
    p.add_argument("--duration", type=_positive_float, help="override the duration, s")
    p.add_argument("--no-figures", action="store_true", help="do not draw figures and report")


def run_sim(args) -> int:
    from hexftc import sim
    from sitl.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except (OSError, ScenarioError) as exc:
        print(f"hexftc sim: {exc}", file=sys.stderr)
        return 2
    try:
        _, summary = sim.run(
            scenario,
            out_dir=args.out,
            seed=args.seed,
            allocator=args.allocator,
            nss=False if args.no_nss else None,
            duration_s=args.duration,
        )
    except ValueError as exc:  # invalid controller settings in the scenario
        print(f"hexftc sim: {exc}", file=sys.stderr)
        return 2
    print_summary(summary)
    if not args.no_figures:
        from hexftc.figures import make_all

        make_all(args.out, vehicle=scenario.vehicle)
    return 0


def print_summary(s: dict) -> None:
    def f(x, fmt="{:.2f}"):
        return "-" if x is None else fmt.format(x)

    print(
        f"{s['scenario']}: seed {s['seed']}, allocator {s['allocator']}, nss {s['nss']}, "
        f"{s['duration_s']:.1f} s, crashed {s['crashed']}"
    )
    print(
        f"  position rmse {f(s['position_rmse_m'])} m, max error {f(s['max_position_error_m'])} m, "
        f"max yaw rate {f(s['max_yaw_rate_deg_s'], '{:.0f}')} deg/s, "
        f"controller step median {f(s['controller_step_us']['median'], '{:.0f}')} us"
    )
    for e in s["events"]:
        print(
            f"  t={e['t_s']:6.1f} s rotor {e['rotor']} -> {e['effectiveness']:.2f}: "
            f"alt loss {f(e['max_altitude_loss_m'])} m, drift {f(e['max_horizontal_drift_m'])} m, "
            f"recovery {f(e['recovery_time_s'], '{:.1f}')} s, "
            f"lam settle {f(e['lambda_hat_settle_time_s'], '{:.1f}')} s, "
            f"yaw {f(e.get('mean_yaw_rate_deg_s'), '{:.0f}')} deg/s"
        )
    print("  lam_hat final " + json.dumps([round(x, 3) for x in s["lambda_hat_final"]]))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hexftc", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sim", help="in-process closed-loop simulation")
    add_sim_arguments(s)
    s.set_defaults(func=run_sim)
    for name, module in (
        ("launch", "hexftc.launch"),
        ("plant", "sitl.mavlink_plant"),
        ("companion", "hexftc.companion"),
        ("figures", "hexftc.figures"),
    ):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError:
            continue
        if not hasattr(mod, "add_arguments"):
            continue
        sp = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("hexftc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
