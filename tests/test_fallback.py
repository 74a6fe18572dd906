"""The plant's fallback controller (sitl/fallback.py) on the real plant and sensor models, in
process: it lands from a moving, tilted start at the documented rate, cuts the motors only
after touchdown, never commands NaN or out of [0, 1], and is deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.model.sensing import AttitudeSample, ImuSample
from hexftc.model.vehicle import Vehicle
from hexftc.scenario import parse_scenario
from hexftc.scenario.config import FailsafeConfig, NavSettings, ScenarioError
from sitl.autopilot.landing import LandingMonitor
from sitl.fallback import FallbackController
from sitl.plant import Plant
from sitl.sensors import SensorSuite

DT_US = 3000  # the sensor period: the fallback runs at each sample, the plant in 1 ms steps


def fly(
    velocity_ned_m_s=(0.0, 0.0, 0.0),
    roll_rad=0.0,
    height_m=5.0,
    seed=3,
    t_max_s=40.0,
    rotor1=1.0,
    lam=None,
    veh=None,
):
    """Hover command for 0.3 s (the fallback only observes), then the fallback flies until it
    has landed and 1 s more; rotor 1 at effectiveness `rotor1`, the fallback told `lam`.
    Returns a dict of what happened."""
    veh = veh or Vehicle()
    q = (math.cos(roll_rad / 2), math.sin(roll_rad / 2), 0.0, 0.0)
    plant = Plant(
        vehicle=veh,
        seed=seed,
        initial_position_ned_m=(0.0, 0.0, -height_m),
        initial_velocity_ned_m_s=velocity_ned_m_s,
        initial_quaternion_wxyz=q,
    )
    plant.set_effectiveness(1, rotor1)
    sensors = SensorSuite(home_lla=(47.397742, 8.545594, 488.0), seed=seed + 1)
    fb = FallbackController(veh)
    if lam is not None:
        fb.set_effectiveness(lam)
    landing = LandingMonitor(veh)  # the vehicle's land detector, as the plant runs it
    u = tuple(veh.u_bar_hover_rotors.tolist())
    t_us, t_landed, commands, rows = 0, None, [], []
    while t_us < t_max_s * 1e6:
        imu, att, gps = sensors.sample(plant, t_us)
        fb.observe(imu, att, gps)
        landing.observe(imu, att, gps, u, fb.lam)
        landing.update(DT_US * 1e-6, descending=fb.engaged)
        if t_us >= 300_000:
            if not fb.engaged:
                fb.engage()
            u = (0.0,) * veh.n_rotors if landing.landed else fb.command(imu, att, DT_US * 1e-6)
            commands.append(u)
        for _ in range(3):
            plant.step(u, 1e-3)
        t_us += DT_US
        s = plant.state
        rows.append((t_us * 1e-6, *s.position_ned_m, *s.velocity_ned_m_s))
        if landing.landed and t_landed is None:
            t_landed = t_us * 1e-6
        if t_landed is not None and t_us * 1e-6 > t_landed + 1.0:
            break
    touch = [e for e in plant.events if e["kind"] == "touchdown"]
    return {
        "plant": plant,
        "t_landed": t_landed,
        "touchdowns": touch,
        "commands": np.array(commands),
        "rows": np.array(rows),
    }


@pytest.fixture(scope="module")
def moving_start():
    """Climbing at 2 m/s and moving 3 m/s north-east, rolled 10 deg, 5 m up."""
    return fly(velocity_ned_m_s=(2.0, 2.0, -2.0), roll_rad=math.radians(10.0))


def test_fallback_lands_at_the_documented_rate_without_a_crash(moving_start):
    r = moving_start
    plant, rows = r["plant"], r["rows"]
    assert not plant.crashed
    assert r["t_landed"] is not None
    first = r["touchdowns"][0]
    rate = NavSettings().land_speed_m_s
    assert abs(first["impact_speed_m_s"] - rate) < 0.15, first  # ~ the descent rate
    assert first["tilt_deg"] < 5.0
    # steady descent between 4 m and 1 m above the ground at the documented rate
    z = rows[:, 3]
    vz = rows[:, 6]
    band = (z > -4.0) & (z < -1.0) & (rows[:, 0] > 1.5)
    assert band.sum() > 100
    assert abs(np.median(vz[band]) - rate) < 0.05
    # the horizontal velocity is damped: it stops within a few metres of where it took over
    assert np.hypot(*plant.state.position_ned_m[:2]) < 6.0
    assert np.hypot(*plant.state.velocity_ned_m_s[:2]) < 0.05


def test_fallback_cuts_the_motors_only_after_touchdown(moving_start):
    r = moving_start
    first_touch = r["touchdowns"][0]["t_s"]
    assert first_touch < r["t_landed"] < first_touch + 3.0  # land detector: ~1 s after
    u = r["commands"]
    n_cut = int(round(1.0 / (DT_US * 1e-6)))
    assert np.all(u[-n_cut:] == 0.0)  # motors cut once landed
    # no cut before touchdown (not while the climb at the start was stopped, thrust low)
    k_touch = int((first_touch - 0.3) / (DT_US * 1e-6))  # commands start at 0.3 s
    assert u[:k_touch].max(axis=1).min() > 0.0
    assert u[:k_touch].mean(axis=1).min() < 0.3  # the climb was stopped by low thrust


def test_fallback_commands_are_finite_in_the_unit_box(moving_start):
    u = moving_start["commands"]
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0


def test_fallback_is_deterministic():
    a = fly(height_m=2.0, t_max_s=10.0)
    b = fly(height_m=2.0, t_max_s=10.0)
    np.testing.assert_array_equal(a["commands"], b["commands"])
    np.testing.assert_array_equal(a["rows"], b["rows"])


def test_fallback_mixer_gives_hover_for_the_hover_wrench():
    """Level, still, at the descent rate: thrust = m g and no moment -> u_bar_hover on every
    rotor (the mixer inverts eq. (5) and eq. (15) of the same Vehicle)."""
    veh = Vehicle()
    fb = FallbackController(veh)
    fb.v_ned = [0.0, 0.0, NavSettings().land_speed_m_s]  # on the descent rate: no error
    fb.engage()
    imu = ImuSample(0, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
    u = fb.command(imu, AttitudeSample(0, 0.0, 0.0, 0.0), 0.003)
    np.testing.assert_allclose(u, [veh.u_bar_hover] * 6, rtol=0, atol=1e-12)


def test_fallback_on_non_finite_samples_stays_finite():
    veh = Vehicle()
    fb = FallbackController(veh)
    fb.engage()
    nan = float("nan")
    for k in range(10):
        imu = ImuSample(k * DT_US, (nan, 0.0, -9.8), (nan, math.inf, 0.0))
        att = AttitudeSample(k * DT_US, nan, 0.0, math.inf)
        fb.observe(imu, att, None)
        u = fb.command(imu, att, 0.003)
        assert all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in u)
    assert all(math.isfinite(x) for x in fb.v_ned)


@pytest.mark.parametrize(
    "table, message",
    [
        # the one land speed is [navigator]'s (read from [failsafe] too): its range
        ({"land_speed_m_s": 0.0}, "failsafe.land_speed_m_s = 0.0: must be within 0.1..3 m/s"),
        ({"link_loss_timeout_s": -1.0}, "failsafe.link_loss_timeout_s = -1.0: must be > 0 s"),
        ({"action": "hover"}, "failsafe.action = 'hover': must be one of 'land' or 'report'"),
        ({"loss_timeout": 0.3}, "failsafe.loss_timeout = 0.3: unknown key"),
    ],
)
def test_failsafe_table_errors_name_the_field(table, message):
    with pytest.raises(ScenarioError) as e:
        parse_scenario({"duration_s": 1.0, "failsafe": table}, name="x")
    assert str(e.value).startswith(message)
    assert "\n" not in str(e.value)


def test_fallback_told_the_effectiveness_lands_after_a_total_rotor_failure():
    """Rotor 1 off (the link lost too): with the companion's last lam_hat the mixer drops the
    dead rotor and the yaw moment, and the vehicle lands at the descent rate."""
    r = fly(rotor1=0.0, lam=(0.0, 1.0, 1.0, 1.0, 1.0, 1.0), t_max_s=30.0)
    assert not r["plant"].crashed and r["t_landed"] is not None
    assert abs(r["touchdowns"][0]["impact_speed_m_s"] - NavSettings().land_speed_m_s) < 0.15
    u = r["commands"]
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0


@pytest.mark.parametrize("airframe", ["octo_x", "quad_x", "hexa_tilted"])
@pytest.mark.slow
def test_fallback_lands_any_airframe(airframe):
    """N rotors, tilted axes: the fallback's mixer is the pseudo-inverse of the airframe's
    B_nu_omega with its own limits; it lands at the descent rate (an octorotor also with rotor 1
    off, told)."""
    veh = Vehicle(airframe=airframe)
    cases = [fly(veh=veh, t_max_s=30.0)]
    if airframe == "octo_x":
        cases.append(fly(veh=veh, rotor1=0.0, lam=(0.0,) + (1.0,) * 7, t_max_s=30.0))
    for r in cases:
        assert not r["plant"].crashed and r["t_landed"] is not None
        touch = r["touchdowns"][0]["impact_speed_m_s"]
        assert abs(touch - NavSettings().land_speed_m_s) < 0.15
        u = r["commands"]
        assert u.shape[1] == veh.n_rotors and u.min() >= 0.0 and u.max() <= 1.0


def test_fallback_effectiveness_input_is_checked():
    fb = FallbackController(Vehicle())
    fb.set_effectiveness((float("nan"), 2.0, -1.0, 0.5, 1.0, 1.0))
    assert fb.lam == (1.0, 1.0, 0.0, 0.5, 1.0, 1.0)
    with pytest.raises(ValueError):
        fb.set_effectiveness((1.0,) * 5)


class _Nav:
    def __init__(self):
        self.armed = True
        self.landed = False

    def disarm(self, force=False, reason=""):
        self.armed = False
        return True, reason


class _Node:
    """What `sitl.autopilot.failsafe.Failsafe` uses of a PlantNode."""

    def __init__(self):
        self.t_us, self.events, self.texts = 0, [], []
        self.engaged_tick = True
        self.navigator = _Nav()
        self.plant = type("P", (), {"events": []})()
        self.telemetry = type("T", (), {"next_hb_wall": 1.0})()

    def statustext(self, text, severity=None):
        self.texts.append(text)

    def poll(self, timeout):
        pass


def test_failsafe_follows_the_navigator_landing_disarms_and_rearming_clears():
    import time

    from sitl.autopilot.failsafe import Failsafe

    node = _Node()
    fs = Failsafe(node, FailsafeConfig(), None)  # no vehicle: report only, no fallback
    fs.start(time.perf_counter() - 1.0)  # the last command 1 s ago
    node.engaged_tick = False  # disarmed on the ground: nothing to save
    fs.realtime_tick(time.perf_counter(), None, None, None, [])
    assert not fs.active and fs.applied((0.5,) * 6) == (0.0,) * 6
    node.engaged_tick = True
    fs.realtime_tick(time.perf_counter(), None, None, None, [])
    assert fs.active and fs.applied((0.5,) * 6) == (0.5,) * 6  # report: holds the command
    assert node.telemetry.next_hb_wall == 0.0  # HEARTBEAT CRITICAL at once
    fs._landed()  # as when the vehicle's land detector fires while the fallback flies
    assert fs.motors_cut and node.navigator.armed  # the navigator disarms after 2 s
    assert fs.applied((0.5,) * 6) == (0.0,) * 6
    fs.realtime_tick(time.perf_counter(), None, None, None, [])
    assert fs.motors_cut  # still armed: not a re-arm
    node.navigator.armed = False  # the navigator's disarm after COM_DISARM_LAND
    fs.realtime_tick(time.perf_counter(), None, None, None, [])
    node.navigator.armed = True  # a ground station arms again
    fs.realtime_tick(time.perf_counter(), None, None, None, [])
    assert not fs.motors_cut and not fs.active
    kinds = [e["kind"] for e in node.events]
    assert kinds == ["failsafe_link_loss", "failsafe_landed", "failsafe_cleared"], kinds
