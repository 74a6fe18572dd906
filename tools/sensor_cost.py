"""Microseconds per `SensorSuite.sample` call as a flight makes them: the paper scenario flown in
process (its rotor faults; the controller and the plant between calls, as in `hexftc sim`),
every call timed with perf_counter_ns (the timer's own cost taken off). Kernels warmed first.

    python tools/sensor_cost.py [--seconds S] [--scenario TOML]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--scenario", default=str(ROOT / "sitl/scenarios/paper.toml"))
    a = p.parse_args(argv)
    if not 0.1 <= a.seconds <= 3600.0:
        print(f"sensor_cost: --seconds = {a.seconds}: must be in [0.1, 3600]", file=sys.stderr)
        return 2
    from hexftc.control.controller import build_controller
    from hexftc.model import jit
    from hexftc.scenario import ScenarioError, load_scenario
    from sitl.build import build_plant, warm_up_plant

    try:
        sc = load_scenario(a.scenario)
    except (OSError, ScenarioError) as exc:
        print(f"sensor_cost: {exc}", file=sys.stderr)
        return 2
    warm_up_plant(sc)
    ctrl = build_controller(sc, {})
    plant, sensors = build_plant(sc)
    dt = ctrl.cfg.dt_s
    n = int(round(a.seconds / dt))
    faults = sorted(sc.faults, key=lambda f: f.t_s)
    ts = np.empty(n)
    pc = time.perf_counter_ns
    fi = 0
    for k in range(n):
        t_s = k * dt
        while fi < len(faults) and faults[fi].t_s <= t_s + 1e-9:
            plant.set_effectiveness(faults[fi].rotor, faults[fi].effectiveness)
            fi += 1
        t_us = int(round(t_s * 1e6))
        t0 = pc()
        imu, att, gps = sensors.sample(plant, t_us)
        ts[k] = pc() - t0
        plant.step(ctrl.step(imu, att, gps, sensors.imu1), dt)
    t0 = pc()
    timer = pc() - t0
    us = (ts[1:] - timer) / 1e3  # the first call reads the plant's outputs afresh: left out
    print(
        f"SensorSuite.sample, {sc.name}, {n - 1} calls ({jit.describe()}): median "
        f"{np.median(us):.2f} us, mean {us.mean():.2f} us, p90 {np.percentile(us, 90):.2f} us, "
        f"p99 {np.percentile(us, 99):.2f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
