"""Kernel warm-up before a run's first step (shell support: knows the controller and the plant).

Each process calls it before its first period, so that loading the compiled kernels from
numba's disk cache (or compiling them on a fresh checkout, ~10-20 s) never lands inside a
3 ms step: without it the first step takes seconds (a lockstep resend, real-time overruns).
"""

from __future__ import annotations

import time

from hexftc.control.controller import build_controller
from hexftc.model import jit
from sitl.build import build_plant, warm_up_plant


def warm_up_controller(scenario, duration_s: float = 1.5) -> float:
    """Fly a throwaway controller against a pure-path copy of the scenario's plant at hover for
    duration_s (1.5 s covers the estimator's recording branch and the position loop's first GPS
    fix). Returns the seconds it took; 0.0 on the pure path."""
    if not jit.use_jit():
        return 0.0
    t0 = time.perf_counter()
    ctrl = build_controller(scenario, {"shadow_estimator": False})
    prev, jit.ENABLED = jit.ENABLED, False
    try:
        plant, sensors = build_plant(scenario)
    finally:
        jit.ENABLED = prev
    dt = ctrl.cfg.dt_s
    dt_us = int(round(dt * 1e6))
    for k in range(int(round(duration_s / dt))):
        u = ctrl.step(*sensors.sample(plant, k * dt_us))
        plant.step(u, dt)
    return time.perf_counter() - t0


def warm_up(scenario, controller: bool = True, plant: bool = True) -> float:
    """Warm the controller's and/or the plant's kernels; seconds taken (0.0 on the pure path)."""
    return (warm_up_controller(scenario) if controller else 0.0) + (
        warm_up_plant(scenario) if plant else 0.0
    )
