"""Sensor faults and the controller's answer, without sockets: the fault models of
`sitl.sensors`, the navigation filter's handling (fix identity, barometer-only start, gating,
re-initialisation rule, barometer offset) and closed-loop flights of the shipped scenarios
through `hexftc sim` (the MAVLink pair: tests/test_sensor_faults_mavlink.py)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from gps_dup_factory import DupSensors
from test_sensors import HOME, FakePlant, gps_ned

from hexftc import sim
from hexftc.control import navigation
from hexftc.control.controller import build_controller
from hexftc.control.navigation import NavConfig, NavFilter
from hexftc.model.rotation import quat_to_rot
from hexftc.model.sensing import isa_altitude_m, isa_pressure_pa
from hexftc.model.vehicle import G_M_S2
from hexftc.scenario import load_scenario, parse_scenario
from hexftc.scenario.config import ScenarioError, SensorConfig, SensorFault
from sitl.build import build_plant
from sitl.sensors import SensorSuite

SCEN = __import__("pathlib").Path(__file__).resolve().parent.parent / "sitl" / "scenarios"
QUIET = SensorConfig(noise=False)
DT_US = 3000


def _suite(faults=(), config=QUIET, seed=0):
    return SensorSuite(config, home_lla=HOME, seed=seed, faults=faults)


def _fly(suite, plant, n, t0_us=0):
    out = []
    for k in range(n):
        t = t0_us + k * DT_US
        plant.set_time(t)
        out.append((t, *suite.sample(plant, t)))
    return out


def _fault(**kw):
    return SensorFault(**kw)


# -- the fault models ---------------------------------------------------------------------------
def test_gps_off_window_delivers_nothing_then_resumes():
    s = _suite([_fault(t_s=1.0, sensor="gps", kind="off", duration_s=2.0)])
    rows = _fly(s, FakePlant(moving=True), 1500)  # 4.5 s
    times = [t for t, _, _, g in rows if g is not None]
    assert not [t for t in times if 1_000_000 <= t < 3_000_000]
    after = [t for t in times if t >= 3_000_000]
    assert after and after[0] <= 3_000_000 + 103_000  # next epoch + latency
    assert [t for t in times if t < 1_000_000]
    ev = [(e["kind"], e["t_s"], e["source"]) for e in s.events]
    assert ev == [("sensor_fault", 1.0, "scenario"), ("sensor_fault_end", 3.0, "scenario")]


def test_gps_glitch_offsets_every_fix_taken_in_the_window():
    off = (10.0, -3.0, 1.5)
    s, p = _suite([_fault(t_s=1.0, sensor="gps", kind="glitch", offset_ned_m=off,
                          duration_s=1.0)]), FakePlant(moving=True)  # fmt: skip
    n_glitched = 0
    for _t, _, _, gps in _fly(s, p, 1200):
        if gps is None:
            continue
        pos, _, _ = p.truth(gps.time_us * 1e-6)
        err = gps_ned(s.frame, gps) - np.asarray(pos)
        in_window = 1_000_000 <= gps.time_us < 2_000_000
        n_glitched += in_window
        assert np.allclose(err, off if in_window else 0.0, atol=0.012), (gps.time_us, err)
    assert n_glitched == 10


@pytest.mark.slow
def test_gps_freeze_and_noise():
    s, p = _suite([_fault(t_s=1.0, sensor="gps", kind="freeze", duration_s=1.0)]), FakePlant(True)
    frozen = [g for _, _, _, g in _fly(s, p, 700) if g is not None and g.time_us >= 1_000_000]
    assert len({(g.lat_deg, g.lon_deg, g.alt_m) for g in frozen}) == 1  # same position ...
    assert len({g.time_us for g in frozen}) == len(frozen)  # ... new times
    cfg = SensorConfig(gps_markov_noise=False)
    base = _suite(config=cfg)
    noisy = _suite([_fault(t_s=0.0, sensor="gps", kind="noise", noise_scale=4.0)], config=cfg)
    p = FakePlant()
    e0, e1 = [], []
    for k in range(30_000):
        p.set_time(k * DT_US)
        if base.sample(p, k * DT_US)[2] is not None:
            e0.append(base.gps_error_ned_m)
        if noisy.sample(p, k * DT_US)[2] is not None:
            e1.append(noisy.gps_error_ned_m)
    assert len(e0) == len(e1) > 290
    ratio = np.std(np.array(e1)[:, 0]) / np.std(np.array(e0)[:, 0])
    assert 3.8 < ratio < 4.2  # same draws, 4x the sigma


def test_baro_model_off_glitch_freeze_and_health():
    faults = [
        _fault(t_s=0.5, sensor="baro", kind="glitch", offset_m=5.0, duration_s=0.5),
        _fault(t_s=1.5, sensor="baro", kind="off", duration_s=0.5),
        _fault(t_s=2.5, sensor="baro", kind="freeze", duration_s=0.5),
    ]
    s, p = _suite(faults), FakePlant(moving=True)  # climbs 0.1 m/s
    seen = {}
    health = []
    for k in range(1200):
        t = k * DT_US
        p.set_time(t)
        imu = s.sample(p, t)[0]
        health.append((t, s.health()["baro"]))
        if imu.baro is None:
            continue
        true_alt = HOME[2] - p.state.position_ned_m[2]
        seen.setdefault(t // 500_000, []).append(imu.baro.pressure_alt_m - true_alt)
        assert imu.baro.abs_pressure_hpa * 100.0 == pytest.approx(
            isa_pressure_pa(imu.baro.pressure_alt_m), abs=0.02
        )
    assert all(abs(e) < 0.06 for e in seen[0])  # exact ISA, 1 Pa (~9 cm) steps
    assert all(abs(e - 5.0) < 0.1 for e in seen[1])  # the glitch
    assert 3 not in seen  # off
    frozen = seen[5]  # the vehicle climbs, the reading does not: error grows 0.1 m/s
    assert frozen[-1] - frozen[0] == pytest.approx(-0.1 * 0.48, abs=0.03)
    bad = {t for t, ok in health if not ok}
    assert min(bad) == 501_000 and 999_000 < max(bad) < 3_000_000  # first sample >= 0.5 s
    assert s.health() == {"gyro": True, "accel": True, "mag": True, "baro": True, "gps": True,
                          "gyro2": True, "accel2": True}  # fmt: skip


@pytest.mark.slow
def test_baro_noise_from_the_ms5611_datasheet():
    s = _suite(config=SensorConfig(baro_turn_on_bias=False, baro_drift=False))
    p = FakePlant()
    rows = _fly(s, p, 40_000)
    alt = np.array([imu.baro.pressure_alt_m for _, imu, _, _ in rows if imu.baro is not None])
    assert len(alt) == 40_000 * 3 // 20  # 50 Hz
    dh_dp = isa_altitude_m(isa_pressure_pa(498.0) + 1.0) - 498.0  # m per Pa here (~ -0.087)
    sigma = math.sqrt(1.2**2 + 1.0 / 12.0) * abs(dh_dp)  # white 1.2 Pa + the 1 Pa quantum
    assert np.std(alt) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(alt) - 498.0) < 0.01


def test_imu_glitch_freeze_noise():
    faults = [
        _fault(t_s=0.3, sensor="imu", kind="glitch", accel_offset_frd_m_s2=(0.5, 0.0, 0.0),
               gyro_offset_frd_rad_s=(0.0, 0.0, 0.1), duration_s=0.3),
        _fault(t_s=0.9, sensor="imu", kind="freeze", duration_s=0.3),
    ]  # fmt: skip
    s, p = _suite(faults), FakePlant(moving=True)
    clean = _suite()
    frozen_acc = None
    for k in range(500):
        t = k * DT_US
        p.set_time(t)
        imu, ref = s.sample(p, t)[0], clean.sample(p, t)[0]
        d_acc = np.subtract(imu.accel_frd_m_s2, ref.accel_frd_m_s2)
        d_gyr = np.subtract(imu.gyro_frd_rad_s, ref.gyro_frd_rad_s)
        if 300_000 <= t < 600_000:
            assert np.allclose(d_acc, (0.5, 0, 0), atol=1e-5) and np.allclose(d_gyr, (0, 0, 0.1))
            assert not s.health()["gyro"] and not s.health()["accel"]
        elif 900_000 <= t < 1_200_000:
            assert imu.accel_frd_m_s2 == frozen_acc
        else:
            assert not d_acc.any() and not d_gyr.any()
            frozen_acc = imu.accel_frd_m_s2
    loud = _suite([_fault(t_s=0.0, sensor="imu", kind="noise", noise_scale=10.0)], SensorConfig())
    base = _suite(config=SensorConfig())
    p, a, b = FakePlant(), [], []
    for k in range(3000):
        p.set_time(k * DT_US)
        a.append(base.sample(p, k * DT_US)[0].gyro_frd_rad_s)
        b.append(loud.sample(p, k * DT_US)[0].gyro_frd_rad_s)
    a, b = np.array(a), np.array(b)
    assert np.std(b[:, 0]) / np.std(a[:, 0]) == pytest.approx(10.0, rel=0.05)


def test_imu_1_is_an_independent_imu_and_leaves_everything_else_as_it_was():
    """Two IMUs against one (the code before the second: its streams appended), with faults on
    IMU 0: IMU 0, the AHRS and GPS sample for sample the same; IMU 1 its own draws of the same
    noise model; a fault on IMU 1 touches IMU 1 only."""
    faults = [
        _fault(t_s=0.3, sensor="imu", kind="glitch", gyro_offset_frd_rad_s=(0.5, 0.0, 0.5),
               duration_s=0.3),
        _fault(t_s=0.9, sensor="imu", kind="freeze", duration_s=0.3),
    ]  # fmt: skip
    cfg = SensorConfig()
    one = _suite(faults, SensorConfig(imu_count=1), seed=4)
    two = _suite(faults, cfg, seed=4)
    frozen1 = _suite([*faults, _fault(t_s=0.6, sensor="imu", instance=1, kind="freeze")], cfg, 4)
    p = FakePlant(moving=True)
    g0, g1 = [], []
    for k in range(6000):
        t = k * DT_US
        p.set_time(t)
        a, b, c = one.sample(p, t), two.sample(p, t), frozen1.sample(p, t)
        assert a == b == c, t  # IMU 0 (with its faults), AHRS, GPS
        assert one.imu1 is None and two.imu1.time_us == t and two.imu1.baro is None
        if t >= 600_000:
            assert frozen1.imu1.gyro_frd_rad_s == frozen1.imu1_first
        elif t == 597_000:
            frozen1.imu1_first = frozen1.imu1.gyro_frd_rad_s
        if t >= 1_500_000:
            g0.append(np.subtract(b[0].gyro_frd_rad_s, p.state.omega_body_rad_s))
            g1.append(np.subtract(two.imu1.gyro_frd_rad_s, p.state.omega_body_rad_s))
    assert two.health()["gyro"] and two.health()["gyro2"]
    assert frozen1.health()["gyro2"] is False and frozen1.health()["gyro"] is True
    e0, e1 = np.array(g0), np.array(g1)
    w0, w1 = e0 - e0.mean(axis=0), e1 - e1.mean(axis=0)  # white parts
    sigma = (
        cfg.gyro_noise_density_mdps_rthz
        * 1e-3
        * math.pi
        / 180
        * math.sqrt(cfg.imu_noise_bandwidth_hz)
    )
    assert np.std(w1, axis=0) == pytest.approx([sigma] * 3, rel=0.06)  # the same model
    assert abs(np.corrcoef(w0[:, 0], w1[:, 0])[0, 1]) < 0.05  # independent draws
    (_, _, ab0, gb0), (_, _, ab1, gb1) = two.imu_bias(0), two.imu_bias(1)
    assert gb0 != gb1 and ab0 != ab1  # own turn-on biases
    ev = [(e["kind"], e.get("instance"), e["detail"]) for e in frozen1.events]
    assert ("sensor_fault", 1, "imu 1 freeze") in ev


def test_imu_instance_is_validated():
    base = {"name": "x", "duration_s": 20.0}
    ok = parse_scenario({**base, "sensor_faults": [  # one window per IMU at the same time
        {"t_s": 1.0, "sensor": "imu", "kind": "freeze", "duration_s": 5.0},
        {"t_s": 2.0, "sensor": "imu", "instance": 1, "kind": "freeze"},
    ]})  # fmt: skip
    assert [f.instance for f in ok.sensor_faults] == [0, 1]
    for data, msg in [
        ({"sensor_faults": [{"t_s": 1.0, "sensor": "gps", "kind": "off", "instance": 1}]},
         "sensor_faults[0].instance = 1: gps has one instance (0)"),
        ({"sensor_faults": [{"t_s": 1.0, "sensor": "imu", "kind": "freeze", "instance": 2}]},
         "sensor_faults[0].instance = 2"),
        ({"sensors": {"imu_count": 1},
          "sensor_faults": [{"t_s": 1.0, "sensor": "imu", "kind": "freeze", "instance": 1}]},
         "sensor_faults[0].instance = 1: sensors.imu_count = 1"),
        ({"sensor_faults": [{"t_s": 1.0, "sensor": "imu", "instance": 1, "kind": "freeze"},
                            {"t_s": 2.0, "sensor": "imu", "instance": 1, "kind": "freeze"}]},
         "sensor_faults[1].t_s = 2.0: imu 1 already has sensor_faults[0] then"),
        ({"sensors": {"imu_count": 3}}, "sensors.imu_count = 3"),
    ]:  # fmt: skip
        with pytest.raises(ScenarioError, match=re.escape(msg)):
            parse_scenario({**base, **data})
    s = _suite(config=SensorConfig(imu_count=1))
    with pytest.raises(ValueError, match="instance = 1: this suite has 1 IMU"):
        s.set_fault("imu", "freeze", instance=1)


def test_set_fault_and_clear_fault_from_anywhere():
    s, p = _suite(), FakePlant()
    _fly(s, p, 10)
    s.set_fault("gps", "off")
    assert s.health()["gps"] is False and s.active_faults == {"gps": "off"}
    assert all(g is None for _, _, _, g in _fly(s, p, 200, t0_us=30_000))
    assert s.clear_fault("gps") is True and s.clear_fault("gps") is False
    assert any(g is not None for _, _, _, g in _fly(s, p, 100, t0_us=630_000))
    assert [(e["kind"], e["source"], round(e["t_s"], 3)) for e in s.events] == [
        ("sensor_fault", "gcs", 0.027),
        ("sensor_fault_end", "gcs", 0.627),
    ]
    with pytest.raises(ScenarioError, match="sensor = 'lidar': must be one of"):
        s.set_fault("lidar", "off")
    with pytest.raises(ScenarioError, match="gps glitch needs offset_ned_m"):
        s.set_fault("gps", "glitch")
    with pytest.raises(ScenarioError, match="offset_m = 3.0: not a parameter of gps off"):
        s.set_fault("gps", "off", offset_m=3.0)
    with pytest.raises(ValueError, match="sensor = 'x'"):
        s.clear_fault("x")


def test_scenario_sensor_faults_validated_in_one_line():
    base = {"name": "x", "duration_s": 20.0}
    ok = parse_scenario({**base, "sensor_faults": [
        {"t_s": 12.0, "sensor": "gps", "kind": "off"},
        {"t_s": 2.0, "sensor": "gps", "kind": "glitch", "offset_ned_m": [1, 2, 3], "duration_s": 1},
        {"t_s": 2.5, "sensor": "baro", "kind": "off", "duration_s": 1},
    ]})  # fmt: skip
    assert [f.t_s for f in ok.sensor_faults] == [2.0, 2.5, 12.0]  # sorted
    assert ok.sensor_faults[2].end_s(20.0) == 20.0  # absent duration: to the end
    for bad, msg in [
        ({"t_s": 1.0, "sensor": "imu", "kind": "off"}, "sensor_faults[0].kind = 'off': not for"),
        ({"t_s": 25.0, "sensor": "gps", "kind": "off"}, "t_s = 25.0: is beyond duration_s"),
        ({"t_s": 1.0, "sensor": "gps", "kind": "noise"}, "gps noise needs noise_scale"),
        ({"t_s": 1.0, "sensor": "gps", "kind": "off", "duration_s": 0}, "duration_s = 0"),
        ({"t_s": 1.0, "sensor": "baro", "kind": "glitch", "offset_m": 1e6}, "offset_m = 1000000"),
    ]:
        with pytest.raises(ScenarioError, match=msg.replace("[", r"\[").replace("]", r"\]")):
            parse_scenario({**base, "sensor_faults": [bad]})
    with pytest.raises(ScenarioError, match=r"sensor_faults\[1\].t_s = 3.0: gps already has"):
        parse_scenario({**base, "sensor_faults": [
            {"t_s": 1.0, "sensor": "gps", "kind": "off", "duration_s": 5.0},
            {"t_s": 3.0, "sensor": "gps", "kind": "freeze"},
        ]})  # fmt: skip


# -- the navigation filter -----------------------------------------------------------------------
R_LEVEL = quat_to_rot((1.0, 0.0, 0.0, 0.0))
F_HOVER = (0.0, 0.0, -G_M_S2)


def _nav_steps(nav, n, k0=0, fixes=None, baro_alt=None):
    """n hover steps from step k0; fixes: {arrival step: (validity step, pos)}; returns k."""
    k = k0
    for _ in range(n):
        k += 1
        nav.predict(F_HOVER, R_LEVEL, DT_US * 1e-6)
        if baro_alt is not None and k % 7 == 0:
            nav.update_baro(baro_alt(k), k * DT_US, k * DT_US)
        if fixes and k in fixes:
            kv, pos = fixes[k]
            nav.update_gps_ned(pos, (0.0, 0.0, 0.0), kv * DT_US, k * DT_US)
    return k


def test_a_fix_already_handled_or_older_is_skipped_by_its_integer_time():
    nav = NavFilter()
    fixes = {k: (k - 33, (0.1 * (k % 3), 0.0, -10.0)) for k in range(66, 700, 33)}
    _nav_steps(nav, 700, fixes=fixes)
    before = (nav.position_ned_m, nav.velocity_ned_m_s, nav.covariance_now(), nav.stats)
    for delay in (1, 7, 20):  # the last fix again (a duplicated datagram) and an older one
        nav.update_gps_ned((5.0, 0.0, -10.0), (0.0, 0.0, 0.0), (693 - 33) * DT_US, 700 * DT_US)
        nav.update_gps_ned((5.0, 0.0, -10.0), (0.0, 0.0, 0.0), (693 - 33 - delay) * DT_US,
                           700 * DT_US)  # fmt: skip
    after = (nav.position_ned_m, nav.velocity_ned_m_s, nav.covariance_now())
    assert after == before[:3]
    assert nav.stats.stale == before[3].stale + 6 and nav.stats.fused == before[3].fused


def test_without_gps_the_vertical_channel_starts_on_the_barometer():
    cfg = NavConfig()
    nav = NavFilter(cfg, home_lla=HOME)
    k = _nav_steps(nav, 190, baro_alt=lambda k: HOME[2] + 12.0)
    assert not nav.vertical_initialized and nav.position_ned_m == (0.0, 0.0, 0.0)
    k = _nav_steps(nav, 20, k0=k, baro_alt=lambda k: HOME[2] + 12.0)  # past gps_timeout_s
    assert nav.vertical_initialized and not nav.initialized
    climb = lambda k: HOME[2] + 12.0 + max(0.0, (k - 400) * 0.003)  # noqa: E731 (1 m/s from k=400)
    k = _nav_steps(nav, 600, k0=k, baro_alt=climb)
    assert nav.position_ned_m[:2] == (0.0, 0.0)  # no horizontal state
    assert nav.position_ned_m[2] == pytest.approx(-12.0 - (k - 400) * 0.003, abs=0.4)
    assert nav.baro_offset_m == 0.0 and nav.stats.baro_fused > 50


def test_baro_offset_is_estimated_against_gps_and_a_baro_step_is_absorbed():
    nav = NavFilter(home_lla=HOME)
    fixes = {k: (k - 33, (0.0, 0.0, -10.0)) for k in range(66, 8000, 33)}

    def baro(k):  # reads 3 m high; from step 4000 a 4 m step (a glitch that stays)
        return HOME[2] + 10.0 + 3.0 + (4.0 if k >= 4000 else 0.0)

    k = _nav_steps(nav, 3990, fixes=fixes, baro_alt=baro)
    assert nav.baro_offset_m == pytest.approx(-3.0, abs=0.05)  # z = p + c: c = -3 m
    _nav_steps(nav, 400, k0=k, fixes=fixes, baro_alt=baro)  # 1.2 s: rejected, then re-estimated
    s = nav.stats
    assert s.baro_rejected > 0 and s.baro_reinitialised == 1
    assert nav.baro_offset_m == pytest.approx(-7.0, abs=0.2)
    assert abs(nav.position_ned_m[2] + 10.0) < 0.1  # not followed


def test_a_jump_shorter_than_reinit_after_s_is_never_followed_a_longer_one_is():
    nav = NavFilter()
    jump = (10.0, 0.0, 0.0)
    fixes = {}
    for k in range(66, 14000, 33):  # 42 s; jumps valid 10-15 s (5 s) and 20-30 s (10 s)
        kv = k - 33
        t = kv * DT_US * 1e-6
        off = jump if (10.0 <= t < 15.0 or 20.0 <= t < 30.0) else (0.0, 0.0, 0.0)
        fixes[k] = (kv, off)
    k = _nav_steps(nav, 6000, fixes=fixes)  # to 18 s: the 5 s jump
    assert nav.stats.rejected >= 49 and nav.stats.reinitialised == 0
    assert abs(nav.position_ned_m[0]) < 0.3
    k = _nav_steps(nav, 3000 + 2300, k0=k, fixes=fixes)  # to 27 s: 7 s of the 10 s jump
    assert nav.stats.reinitialised == 1  # after reinit_after_s = 7 s of rejections
    assert nav.position_ned_m[0] == pytest.approx(10.0, abs=0.3)


# -- the controller: fix identity, closed loops --------------------------------------------------
def _sim_with(monkeypatch, scenario, wrap, duration_s):
    holder = {}

    def built(sc, seed=None):
        plant, sensors = build_plant(sc, seed)
        holder["sensors"] = wrap(sensors)
        return plant, holder["sensors"]

    monkeypatch.setattr(sim, "build_plant", built)
    tr, s = sim.run(scenario, duration_s=duration_s, progress=False, warm=False)
    return tr, s, holder["sensors"]


@pytest.mark.slow
def test_duplicated_and_reordered_gps_fixes_do_not_change_the_flight(monkeypatch):
    sc = load_scenario(SCEN / "hover.toml")
    clean, _, _ = _sim_with(monkeypatch, sc, lambda s: s, 6.0)
    dup, _, sensors = _sim_with(monkeypatch, sc, DupSensors, 6.0)
    assert sensors.dups >= 12
    for k in clean:
        if k != "controller_step_us":
            np.testing.assert_array_equal(clean[k], dup[k], err_msg=k)
    # the check can fail: a filter that forgets which fixes it handled fuses them twice (gps_z
    # comes before every fusion of a fix, in the fast path's kernel and in update_gps alike)
    orig = NavFilter.gps_z

    def forgetful(self, *a):
        self._I[navigation._I.has_last_gps] = 0
        return orig(self, *a)

    monkeypatch.setattr(NavFilter, "gps_z", forgetful)
    again, _, _ = _sim_with(monkeypatch, sc, DupSensors, 6.0)
    assert not np.array_equal(clean["pos_true_ned_m"], again["pos_true_ned_m"])


def _window(s, sensor):
    (w,) = [w for w in s["sensor_faults"] if w["sensor"] == sensor]
    return w


@pytest.fixture(scope="module")
def gps_off_run(shipped_flight):
    return shipped_flight("gps_off.toml")


def test_gps_off_10_s_in_hover_holds_altitude_and_reports(gps_off_run):
    tr, s = gps_off_run
    assert not s["crashed"]
    w = _window(s, "gps")
    assert (w["t0_s"], w["t1_s"], w["kind"], w["source"]) == (10.0, 20.0, "off", "scenario")
    assert w["max_altitude_deviation_m"] < 1.0  # measured 0.17 m
    assert w["max_horizontal_excursion_m"] < 1.5  # dead reckoning; measured 0.6 m
    assert w["max_tilt_deg"] < 5.0  # incl. the returning fix, slewed in; measured 1.0 deg
    assert 0.5 <= w["reported_after_s"] <= 0.62 and w["report"].startswith("GPS lost")
    kinds = [(e["kind"], e["source"]) for e in s["failsafes"]]
    assert kinds == [("gps_lost", "companion"), ("gps_regained", "companion")]
    lost, back = s["failsafes"]
    assert 10.5 <= lost["t_s"] <= 10.62 and 20.0 < back["t_s"] <= 20.25
    t = tr["t_s"]
    m = (t > 10.6) & (t < 20.0)
    est_err = tr["pos_est_ned_m"][m] - tr["pos_true_ned_m"][m]
    assert np.ptp(est_err[:, 2]) < 0.5  # the vertical estimate on the barometer


@pytest.mark.slow
def test_gps_glitch_10_m_is_rejected_reported_and_not_followed(shipped_flight):
    tr, s = shipped_flight("gps_glitch.toml")
    assert not s["crashed"]
    w = _window(s, "gps")
    assert w["kind"] == "glitch" and list(w["params"]["offset_ned_m"]) == [10.0, 0.0, 0.0]
    assert w["max_horizontal_excursion_m"] < 1.0  # measured 0.13 m
    assert w["max_altitude_deviation_m"] < 1.0
    assert w["reported_after_s"] < 0.2 and w["report"].startswith("GPS glitch")
    kinds = [e["kind"] for e in s["failsafes"]]
    assert kinds[:2] == ["gps_glitch", "gps_lost"] and "gps_reset" not in kinds
    assert "gps_regained" in kinds


@pytest.mark.slow
def test_no_gps_ever_holds_altitude_on_the_barometer_flags_it_and_lands(shipped_flight):
    tr, s = shipped_flight("no_gps.toml")
    assert not s["crashed"] and s["navigation"]["no_position_fix"] is True
    assert s["position_rmse_m"] is None  # no reference flown: said so, no number made up
    kinds = [e["kind"] for e in s["failsafes"]]
    assert kinds == ["no_gps", "gps_land", "landed"]
    t, d = tr["t_s"], tr["pos_true_ned_m"][:, 2]
    hold = (t > 0.6) & (t < 15.0)
    assert np.max(np.abs(d[hold] + 10.0)) < 1.0  # altitude held on the barometer
    w = _window(s, "gps")
    assert w["measured_until_s"] == pytest.approx(15.0, abs=0.01)  # until the landing began
    assert w["max_altitude_deviation_m"] < 1.0
    assert d[-1] == 0.0 and s["navigation"]["landed_t_s"] < 40.0  # on the ground, motors off
    assert np.all(tr["u_bar_applied"][t > s["navigation"]["landed_t_s"] + 0.01] == 0.0)
    assert "no position fix" in sim.format_summary(s)


@pytest.mark.slow
def test_gps_lost_for_good_dead_reckons_then_lands_after_land_after_s():
    import dataclasses

    sc = load_scenario(SCEN / "gps_off.toml")
    sc = dataclasses.replace(sc, duration_s=45.0, sensor_faults=(
        SensorFault(t_s=5.0, sensor="gps", kind="off"),))  # fmt: skip
    tr, s = sim.run(sc, progress=False)
    assert not s["crashed"]
    ev = {e["kind"]: e["t_s"] for e in s["failsafes"]}
    assert list(ev) == ["gps_lost", "gps_land", "landed"]
    assert ev["gps_land"] - ev["gps_lost"] == pytest.approx(15.0 - 0.6, abs=0.01)
    t, d, v = tr["t_s"], tr["pos_true_ned_m"][:, 2], tr["vel_true_ned_m_s"][:, 2]
    hold = (t > 5.0) & (t < ev["gps_land"])
    assert np.max(np.abs(d[hold] + 10.0)) < 1.0  # measured 0.2 m (dead reckoning 15 s)
    down = (t > ev["gps_land"] + 4.0) & (d < -1.0)
    assert np.mean(v[down]) == pytest.approx(0.7, abs=0.05)  # the documented descent rate
    touchdown = t[np.argmax(d >= 0.0)]
    assert 0.0 < ev["landed"] - touchdown < 4.0  # measured 2.3 s (the land detector)
    assert np.all(tr["u_bar_applied"][t > ev["landed"] + 0.01] == 0.0)


@pytest.mark.slow
def test_baro_glitch_is_absorbed_and_baro_loss_falls_back_to_gps():
    import dataclasses

    sc = load_scenario(SCEN / "gps_off.toml")
    sc = dataclasses.replace(sc, duration_s=25.0, sensor_faults=(
        SensorFault(t_s=5.0, sensor="baro", kind="glitch", offset_m=5.0, duration_s=5.0),
        SensorFault(t_s=15.0, sensor="baro", kind="off", duration_s=5.0),
    ))  # fmt: skip
    tr, s = sim.run(sc, progress=False)
    assert not s["crashed"]
    kinds = [e["kind"] for e in s["failsafes"]]
    assert kinds == ["baro_glitch", "baro_reset", "baro_glitch", "baro_reset", "baro_lost",
                     "baro_regained"]  # fmt: skip
    glitch, off = s["sensor_faults"]
    assert glitch["reported_after_s"] < 0.2 and off["reported_after_s"] < 0.55  # 0.14, 0.48 s
    for w in (glitch, off):
        assert w["max_altitude_deviation_m"] < 1.0  # the 5 m step is not followed


def test_controller_events_are_plain_records(gps_off_run):
    _, s = gps_off_run
    ctrl = build_controller(load_scenario(SCEN / "gps_off.toml"))
    assert ctrl.events == [] and ctrl.nav_mode == "wait"
    for e in s["failsafes"]:
        assert set(e) == {"t_s", "source", "kind", "detail"} and len(e["detail"]) <= 39
