"""Imported once by the local pool's forkserver (`multiprocessing.set_forkserver_preload`):
the heavy imports and the compiled kernels are loaded there, so every worker forked from it
starts warm, also a fresh pool after a worker was killed. A worker's initializer still flies
its warm-up (`engine.init_worker`) for the campaign's own configuration (e.g. another
allocator), which then costs the flight alone. Nothing here may raise: a failure only means
the workers load the kernels themselves, as without the preload.
"""

from __future__ import annotations

import gc


def _preload() -> None:
    try:
        from hexftc.campaign import engine  # noqa: F401  (what a worker runs)
        from hexftc.scenario import load_scenario
        from hexftc.sim import warm_up

        warm_up(load_scenario(None))  # the paper's: the default controller and plant kernels
    except Exception:  # noqa: BLE001, S110 - a cold start instead
        pass
    gc.collect()
    gc.freeze()  # what the workers inherit is never scanned by their collections


_preload()
