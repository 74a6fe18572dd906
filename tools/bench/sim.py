"""3. In-process simulation speed on the paper scenario (`hexftc.sim.run`), and its profile."""

from __future__ import annotations

import time

from hexftc import sim
from hexftc.model import jit
from hexftc.scenario import load_scenario
from hexftc.sim import warm_up

from .common import PAPER, Size, top_functions


def bench_sim(size: Size) -> dict:
    scn = load_scenario(PAPER)
    duration = size.sim_s
    # First use in a process loads the compiled kernels from numba's disk cache (~1-2 s; a
    # compile after a source change ~20 s): timed apart, so the factors below are steady state.
    t0 = time.perf_counter()
    sim.run(scn, shadow_estimator=True, duration_s=0.03, progress=False)
    out = {"first_use_s": time.perf_counter() - t0, "compiled_path": jit.describe()}
    for label, shadow in (("default", True), ("no_shadow", False)):
        _, summ = sim.run(scn, shadow_estimator=shadow, duration_s=duration, progress=False)
        out[label] = {
            "realtime_factor": summ.get("realtime_factor")
            or summ.get("meta", {}).get("realtime_factor"),
            "crashed": summ.get("crashed", summ.get("meta", {}).get("crashed")),
        }
    out["sim_s"] = duration if duration is not None else scn.duration_s
    out["hot_spots"] = profile_sim(scn, size.profile_s)
    return out


def profile_sim(scn, duration_s: float, top: int = 20) -> list:
    """cProfile of `sim.run` (shadow on) over duration_s; per control step (3 ms of sim)."""
    import cProfile

    warm_up(scn)
    pr = cProfile.Profile()
    pr.enable()
    sim.run(scn, shadow_estimator=True, duration_s=duration_s, progress=False, warm=False)
    pr.disable()
    return top_functions(pr, int(round(duration_s / 0.003)), top)
