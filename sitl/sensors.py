"""Sensor models of the SITL plant: IMU, AHRS attitude and GPS from the plant's true state.

`SensorSuite.sample(plant, t_us)` is called once per control period (3 ms) and returns the
samples of `model.sensing`, already passed through the wire quantisation (`quantize_*`), so the
in-process simulator and the MAVLink pair feed the controller identical numbers.

Noise models (every component can be switched off; `noise=False` switches all off and gives
exact quantised truth):

- IMU (body FRD): y = truth + b_0 + b_rw(t) + w. w white, per-sample sigma = noise density *
  sqrt(noise bandwidth); b_rw a random walk, increment sigma = rw density * sqrt(dt); b_0 a
  turn-on bias drawn once. Defaults: TDK InvenSense ICM-20602 datasheet (DS-000176): accel noise
  100 ug/sqrt(Hz), gyro 4 mdps/sqrt(Hz) (MPU-6000: 400 ug/sqrt(Hz), 5 mdps/sqrt(Hz)), noise
  bandwidth 166.7 Hz (= half the 333 Hz read rate: a DLPF set near Nyquist, e.g. the gyro's
  176 Hz setting). Per-sample sigma: 0.0127 m/s^2 and 0.0516 deg/s = 9.0e-4 rad/s. Neither
  datasheet gives a bias instability; the random-walk densities are those RotorS / PX4 SITL use
  (ADIS16448-derived: 6e-3 m/s^3/sqrt(Hz), 3.9e-5 rad/s^2/sqrt(Hz)). Turn-on bias: what is left
  after the autopilot's calibration (datasheet raw tolerances +-25 mg / +-1 dps are removed by
  calibration): 3 mg and 0.1 deg/s per axis (1 sigma).
  The truth is the plant's specific force at the sample time plus, as a delta-velocity IMU
  integrates it, the mean acceleration the ground's contact gave over the sample interval
  (`Plant.contact_dv_ned_m_s`: a touchdown's impulse, friction; zero in the air), rotated to
  the body: the readings integrate to the motion. The rigid ground stops a touchdown within
  one substep, so its impulse falls into one sample (0.7 m/s in 3 ms: ~24 g, no range limit
  modelled; a real landing gear spreads it over tens of ms).
- AHRS (ZYX Euler): truth + white (0.2 deg roll/pitch, 0.5 deg yaw) + a yaw random walk
  (0.05 deg/sqrt(s): ~0.6 deg after 140 s, a magnetometer-aided heading wandering slowly).
- GPS: position truth(t_v) + white + first-order Gauss-Markov, velocity truth(t_v) + white,
  converted to WGS-84 with `geodesy.LocalFrame` about `home_lla`. Fixes are taken at the
  first call at or after each epoch (rate `gps_rate_hz`, epochs counted from the first call);
  t_v, the time of that call, is `GpsSample.time_us`. A fix is delivered at the first call at or
  after t_v + latency, at most one per call. Defaults: u-blox M8N/M9N class. The datasheet CEP
  (2.5 m M8N, 1.5 m M9N) is a 24 h absolute figure dominated by slowly changing atmospheric and
  orbit errors; over a flight of minutes they appear as a wandering offset (Gauss-Markov 0.5 m
  horizontal / 1.0 m vertical per axis, tau 200 s) on top of fix-to-fix noise (0.2 m / 0.4 m,
  vertical about twice horizontal as the geometry's VDOP/HDOP). Velocity: datasheet 0.05 m/s
  speed accuracy, 0.1 m/s vertical. Latency 100 ms (typical of M8 navigation output at 10 Hz).

- Barometer: MEAS / TE MS5611-01BA03 (the Pixhawk barometer) at OSR 4096. The reading is the
  ISA static pressure at the true altitude (home altitude - d) + a turn-on offset (datasheet
  accuracy +-1.5 mbar at 25 C, taken as 2 sigma: 75 Pa, ~6.5 m) + a random-walk drift (thermal:
  error band +-2.5 mbar over -20..85 C; 0.3 Pa/sqrt(s), ~3 Pa after 100 s) + white noise (RMS
  resolution 0.012 mbar = 1.2 Pa, ~0.10 m), quantised to the sensor's 0.01 mbar (1 Pa) output
  step, at 50 Hz (a pressure and a temperature conversion of 8.22 ms each). The reading goes out
  as HIGHRES_IMU abs_pressure (hPa), pressure_alt (ISA altitude, m) and temperature (ISA,
  deg C), float32 (`sensing.baro_from_pressure`, bit for bit); between readings `ImuSample.baro`
  is None. The conversion's 8 ms integration (truth ~4 ms old) is below one control step and is
  not modelled.

Faults (`set_fault(sensor, kind, **params)`, `clear_fault(sensor)`, and a scenario's
[[sensor_faults]] applied here at the sample times, so `hexftc sim` and the MAVLink pair see the
same): gps off / glitch (offset_ned_m) / noise (noise_scale) / freeze, baro the same with
offset_m, imu (instance 0 or 1) glitch (accel/gyro offsets) / noise / freeze. `health()` says
which sensors are present and fault-free now; `events` lists every fault start and end with
its time.

Two IMUs (`imu_count`, default 2): IMU 1 is the same model with its own draws from its own
streams (appended to `_STREAMS`, so IMU 0, the AHRS and GPS draw what they drew with one IMU);
its sample of each call is `imu1` (no barometer). Faults take the IMU `instance`.

Randomness: one `numpy.random.Generator` per noise component, all spawned from
`SeedSequence(seed)` in the fixed order of `_STREAMS`, so switching one component off does not
change any other's noise. Normals are drawn in blocks of 3072 and served as Python floats.

Compiled path (numba, `hexftc.model.jit`; off with HEXFTC_JIT=0): the IMUs and the AHRS of a
call are one kernel call (`_sense_w`, reading a compiled `sitl.plant.Plant`'s own buffer, or
`_sense` of the truth's floats for any other plant and at a ground impulse), the same
operations in the same order as the Python model above, which stays the reference; their
streams' blocks are served from a float64 array instead of a list, the same numbers in the same
order. Barometer, GPS and faults stay Python. Bit for bit: tests/test_jit_sensors.py.
"""

from __future__ import annotations

import math
import struct
from collections import deque

import numpy as np

from hexftc.model import jit
from hexftc.model.geodesy import LocalFrame
from hexftc.model.rotation import quat_to_euler, rot_apply_T, rot_from_quat
from hexftc.model.sensing import (
    AttitudeSample,
    BaroSample,
    GpsSample,
    ImuSample,
    isa_altitude_m,
    isa_pressure_pa,
    isa_temperature_c,
    quantize_gps,
    quantize_imu,
)
from hexftc.model.vehicle import G_M_S2
from hexftc.scenario.config import SensorConfig, SensorConfigError, SensorFault  # noqa: F401 (re-exported)
from sitl.plant import SENSOR_SF, SENSOR_STATE

_D2R = math.pi / 180.0
_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi
_BLOCK = 3072  # normals per refill, a multiple of 3
_F32x6 = struct.Struct("<6f")
_F32x3 = struct.Struct("<3f")

# Order matters: stream i is SeedSequence(seed).spawn(...)[i]. Append only.
_STREAMS = (
    "accel_white",
    "accel_rw",
    "accel_turn_on",
    "gyro_white",
    "gyro_rw",
    "gyro_turn_on",
    "ahrs_white",
    "ahrs_yaw_rw",
    "gps_white",
    "gps_markov",
    "gps_vel",
    "baro_white",
    "baro_drift",
    "baro_turn_on",
    # the second IMU (instance 1): its own streams, so instance 0 draws what it always drew
    "imu1_accel_white",
    "imu1_accel_rw",
    "imu1_accel_turn_on",
    "imu1_gyro_white",
    "imu1_gyro_rw",
    "imu1_gyro_turn_on",
)
SENSORS = ("gps", "imu", "baro")


def _unit(sensor: str, instance: int = 0) -> str:
    """Key of a faultable unit: "gps", "baro", "imu" (IMU 0) or "imu1" (IMU 1)."""
    return f"{sensor}{instance}" if instance else sensor


class _Normals:
    """Standard normals from one generator, drawn in blocks, served as Python floats."""

    __slots__ = ("_rng", "_buf", "_i")

    def __init__(self, seed_seq: np.random.SeedSequence) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed_seq))
        self._buf: list[float] = []
        self._i = _BLOCK

    def next3(self) -> tuple[float, float, float]:
        i = self._i
        if i >= _BLOCK:
            self._buf = self._rng.standard_normal(_BLOCK).tolist()
            i = 0
        self._i = i + 3
        b = self._buf
        return b[i], b[i + 1], b[i + 2]

    def next1(self) -> float:
        i = self._i
        if i >= _BLOCK:
            self._buf = self._rng.standard_normal(_BLOCK).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def take_block(self) -> np.ndarray:
        """The next block as a float64 array, for a kernel that serves it instead (the same
        numbers in the same order as `next3` / `next1` would: only when this buffer is used up)."""
        if self._i < _BLOCK:
            raise RuntimeError("take_block: the current block is not used up")
        return self._rng.standard_normal(_BLOCK)


def _floats(v) -> list:
    """A plant vector (numpy array, tuple or list) as a list of Python floats."""
    try:
        return v.tolist()
    except AttributeError:
        return [float(x) for x in v]


def _imu_wire(t_us: int, f0, f1, f2, w0, w1, w2, baro=None) -> ImuSample:
    """`quantize_imu(ImuSample(...))`, bit-identical (float32 round-to-nearest), ~8x faster.
    `baro` is already quantised (`baro_from_pressure`)."""
    try:
        a0, a1, a2, g0, g1, g2 = _F32x6.unpack(_F32x6.pack(f0, f1, f2, w0, w1, w2))
    except OverflowError:  # beyond float32 range: let the reference quantiser decide
        return quantize_imu(ImuSample(t_us, (f0, f1, f2), (w0, w1, w2), baro))
    return ImuSample(t_us, (a0, a1, a2), (g0, g1, g2), baro)


def _baro_wire(pressure_pa: float) -> BaroSample:
    """`sensing.baro_from_pressure(pressure_pa)`, bit-identical (float32 by struct), faster."""
    alt = isa_altitude_m(pressure_pa)
    return BaroSample(*_F32x3.unpack(_F32x3.pack(pressure_pa / 100.0, alt, isa_temperature_c(alt))))


def _attitude_wire(t_us: int, roll: float, pitch: float, yaw: float) -> AttitudeSample:
    """`quantize_attitude(AttitudeSample(...))`, bit-identical, faster (angles are < 4)."""
    r, p, y = _F32x3.unpack(_F32x3.pack(roll, pitch, yaw))
    return AttitudeSample((t_us // 1000) * 1000, r, p, y)


@jit.core
def _wrap_pi(a: float) -> float:
    """a wrapped to (-pi, pi] (a scalar core: the AHRS kernel calls it too)."""
    if -math.pi < a <= math.pi:
        return a
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


class _Imu:
    """One IMU (body FRD): truth + bias (turn-on + random walk) + white noise, and its fault
    switches (glitch offsets, noise factor, freeze). `prefix` names its noise streams ("" for
    IMU 0: the streams it always had; "imu1_" for IMU 1)."""

    __slots__ = (
        "acc_w", "gyr_w", "acc_rw", "gyr_rw", "ba", "bg", "b_acc0", "b_gyr0", "n_acc_w",
        "n_acc_rw", "n_gyr_w", "n_gyr_rw", "fault", "freeze", "acc_off", "gyr_off", "scale",
        "last",
    )  # fmt: skip

    def __init__(self, c: SensorConfig, rng: dict, prefix: str) -> None:
        on = c.active
        self.n_acc_w = rng[prefix + "accel_white"].next3
        self.n_acc_rw = rng[prefix + "accel_rw"].next3
        self.n_gyr_w = rng[prefix + "gyro_white"].next3
        self.n_gyr_rw = rng[prefix + "gyro_rw"].next3
        # Per-sample white sigma, random-walk density, turn-on bias (drawn once).
        rbw = math.sqrt(c.imu_noise_bandwidth_hz)
        white = on("imu_white_noise")
        self.acc_w = c.accel_noise_density_ug_rthz * 1e-6 * G_M_S2 * rbw if white else 0.0
        self.gyr_w = c.gyro_noise_density_mdps_rthz * 1e-3 * _D2R * rbw if white else 0.0
        self.acc_rw = c.accel_bias_random_walk_m_s3_rthz if on("imu_bias_random_walk") else 0.0
        self.gyr_rw = c.gyro_bias_random_walk_rad_s2_rthz if on("imu_bias_random_walk") else 0.0
        b_acc = b_gyr = (0.0, 0.0, 0.0)
        if on("imu_turn_on_bias"):
            s = c.accel_turn_on_bias_sigma_m_s2
            b_acc = tuple(s * n for n in rng[prefix + "accel_turn_on"].next3())
            s = c.gyro_turn_on_bias_sigma_rad_s
            b_gyr = tuple(s * n for n in rng[prefix + "gyro_turn_on"].next3())
        self.b_acc0, self.b_gyr0 = b_acc, b_gyr
        self.ba = list(b_acc)  # current total accel bias
        self.bg = list(b_gyr)
        self.fault = self.freeze = False
        self.acc_off = self.gyr_off = (0.0, 0.0, 0.0)
        self.scale = 1.0
        self.last: tuple | None = None  # the last values sent (what a freeze repeats)

    def set_fault(self, f) -> None:
        """The switches of fault `f` (a SensorFault of this IMU, or None: healthy)."""
        self.fault = f is not None
        self.freeze = f is not None and f.kind == "freeze"
        g = f if f is not None and f.kind == "glitch" else None
        self.acc_off = (g.accel_offset_frd_m_s2 or (0.0, 0.0, 0.0)) if g else (0.0, 0.0, 0.0)
        self.gyr_off = (g.gyro_offset_frd_rad_s or (0.0, 0.0, 0.0)) if g else (0.0, 0.0, 0.0)
        self.scale = f.noise_scale if f is not None and f.kind == "noise" else 1.0

    def read(self, f0, f1, f2, w0, w1, w2, dt):
        """The six values (specific force m/s^2, rate rad/s) before wire quantisation, from the
        true ones; dt (s) since the last call drives the bias random walk."""
        ba, bg = self.ba, self.bg
        if dt > 0.0:
            if self.acc_rw:
                s = self.acc_rw * math.sqrt(dt)
                n0, n1, n2 = self.n_acc_rw()
                ba[0] += s * n0
                ba[1] += s * n1
                ba[2] += s * n2
            if self.gyr_rw:
                s = self.gyr_rw * math.sqrt(dt)
                n0, n1, n2 = self.n_gyr_rw()
                bg[0] += s * n0
                bg[1] += s * n1
                bg[2] += s * n2
        f0 += ba[0]
        f1 += ba[1]
        f2 += ba[2]
        w0 += bg[0]
        w1 += bg[1]
        w2 += bg[2]
        fault = self.fault
        if self.acc_w:
            s = self.acc_w * self.scale if fault else self.acc_w
            n0, n1, n2 = self.n_acc_w()
            f0 += s * n0
            f1 += s * n1
            f2 += s * n2
        if self.gyr_w:
            s = self.gyr_w * self.scale if fault else self.gyr_w
            n0, n1, n2 = self.n_gyr_w()
            w0 += s * n0
            w1 += s * n1
            w2 += s * n2
        if fault:
            if self.freeze and self.last is not None:
                return self.last
            o, r = self.acc_off, self.gyr_off
            f0, f1, f2 = f0 + o[0], f1 + o[1], f2 + o[2]
            w0, w1, w2 = w0 + r[0], w1 + r[1], w2 + r[2]
        v = (f0, f1, f2, w0, w1, w2)
        self.last = v
        return v


# -- the compiled twin of the 3 ms path (IMUs and AHRS) --------------------------------------
# `_Imu.read` + `_imu_wire` for both IMUs and `SensorSuite._ahrs_sample` as one numba kernel,
# the same operations in the same order (bit for bit: tests/test_jit_sensors.py). The Python
# code above stays the reference and the path without numba (HEXFTC_JIT=0). The kernel's state
# (switches, biases, the last values, the AHRS yaw drift) lives in one float64 buffer `S`; its
# normals in `NB`, one row of _BLOCK per stream of _KERNEL_STREAMS, with the read position of
# each row in S: the numbers the `_Normals` of that stream would serve, in the same order (a row
# is refilled from its generator by the shell once the kernel has used it up).
_KERNEL_STREAMS = (
    "accel_white", "accel_rw", "gyro_white", "gyro_rw",  # IMU 0: rows 0-3
    "imu1_accel_white", "imu1_accel_rw", "imu1_gyro_white", "imu1_gyro_rw",  # IMU 1: rows 4-7
    "ahrs_white", "ahrs_yaw_rw",  # rows 8, 9
)  # fmt: skip
_ROWS = len(_KERNEL_STREAMS)
_ROW_AHRS_W, _ROW_YAW_RW = 8, 9
# One IMU's fields (`_Imu`'s attributes); has_last: `last` is set (1.0) or None (0.0).
_IMU = jit.layout(
    "ImuState", acc_w=1, gyr_w=1, acc_rw=1, gyr_rw=1, fault=1, freeze=1, scale=1, acc_off=3,
    gyr_off=3, ba=3, bg=3, last=6, has_last=1,
)  # fmt: skip
_SS = jit.layout(
    "SensorState", imu=2 * _IMU.size, n_imu=1, att_w=1, rp_s=1, yaw_s=1, yaw_rw=1, yaw_drift=1,
    idx=_ROWS,
)  # fmt: skip
_ST_REFILL, _ST_OVER0, _ST_OVER1, _ST_NONFINITE = 1, 2, 4, 8  # status bits of `_sense`


@jit.core
def _draw3(S, NB, row):
    """`_Normals.next3` of kernel stream `row` (the shell keeps the row from running dry)."""
    i = int(S[_SS.idx + row])
    S[_SS.idx + row] = i + 3
    return NB[row, i], NB[row, i + 1], NB[row, i + 2]


@jit.core
def _draw1(S, NB, row):
    """`_Normals.next1` of kernel stream `row`."""
    i = int(S[_SS.idx + row])
    S[_SS.idx + row] = i + 1
    return NB[row, i]


@jit.core
def _f32_over(x):
    """(x rounded to float32 as a float, 1 if that overflows: struct.pack's OverflowError)."""
    y = float(np.float32(x))
    return y, (1 if math.isinf(y) and not math.isinf(x) else 0)


@jit.core
def _imu_read_k(S, NB, o, row, f0, f1, f2, w0, w1, w2, dt):
    """`_Imu.read` of the IMU at S[o:], its streams at rows row..row + 3."""
    if dt > 0.0:  # the bias random walks: accelerometer (stream row + 1), then gyro (row + 3)
        for rw_at, bias, r in ((_IMU.acc_rw, _IMU.ba, row + 1), (_IMU.gyr_rw, _IMU.bg, row + 3)):
            rw = S[o + rw_at]
            if rw != 0.0:
                s = rw * math.sqrt(dt)
                n0, n1, n2 = _draw3(S, NB, r)
                S[o + bias] += s * n0
                S[o + bias + 1] += s * n1
                S[o + bias + 2] += s * n2
    f0 += S[o + _IMU.ba]
    f1 += S[o + _IMU.ba + 1]
    f2 += S[o + _IMU.ba + 2]
    w0 += S[o + _IMU.bg]
    w1 += S[o + _IMU.bg + 1]
    w2 += S[o + _IMU.bg + 2]
    fault = S[o + _IMU.fault] != 0.0
    aw = S[o + _IMU.acc_w]
    if aw != 0.0:
        s = aw * S[o + _IMU.scale] if fault else aw
        n0, n1, n2 = _draw3(S, NB, row)
        f0 += s * n0
        f1 += s * n1
        f2 += s * n2
    gw = S[o + _IMU.gyr_w]
    if gw != 0.0:
        s = gw * S[o + _IMU.scale] if fault else gw
        n0, n1, n2 = _draw3(S, NB, row + 2)
        w0 += s * n0
        w1 += s * n1
        w2 += s * n2
    L = o + _IMU.last
    if fault:
        if S[o + _IMU.freeze] != 0.0 and S[o + _IMU.has_last] != 0.0:
            return S[L], S[L + 1], S[L + 2], S[L + 3], S[L + 4], S[L + 5]
        a, g = o + _IMU.acc_off, o + _IMU.gyr_off
        f0, f1, f2 = f0 + S[a], f1 + S[a + 1], f2 + S[a + 2]
        w0, w1, w2 = w0 + S[g], w1 + S[g + 1], w2 + S[g + 2]
    S[L], S[L + 1], S[L + 2], S[L + 3], S[L + 4], S[L + 5] = f0, f1, f2, w0, w1, w2
    S[o + _IMU.has_last] = 1.0
    return f0, f1, f2, w0, w1, w2


@jit.core
def _imu_wire_k(S, NB, o, row, f0, f1, f2, w0, w1, w2, dt):
    """`_imu_wire` of `_imu_read_k`: the six values as float32, and 1 if one overflows (then
    the shell quantises S's `last` with the reference quantiser)."""
    v0, v1, v2, v3, v4, v5 = _imu_read_k(S, NB, o, row, f0, f1, f2, w0, w1, w2, dt)
    a0, o0 = _f32_over(v0)
    a1, o1 = _f32_over(v1)
    a2, o2 = _f32_over(v2)
    a3, o3 = _f32_over(v3)
    a4, o4 = _f32_over(v4)
    a5, o5 = _f32_over(v5)
    return a0, a1, a2, a3, a4, a5, (o0 | o1 | o2 | o3 | o4 | o5)


@jit.core
def _ahrs_k(S, NB, dt, qw, qx, qy, qz):
    """`SensorSuite._ahrs_sample`'s angles, as float32."""
    roll, pitch, yaw = quat_to_euler((qw, qx, qy, qz))
    yaw_rw = S[_SS.yaw_rw]
    if yaw_rw != 0.0 and dt > 0.0:
        S[_SS.yaw_drift] += yaw_rw * math.sqrt(dt) * _draw1(S, NB, _ROW_YAW_RW)
    yaw += S[_SS.yaw_drift]
    if S[_SS.att_w] != 0.0:
        n0, n1, n2 = _draw3(S, NB, _ROW_AHRS_W)
        rp_s = S[_SS.rp_s]
        roll = _wrap_pi(roll + rp_s * n0)
        pitch = min(_HALF_PI, max(-_HALF_PI, pitch + rp_s * n1))
        yaw += S[_SS.yaw_s] * n2
    yaw = _wrap_pi(yaw)
    return float(np.float32(roll)), float(np.float32(pitch)), float(np.float32(yaw))


@jit.core
def _sense_core(S, NB, dt, f0, f1, f2, w0, w1, w2, qw, qx, qy, qz):
    """One call's IMU and AHRS values from the truth (`SensorSuite._truth`): (status, IMU 0's
    six wire values, IMU 1's six (zeros with one IMU), roll, pitch, yaw). Status bits:
    _ST_REFILL a stream's row is used up (refill before the next call), _ST_OVER0 / _ST_OVER1
    an IMU's value overflows float32."""
    a0, a1, a2, a3, a4, a5, over0 = _imu_wire_k(S, NB, _SS.imu, 0, f0, f1, f2, w0, w1, w2, dt)
    b0 = b1 = b2 = b3 = b4 = b5 = 0.0
    over1 = 0
    if S[_SS.n_imu] > 1.0:
        o = _SS.imu + _IMU.size
        b0, b1, b2, b3, b4, b5, over1 = _imu_wire_k(S, NB, o, 4, f0, f1, f2, w0, w1, w2, dt)
    roll, pitch, yaw = _ahrs_k(S, NB, dt, qw, qx, qy, qz)
    status = _ST_OVER0 * over0 + _ST_OVER1 * over1
    for r in range(_ROWS):
        if S[_SS.idx + r] >= _BLOCK:
            status |= _ST_REFILL
            break
    return (
        float(status), a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, roll, pitch, yaw,
    )  # fmt: skip


def _sense(S, NB, dt, f0, f1, f2, w0, w1, w2, qw, qx, qy, qz):
    """`_sense_core` of `SensorSuite._truth`'s floats (any plant; a ground impulse added)."""
    return _sense_core(S, NB, dt, f0, f1, f2, w0, w1, w2, qw, qx, qy, qz)


def _sense_w(S, NB, W, dt):
    """`_sense_core` of the truth in a compiled Plant's buffer (`Plant.sensor_buffer`: the state
    at SENSOR_STATE as `state_tuple()`, the specific force at SENSOR_SF), with no ground impulse
    to add; only _ST_NONFINITE (nothing done) if `_truth` would raise."""
    o = SENSOR_STATE
    f0, f1, f2 = W[SENSOR_SF], W[SENSOR_SF + 1], W[SENSOR_SF + 2]
    w0, w1, w2 = W[o + 10], W[o + 11], W[o + 12]
    qw, qx, qy, qz = W[o + 6], W[o + 7], W[o + 8], W[o + 9]
    if not math.isfinite(f0 + f1 + f2 + w0 + w1 + w2 + qw + qx + qy + qz):
        z = 0.0
        return (float(_ST_NONFINITE), z, z, z, z, z, z, z, z, z, z, z, z, z, z, z)
    return _sense_core(S, NB, dt, f0, f1, f2, w0, w1, w2, qw, qx, qy, qz)


_SENSE_J, _SENSE_PY = jit.kernel(_sense)
_SENSE_W, _SENSE_W_PY = jit.kernel(_sense_w)


class _FloatsView:
    """A plant seen without its buffer: the suite takes `_sense` (the touchdown's path)."""

    def __init__(self, plant) -> None:
        self.t_s = plant.t_s
        self.state_tuple = plant.state_tuple
        self.specific_force_frd_m_s2 = plant.specific_force_frd_m_s2
        self.contact_dv_ned_m_s = plant.contact_dv_ned_m_s


def warm_up(plant) -> None:
    """Load (or compile) both kernels, `_sense_w` on `plant`'s buffer and `_sense` of its
    floats (first needed at a touchdown, mid-flight), with throwaway suites. Nothing on the
    Python path."""
    if not jit.use_jit():
        return
    t_us = round(plant.t_s * 1e6)
    SensorSuite().sample(plant, t_us)
    SensorSuite().sample(_FloatsView(plant), t_us)


class SensorSuite:
    """IMU, AHRS and GPS models fed with the plant's true state.

    Inputs of `sample(plant, t_us)`: a plant with `t_s` (s), `state.position_ned_m` (m),
    `state.velocity_ned_m_s` (m/s), `state.quaternion_wxyz` (body FRD -> NED),
    `state.omega_body_rad_s` (rad/s, FRD) and `specific_force_frd_m_s2` (m/s^2, FRD), at
    simulation time t_us (int, microseconds, non-decreasing between calls).
    Output: `(ImuSample, AttitudeSample, GpsSample | None)`, quantised as on the wire.

    Deterministic: the same seed and the same sequence of calls give bit-identical samples.
    """

    def __init__(
        self,
        config: SensorConfig | None = None,
        home_lla: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        seed: int = 0,
        faults=(),
    ) -> None:
        """`faults`: a scenario's `sensor_faults` (SensorFault windows), applied from the
        sample times."""
        c = config if config is not None else SensorConfig()
        if not isinstance(c, SensorConfig):
            raise TypeError(f"config = {c!r}: must be a SensorConfig")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed = {seed!r}: must be a non-negative integer")
        if len(home_lla) != 3:
            raise ValueError(f"home_lla = {home_lla!r}: must be (lat_deg, lon_deg, alt_m)")
        self.config = c
        self.frame = LocalFrame(*(float(x) for x in home_lla))
        ss = np.random.SeedSequence(int(seed)).spawn(len(_STREAMS))
        rng = {name: _Normals(s) for name, s in zip(_STREAMS, ss, strict=True)}
        self._rng = rng
        self._init_imus(c, rng)
        self._init_ahrs(c, rng)
        self._init_gps(c, rng)
        self._init_baro(c, rng, float(home_lla[2]))
        self._S = self._NB = None  # the compiled path's buffers (None: the Python path)
        if jit.use_jit():
            self._init_kernel()
        self._init_faults(c, faults)

    def _init_imus(self, c: SensorConfig, rng: dict) -> None:
        """IMUs: instance 0 on the streams it always had, instance 1 on its own."""
        self._imus = tuple(_Imu(c, rng, ("", "imu1_")[i]) for i in range(c.imu_count))
        self._imu0 = self._imus[0]
        self.accel_turn_on_bias_frd_m_s2 = self._imu0.b_acc0
        self.gyro_turn_on_bias_frd_rad_s = self._imu0.b_gyr0
        self.imu1: ImuSample | None = None  # IMU 1's sample of the last `sample` call
        self._t_last_us: int | None = None
        self._contact_dv: tuple | None = None  # the plant's contact_dv_ned_m_s at the last sample

    def _init_ahrs(self, c: SensorConfig, rng: dict) -> None:
        on = c.active
        self._n_att_w, self._n_yaw_rw = rng["ahrs_white"].next3, rng["ahrs_yaw_rw"].next1
        self._att_w = on("ahrs_white_noise")
        self._rp_s = c.ahrs_roll_pitch_sigma_deg * _D2R
        self._yaw_s = c.ahrs_yaw_sigma_deg * _D2R
        self._yaw_rw = c.ahrs_yaw_random_walk_deg_rt_s * _D2R if on("ahrs_yaw_random_walk") else 0.0
        self._yaw_drift = 0.0

    def _init_gps(self, c: SensorConfig, rng: dict) -> None:
        on = c.active
        self._gps_period_us = 1e6 / c.gps_rate_hz
        self._gps_latency_us = c.gps_latency_s * 1e6
        self._gps_white = (c.gps_white_sigma_h_m, c.gps_white_sigma_h_m, c.gps_white_sigma_v_m)
        self._gps_white_on = on("gps_white_noise")
        self._gm_on = on("gps_markov_noise")
        self._gm_sigma = (c.gps_markov_sigma_h_m, c.gps_markov_sigma_h_m, c.gps_markov_sigma_v_m)
        self._gm_tau = (c.gps_markov_tau_h_s, c.gps_markov_tau_h_s, c.gps_markov_tau_v_s)
        self._gm = [0.0, 0.0, 0.0]
        if self._gm_on and c.gps_markov_stationary_start:
            n = rng["gps_markov"].next3()
            self._gm = [self._gm_sigma[i] * n[i] for i in range(3)]
        self._vel_on = on("gps_velocity_noise")
        self._vel_s = (c.gps_vel_sigma_h_m_s, c.gps_vel_sigma_h_m_s, c.gps_vel_sigma_v_m_s)
        self._gps_err = tuple(self._gm)
        self._gps_pending: deque = deque()  # (delivery_us, GpsSample)
        self._gps_t0_us: int | None = None
        self._gps_k = 0  # index of the next epoch
        self._gps_next_us = 0.0
        self._gps_last_valid_us: int | None = None
        self._gps_last_fix: GpsSample | None = None

    def _init_baro(self, c: SensorConfig, rng: dict, home_alt_m: float) -> None:
        on = c.active
        self._home_alt_m = home_alt_m
        self._baro_on = bool(c.baro_present)
        self._baro_period_us = 1e6 / c.baro_rate_hz
        self._baro_t0_us: int | None = None
        self._baro_k = 0
        self._baro_next_us = -math.inf if self._baro_on else math.inf  # first call: a reading
        self._baro_w = c.baro_noise_pa if on("baro_white_noise") else 0.0
        self._baro_rw = c.baro_drift_pa_rt_s if on("baro_drift") else 0.0
        self._baro_res = c.baro_resolution_pa
        b0 = 0.0
        if on("baro_turn_on_bias"):
            b0 = c.baro_turn_on_bias_sigma_pa * rng["baro_turn_on"].next1()
        self.baro_turn_on_bias_pa = b0
        self._baro_drift_pa = 0.0
        self._baro_last_us: int | None = None
        self._baro_last_pa: float | None = None
        self._baro_err_m = 0.0

    def _init_kernel(self) -> None:
        """The compiled path's buffers: S with the IMUs' and the AHRS's constants and state
        (as built above), NB with the first block of each kernel stream."""
        S = np.zeros(_SS.size)
        for i, m in enumerate(self._imus):
            o = _SS.imu + i * _IMU.size
            S[o + _IMU.acc_w], S[o + _IMU.gyr_w] = m.acc_w, m.gyr_w
            S[o + _IMU.acc_rw], S[o + _IMU.gyr_rw] = m.acc_rw, m.gyr_rw
            S[o + _IMU.ba : o + _IMU.ba + 3] = m.ba
            S[o + _IMU.bg : o + _IMU.bg + 3] = m.bg
        S[_SS.n_imu] = len(self._imus)
        S[_SS.att_w] = 1.0 if self._att_w else 0.0
        S[_SS.rp_s], S[_SS.yaw_s] = self._rp_s, self._yaw_s
        S[_SS.yaw_rw], S[_SS.yaw_drift] = self._yaw_rw, self._yaw_drift
        NB = np.empty((_ROWS, _BLOCK))
        for r, name in enumerate(_KERNEL_STREAMS):
            NB[r] = self._rng[name].take_block()
        self._S, self._NB = S, NB

    def _refill(self) -> None:
        """The kernel streams whose row is used up: their generator's next block."""
        S, NB = self._S, self._NB
        for r, name in enumerate(_KERNEL_STREAMS):
            if S[_SS.idx + r] >= _BLOCK:
                NB[r] = self._rng[name].take_block()
                S[_SS.idx + r] = 0.0

    def _init_faults(self, c: SensorConfig, faults) -> None:
        """The scenario's windows (start, end or None, fault), those active now."""
        self.events: list[dict] = []
        plan = []
        for f in sorted(faults, key=lambda f: f.t_s):
            if not isinstance(f, SensorFault):
                raise TypeError(f"faults: {f!r} is not a hexftc.scenario.config.SensorFault")
            if f.sensor == "imu" and f.instance >= c.imu_count:
                raise SensorConfigError(
                    f"faults: imu instance {f.instance}: imu_count = {c.imu_count}"
                )
            end = None if f.duration_s is None else round((f.t_s + f.duration_s) * 1e6)
            plan.append((round(f.t_s * 1e6), end, f))
        self._plan = plan
        self._plan_i = 0
        self._active: dict[str, tuple] = {}  # unit (`_unit`) -> (fault, source, end_us or None)
        self._next_fault_us = plan[0][0] if plan else math.inf
        self._apply_faults()

    # -- read-outs for tests and traces --------------------------------------------------------
    @property
    def gps_error_ned_m(self) -> tuple[float, float, float]:
        """Position error (m, NED) of the latest GPS fix taken (white + Gauss-Markov), before
        wire quantisation; before the first fix, the initial Gauss-Markov error."""
        return self._gps_err

    @property
    def gps_markov_error_ned_m(self) -> tuple[float, float, float]:
        """Current Gauss-Markov (slowly wandering) part of the GPS position error, m."""
        return tuple(self._gm)

    @property
    def accel_bias_frd_m_s2(self) -> tuple[float, float, float]:
        """Current accelerometer bias (turn-on + random walk) of IMU 0, m/s^2."""
        return self.imu_bias(0)[0]

    @property
    def gyro_bias_frd_rad_s(self) -> tuple[float, float, float]:
        """Current gyro bias (turn-on + random walk) of IMU 0, rad/s."""
        return self.imu_bias(0)[1]

    def imu_bias(self, instance: int) -> tuple[tuple, tuple, tuple, tuple]:
        """IMU `instance`'s (accel bias, gyro bias, accel turn-on, gyro turn-on) now: m/s^2,
        rad/s."""
        m = self._imus[instance]
        if self._S is None:
            return tuple(m.ba), tuple(m.bg), m.b_acc0, m.b_gyr0
        o = _SS.imu + instance * _IMU.size + _IMU.ba
        b = self._S[o : o + 6].tolist()  # ba, bg
        return tuple(b[:3]), tuple(b[3:]), m.b_acc0, m.b_gyr0

    @property
    def imu_count(self) -> int:
        return len(self._imus)

    @property
    def ahrs_yaw_drift_rad(self) -> float:
        """Current random-walk part of the AHRS yaw error, rad."""
        return self._yaw_drift if self._S is None else float(self._S[_SS.yaw_drift])

    @property
    def baro_drift_pa(self) -> float:
        """Current random-walk part of the barometer offset, Pa."""
        return self._baro_drift_pa

    @property
    def baro_error_m(self) -> float:
        """Pressure-altitude error (m) of the latest reading vs the true altitude, before wire
        quantisation (the offset, drift, noise and a glitch, in metres)."""
        return self._baro_err_m

    # -- faults ---------------------------------------------------------------------------------
    def set_fault(
        self, sensor: str, kind: str, *, source: str = "gcs", instance: int = 0, **params
    ) -> None:
        """Give `sensor` ("gps", "imu", "baro"; an IMU by `instance` 0 or 1) fault `kind`
        ("off", "glitch", "noise", "freeze") with its parameters (`offset_ned_m`, `offset_m`,
        `accel_offset_frd_m_s2`, `gyro_offset_frd_rad_s`, `noise_scale`: see
        `hexftc.scenario.config.SensorFault`) from the next sample on, until `clear_fault`.
        Replaces a fault active on that unit. Bad arguments raise `ScenarioError` (one line
        naming the field)."""
        t_us = self._t_last_us or 0
        f = SensorFault(t_s=t_us * 1e-6, sensor=sensor, kind=kind, instance=instance, **params)
        if sensor == "imu" and instance >= len(self._imus):
            raise SensorConfigError(f"instance = {instance}: this suite has {len(self._imus)} IMU")
        self._start(f, source, None, t_us)

    def clear_fault(self, sensor: str, *, source: str = "gcs", instance: int = 0) -> bool:
        """End the fault of `sensor` (IMU `instance`); True if there was one."""
        if sensor not in SENSORS:
            raise SensorConfigError(f"sensor = {sensor!r}: must be one of {', '.join(SENSORS)}")
        unit = _unit(sensor, instance)
        if unit not in self._active:
            return False
        self._end(unit, source, self._t_last_us or 0)
        return True

    def health(self) -> dict[str, bool]:
        """Present and fault-free now, per sensor: gyro, accel (IMU 0), mag (AHRS heading:
        never faulted), baro, gps; with two IMUs also gyro2, accel2 (IMU 1)."""
        a = self._active
        imu = "imu" not in a
        h = {
            "gyro": imu,
            "accel": imu,
            "mag": True,
            "baro": self._baro_on and "baro" not in a,
            "gps": "gps" not in a,
        }
        if len(self._imus) > 1:
            h["gyro2"] = h["accel2"] = "imu1" not in a
        return h

    @property
    def fault_plan(self) -> tuple:
        """The scenario's fault windows (SensorFault), in time order."""
        return tuple(f for _, _, f in self._plan)

    @property
    def active_faults(self) -> dict[str, str]:
        """unit ("gps", "baro", "imu" = IMU 0, "imu1" = IMU 1) -> kind of the faults active now."""
        return {k: v[0].kind for k, v in self._active.items()}

    def _name(self, f: SensorFault) -> str:
        """How events name the unit: "imu 1" for IMU 1 (and "imu 0" with two IMUs), else the
        sensor."""
        if f.sensor == "imu" and (f.instance or len(self._imus) > 1):
            return f"imu {f.instance}"
        return f.sensor

    def _start(self, f: SensorFault, source: str, end_us, t_us: int) -> None:
        unit = _unit(f.sensor, f.instance)
        if unit in self._active:
            self._end(unit, source, t_us)
        self._active[unit] = (f, source, end_us)
        p = ", ".join(f"{k} {v}" for k, v in f.params.items())
        until = "" if end_us is None else f" until {end_us * 1e-6:.3f} s"
        detail = f"{self._name(f)} {f.kind}{' (' + p + ')' if p else ''}{until}"
        self._event("sensor_fault", f, source, t_us, detail, params=f.params)

    def _end(self, unit: str, source: str, t_us: int) -> None:
        f, _, _ = self._active.pop(unit)
        self._event("sensor_fault_end", f, source, t_us, f"{self._name(f)} {f.kind} ended")

    def _event(self, kind: str, f: SensorFault, source: str, t_us: int, detail: str, **extra):
        """A fault window's start or end in `events` (then the switches set anew)."""
        e = {"t_s": t_us * 1e-6, "source": source, "kind": kind, "sensor": f.sensor}
        e.update(fault=f.kind, **extra, detail=detail)
        if f.sensor == "imu":
            e["instance"] = f.instance
        self.events.append(e)
        self._apply_faults()

    def _fault_tick(self, t_us: int) -> None:
        """Scenario windows that end or start at or before t_us (ends first)."""
        for unit, (_, _, end) in list(self._active.items()):
            if end is not None and end <= t_us:
                self._end(unit, "scenario", end)
        plan = self._plan
        while self._plan_i < len(plan) and plan[self._plan_i][0] <= t_us:
            t0, end, f = plan[self._plan_i]
            self._plan_i += 1
            if end is not None and end <= t_us:  # a window shorter than the call spacing
                self._start(f, "scenario", end, t0)
                self._end(_unit(f.sensor, f.instance), "scenario", end)
            else:
                self._start(f, "scenario", end, t0)
        nxt = [e for _, _, e in self._active.values() if e is not None]
        if self._plan_i < len(plan):
            nxt.append(plan[self._plan_i][0])
        self._next_fault_us = min(nxt) if nxt else math.inf

    def _apply_faults(self) -> None:
        """The per-sensor switches the sample path reads."""
        a = self._active

        def get(sensor, kind):
            e = a.get(sensor)
            return e[0] if e is not None and e[0].kind == kind else None

        g = get("gps", "glitch")
        self._gps_off = get("gps", "off") is not None
        self._gps_freeze = get("gps", "freeze") is not None
        self._gps_offset = g.offset_ned_m if g is not None else None
        n = get("gps", "noise")
        self._gps_scale = n.noise_scale if n is not None else 1.0
        g = get("baro", "glitch")
        self._baro_off = get("baro", "off") is not None
        self._baro_freeze = get("baro", "freeze") is not None
        self._baro_offset_m = g.offset_m if g is not None else 0.0
        n = get("baro", "noise")
        self._baro_scale = n.noise_scale if n is not None else 1.0
        for i, m in enumerate(self._imus):
            e = a.get(_unit("imu", i))
            m.set_fault(e[0] if e is not None else None)
            if self._S is not None:  # the compiled path reads the switches from S
                o = _SS.imu + i * _IMU.size
                S = self._S
                S[o + _IMU.fault], S[o + _IMU.freeze] = float(m.fault), float(m.freeze)
                S[o + _IMU.scale] = m.scale
                S[o + _IMU.acc_off : o + _IMU.acc_off + 3] = m.acc_off
                S[o + _IMU.gyr_off : o + _IMU.gyr_off + 3] = m.gyr_off
        if self._t_last_us is not None:  # a fault set from outside: its end may come first
            nxt = [e for _, _, e in a.values() if e is not None]
            if self._plan_i < len(self._plan):
                nxt.append(self._plan[self._plan_i][0])
            self._next_fault_us = min(nxt) if nxt else math.inf

    # -- the 3 ms call --------------------------------------------------------------------------
    def sample(self, plant, t_us: int) -> tuple[ImuSample, AttitudeSample, GpsSample | None]:
        """Samples of all sensors at time t_us (int, us); see the class docstring."""
        dt = self._advance(plant, t_us)
        t_us = int(t_us)
        if t_us >= self._next_fault_us:
            self._fault_tick(t_us)
        if self._S is not None:  # the IMUs and the AHRS in one compiled call
            return self._sample_compiled(plant, t_us, dt)
        st, q, f, w = self._truth(plant, t_us, dt)
        imu = self._imu_samples(st, f, w, t_us, dt)
        att = self._ahrs_sample(q, t_us, dt)
        return imu, att, self._gps_sample(st, t_us)

    def _sample_compiled(self, plant, t_us: int, dt: float):
        """`_truth`, `_imu_samples`, `_ahrs_sample` and `_gps_sample` with the IMUs and the
        AHRS as one kernel call: `_sense_w` on a compiled `sitl.plant.Plant`'s own buffer when
        the ground gave no impulse since the last call (the usual period), else `_sense` of
        `_truth`'s floats. The state tuple only when the barometer or the GPS reads it."""
        get_buffer = getattr(plant, "sensor_buffer", None)
        W = get_buffer() if get_buffer is not None else None
        st = None
        if W is not None:  # `_truth`'s contact bookkeeping: no new impulse -> nothing to add
            dv = plant.contact_dv_ned_m_s
            last = self._contact_dv
            if last is not None and dt > 0.0 and dv != last:
                W = None  # an impulse: `_truth` adds it to the specific force
            elif last is None or dt > 0.0:
                self._contact_dv = dv
        if W is not None:
            r = _SENSE_W(self._S, self._NB, W, dt)
            if r[0] == _ST_NONFINITE:  # nothing done: `_truth` raises its error
                self._contact_dv = last
                self._truth(plant, t_us, dt)
        else:
            st, q, f, w = self._truth(plant, t_us, dt)
            r = _SENSE_J(self._S, self._NB, dt, *f, *w, *q)
        status = int(r[0])
        gps_due = self._gps_t0_us is None or t_us >= self._gps_next_us  # a fix to take
        if st is None and (gps_due or t_us >= self._baro_next_us):
            st = plant.state_tuple()
        if status & _ST_REFILL:
            self._refill()
        baro = self._baro_sample(st, t_us) if t_us >= self._baro_next_us else None
        if status & _ST_OVER0:  # beyond float32: the reference quantiser on the raw values
            o = _SS.imu + _IMU.last
            imu = _imu_wire(t_us, *self._S[o : o + 6].tolist(), baro)
        else:
            imu = ImuSample(t_us, r[1:4], r[4:7], baro)
        if len(self._imus) > 1:
            if status & _ST_OVER1:
                o = _SS.imu + _IMU.size + _IMU.last
                self.imu1 = _imu_wire(t_us, *self._S[o : o + 6].tolist())
            else:
                self.imu1 = ImuSample(t_us, r[7:10], r[10:13], None)
        att = AttitudeSample((t_us // 1000) * 1000, r[13], r[14], r[15])
        pending = self._gps_pending
        if gps_due or (pending and pending[0][0] <= t_us):  # else `_gps_sample` gives None
            return imu, att, self._gps_sample(st, t_us)
        return imu, att, None

    def _advance(self, plant, t_us: int) -> float:
        """The time since the last call, s (0 at the first); t_us becomes the last call's."""
        if isinstance(t_us, bool) or not isinstance(t_us, (int, np.integer)):
            raise TypeError(f"t_us = {t_us!r}: must be an integer number of microseconds")
        t_us = int(t_us)
        t_last = self._t_last_us
        if t_last is None:
            dt = 0.0
        elif t_us < t_last:
            raise ValueError(f"t_us = {t_us}: earlier than the previous call ({t_last})")
        else:
            dt = (t_us - t_last) * 1e-6
        if abs(plant.t_s * 1e6 - t_us) > 1000.0:
            raise ValueError(f"t_us = {t_us}: plant.t_s = {plant.t_s!r} s is more than 1 ms off")
        self._t_last_us = t_us
        return dt

    def _truth(self, plant, t_us: int, dt: float):
        """(state, quaternion, specific force FRD m/s^2, rate FRD rad/s) the sensors measure:
        the ground's contact impulse since the last call added to the specific force as its
        mean over the interval."""
        state_tuple = getattr(plant, "state_tuple", None)
        if state_tuple is not None:  # sitl.plant.Plant: 13 floats, no arrays
            st = state_tuple()
            q = st[6:10]
            w0, w1, w2 = st[10:13]
        else:  # any plant with a `state` of arrays / sequences
            st = plant.state
            w0, w1, w2 = _floats(st.omega_body_rad_s)
            q = _floats(st.quaternion_wxyz)
        sf = plant.specific_force_frd_m_s2
        f0, f1, f2 = sf if type(sf) is tuple else _floats(sf)
        dv = getattr(plant, "contact_dv_ned_m_s", None)  # the ground's impulse since the last
        last = self._contact_dv
        if dv is not None and (last is None or dt > 0.0):
            self._contact_dv = dv
            if last is not None and dv != last:  # its mean over the interval, in the body
                a = rot_apply_T(
                    rot_from_quat(*q), [(x - y) / dt for x, y in zip(dv, last, strict=True)]
                )
                f0, f1, f2 = f0 + a[0], f1 + a[1], f2 + a[2]
        if not math.isfinite(f0 + f1 + f2 + w0 + w1 + w2 + q[0] + q[1] + q[2] + q[3]):
            raise ValueError(
                f"plant state not finite at t_us = {t_us}: specific_force_frd_m_s2 = "
                f"{(f0, f1, f2)}, omega_body_rad_s = {(w0, w1, w2)}, quaternion_wxyz = {list(q)}"
            )
        return st, q, (f0, f1, f2), (w0, w1, w2)

    def _imu_samples(self, st, f, w, t_us: int, dt: float) -> ImuSample:
        """IMUs: truth + bias (turn-on + random walk) + white; the barometer rides on IMU 0.
        IMU 1's sample (if any) goes to `imu1`; IMU 0's is returned."""
        imus = self._imus
        v = imus[0].read(*f, *w, dt)
        baro = self._baro_sample(st, t_us) if t_us >= self._baro_next_us else None
        imu = _imu_wire(t_us, *v, baro)
        if len(imus) > 1:
            self.imu1 = _imu_wire(t_us, *imus[1].read(*f, *w, dt))
        return imu

    def _ahrs_sample(self, q, t_us: int, dt: float) -> AttitudeSample:
        """AHRS: ZYX Euler of the true attitude + white + yaw random walk."""
        roll, pitch, yaw = quat_to_euler(q)
        if self._yaw_rw and dt > 0.0:
            self._yaw_drift += self._yaw_rw * math.sqrt(dt) * self._n_yaw_rw()
        yaw += self._yaw_drift
        if self._att_w:
            n0, n1, n2 = self._n_att_w()
            roll = _wrap_pi(roll + self._rp_s * n0)
            pitch = min(_HALF_PI, max(-_HALF_PI, pitch + self._rp_s * n1))
            yaw += self._yaw_s * n2
        return _attitude_wire(t_us, roll, pitch, _wrap_pi(yaw))

    def _gps_sample(self, st, t_us: int) -> GpsSample | None:
        """GPS: take a fix at each epoch, deliver it `latency` later (None: nothing due)."""
        if self._gps_t0_us is None:
            self._gps_t0_us = t_us
            self._gps_next_us = float(t_us)
        if t_us >= self._gps_next_us:
            if not self._gps_off:
                self._gps_fix(st, t_us)
            while self._gps_next_us <= t_us:  # skip epochs missed by sparse calls
                self._gps_k += 1
                self._gps_next_us = self._gps_t0_us + self._gps_k * self._gps_period_us
        pending = self._gps_pending
        gps = pending.popleft()[1] if pending and pending[0][0] <= t_us else None
        if gps is not None and self._gps_off:
            gps = None  # a receiver switched off delivers nothing, not even older fixes
        return gps

    def _baro_sample(self, st, t_us: int):
        """The barometer reading due at t_us (`BaroSample`), or None between readings / off."""
        if self._baro_t0_us is None:
            self._baro_t0_us = t_us
            self._baro_next_us = float(t_us)
        while self._baro_next_us <= t_us:
            self._baro_k += 1
            self._baro_next_us = self._baro_t0_us + self._baro_k * self._baro_period_us
        last = self._baro_last_us
        self._baro_last_us = t_us
        if self._baro_rw and last is not None:
            self._baro_drift_pa += (
                self._baro_rw * math.sqrt((t_us - last) * 1e-6) * self._rng["baro_drift"].next1()
            )
        if self._baro_off:
            return None
        d = st[2] if type(st) is tuple else _floats(st.position_ned_m)[2]
        alt_true = self._home_alt_m - d
        if self._baro_freeze and self._baro_last_pa is not None:
            p = self._baro_last_pa
        else:
            p = isa_pressure_pa(alt_true + self._baro_offset_m)
            p += self.baro_turn_on_bias_pa + self._baro_drift_pa
            if self._baro_w:
                p += self._baro_w * self._baro_scale * self._rng["baro_white"].next1()
            if self._baro_res > 0.0:
                p = round(p / self._baro_res) * self._baro_res
            self._baro_last_pa = p
        b = _baro_wire(p)
        self._baro_err_m = b.pressure_alt_m - alt_true
        return b

    def _gps_fix(self, st, t_us: int) -> None:
        """Take a fix from `st`: a 13-float `state_tuple()` or a plant `state` object."""
        if type(st) is tuple:
            p, v = st[0:3], list(st[3:6])
        else:
            p = _floats(st.position_ned_m)
            v = _floats(st.velocity_ned_m_s)
        if not math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2]):
            raise ValueError(
                f"plant state not finite at t_us = {t_us}: position_ned_m = {p}, "
                f"velocity_ned_m_s = {v}"
            )
        gm = self._gm
        if self._gm_on and self._gps_last_valid_us is not None:
            dt = (t_us - self._gps_last_valid_us) * 1e-6
            n = self._rng["gps_markov"].next3()
            for i in range(3):  # exact discretisation of dx = -x/tau dt + sigma sqrt(2/tau) dW
                phi = math.exp(-dt / self._gm_tau[i])
                gm[i] = phi * gm[i] + self._gm_sigma[i] * math.sqrt(1.0 - phi * phi) * n[i]
        self._gps_last_valid_us = t_us
        last = self._gps_last_fix
        if self._gps_freeze and last is not None:  # the last fix again, with a new time
            fix = GpsSample(t_us, last.lat_deg, last.lon_deg, last.alt_m, last.vel_ned_m_s)
            self._gps_pending.append((t_us + self._gps_latency_us, quantize_gps(fix)))
            return
        e = list(gm)
        k = self._gps_scale
        if self._gps_white_on:
            n = self._rng["gps_white"].next3()
            s = self._gps_white
            e = [e[0] + k * s[0] * n[0], e[1] + k * s[1] * n[1], e[2] + k * s[2] * n[2]]
        if self._vel_on:
            n = self._rng["gps_vel"].next3()
            s = self._vel_s
            v = [v[0] + k * s[0] * n[0], v[1] + k * s[1] * n[1], v[2] + k * s[2] * n[2]]
        o = self._gps_offset
        if o is not None:  # a glitch: the receiver's solution jumps
            e = [e[0] + o[0], e[1] + o[1], e[2] + o[2]]
        self._gps_err = (e[0], e[1], e[2])
        lat, lon, alt = self.frame.to_lla(p[0] + e[0], p[1] + e[1], p[2] + e[2])
        fix = quantize_gps(GpsSample(t_us, lat, lon, alt, (v[0], v[1], v[2])))
        self._gps_last_fix = fix
        self._gps_pending.append((t_us + self._gps_latency_us, fix))
