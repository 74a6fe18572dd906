"""Where the MAVLink shells get their core objects from (the real ones, by default).

A factory is a module exposing `load_scenario(path)`, `build_plant(scenario, seed) ->
(plant, sensors)`, `build_controller(scenario, overrides)`, `TraceRecorder`, `plant_row`,
`controller_row`, `merge_by_time`, `summarize`, and optionally `warm_up(scenario, controller,
plant)` (run before the first step). The controller offers `command(imu, att, gps) -> 6 floats`
and `learn()` (the companion sends the command between the two). The shells take `--factory
MODULE` (hidden option) so tests can run the transport with tiny stand-ins; by default they use
this module, which re-exports the objects `hexftc sim` uses, so both paths fly identical objects.
"""

from __future__ import annotations

import importlib
from pathlib import Path

DEFAULT_FACTORY = "hexftc.mavlink_factory"
PAPER_SCENARIO = Path(__file__).resolve().parent.parent / "sitl" / "scenarios" / "paper.toml"


def load(name: str | None):
    """The factory module `name` (default: this one)."""
    return importlib.import_module(name or DEFAULT_FACTORY)


def load_scenario(path):
    from sitl.scenario import load_scenario as _load

    return _load(path if path is not None else PAPER_SCENARIO)


def build_plant(scenario, seed):
    from hexftc.sim import build_plant as _build

    return _build(scenario, seed)


def warm_up(scenario, controller: bool = True, plant: bool = True) -> float:
    """Load (or compile) the compiled kernels before the first real step; seconds taken."""
    from hexftc.sim import warm_up as _warm

    return _warm(scenario, controller=controller, plant=plant)


def build_controller(scenario, overrides):
    from hexftc.sim import build_controller as _build

    return _build(scenario, overrides)


# The per-row functions run every 3 ms: re-exported directly, not wrapped.
from hexftc.metrics import summarize  # noqa: E402
from hexftc.trace import TraceRecorder, controller_row, merge_by_time, plant_row  # noqa: E402

__all__ = [
    "DEFAULT_FACTORY",
    "PAPER_SCENARIO",
    "TraceRecorder",
    "build_controller",
    "build_plant",
    "controller_row",
    "load",
    "load_scenario",
    "merge_by_time",
    "plant_row",
    "summarize",
    "warm_up",
]
