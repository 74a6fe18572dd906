"""Where the companion process and `hexftc launch` get their core objects (the real ones).

A companion factory is a module exposing `load_scenario(path)`, `build_controller(scenario,
overrides)`, `TraceRecorder`, `controller_row`, and optionally `warm_up(scenario)` (run before
the first step), `controller_values` with its `controller_layout` (flat trace rows, no dict per
period: `hexftc.outputs.trace`; `controller_writer`: those rows written in place, compiled) and
`controller_config(scenario, overrides)` (launch validates the `[controller]` table with it
before it starts any process). Launch summarises the merged trace with the factory's
`summarize` if it has one, else `hexftc.analysis.metrics.summarize` (the companion itself never
analyses). The controller offers `command(imu, att, gps) -> 6 floats` and `learn()` (the
companion sends the command between the two). The plant process's counterpart is
`sitl.factory`. `--factory MODULE` (hidden option) replaces both, so tests can run the
transport with tiny stand-ins.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from hexftc.control.config import controller_config
from hexftc.model import lazy
from hexftc.scenario import load_scenario

if TYPE_CHECKING:  # at run time: module __getattr__ below
    from hexftc.companion.warmup import warm_up_controller as warm_up
    from hexftc.control.controller import build_controller
    from hexftc.outputs.trace import (
        TraceRecorder,
        controller_layout,
        controller_row,
        controller_values,
        controller_writer,
    )

NAME = "hexftc.companion.factory"
PLANT_FACTORY = "sitl.factory"
# The controller's side, imported when first asked for: launch reads the scenario and the
# [controller] table from here, and loads neither the controller nor numba (~0.8 s of CPU).
_LAZY = {
    "build_controller": ("hexftc.control.controller", "build_controller"),
    "warm_up": ("hexftc.companion.warmup", "warm_up_controller"),
    "TraceRecorder": ("hexftc.outputs.trace", "TraceRecorder"),
    "controller_row": ("hexftc.outputs.trace", "controller_row"),
    "controller_values": ("hexftc.outputs.trace", "controller_values"),
    "controller_layout": ("hexftc.outputs.trace", "controller_layout"),
    "controller_writer": ("hexftc.outputs.trace", "controller_writer"),
}

__getattr__ = lazy.attributes(__name__, _LAZY)


def load(name: str | None, default: str = NAME):
    """The factory module `name` (default: `default`)."""
    return importlib.import_module(name or default)


__all__ = [
    "NAME",
    "PLANT_FACTORY",
    "TraceRecorder",
    "build_controller",
    "controller_config",
    "controller_layout",
    "controller_row",
    "controller_values",
    "controller_writer",
    "load",
    "load_scenario",
    "warm_up",
]
