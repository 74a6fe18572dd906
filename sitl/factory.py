"""The plant process's default factory: where `hexftc plant` gets its core objects.

A plant factory is a module exposing `load_scenario(path)`, `build_plant(scenario, seed) ->
(plant, sensors)`, `TraceRecorder`, `plant_row`, and optionally `warm_up(scenario)` (run before
the first step) and `plant_values` with its `plant_layout` (flat trace rows, no dict per
period: `hexftc.outputs.trace`) and `plant_writer` (those rows written in place, compiled). The
shells take `--factory MODULE` (hidden option) so that tests can run the transport with tiny
stand-ins; this default re-exports the objects `hexftc sim` flies.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hexftc.model import lazy
from hexftc.outputs.trace import (
    TraceRecorder,
    plant_layout,
    plant_row,
    plant_values,
    plant_writer,
)
from hexftc.scenario import load_scenario

if TYPE_CHECKING:  # at run time: module __getattr__ below
    from sitl.build import build_plant
    from sitl.build import warm_up_plant as warm_up

NAME = "sitl.factory"
# The plant and its sensors (their kernels, numba: ~0.3 s of CPU) imported when first asked
# for, after the scenario was read: a bad scenario is named without them.
_LAZY = {"build_plant": ("sitl.build", "build_plant"), "warm_up": ("sitl.build", "warm_up_plant")}

__getattr__ = lazy.attributes(__name__, _LAZY)


__all__ = [
    "NAME",
    "TraceRecorder",
    "build_plant",
    "load_scenario",
    "plant_layout",
    "plant_row",
    "plant_values",
    "plant_writer",
    "warm_up",
]
