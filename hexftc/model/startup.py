"""A program's start-up without CPython's cyclic garbage collector.

Starting a process (imports, numba, pydantic's schemas, kernels from the cache, the warm-up)
allocates hundreds of thousands of objects that live as long as the process; the collector's
passes over them find next to nothing to free. Without them a `hexftc launch` of its three
processes takes ~0.1 s less CPU (2.74 -> 2.62 s, medians of six 0.1 s hover launches; 2.53 s
with the collector off for the whole run).

A program module imports this module first (before anything else it imports). When that
module is the process's program (`python -m MODULE` for one of `PROGRAMS`, or the `hexftc`
console script) the collector is switched off; `done()` switches it back on once the start-up
is over (before a loop's `GcPacer`, which collects and freezes what start-up left). Imported
anywhere else (a test, a notebook, another program) nothing changes and `done()` does nothing.
"""

from __future__ import annotations

import gc
import os
import sys

PROGRAMS = ("hexftc.cli", "hexftc.launch", "hexftc.companion.process", "sitl.autopilot.node")


def _is_program() -> bool:
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None:
        return spec.name in PROGRAMS
    return bool(sys.argv) and os.path.basename(sys.argv[0]) == "hexftc"  # the console script


_held = _is_program() and gc.isenabled()
if _held:
    gc.disable()


def done() -> None:
    """The start-up is over: the collector back on (if this module switched it off)."""
    global _held
    if _held:
        _held = False
        gc.enable()


def holding() -> bool:
    """Whether the collector is off for a program's start-up now."""
    return _held
