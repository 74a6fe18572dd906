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

Randomness: one `numpy.random.Generator` per noise component, all spawned from
`SeedSequence(seed)` in the fixed order of `_STREAMS`, so switching one component off does not
change any other's noise. Normals are drawn in blocks of 3072 and served as Python floats.
"""

from __future__ import annotations

import math
import struct
from collections import deque

import numpy as np

from hexftc.model.geodesy import LocalFrame
from hexftc.model.rotation import quat_to_euler
from hexftc.model.sensing import (
    AttitudeSample,
    GpsSample,
    ImuSample,
    quantize_gps,
    quantize_imu,
)
from hexftc.model.vehicle import G_M_S2
from sitl.config import SensorConfig, SensorConfigError  # noqa: F401 (re-exported)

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
)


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


def _floats(v) -> list:
    """A plant vector (numpy array, tuple or list) as a list of Python floats."""
    try:
        return v.tolist()
    except AttributeError:
        return [float(x) for x in v]


def _imu_wire(t_us: int, f0, f1, f2, w0, w1, w2) -> ImuSample:
    """`quantize_imu(ImuSample(...))`, bit-identical (float32 round-to-nearest), ~8x faster."""
    try:
        a0, a1, a2, g0, g1, g2 = _F32x6.unpack(_F32x6.pack(f0, f1, f2, w0, w1, w2))
    except OverflowError:  # beyond float32 range: let the reference quantiser decide
        return quantize_imu(ImuSample(t_us, (f0, f1, f2), (w0, w1, w2)))
    return ImuSample(t_us, (a0, a1, a2), (g0, g1, g2))


def _attitude_wire(t_us: int, roll: float, pitch: float, yaw: float) -> AttitudeSample:
    """`quantize_attitude(AttitudeSample(...))`, bit-identical, faster (angles are < 4)."""
    r, p, y = _F32x3.unpack(_F32x3.pack(roll, pitch, yaw))
    return AttitudeSample((t_us // 1000) * 1000, r, p, y)


def _wrap_pi(a: float) -> float:
    if -math.pi < a <= math.pi:
        return a
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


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
    ) -> None:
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
        self._n_acc_w, self._n_acc_rw = rng["accel_white"].next3, rng["accel_rw"].next3
        self._n_gyr_w, self._n_gyr_rw = rng["gyro_white"].next3, rng["gyro_rw"].next3
        self._n_att_w, self._n_yaw_rw = rng["ahrs_white"].next3, rng["ahrs_yaw_rw"].next1
        on = c.active

        # IMU: per-sample white sigma, random-walk density, turn-on bias (drawn once).
        rbw = math.sqrt(c.imu_noise_bandwidth_hz)
        white = on("imu_white_noise")
        self._acc_w = c.accel_noise_density_ug_rthz * 1e-6 * G_M_S2 * rbw if white else 0.0
        self._gyr_w = c.gyro_noise_density_mdps_rthz * 1e-3 * _D2R * rbw if white else 0.0
        self._acc_rw = c.accel_bias_random_walk_m_s3_rthz if on("imu_bias_random_walk") else 0.0
        self._gyr_rw = c.gyro_bias_random_walk_rad_s2_rthz if on("imu_bias_random_walk") else 0.0
        b_acc = b_gyr = (0.0, 0.0, 0.0)
        if on("imu_turn_on_bias"):
            s = c.accel_turn_on_bias_sigma_m_s2
            b_acc = tuple(s * n for n in rng["accel_turn_on"].next3())
            s = c.gyro_turn_on_bias_sigma_rad_s
            b_gyr = tuple(s * n for n in rng["gyro_turn_on"].next3())
        self.accel_turn_on_bias_frd_m_s2 = b_acc
        self.gyro_turn_on_bias_frd_rad_s = b_gyr
        self._ba = list(b_acc)  # current total accel bias
        self._bg = list(b_gyr)

        # AHRS.
        self._att_w = on("ahrs_white_noise")
        self._rp_s = c.ahrs_roll_pitch_sigma_deg * _D2R
        self._yaw_s = c.ahrs_yaw_sigma_deg * _D2R
        self._yaw_rw = c.ahrs_yaw_random_walk_deg_rt_s * _D2R if on("ahrs_yaw_random_walk") else 0.0
        self._yaw_drift = 0.0

        # GPS.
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
        self._t_last_us: int | None = None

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
        """Current accelerometer bias (turn-on + random walk), m/s^2."""
        return tuple(self._ba)

    @property
    def gyro_bias_frd_rad_s(self) -> tuple[float, float, float]:
        """Current gyro bias (turn-on + random walk), rad/s."""
        return tuple(self._bg)

    @property
    def ahrs_yaw_drift_rad(self) -> float:
        """Current random-walk part of the AHRS yaw error, rad."""
        return self._yaw_drift

    # -- the 3 ms call --------------------------------------------------------------------------
    def sample(self, plant, t_us: int) -> tuple[ImuSample, AttitudeSample, GpsSample | None]:
        """Samples of all sensors at time t_us (int, us); see the class docstring."""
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
        if not math.isfinite(f0 + f1 + f2 + w0 + w1 + w2 + q[0] + q[1] + q[2] + q[3]):
            raise ValueError(
                f"plant state not finite at t_us = {t_us}: specific_force_frd_m_s2 = "
                f"{(f0, f1, f2)}, omega_body_rad_s = {(w0, w1, w2)}, quaternion_wxyz = {list(q)}"
            )

        # IMU: truth + bias (turn-on + random walk) + white.
        ba, bg = self._ba, self._bg
        if dt > 0.0:
            if self._acc_rw:
                s = self._acc_rw * math.sqrt(dt)
                n0, n1, n2 = self._n_acc_rw()
                ba[0] += s * n0
                ba[1] += s * n1
                ba[2] += s * n2
            if self._gyr_rw:
                s = self._gyr_rw * math.sqrt(dt)
                n0, n1, n2 = self._n_gyr_rw()
                bg[0] += s * n0
                bg[1] += s * n1
                bg[2] += s * n2
        f0 += ba[0]
        f1 += ba[1]
        f2 += ba[2]
        w0 += bg[0]
        w1 += bg[1]
        w2 += bg[2]
        if self._acc_w:
            s = self._acc_w
            n0, n1, n2 = self._n_acc_w()
            f0 += s * n0
            f1 += s * n1
            f2 += s * n2
        if self._gyr_w:
            s = self._gyr_w
            n0, n1, n2 = self._n_gyr_w()
            w0 += s * n0
            w1 += s * n1
            w2 += s * n2
        imu = _imu_wire(t_us, f0, f1, f2, w0, w1, w2)

        # AHRS: ZYX Euler of the true attitude + white + yaw random walk.
        roll, pitch, yaw = quat_to_euler(q)
        if self._yaw_rw and dt > 0.0:
            self._yaw_drift += self._yaw_rw * math.sqrt(dt) * self._n_yaw_rw()
        yaw += self._yaw_drift
        if self._att_w:
            n0, n1, n2 = self._n_att_w()
            roll = _wrap_pi(roll + self._rp_s * n0)
            pitch = min(_HALF_PI, max(-_HALF_PI, pitch + self._rp_s * n1))
            yaw += self._yaw_s * n2
        att = _attitude_wire(t_us, roll, pitch, _wrap_pi(yaw))

        # GPS: take a fix at each epoch, deliver it `latency` later.
        if self._gps_t0_us is None:
            self._gps_t0_us = t_us
            self._gps_next_us = float(t_us)
        if t_us >= self._gps_next_us:
            self._gps_fix(st, t_us)
            while self._gps_next_us <= t_us:  # skip epochs missed by sparse calls
                self._gps_k += 1
                self._gps_next_us = self._gps_t0_us + self._gps_k * self._gps_period_us
        pending = self._gps_pending
        gps = pending.popleft()[1] if pending and pending[0][0] <= t_us else None
        return imu, att, gps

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
        e = list(gm)
        if self._gps_white_on:
            n = self._rng["gps_white"].next3()
            s = self._gps_white
            e = [e[0] + s[0] * n[0], e[1] + s[1] * n[1], e[2] + s[2] * n[2]]
        if self._vel_on:
            n = self._rng["gps_vel"].next3()
            s = self._vel_s
            v = [v[0] + s[0] * n[0], v[1] + s[1] * n[1], v[2] + s[2] * n[2]]
        self._gps_err = (e[0], e[1], e[2])
        lat, lon, alt = self.frame.to_lla(p[0] + e[0], p[1] + e[1], p[2] + e[2])
        fix = quantize_gps(GpsSample(t_us, lat, lon, alt, (v[0], v[1], v[2])))
        self._gps_pending.append((t_us + self._gps_latency_us, fix))
