"""Where the companion process and `hexftc launch` get their core objects (the real ones).

A companion factory is a module exposing `load_scenario(path)`, `build_controller(scenario,
overrides)`, `TraceRecorder`, `controller_row`, and optionally `warm_up(scenario)` (run before
the first step); launch also uses its `summarize` (the merge by time is the real
`hexftc.outputs.trace.merge_files`, reading the streamed files), and, if present,
`controller_config(scenario, overrides)` to validate the `[controller]` table before it starts
any process. The controller offers
`command(imu, att, gps) -> 6 floats` and `learn()` (the companion sends the command between the
two). The plant process's counterpart is `sitl.factory`. `--factory MODULE` (hidden option)
replaces both, so tests can run the transport with tiny stand-ins.
"""

from __future__ import annotations

import importlib

from hexftc.control.config import controller_config
from hexftc.control.controller import build_controller
from hexftc.outputs.metrics import summarize
from hexftc.outputs.trace import TraceRecorder, controller_row, merge_by_time
from hexftc.warmup import warm_up_controller as warm_up
from sitl.scenario import load_scenario

NAME = "hexftc.link.factory"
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
    "merge_by_time",
    "summarize",
    "warm_up",
]
