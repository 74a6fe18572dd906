"""Where the companion process and `hexftc launch` get their core objects (the real ones).

A companion factory is a module exposing `load_scenario(path)`, `build_controller(scenario,
overrides)`, `TraceRecorder`, `controller_row`, and optionally `warm_up(scenario)` (run before
the first step) and `controller_config(scenario, overrides)` (launch validates the
`[controller]` table with it before it starts any process). Launch summarises the merged trace
with the factory's `summarize` if it has one, else `hexftc.analysis.metrics.summarize` (the
companion itself never analyses). The controller offers
`command(imu, att, gps) -> 6 floats` and `learn()` (the companion sends the command between the
two). The plant process's counterpart is `sitl.factory`. `--factory MODULE` (hidden option)
replaces both, so tests can run the transport with tiny stand-ins.
"""

from __future__ import annotations

import importlib

from hexftc.companion.warmup import warm_up_controller as warm_up
from hexftc.control.config import controller_config
from hexftc.control.controller import build_controller
from hexftc.outputs.trace import TraceRecorder, controller_row
from hexftc.scenario import load_scenario

NAME = "hexftc.companion.factory"
PLANT_FACTORY = "sitl.factory"


def load(name: str | None, default: str = NAME):
    """The factory module `name` (default: `default`)."""
    return importlib.import_module(name or default)


__all__ = [
    "NAME",
    "PLANT_FACTORY",
    "TraceRecorder",
    "build_controller",
    "controller_config",
    "controller_row",
    "load",
    "load_scenario",
    "warm_up",
]
