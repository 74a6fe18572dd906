"""Kernel warm-up before the companion's first step, from synthetic samples (no plant).

Each process calls it before its first period, so that loading the compiled kernels from
numba's disk cache (or compiling them on a fresh checkout, ~10-20 s) never lands inside a
3 ms step: without it the first step takes seconds (a lockstep resend, real-time overruns).
The companion runs where the simulator is not installed, so it flies a throwaway controller on
samples made here (`hexftc.model.sensing`: level hover at the scenario's start, GPS fixes and
barometer readings at their configured rates), never on `sitl`'s plant. The plant side warms
its own kernels (`sitl.build.warm_up_plant`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from hexftc.control.controller import build_controller
from hexftc.model import jit
from hexftc.model.geodesy import ned_to_lla
from hexftc.model.sensing import (
    AttitudeSample,
    GpsSample,
    ImuSample,
    baro_from_pressure,
    isa_pressure_pa,
    quantize_attitude,
    quantize_gps,
    quantize_imu,
)
from hexftc.model.vehicle import G_M_S2
from hexftc.outputs.trace import controller_layout


def hover_samples(scenario, duration_s: float, dt_us: int):
    """(imu, att, gps or None) of a vehicle at rest in level hover at the scenario's start,
    quantised as on the wire, every dt_us for duration_s: GPS fixes at `gps_rate_hz`, barometer
    readings at `baro_rate_hz` (ISA pressure of the start altitude)."""
    sens = scenario.sensors
    yaw = math.radians(scenario.initial_yaw_deg)
    lat, lon, alt = ned_to_lla(*scenario.initial_position_ned_m, *scenario.home_lla)
    gps_every = max(1, round(1e6 / (sens.gps_rate_hz * dt_us)))
    baro_every = max(1, round(1e6 / (sens.baro_rate_hz * dt_us)))
    baro = baro_from_pressure(isa_pressure_pa(alt))
    for k in range(int(round(duration_s * 1e6 / dt_us))):
        t_us = k * dt_us
        imu = ImuSample(
            t_us, (0.0, 0.0, -G_M_S2), (0.0, 0.0, 0.0), baro if k % baro_every == 0 else None
        )
        att = AttitudeSample(t_us, 0.0, 0.0, yaw)
        gps = GpsSample(t_us, lat, lon, alt, (0.0, 0.0, 0.0)) if k % gps_every == 0 else None
        yield quantize_imu(imu), quantize_attitude(att), None if gps is None else quantize_gps(gps)


def warm_up_controller(scenario, duration_s: float = 1.5) -> float:
    """Fly a throwaway controller of the scenario on synthetic hover samples for duration_s
    (1.5 s: the estimator's recording branch and the position loop after its first GPS fixes).
    Returns the seconds it took; 0.0 on the pure path (nothing to load)."""
    if not jit.use_jit():
        return 0.0
    t0 = time.perf_counter()
    ctrl = build_controller(scenario, {"shadow_estimator": False})
    dt_us = int(round(ctrl.cfg.dt_s * 1e6))
    for imu, att, gps in hover_samples(scenario, duration_s, dt_us):
        ctrl.step(imu, att, gps)
    ctrl.warm_up_fast()  # the usual period's kernel (the vote may keep the hover off it)
    ctrl.estimator.warm_up()  # and the recording rule's eigenvalue routines
    write = ctrl.trace_writer()  # the trace row's
    if write is not None:
        write(np.empty(controller_layout(ctrl.n_rotors).width), 0.0)
    return time.perf_counter() - t0
