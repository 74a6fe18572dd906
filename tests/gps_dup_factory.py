"""A factory module for `--factory gps_dup_factory` (tests/ on PYTHONPATH): the real plant,
controller and outputs, with sensors that hand some GPS fixes over again later, as a network
duplicating or delaying a datagram would: every 4th fix comes again 7, 20 or 130 control steps
later (the same GLOBAL_POSITION_INT, from the plant's own socket). With HEXFTC_TEST_DUP_LOG set,
the plant appends one line per repeated fix to that file."""

from __future__ import annotations

import os

from hexftc.companion.factory import (  # noqa: F401 (the companion's and launch's objects)
    TraceRecorder,
    build_controller,
    controller_config,
    controller_row,
    load_scenario,
    warm_up,
)
from hexftc.outputs.trace import plant_row  # noqa: F401 (the plant's)
from sitl.build import build_plant as _build_plant

NAME = "gps_dup_factory"
DT_US = 3000


class DupSensors:
    """A SensorSuite that hands every 4th fix over again `delays` steps later (on a step
    without a fresh fix); everything else is the wrapped suite's."""

    def __init__(self, inner, delays=(7, 20, 130)) -> None:
        self._s, self._delays, self._q, self._n, self.dups = inner, delays, [], 0, 0
        self._log = os.environ.get("HEXFTC_TEST_DUP_LOG")

    def __getattr__(self, name):
        return getattr(self._s, name)

    def sample(self, plant, t_us):
        imu, att, gps = self._s.sample(plant, t_us)
        k = t_us // DT_US
        if gps is not None:
            self._n += 1
            if self._n % 4 == 0:
                self._q.append((k + self._delays[(self._n // 4) % len(self._delays)], gps))
                self._q.sort(key=lambda x: x[0])
        elif self._q and self._q[0][0] <= k:
            gps = self._q.pop(0)[1]
            self.dups += 1
            if self._log:
                with open(self._log, "a") as fh:
                    fh.write(f"{t_us} {gps.time_us}\n")
        return imu, att, gps


def build_plant(scenario, seed=None):
    plant, sensors = _build_plant(scenario, seed)
    return plant, DupSensors(sensors)
