"""Command-line arguments shared by every entry point (`hexftc sim`, `launch`, `plant`,
`companion`, ...): one definition per option, and argument types that turn untrusted text into
a clear one-line error (argparse exits with code 2), never a traceback."""

from __future__ import annotations

import argparse

from hexftc.model.config import MAX_DURATION_S

DEFAULT_PORT_BASE = 14600  # plant N, companion N+1, plant's ground-station socket N+2


def duration_s(text: str) -> float:
    """A positive duration in seconds, at most MAX_DURATION_S (as a scenario's duration_s)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and x <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(
            f"{text!r} must be a duration in seconds, > 0 and <= {MAX_DURATION_S:.0f}"
        )
    return x


def seed(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed {text!r} is not an integer") from None
    if not 0 <= x < 2**32:
        raise argparse.ArgumentTypeError(f"seed {text!r} must be in [0, 2^32)")
    return x


def port_base(text: str) -> int:
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port base {text!r} is not an integer") from None
    if not 1024 <= x <= 65532:
        raise argparse.ArgumentTypeError(f"port base {text!r} must be in [1024, 65532]")
    return x


def add_scenario(p: argparse.ArgumentParser, optional: bool = True, what: str = "") -> None:
    if optional:
        p.add_argument(
            "scenario", nargs="?", default=None, help=f"scenario TOML{what} (default: paper)"
        )
    else:
        p.add_argument("scenario", help="scenario TOML file (e.g. sitl/scenarios/paper.toml)")


def add_mode(p: argparse.ArgumentParser) -> None:
    """--lockstep (default) / --realtime."""
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="deterministic, as fast as the machine allows (default)",
    )
    mode.add_argument(
        "--realtime", dest="lockstep", action="store_false", help="plant on the wall clock"
    )


def add_port_base(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port-base",
        type=port_base,
        default=DEFAULT_PORT_BASE,
        help="UDP ports on 127.0.0.1: N (plant), N+1 (companion), N+2 (plant's GCS socket)",
    )


def add_factory(p: argparse.ArgumentParser) -> None:
    """Hidden: the module the shells take their core objects from (tests use stand-ins)."""
    p.add_argument("--factory", default=None, help=argparse.SUPPRESS)


def add_run_overrides(p: argparse.ArgumentParser) -> None:
    """--duration, --seed: override the scenario's."""
    p.add_argument("--duration", type=duration_s, default=None, help="s (default: scenario)")
    p.add_argument("--seed", type=seed, default=None, help="override the scenario's seed")


def add_controller_overrides(p: argparse.ArgumentParser, allocators) -> None:
    """--allocator (one of `allocators`), --no-nss: override the scenario's [controller]."""
    p.add_argument("--allocator", default=None, choices=list(allocators), help="allocator")
    p.add_argument(
        "--no-nss",
        dest="nss",
        action="store_false",
        default=None,
        help="estimator without null-space shaping",
    )


def link_loss_timeout_s(text: str) -> float:
    """Seconds without a companion command before the plant's failsafe (as [failsafe])."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < x <= 60:
        raise argparse.ArgumentTypeError(f"{text!r} must be a time in seconds, > 0 and <= 60")
    return x


def add_failsafe(p: argparse.ArgumentParser) -> None:
    """--link-loss-timeout: override the scenario's [failsafe] link_loss_timeout_s."""
    p.add_argument(
        "--link-loss-timeout",
        type=link_loss_timeout_s,
        default=None,
        metavar="S",
        help="real time: failsafe after S s without a companion command (default: the "
        "scenario's [failsafe] link_loss_timeout_s, 0.3; docs/failsafes.md)",
    )


def add_gcs(p: argparse.ArgumentParser, default_url: str) -> None:
    p.add_argument(
        "--gcs",
        action="append",
        default=None,
        metavar="URL",
        help=f"ground station to send telemetry to (repeatable; default {default_url}, "
        "'none' for no ground station)",
    )


def add_signing_key(p: argparse.ArgumentParser) -> None:
    """--signing-key FILE: MAVLink 2 signing (hexftc.link.security; the file, never the key)."""
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="sign every message and drop unsigned or wrongly signed ones; FILE (mode 600) "
        "holds a passphrase, the secret is its SHA-256 (as MAVProxy's `signing key`)",
    )
