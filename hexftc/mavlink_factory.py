"""Where the MAVLink shells get their core objects from (the real ones, by default).

A factory is a module exposing `load_scenario(path)`, `build_plant(scenario, seed) ->
(plant, sensors)`, `build_controller(scenario, overrides)`, `TraceRecorder`, `plant_row`,
`controller_row`, `merge_by_time`, `summarize`. The shells take `--factory MODULE` (hidden
option) so tests can run the transport with tiny stand-ins; by default they use this module,
which re-exports the objects `hexftc sim` uses, so both paths fly identical objects.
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


def build_controller(scenario, overrides):
    from hexftc.sim import build_controller as _build

    return _build(scenario, overrides)


def TraceRecorder():  # noqa: N802 - mirrors the class name
    from hexftc.trace import TraceRecorder as _T

    return _T()


def plant_row(plant, t_s, u_bar_applied, sensors=None):
    from hexftc.trace import plant_row as _row

    return _row(plant, t_s, u_bar_applied, sensors)


def controller_row(ctrl, t_s):
    from hexftc.trace import controller_row as _row

    return _row(ctrl, t_s)


def merge_by_time(plant_arrays, controller_arrays):
    from hexftc.trace import merge_by_time as _merge

    return _merge(plant_arrays, controller_arrays)


def summarize(trace_arrays, scenario, meta):
    from hexftc.metrics import summarize as _summarize

    return _summarize(trace_arrays, scenario, meta)
