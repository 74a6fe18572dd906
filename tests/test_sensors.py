"""Sensor models: noise statistics, determinism, GPS latency and rate, exact truth without noise."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from hexftc.model.geodesy import LocalFrame
from hexftc.model.rotation import euler_to_quat, quat_to_euler
from hexftc.model.sensing import (
    AttitudeSample,
    ImuSample,
    baro_from_pressure,
    isa_pressure_pa,
    quantize_attitude,
    quantize_imu,
)
from hexftc.model.vehicle import G_M_S2
from sitl.sensors import SensorConfig, SensorConfigError, SensorSuite

HOME = (47.397742, 8.545594, 488.0)
D2R = math.pi / 180.0
QUIET = dict(noise=False)


class FakePlant:
    """Stand-in for sitl.plant.Plant: a rigid body on a prescribed trajectory."""

    def __init__(self, moving=False):
        self.moving = moving
        self.set_time(0)

    def truth(self, t_s):
        if not self.moving:
            return (1.0, -2.0, -10.0), (0.0, 0.0, 0.0), (0.05, -0.02, 0.7)
        pos = (3.0 * math.sin(0.5 * t_s), 2.0 * t_s, -10.0 - 0.1 * t_s)
        vel = (1.5 * math.cos(0.5 * t_s), 2.0, -0.1)
        return pos, vel, (0.1 * math.sin(t_s), 0.05, 0.7 + 0.3 * t_s)

    def set_time(self, t_us):
        self.t_s = t_us * 1e-6
        pos, vel, euler = self.truth(self.t_s)
        self.state = SimpleNamespace(
            position_ned_m=np.array(pos),
            velocity_ned_m_s=np.array(vel),
            quaternion_wxyz=np.array(euler_to_quat(*euler)),
            omega_body_rad_s=np.array([0.3, -0.2, 1.5 * math.sin(self.t_s) * self.moving]),
        )
        fz = -G_M_S2 + 0.1 * math.cos(self.t_s) * self.moving
        self.specific_force_frd_m_s2 = np.array([0.4, -0.3, fz])


def run(suite, plant, step_us, n, t0_us=0):
    """n calls every step_us; returns lists of (t_us, imu, att, gps_or_None)."""
    out = []
    for k in range(n):
        t = t0_us + k * step_us
        plant.set_time(t)
        out.append((t, *suite.sample(plant, t)))
    return out


def suite(seed=0, **overrides):
    return SensorSuite(SensorConfig.from_overrides(overrides), home_lla=HOME, seed=seed)


def gps_ned(frame, fix):
    return np.array(frame.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m))


# ---------------------------------------------------------------------------------------------
def test_no_noise_is_exact_quantised_truth():
    s, p = suite(**QUIET), FakePlant(moving=True)
    fixes = baros = 0
    for k in range(400):
        t = 3000 * k
        p.set_time(t)
        imu, att, gps = s.sample(p, t)
        # the barometer rides in HIGHRES_IMU: exact ISA pressure, 1 Pa steps, float32 fields
        baro = None
        if k * 3000 % 20000 < 3000:  # 50 Hz readings at the first call at or after each epoch
            baro = baro_from_pressure(round(isa_pressure_pa(HOME[2] - p.state.position_ned_m[2])))
            baros += 1
        assert imu == quantize_imu(
            ImuSample(t, tuple(p.specific_force_frd_m_s2), tuple(p.state.omega_body_rad_s), baro)
        )
        roll, pitch, yaw = quat_to_euler(tuple(p.state.quaternion_wxyz))
        assert att == quantize_attitude(AttitudeSample(t, roll, pitch, yaw))
        if gps is not None:
            fixes += 1
            pos, vel, _ = p.truth(gps.time_us * 1e-6)
            # Wire quantisation: 1e-7 deg (<= 1.2 cm), 1 mm, 1 cm/s.
            assert np.allclose(gps_ned(s.frame, gps), pos, atol=0.012, rtol=0)
            assert np.allclose(gps.vel_ned_m_s, vel, atol=0.005 + 1e-9, rtol=0)
    assert fixes >= 10 and baros == 60
    assert s.gps_error_ned_m == (0.0, 0.0, 0.0)
    assert abs(s.baro_error_m) < 0.05  # the 1 Pa step is ~9 cm
    assert s.accel_bias_frd_m_s2 == (0.0, 0.0, 0.0)


def test_gps_latency_and_validity_time():
    s, p = suite(**QUIET, gps_latency_s=0.1), FakePlant(moving=True)
    delays = []
    for t, _, _, gps in run(s, p, 3000, 2000):
        if gps is not None:
            delays.append(t - gps.time_us)
            pos, _, _ = p.truth(gps.time_us * 1e-6)
            assert np.allclose(gps_ned(s.frame, gps), pos, atol=0.012, rtol=0)
            # Not the truth at delivery: the vehicle moves 2 m/s east, 0.2 m in 100 ms.
            assert abs(gps_ned(s.frame, gps)[1] - p.truth(t * 1e-6)[0][1]) > 0.15
    delays = np.array(delays)
    assert len(delays) >= 55
    assert np.all(delays >= 100_000) and np.all(delays < 103_000)


@pytest.mark.parametrize("latency_s", [0.0, 0.25])
def test_gps_latency_other_values(latency_s):
    s, p = suite(**QUIET, gps_latency_s=latency_s), FakePlant(moving=True)
    delays = [t - g.time_us for t, _, _, g in run(s, p, 3000, 1000) if g is not None]
    lat_us = latency_s * 1e6
    assert len(delays) >= 20
    assert all(lat_us <= d < lat_us + 3000 for d in delays)


@pytest.mark.parametrize("rate_hz", [10.0, 5.0, 4.0])
def test_gps_rate(rate_hz):
    s, p = suite(**QUIET, gps_rate_hz=rate_hz, gps_latency_s=0.0), FakePlant()
    out = run(s, p, 3000, 3334)  # 10 s
    t_valid = np.array([g.time_us for *_, g in out if g is not None])
    period_us = 1e6 / rate_hz
    assert len(t_valid) == pytest.approx(10.0 * rate_hz, abs=1)
    spacing = np.diff(t_valid)
    assert np.all(np.abs(spacing - period_us) < 3000)
    assert np.mean(spacing) == pytest.approx(period_us, abs=100)  # no drift of the epochs


def test_gps_at_most_one_per_call_in_order():
    """Sparse calls (0.25 s) with 10 Hz GPS and 1 s latency: one fix per call, oldest first."""
    s, p = suite(**QUIET, gps_latency_s=1.0), FakePlant()
    out = run(s, p, 250_000, 40)
    times = [g.time_us for *_, g in out if g is not None]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert all(sum(g is not None for g in (o[3],)) <= 1 for o in out)
    assert out[4][3] is not None and out[4][0] - out[4][3].time_us == 1_000_000


@pytest.mark.slow
def test_gps_white_noise_statistics():
    s, p = suite(gps_markov_noise=False, gps_latency_s=0.0), FakePlant()
    pos, _, _ = p.truth(0.0)
    err = np.array([gps_ned(s.frame, g) - pos for *_, g in run(s, p, 100_000, 20000)])
    assert np.all(np.abs(err.mean(axis=0)) < 0.02)
    assert err.std(axis=0) == pytest.approx([0.2, 0.2, 0.4], rel=0.05)
    # No correlation from fix to fix.
    assert abs(np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]) < 0.05


@pytest.mark.slow
def test_gps_markov_statistics():
    """Gauss-Markov: stationary std = sigma, autocorrelation exp(-lag / tau)."""
    s = suite(
        gps_white_noise=False,
        gps_latency_s=0.0,
        gps_markov_tau_h_s=1.0,
        gps_markov_tau_v_s=2.0,
        gps_markov_sigma_h_m=0.5,
        gps_markov_sigma_v_m=1.0,
    )
    p = FakePlant()
    pos, _, _ = p.truth(0.0)
    err = np.array([gps_ned(s.frame, g) - pos for *_, g in run(s, p, 100_000, 20000)])
    assert err.std(axis=0) == pytest.approx([0.5, 0.5, 1.0], rel=0.10)
    for axis, tau in ((0, 1.0), (1, 1.0), (2, 2.0)):
        lag = int(round(tau / 0.1))
        r = np.corrcoef(err[lag:, axis], err[:-lag, axis])[0, 1]
        assert r == pytest.approx(math.exp(-1.0), abs=0.08)
    # The error of the last fix is what gps_error_ned_m reports.
    assert np.allclose(err[-1], s.gps_error_ned_m, atol=0.012)


def test_gps_velocity_noise():
    s = suite(gps_white_noise=False, gps_markov_noise=False, gps_latency_s=0.0)
    vel = np.array([g.vel_ned_m_s for *_, g in run(s, FakePlant(), 100_000, 10000)])
    assert vel.std(axis=0) == pytest.approx([0.05, 0.05, 0.1], rel=0.06)  # +1 cm/s rounding


def test_imu_white_noise_from_datasheet_density():
    s = suite(imu_bias_random_walk=False, imu_turn_on_bias=False)
    p = FakePlant()
    out = run(s, p, 3000, 20000)
    acc = np.array([o[1].accel_frd_m_s2 for o in out]) - p.specific_force_frd_m_s2
    gyr = np.array([o[1].gyro_frd_rad_s for o in out]) - p.state.omega_body_rad_s
    # ICM-20602: 100 ug/sqrt(Hz), 4 mdps/sqrt(Hz), bandwidth 1 / (2 * 3 ms).
    bw = 1.0 / 0.006
    assert acc.std(axis=0) == pytest.approx([100e-6 * G_M_S2 * math.sqrt(bw)] * 3, rel=0.03)
    assert gyr.std(axis=0) == pytest.approx([0.004 * D2R * math.sqrt(bw)] * 3, rel=0.03)
    assert np.all(np.abs(acc.mean(axis=0)) < 1e-3)


@pytest.mark.parametrize("step_us", [3000, 500_000])
def test_imu_bias_random_walk_growth(step_us):
    """Bias increments are independent with std = density * sqrt(dt)."""
    s = suite(imu_white_noise=False, imu_turn_on_bias=False, ahrs_white_noise=False)
    p = FakePlant()
    ba, bg, meas = [], [], []
    for k in range(10000):
        p.set_time(k * step_us)
        imu, _, _ = s.sample(p, k * step_us)
        ba.append(s.accel_bias_frd_m_s2)
        bg.append(s.gyro_bias_frd_rad_s)
        meas.append(np.subtract(imu.gyro_frd_rad_s, p.state.omega_body_rad_s))
    ba, bg, dt = np.array(ba), np.array(bg), step_us * 1e-6
    assert np.allclose(meas, bg, atol=1e-6)  # the measurement carries the bias
    da, dg = np.diff(ba, axis=0), np.diff(bg, axis=0)
    assert da.std(axis=0) == pytest.approx([6.0e-3 * math.sqrt(dt)] * 3, rel=0.04)
    assert dg.std(axis=0) == pytest.approx([3.8785e-5 * math.sqrt(dt)] * 3, rel=0.04)
    assert abs(np.corrcoef(dg[1:, 0], dg[:-1, 0])[0, 1]) < 0.05


@pytest.mark.slow
def test_imu_turn_on_bias_is_constant_and_distributed():
    draws = []
    for seed in range(300):
        s = suite(seed=seed, imu_white_noise=False, imu_bias_random_walk=False)
        p = FakePlant()
        out = run(s, p, 3000, 3)
        g0 = np.subtract(out[0][1].gyro_frd_rad_s, p.state.omega_body_rad_s)
        g2 = np.subtract(out[2][1].gyro_frd_rad_s, p.state.omega_body_rad_s)
        assert np.allclose(g0, g2, atol=1e-7)  # constant
        draws.append(s.gyro_turn_on_bias_frd_rad_s)
    assert np.std(draws) == pytest.approx(0.1 * D2R, rel=0.08)


@pytest.mark.slow
def test_ahrs_noise_and_yaw_random_walk():
    s = suite(ahrs_yaw_random_walk=False)
    p = FakePlant()
    out = run(s, p, 3000, 20000)
    truth = quat_to_euler(tuple(p.state.quaternion_wxyz))
    e = np.array([(a.roll_rad, a.pitch_rad, a.yaw_rad) for _, _, a, _ in out]) - truth
    assert e.std(axis=0) == pytest.approx([0.2 * D2R, 0.2 * D2R, 0.5 * D2R], rel=0.03)
    s = suite(ahrs_white_noise=False)
    drift = []
    for *_, a, _ in run(s, p, 100_000, 10000):
        drift.append(a.yaw_rad - truth[2])
        assert a.roll_rad == pytest.approx(truth[0], abs=1e-7)
    inc = np.diff(drift)
    assert inc.std() == pytest.approx(0.05 * D2R * math.sqrt(0.1), rel=0.04)


def test_ahrs_yaw_wraps():
    s, p = suite(seed=3), FakePlant()
    p.truth = lambda t: ((0, 0, 0), (0, 0, 0), (0.0, 0.0, math.pi - 1e-4))
    yaws = [a.yaw_rad for _, _, a, _ in run(s, p, 3000, 500)]
    assert all(-math.pi <= y <= math.pi for y in yaws)
    assert min(yaws) < -3.0 and max(yaws) > 3.0  # noise crosses the +-pi seam


def test_determinism_and_independent_streams():
    a = run(suite(seed=7), FakePlant(moving=True), 3000, 300)
    b = run(suite(seed=7), FakePlant(moving=True), 3000, 300)
    c = run(suite(seed=8), FakePlant(moving=True), 3000, 300)
    assert a == b
    assert [o[1] for o in a] != [o[1] for o in c]
    assert [o[3] for o in a if o[3]] != [o[3] for o in c if o[3]]
    # Switching GPS (or AHRS) noise off changes neither IMU nor the other GPS components.
    quieter = suite(seed=7, gps_white_noise=False, ahrs_white_noise=False)
    d = run(quieter, FakePlant(True), 3000, 300)
    assert [o[1] for o in a] == [o[1] for o in d]
    assert [o[3].vel_ned_m_s for o in a if o[3]] == [o[3].vel_ned_m_s for o in d if o[3]]


def test_numpy_and_tuple_plants_agree():
    p1, p2 = FakePlant(True), FakePlant(True)
    s1, s2 = suite(seed=1), suite(seed=1)
    for k in range(100):
        t = 3000 * k
        p1.set_time(t)
        p2.set_time(t)
        p2.specific_force_frd_m_s2 = tuple(p2.specific_force_frd_m_s2)
        p2.state.omega_body_rad_s = list(p2.state.omega_body_rad_s)
        assert s1.sample(p1, t) == s2.sample(p2, t)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"gps_rate": 10.0}, "sensors.gps_rate = 10.0: unknown key"),
        ({"gps_rate_hz": True}, "sensors.gps_rate_hz = True: must be a number"),
        ({"gps_rate_hz": "10"}, "sensors.gps_rate_hz = '10': must be a number"),
        ({"gps_rate_hz": 0.0}, "sensors.gps_rate_hz = 0.0: must be > 0"),
        ({"gps_latency_s": -0.1}, "sensors.gps_latency_s = -0.1: must be >= 0"),
        ({"gps_white_sigma_h_m": math.nan}, "sensors.gps_white_sigma_h_m = nan: must be finite"),
        ({"noise": 1}, "sensors.noise = 1: must be true/false"),
        ({"imu_noise_bandwidth_hz": math.inf}, "sensors.imu_noise_bandwidth_hz = inf"),
    ],
)
def test_config_refuses_bad_overrides(overrides, message):
    with pytest.raises(SensorConfigError) as e:
        SensorConfig.from_overrides(overrides)
    assert message in str(e.value)


def test_config_overrides_accept_ints_and_keep_others():
    c = SensorConfig.from_overrides({"gps_rate_hz": 5, "noise": False})
    assert c.gps_rate_hz == 5.0 and isinstance(c.gps_rate_hz, float) and not c.noise
    assert c.gps_latency_s == SensorConfig().gps_latency_s


def test_bad_calls_raise():
    s, p = suite(), FakePlant()
    p.set_time(3000)
    s.sample(p, 3000)
    with pytest.raises(ValueError, match="t_us = 0: earlier"):
        p.set_time(0)
        s.sample(p, 0)
    with pytest.raises(TypeError, match="t_us = 0.003"):
        s.sample(p, 0.003)
    p.set_time(6000)
    with pytest.raises(ValueError, match="plant.t_s"):
        s.sample(p, 6_000_000)
    p.state.omega_body_rad_s = np.array([0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="omega_body_rad_s"):
        s.sample(p, 6000)
    with pytest.raises(ValueError, match="seed = -1"):
        SensorSuite(seed=-1)
    frame = LocalFrame(*HOME)  # the suite's frame is the same local frame
    assert suite().frame.to_ned(*HOME) == frame.to_ned(*HOME)


def test_fast_wire_quantisation_is_bit_identical_to_reference():
    from hexftc.model.sensing import quantize_attitude, quantize_imu
    from sitl.sensors import _attitude_wire, _imu_wire

    rng = np.random.default_rng(0)
    for v in rng.normal(scale=[[1, 1, 10, 0.1, 1, 5]], size=(2000, 6)) * 10.0 ** rng.integers(
        -6, 3, size=(2000, 1)
    ):
        t = int(rng.integers(0, 10**9))
        ref = quantize_imu(ImuSample(t, tuple(v[:3]), tuple(v[3:])))
        assert _imu_wire(t, *v.tolist()) == ref
        ref = quantize_attitude(AttitudeSample(t, *v[:3].tolist()))
        assert _attitude_wire(t, *v[:3].tolist()) == ref


def test_fast_baro_quantisation_is_bit_identical_to_reference():
    from sitl.sensors import _baro_wire

    rng = np.random.default_rng(2)
    for p in list(rng.uniform(1000.0, 120000.0, 5000)) + [float(x) for x in range(95000, 96000)]:
        assert _baro_wire(p) == baro_from_pressure(p)


def test_plant_fast_path_equals_the_generic_state_path():
    """A real Plant is read through `state_tuple()`; the same plant seen only through `state`
    (arrays) and `specific_force_frd_m_s2` must give identical samples."""
    from sitl.plant import Plant

    class ArraysOnly:
        def __init__(self, plant):
            self._p = plant

        t_s = property(lambda self: self._p.t_s)
        state = property(lambda self: self._p.state)
        specific_force_frd_m_s2 = property(lambda self: self._p.specific_force_frd_m_s2)

    p = Plant(initial_position_ned_m=(0.0, 0.0, -10.0), initial_omega_body_rad_s=(0.2, -0.1, 0.3))
    s_fast, s_ref = suite(seed=3), suite(seed=3)
    rng = np.random.default_rng(0)
    fixes = 0
    for k in range(200):
        t = 3000 * k
        a, b = s_fast.sample(p, t), s_ref.sample(ArraysOnly(p), t)
        assert a == b
        fixes += a[2] is not None
        p.step(np.clip(p.vehicle.u_bar_hover + 0.05 * rng.standard_normal(6), 0, 1), 0.003)
    assert fixes >= 4  # 0.6 s at 10 Hz, 0.1 s latency
    assert s_fast.gps_error_ned_m == s_ref.gps_error_ned_m


def test_accelerometer_integrates_to_the_motion_through_a_touchdown_and_a_slide():
    """Newton: the accelerometer reads every non-gravitational force, the ground's too, so
    R f + g integrated over the samples is the velocity change. The rigid ground stops a
    touchdown within one substep and friction stops the slide; a point sample of the specific
    force misses both (the issue-17 hop: the companion's estimate went on descending at
    0.7 m/s for a second after touchdown). Idle rotors, 0.2 m up, sliding at (2, 1) m/s."""
    from hexftc.model.rotation import quat_to_rot, rot_apply
    from hexftc.model.vehicle import Vehicle
    from sitl.plant import Plant

    veh = Vehicle()
    v0 = (2.0, 1.0, 0.0)
    p = Plant(veh, initial_position_ned_m=(0.0, 0.0, -0.2), initial_velocity_ned_m_s=v0,
              initial_rotor_speed_rad_s=veh.omega_min_rad_s)  # fmt: skip
    s = suite(**QUIET)
    s.sample(p, 0)
    v = list(v0)
    for k in range(1, 501):  # 1.5 s: falls, touches down, slides, stops
        p.step([0.0] * 6, 0.003)
        imu = s.sample(p, 3000 * k)[0]
        a = rot_apply(quat_to_rot(p.state_tuple()[6:10]), imu.accel_frd_m_s2)
        v = [v[0] + a[0] * 0.003, v[1] + a[1] * 0.003, v[2] + (a[2] + G_M_S2) * 0.003]
    assert [e["kind"] for e in p.events] == ["touchdown"] and p.on_ground
    assert p.events[0]["impact_speed_m_s"] > 1.5
    np.testing.assert_array_equal(p.state.velocity_ned_m_s, 0.0)  # at rest
    np.testing.assert_allclose(v, 0.0, atol=0.02)  # ... and the IMU says so
    p.step([0.0] * 6, 0.003)  # resting: the ground holds the weight, nothing more
    assert s.sample(p, 3000 * 501)[0].accel_frd_m_s2 == pytest.approx((0, 0, -G_M_S2), abs=1e-4)
