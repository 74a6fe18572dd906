"""The sensor models' compiled path (sitl/sensors.py `_sense`, `_sense_w`) against the Python
model it replaces in a flight (the reference, and the path with HEXFTC_JIT=0).

Each test builds the same suite twice, with `jit.ENABLED` False (the Python `_Imu.read`,
`_ahrs_sample`) and True (one kernel call per sample), feeds both the same plant at the same
times and requires the same results after every call, bit for bit (`repr` of the samples: -0.0,
NaN and the types count): IMU 0 (with the barometer), IMU 1, the AHRS, the GPS, the biases, the
yaw drift, health, the fault events. The flights run long enough for every kernel stream to be
refilled several times (a block of 3072 normals lasts 1024 calls), with every sensor fault kind
on every unit, both IMU counts, faults from the scenario and from outside, noise components off,
a generic plant (arrays, no `sensor_buffer`), a touchdown (the ground's impulse: the floats path),
float32 overflow (the reference quantiser) and a non-finite truth (the same error). Skipped when
numba is not installed or HEXFTC_JIT=0.
"""

from __future__ import annotations

import math
import pickle
import warnings
from types import SimpleNamespace

import helpers
import numpy as np
import pytest

pytest.importorskip("numba")

from hexftc.model import jit  # noqa: E402
from hexftc.model.rotation import euler_to_quat  # noqa: E402
from sitl import sensors as sensors_mod  # noqa: E402
from sitl.plant import SENSOR_SF, SENSOR_STATE, Plant  # noqa: E402
from sitl.sensors import SensorConfig, SensorFault, SensorSuite  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")

HOME = (47.397742, 8.545594, 488.0)
DT_US = 3000


def pair(monkeypatch, config=None, faults=(), seed=5):
    """(pure, compiled) suites of one config, really on the two paths."""
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = SensorSuite(config, home_lla=HOME, seed=seed, faults=faults)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = SensorSuite(config, home_lla=HOME, seed=seed, faults=faults)
    assert pure._S is None and comp._S is not None
    return pure, comp


def readouts(s: SensorSuite) -> tuple:
    """Everything a suite shows after a call (compared as one exact string: `_same_repr`)."""
    n = s.imu_count
    return (
        s.imu1,
        [s.imu_bias(i) for i in range(n)],
        s.accel_bias_frd_m_s2,
        s.gyro_bias_frd_rad_s,
        s.ahrs_yaw_drift_rad,
        s.gps_error_ned_m,
        s.gps_markov_error_ned_m,
        s.baro_drift_pa,
        s.baro_error_m,
        s.health(),
        s.active_faults,
        s.events,
    )


def _same_repr(a, b) -> bool:
    """repr(a) == repr(b), proven first by equal protocol-5 pickles (C speed; the repr of the
    growing event list was most of a call). The values here (None, bool, int, float, str, tuple,
    list, dict, the slotted sample dataclasses, numpy scalars and arrays) pickle as their type,
    their items in order and every float's 8 bytes, and their repr is a function of just that:
    equal pickles, equal repr. Unequal pickles (an object shared on one side only, a NaN of
    another payload) decide nothing: repr does."""
    return pickle.dumps(a, protocol=5) == pickle.dumps(b, protocol=5) or repr(a) == repr(b)


def same_call(pure, comp, plant, t_us, plant_b=None):
    """Both suites sample at t_us (the compiled one `plant_b` if given); the same out."""
    a = pure.sample(plant, t_us)
    b = comp.sample(plant if plant_b is None else plant_b, t_us)
    assert _same_repr(a, b), t_us
    assert _same_repr(readouts(pure), readouts(comp)), t_us
    return a


def every_fault(imu_count: int) -> list:
    """Windows of every kind on every unit, some overlapping across units, some short."""
    f = [
        SensorFault(t_s=0.5, sensor="imu", kind="glitch", duration_s=0.7,
                    accel_offset_frd_m_s2=(0.5, -0.2, 0.1), gyro_offset_frd_rad_s=(0.01, 0, -0.02)),
        SensorFault(t_s=1.3, sensor="imu", kind="noise", duration_s=0.8, noise_scale=4.0),
        SensorFault(t_s=2.2, sensor="imu", kind="freeze", duration_s=0.5),
        SensorFault(t_s=2.8, sensor="imu", kind="glitch", duration_s=0.002,  # shorter than a call
                    gyro_offset_frd_rad_s=(0.0, 0.05, 0.0)),
        SensorFault(t_s=3.0, sensor="imu", kind="noise", duration_s=0.4, noise_scale=0.0),
        SensorFault(t_s=0.2, sensor="gps", kind="glitch", duration_s=0.6, offset_ned_m=(3, -2, 1)),
        SensorFault(t_s=1.0, sensor="gps", kind="noise", duration_s=0.6, noise_scale=5.0),
        SensorFault(t_s=1.8, sensor="gps", kind="freeze", duration_s=0.6),
        SensorFault(t_s=2.6, sensor="gps", kind="off", duration_s=0.6),
        SensorFault(t_s=0.3, sensor="baro", kind="glitch", duration_s=0.5, offset_m=4.0),
        SensorFault(t_s=1.0, sensor="baro", kind="noise", duration_s=0.5, noise_scale=8.0),
        SensorFault(t_s=1.7, sensor="baro", kind="freeze", duration_s=0.5),
        SensorFault(t_s=2.4, sensor="baro", kind="off", duration_s=0.5),
    ]  # fmt: skip
    if imu_count > 1:
        f += [
            SensorFault(t_s=0.9, sensor="imu", instance=1, kind="freeze", duration_s=0.6),
            SensorFault(t_s=1.6, sensor="imu", instance=1, kind="glitch", duration_s=0.9,
                        accel_offset_frd_m_s2=(-1.0, 0.0, 0.3)),
            SensorFault(t_s=2.6, sensor="imu", instance=1, kind="noise", noise_scale=3.0),
        ]  # fmt: skip
    return f


def fly(pure, comp, n_calls, outside=True, seed=0):
    """A compiled Plant flown with jittered hover commands; both suites sample it every 3 ms;
    from outside (as the GCS does) faults set and cleared on the way."""
    plant = Plant(
        initial_position_ned_m=(0.0, 0.0, -10.0), initial_omega_body_rad_s=(0.2, -0.1, 0.3)
    )
    assert plant.sensor_buffer() is not None  # the compiled plant: the buffer path
    rng = np.random.default_rng(seed)
    hover = plant.vehicle.u_bar_hover
    actions = {
        400: lambda s: s.set_fault("imu", "freeze"),
        520: lambda s: s.clear_fault("imu"),
        700: lambda s: s.set_fault("imu", "glitch", gyro_offset_frd_rad_s=(0.1, 0.0, 0.0)),
        701: lambda s: s.set_fault("imu", "noise", noise_scale=2.0),  # replaces the glitch
        900: lambda s: s.clear_fault("imu"),
        1500: lambda s: s.set_fault("gps", "off"),
        1700: lambda s: s.clear_fault("gps"),
    }
    if pure.imu_count > 1:
        actions[1100] = lambda s: s.set_fault("imu", "freeze", instance=1)
        actions[1300] = lambda s: s.clear_fault("imu", instance=1)
    fixes = 0
    for k in range(n_calls):
        if outside and k in actions:
            actions[k](pure)
            actions[k](comp)
        fixes += same_call(pure, comp, plant, k * DT_US)[2] is not None
        plant.step(np.clip(hover + 0.08 * rng.standard_normal(plant.n_rotors), 0.0, 1.0), 0.003)
        if k == 2000:  # a new effectiveness: the plant's outputs recomputed before the next read
            plant.set_effectiveness(3, 0.4)
    return fixes


@pytest.mark.parametrize("imu_count", [1, 2])
def test_compiled_equals_python_with_every_fault_kind(monkeypatch, imu_count):
    cfg = SensorConfig.from_overrides({"imu_count": imu_count})
    pure, comp = pair(monkeypatch, cfg, every_fault(imu_count))
    refills = []
    refill = comp._refill
    comp._refill = lambda: (refills.append(1), refill())
    fixes = fly(pure, comp, 3300)  # ~10 s: each stream's block refilled three times
    assert fixes > 80 and len(refills) >= 3
    kinds = {(e["sensor"], e["fault"]) for e in comp.events if e["kind"] == "sensor_fault"}
    for sensor in ("imu", "gps", "baro"):
        for kind in ("glitch", "noise", "freeze") + (() if sensor == "imu" else ("off",)):
            assert (sensor, kind) in kinds


@pytest.mark.parametrize(
    "overrides",
    [
        {"noise": False},
        {"imu_white_noise": False, "ahrs_yaw_random_walk": False},
        {"imu_bias_random_walk": False, "imu_turn_on_bias": False, "ahrs_white_noise": False},
        {"imu_count": 1, "baro_present": False},
    ],
    ids=["noise_off", "white_and_yaw_walk_off", "walk_bias_ahrs_white_off", "one_imu_no_baro"],
)
def test_compiled_equals_python_with_noise_components_off(monkeypatch, overrides):
    cfg = SensorConfig.from_overrides(overrides)
    pure, comp = pair(monkeypatch, cfg, every_fault(cfg.imu_count), seed=11)
    fly(pure, comp, 1200, seed=1)


class ArraysPlant:
    """A generic plant: `state` of numpy arrays, specific force an array, no contact, no
    `sensor_buffer`, moving and spinning (the AHRS angles wrap)."""

    def __init__(self):
        self.set_time(0)

    def set_time(self, t_us):
        t = self.t_s = t_us * 1e-6
        euler = (3.1 * math.sin(0.7 * t), 1.5 * math.sin(0.3 * t), 2.0 * t)
        self.state = SimpleNamespace(
            position_ned_m=np.array([3.0 * math.sin(0.5 * t), 2.0 * t, -10.0 - 0.1 * t]),
            velocity_ned_m_s=np.array([1.5 * math.cos(0.5 * t), 2.0, -0.1]),
            quaternion_wxyz=np.array(euler_to_quat(*euler)),
            omega_body_rad_s=np.array([0.3, -0.2, 1.5 * math.sin(t)]),
        )
        self.specific_force_frd_m_s2 = np.array([0.4, -0.3, -9.81 + 0.1 * math.cos(t)])


@pytest.mark.parametrize("imu_count", [1, 2])
def test_compiled_equals_python_on_a_generic_plant(monkeypatch, imu_count):
    cfg = SensorConfig.from_overrides({"imu_count": imu_count})
    pure, comp = pair(monkeypatch, cfg, every_fault(imu_count), seed=2)
    plant = ArraysPlant()
    t = 0
    for k in range(2500):
        t += (DT_US, 1000, 0, 7000)[k % 4]  # uneven spacing, repeated times (dt = 0)
        plant.set_time(t)
        same_call(pure, comp, plant, t)


def test_compiled_equals_python_through_a_touchdown(monkeypatch):
    """Dropped from 0.5 m with the motors idle: the ground's impulse and friction change the
    plant's contact_dv, which the compiled suite takes through `_truth` and `_sense`."""
    pure, comp = pair(monkeypatch)
    floats_calls = []
    sense = sensors_mod._SENSE_J
    monkeypatch.setattr(sensors_mod, "_SENSE_J", lambda *a: (floats_calls.append(1), sense(*a))[1])
    plant = Plant(initial_position_ned_m=(0.0, 0.0, -0.5), initial_velocity_ned_m_s=(1.0, 0, 0))
    impulses = 0
    last = plant.contact_dv_ned_m_s
    for k in range(400):
        same_call(pure, comp, plant, k * DT_US)
        plant.step([0.0] * plant.n_rotors, 0.003)
        impulses += plant.contact_dv_ned_m_s != last
        last = plant.contact_dv_ned_m_s
    assert impulses > 3 and 3 <= len(floats_calls) <= impulses + 1


class Poked:
    """A compiled Plant seen through a copy of its buffer with one value replaced: for the
    suite on the buffer path, and (`reference`) the same values through the generic path."""

    def __init__(self, plant, index, value):
        self._W = plant.sensor_buffer().copy()
        self._W[index] = value
        self.t_s = plant.t_s
        self.contact_dv_ned_m_s = plant.contact_dv_ned_m_s
        self._st = tuple(self._W[SENSOR_STATE : SENSOR_STATE + 13].tolist())
        self.specific_force_frd_m_s2 = tuple(self._W[SENSOR_SF : SENSOR_SF + 3].tolist())

    def sensor_buffer(self):
        return self._W

    def state_tuple(self):
        return self._st


@pytest.mark.parametrize("value", [math.nan, math.inf])
@pytest.mark.parametrize(
    "index", [SENSOR_SF + 1, SENSOR_STATE + 11, SENSOR_STATE + 7], ids=["force", "rate", "quat"]
)
def test_a_non_finite_truth_raises_the_same_error(monkeypatch, index, value):
    pure, comp = pair(monkeypatch)
    plant = Plant(initial_position_ned_m=(0.0, 0.0, -10.0))
    for k in range(5):
        same_call(pure, comp, plant, k * DT_US)
        plant.step(plant.vehicle.u_bar_hover_rotors, 0.003)
    bad = Poked(plant, index, value)
    errors = []
    for s in (pure, comp):
        with pytest.raises(ValueError, match="plant state not finite") as e:
            s.sample(bad, 5 * DT_US)
        errors.append(str(e.value))
    assert errors[0] == errors[1]


def test_float32_overflow_takes_the_reference_quantiser(monkeypatch):
    """A specific force beyond float32 (finite in float64): struct's OverflowError on the
    Python path, the kernel's flag on the compiled one; both give what `quantize_imu` gives."""
    pure, comp = pair(monkeypatch, SensorConfig.from_overrides({"noise": False}))
    plant = Plant(initial_position_ned_m=(0.0, 0.0, -10.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow in the cast
        for k, value in enumerate((1e39, -4e38, 3.0e38, 1e39)):
            bad = Poked(plant, SENSOR_SF + k % 3, value)
            a = same_call(pure, comp, bad, 0 if k == 0 else k * DT_US)
            if abs(value) > 3.5e38:
                assert math.isinf(a[0].accel_frd_m_s2[k % 3])
            plant.step(plant.vehicle.u_bar_hover_rotors, 0.003)


@pytest.mark.pair
def test_the_plant_warm_up_loads_both_sensor_kernels():
    # In a fresh process: `warm_up_plant` loads (or compiles) `_sense_w` and `_sense` (the
    # touchdown's, not needed before one) with the argument types of the real calls, so flying
    # afterwards adds no signature (a missing one would compile, seconds, inside a 3 ms step).
    code = """
from sitl import sensors
from sitl.build import warm_up_plant
from hexftc.scenario import load_scenario
scn = load_scenario("sitl/scenarios/paper.toml")
warm_up_plant(scn)
kernels = (sensors._SENSE_W, sensors._SENSE_J)
"""
    before, after = helpers.kernel_signatures_around_a_flight(code)
    assert all(len(b) == 1 for b in before), before
    assert after == before
