"""The plant side of a run: the plant, its wind and its sensors, built from a scenario.

`hexftc sim` and the plant process (`hexftc plant`) both build their objects here, so both fly
the same plant. Nothing here knows the controller or the loop that joins the two.
"""

from __future__ import annotations

import math
import time

import numpy as np

from hexftc.model import jit
from hexftc.outputs.trace import plant_layout
from sitl.plant import Plant
from sitl.sensors import SensorSuite
from sitl.sensors import warm_up as warm_up_sensors
from sitl.wind import Wind


def build_wind(scenario, seed: int) -> Wind | None:
    """The scenario's wind (None in still air); its noise seed is derived from `seed`."""
    w = scenario.wind
    if w is None or (all(x == 0.0 for x in w.mean_ned_m_s) and w.turbulence_sigma_m_s <= 0):
        return None
    return Wind(
        mean_ned_m_s=tuple(w.mean_ned_m_s),
        turbulence_sigma_m_s=w.turbulence_sigma_m_s,
        seed=seed + 7919,
        length_scale_m=w.length_scale_m,
        min_airspeed_m_s=w.min_airspeed_m_s,
    )


def build_plant(scenario, seed: int | None = None) -> tuple[Plant, SensorSuite]:
    """Plant (with wind) and sensor suite for a scenario; `seed` overrides the scenario's."""
    seed = scenario.seed if seed is None else int(seed)
    plant = Plant(
        vehicle=scenario.vehicle,
        seed=seed,
        wind=build_wind(scenario, seed),
        initial_position_ned_m=tuple(scenario.initial_position_ned_m),
        initial_yaw_rad=math.radians(scenario.initial_yaw_deg),
    )
    sensors = SensorSuite(
        scenario.sensors,
        home_lla=tuple(scenario.home_lla),
        seed=seed + 104729,
        faults=scenario.sensor_faults,  # [[sensor_faults]]: applied by the suite at its samples
    )
    return plant, sensors


def warm_up_plant(scenario, duration_s: float = 0.3) -> float:
    """Fly a throwaway copy of the scenario's plant at the hover command for duration_s so that
    its compiled kernels are loaded from numba's disk cache (or compiled on a fresh checkout)
    before a real run's first step. Returns the seconds it took; 0.0 on the pure path."""
    if not jit.use_jit():
        return 0.0
    t0 = time.perf_counter()
    plant, sensors = build_plant(scenario)
    u = plant.vehicle.u_bar_hover_rotors.tolist()
    dt_us = 3000
    for k in range(int(round(duration_s / (dt_us * 1e-6)))):
        sensors.sample(plant, k * dt_us)
        plant.step(u, dt_us * 1e-6)
    warm_up_sensors(plant)  # the sensors' second kernel: a touchdown's
    write = plant.trace_writer(sensors)  # the trace row's (u_bar an array, or copied into one)
    write(np.empty(plant_layout(plant.n_rotors).width), 0.0, np.array(u))
    return time.perf_counter() - t0
