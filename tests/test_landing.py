"""Landing that ends (issue 17 item 1): the vehicle's one land detector (sitl/autopilot/landing.py)
and every landing path with every single rotor failed.

- the detector as a functional core, fed with numbers: its three stages and their times, each
  criterion resetting it, the idle path, lift-off only after a climb;
- the navigator's landing leg: down with no floor, never up (the defect: a target 0.5 m below
  the ground in a GPS frame reading 1.2 m low left the vehicle hovering above the ground);
- every rotor (total failure, yaw given up: the vehicle spins) x every landing path (LAND
  command, mission LAND, RTL, link-loss fallback, GPS-loss landing), in process on the plant's
  autopilot objects and the companion's controller (tests/landing_harness.py): landed,
  disarmed, touchdown speed at the land speed, landed at the detector's time, no lift-off
  after touchdown (LIFTOFF_M);
- the MAVLink pair in lockstep (`hexftc launch`, a pymavlink ground station sending the
  commands): the reported defect (rotor 5 off, the GPS reading low), a LAND command, an RTL
  command and a GPS-loss landing, each landed and disarmed with EXTENDED_SYS_STATE ON_GROUND and
  HEARTBEAT STANDBY at the ground station, at the times the in-process flight gives.
"""

from __future__ import annotations

import math
import time
import tomllib

import numpy as np
import pytest
from helpers import launch, load_npz
from landing_harness import fly
from test_sensor_faults_mavlink import Ground

from hexftc.link import wire
from hexftc.model.geodesy import LocalFrame
from hexftc.scenario import parse_scenario
from sitl.autopilot import modes
from sitl.autopilot.landing import LandDetector, VerticalEstimator
from sitl.autopilot.navigator import Navigator

m2 = wire.mavlink2
DT = 0.003
HOME = (47.397742, 8.545594, 488.0)
# No lift-off after touchdown: never more than this above the ground. The rigid ground has no
# bounce; what it shows right after an impact is the thrust coming down through the rotors' lag
# (<= 0.05 mm measured; a real landing gear would stay compressed). The controller's hop that
# this catches (the companion's estimate blind to the touchdown) was 1.3-3.8 cm.
LIFTOFF_M = 0.001


# -- the detector, fed with numbers ----------------------------------------------------------
def _run(det, seconds, **kw):
    """Feed `det` constant inputs for `seconds`; returns the time it first said landed."""
    args = dict(vd_m_s=0.0, d_m=0.0, accel_m_s2=0.1, thrust_ratio=0.8, support=0.2)
    args.update(descending=True, vxy_m_s=0.0)
    args.update(kw)
    for k in range(int(round(seconds / DT))):
        if det.update(DT, **args):
            return (k + 1) * DT
    return None


def test_detector_stages_take_the_trigger_time():
    det = LandDetector()
    stages = []
    for _ in range(400):
        det.update(DT, vd_m_s=0.05, d_m=0.0, accel_m_s2=0.1, thrust_ratio=0.8, support=0.2,
                   descending=True, vxy_m_s=0.1)  # fmt: skip
        stages.append((det.ground_contact, det.maybe_landed, det.landed))
        if det.landed:
            break
    t_contact = stages.index((True, False, False)) * DT
    t_maybe = stages.index((True, True, False)) * DT
    t_landed = len(stages) * DT
    assert t_contact == pytest.approx(1 / 3, abs=2 * DT)
    assert t_maybe == pytest.approx(2 / 3, abs=2 * DT)
    assert t_landed == pytest.approx(1.0, abs=2 * DT)
    assert det.landed and not det.why


@pytest.mark.parametrize(
    "inputs, why",
    [
        ({"vd_m_s": 0.3}, "vertical speed"),  # still descending (LNDMC_Z_VEL_MAX 0.25)
        ({"vd_m_s": -0.3}, "vertical speed"),  # climbing
        ({"vxy_m_s": 1.6}, "horizontal speed"),  # sliding (LNDMC_XY_VEL_MAX 1.5)
        ({"accel_m_s2": 1.2}, "acceleration"),  # falling or braking
        ({"support": 0.05}, "thrust"),  # the thrust carries the weight: in the air
        ({"descending": False, "thrust_ratio": 0.8}, "thrust"),  # no descent, not idle
    ],
)
def test_detector_any_failing_criterion_keeps_it_in_the_air(inputs, why):
    det = LandDetector()
    assert _run(det, 5.0, **inputs) is None and det.why == why
    assert _run(det, 1.2) is not None  # and once they all hold, 1 s later it has landed


def test_detector_a_criterion_failing_once_restarts_the_count():
    det = LandDetector()
    assert _run(det, 0.9) is None
    assert det.maybe_landed  # the speed bound is now 2.5 x 0.25 m/s (PX4)
    det.update(DT, vd_m_s=0.5, d_m=0.0, accel_m_s2=0.1, thrust_ratio=0.8, support=0.2,
               descending=True)  # fmt: skip
    assert det.maybe_landed
    det.update(DT, vd_m_s=0.7, d_m=0.0, accel_m_s2=0.1, thrust_ratio=0.8, support=0.2,
               descending=True)  # fmt: skip
    assert not det.ground_contact and not det.maybe_landed
    assert _run(det, 0.9) is None and _run(det, 0.2) is not None


def test_detector_idle_motors_land_without_a_commanded_descent():
    """The companion's GPS-loss landing cuts its motors itself: the plant knows of no descent,
    the motors at idle (thrust under 30 % of the weight) and no movement are enough."""
    det = LandDetector()
    assert _run(det, 1.2, descending=False, thrust_ratio=0.05, support=0.95) is not None


def test_detector_uses_no_body_rates_and_stays_landed_until_a_climb():
    """There is no body-rate input at all: a vehicle spinning about its yaw axis (yaw given up
    after a total rotor failure) lands like any other. Landed, it ignores thrust and movement
    and leaves only once the vertical estimate has risen liftoff_m (a takeoff)."""
    det = LandDetector()
    assert _run(det, 1.2, d_m=0.0) is not None
    assert _run(det, 1.0, vd_m_s=-0.6, thrust_ratio=1.3, support=-0.2, d_m=-0.25)
    assert det.landed
    det.update(DT, vd_m_s=-0.6, d_m=-0.31, accel_m_s2=0.5, thrust_ratio=1.3, support=0.0,
               descending=False)  # fmt: skip
    assert not det.landed


def test_vertical_estimator_follows_a_touchdown_with_and_without_gps():
    """Descending at 0.5 m/s, then on the ground, with an accelerometer that never sees the
    impulse that stopped it (the worst case; the plant's IMU does sense it): the speed estimate
    is under the detector's 0.25 m/s within 0.3 s with GPS, within 0.7 s on the barometer
    alone, and stays there (the filter's undershoot is under 0.15 m/s); the height estimate
    moves by under 0.1 m (the lift-off bound is 0.3 m)."""
    from hexftc.model.sensing import AttitudeSample, BaroSample, GpsSample, ImuSample
    from hexftc.model.vehicle import G_M_S2

    def run(with_gps):
        est = VerticalEstimator()
        z, vd, t_us, rows = -5.0, 0.5, 0, []
        while t_us < 16_000_000:
            if z >= 0.0:
                z, vd = 0.0, 0.0
            baro = BaroSample(950.0, 488.0 - z, 15.0) if t_us % 21_000 == 0 else None
            imu = ImuSample(t_us, (0.0, 0.0, -G_M_S2), (0.0, 0.0, 0.0), baro)
            gps = None
            if with_gps and t_us % 99_000 == 0 and t_us > 200_000:  # 10 Hz, 99 ms old
                gps = GpsSample(t_us - 99_000, 47.0, 8.0, 488.0 - z, (0.0, 0.0, vd))
            est.observe(imu, AttitudeSample(t_us, 0.0, 0.0, 0.0), gps)
            rows.append((t_us * 1e-6, z, est.vd_m_s, est.d_m))
            z += vd * DT
            t_us += 3000
        a = np.array(rows)
        on = a[:, 1] >= 0.0
        t_td = a[np.argmax(on), 0]
        below = on & (np.abs(a[:, 2]) < 0.25)
        t_below = a[np.argmax(below), 0] - t_td
        later = a[:, 0] >= t_td + t_below
        return t_below, np.abs(a[later, 2]).max(), np.abs(a[on, 3] - a[on, 3][-1]).max()

    for with_gps, bound in ((True, 0.3), (False, 0.7)):
        t_below, vd_after, d_moved = run(with_gps)
        assert t_below < bound, (with_gps, t_below)
        assert vd_after < 0.25 and d_moved < 0.1, (with_gps, vd_after, d_moved)


# -- the navigator's landing leg ------------------------------------------------------------
def _land_point_mass(bias_m):
    """A point mass that follows the navigator's target with a first-order lag, in a frame
    reading `bias_m` low (its GPS altitude: position + bias, NED down); the ground stops it.
    The navigator hears "landed" when it has been still on the ground for 1 s (a stand-in for
    the detector). Returns (navigator, lowest true height after touchdown, final true d)."""
    nav = Navigator((0.0, 0.0, -4.0), on_ground=False, armed=True)
    assert nav.set_mode(modes.LAND)[0]
    p, goal, still, t = -4.0, -4.0, 0.0, 0.0
    touched, highest = False, None
    while t < 60.0 and nav.armed:
        t += 0.1
        target = nav.tick(t, (0.0, 0.0, p + bias_m), (0.0, 0.0, 0.0), still >= 1.0)
        goal = target[2] - bias_m if target is not None else goal
        if nav.engaged:
            p = min(p + (goal - p) * 0.1 / 0.5, 0.0)
        still = still + 0.1 if p == 0.0 else 0.0
        touched = touched or p == 0.0
        if touched:
            highest = p if highest is None else min(highest, p)
    return nav, highest, p


@pytest.mark.parametrize("bias_m", [-2.0, 0.0, 1.2, 2.5])
def test_navigator_landing_descends_until_the_ground_whatever_the_altitude_error(bias_m):
    """The reported defect: the landing target sat 0.5 m below the ground in the vehicle's
    frame, so with the GPS reading 1.2 m low (bias +1.2, NED down) the vehicle stopped 0.7 m
    above the ground and hovered there, armed, LANDING. Now the carrot goes down until the
    detector says landed: it touches down and disarms for any error, and never rises again."""
    nav, highest, p = _land_point_mass(bias_m)
    kinds = [e["kind"] for e in nav.events]
    assert p == 0.0 and highest == 0.0
    assert kinds.index("landed") < kinds.index("disarmed") and not nav.armed
    assert nav.landed_state == m2.MAV_LANDED_STATE_ON_GROUND


def test_landing_carrot_never_rises_and_leads_at_most_land_lead_m():
    nav = Navigator((0.0, 0.0, -4.0), on_ground=False, armed=True)
    nav.set_mode(modes.LAND)
    zs, t = [], 0.0
    pos = -4.0
    for k in range(400):  # the vehicle stalls at 3 m, then its estimate jumps up and down
        t += 0.1
        pos = -3.0 if k > 30 else pos + 0.05
        est = pos + (0.8 if k % 20 < 10 else -0.8)
        nav.tick(t, (0.0, 0.0, est), (0.0, 0.0, 0.0), False)
        zs.append(nav.carrot[2])
    assert all(b >= a for a, b in zip(zs, zs[1:], strict=False))  # never up
    assert max(zs) <= -3.0 + 0.8 + nav.settings.land_lead_m + 1e-9  # the lead bound
    assert max(zs) > -3.0 + nav.settings.land_lead_m - 0.9  # it does lead


def test_after_a_mission_land_item_the_vehicle_stays_down():
    """A LAND item with items after it: the vehicle lands, the mission pauses (no lift-off
    without a command) and it disarms; arming again in Mission mode resumes it."""
    from sitl.autopilot.navigator import MissionItem

    def item(seq, cmd, alt=0.0):
        return MissionItem(seq, m2.MAV_FRAME_LOCAL_NED, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0,
                           math.nan, 0, 0, -alt)  # fmt: skip

    nav = Navigator((0.0, 0.0, -3.0), on_ground=False, armed=True)
    nav.set_mission([item(0, m2.MAV_CMD_NAV_LAND), item(1, m2.MAV_CMD_NAV_WAYPOINT, 3.0)])
    nav.set_mode(modes.MISSION)
    nav.tick(0.1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)  # the detector: landed
    assert nav.landed and not nav.engaged and nav.mission_state == m2.MISSION_STATE_PAUSED
    nav.tick(2.2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert not nav.armed and nav.carrot[2] >= 0.0
    nav.arm()
    assert nav.engaged and nav.mission_state == m2.MISSION_STATE_ACTIVE and nav.current == 1


# -- every rotor x every landing path --------------------------------------------------------
PATHS = ("land_command", "mission_land", "rtl", "link_loss", "gps_loss")
T_ACTION_S = 3.0  # the landing starts (the rotor failed at 0.5 s)
START = (3.0, 2.0, -4.0)


def scenario_text(path: str, rotor: int, gps_bias_m: float = 0.0) -> str:
    """A short flight: hover at 4 m, rotor `rotor` off at 0.5 s, the landing path at 3 s."""
    top, tables = "", ""
    duration = 25.0 if path == "rtl" or gps_bias_m else 19.5
    if path == "mission_land":
        top = f"mission_start_s = {T_ACTION_S}\n"
        tables = '[[mission]]\ncommand = "land"\nposition_ned_m = [1.0, 1.0, 0.0]\n'
    elif path == "gps_loss":  # no fix from 2 s: the companion lands after 1 s without one
        tables = (
            '[[sensor_faults]]\nt_s = 2.0\nsensor = "gps"\nkind = "off"\n'
            "[controller.sensor_loss]\nland_after_s = 1.0\n"
        )
    if gps_bias_m:
        tables += (
            f'[[sensor_faults]]\nt_s = 0.0\nsensor = "gps"\nkind = "glitch"\n'
            f"offset_ned_m = [0.0, 0.0, {gps_bias_m}]\n"
        )
    return f"""name = "{path}_rotor{rotor}"
duration_s = {duration}
seed = 5
home_lla = [{HOME[0]}, {HOME[1]}, {HOME[2]}]
initial_position_ned_m = [{START[0]}, {START[1]}, {START[2]}]
{top}
[[commands]]
t_s = 0.0
position_ned_m = [{START[0]}, {START[1]}, {START[2]}]

[[faults]]
t_s = 0.5
rotor = {rotor}
effectiveness = 0.0

{tables}"""


def _scenario(path, rotor, gps_bias_m=0.0):
    d = tomllib.loads(scenario_text(path, rotor, gps_bias_m))
    return parse_scenario(d, name=d["name"])


def _rtl(nav):  # as a ground station: RTL_RETURN_ALT 4 m, home at the origin, RTL
    nav.settings = nav.settings.clipped(rtl_alt_m=4.0)
    nav.set_home((0.0, 0.0, 0.0))
    nav.set_mode(modes.RETURN)


ACTIONS = {
    "land_command": [(T_ACTION_S, lambda nav: nav.land())],  # MAV_CMD_NAV_LAND, here
    "rtl": [(T_ACTION_S, _rtl)],
}


def _landed_within_s(path: str, land_speed_m_s: float) -> float:
    """Touchdown -> landed at most: the detector's three stages (1 s, `land_detect_s`) once the
    ground carries weight, + 0.2 s. The GPS-loss landing first waits for the companion's own
    detector (its reference 1 m below the estimate at the land speed, held `landed_after_s`
    1 s, hexftc/control/controller.py) to cut the motors."""
    if path == "gps_loss":
        return 1.0 / land_speed_m_s + 1.0 + 1.0 + 0.2
    return 1.0 + 0.2


LOCKSTEP_CASES = [
    ("mission_land", 5, 1.2),  # the reported defect: motor 5 off, GPS altitude low
    ("land_command", 2, 0.0),
    ("rtl", 4, 0.0),
    ("gps_loss", 6, 0.0),
]
_KEPT: dict = {}  # the in-process flights the lockstep tests compare with, flown once


def fly_path(path, rotor, gps_bias_m=0.0):
    key = (path, rotor, float(gps_bias_m))
    if key in _KEPT:
        return _KEPT[key]
    link = T_ACTION_S if path == "link_loss" else None
    r = fly(_scenario(path, rotor, gps_bias_m), ACTIONS.get(path, ()), link_loss_s=link)
    if key in LOCKSTEP_CASES:
        _KEPT[key] = r
    return r


def landing_numbers(r) -> dict:
    """What the table in docs/failsafes.md reports for one flight."""
    rows = np.array([x[:3] + x[6:7] for x in r["rows"]])
    td = r["touchdowns"]
    t_td = td[0]["t_s"]
    landed = next(e["t_s"] for e in r["events"] if e["kind"] == "landed")
    after = rows[rows[:, 0] >= t_td]
    return {
        "touchdown_s": t_td,
        "touchdown_speed_m_s": td[0]["impact_speed_m_s"],
        "landed_after_s": landed - t_td,
        "disarmed_after_s": r["t_disarm"] - t_td,
        "max_height_after_m": float(-after[:, 1].min()),
        "yaw_rate_deg_s": float(np.degrees(np.abs(rows[rows[:, 0] < t_td, 3][-333:]).mean())),
    }


@pytest.mark.slow
@pytest.mark.parametrize("rotor", range(1, 7))
@pytest.mark.parametrize("path", PATHS)
def test_every_rotor_every_landing_path_lands_and_disarms(path, rotor):
    r = fly_path(path, rotor)
    plant, nav = r["plant"], r["navigator"]
    assert not plant.crashed
    assert plant.effectiveness[rotor - 1] == 0.0
    kinds = [e["kind"] for e in r["events"]]
    assert "landed" in kinds and "disarmed" in kinds, kinds
    assert kinds.index("landed") < kinds.index("disarmed")
    assert next(e for e in r["events"] if e["kind"] == "disarmed")["reason"] == "landed"
    assert not nav.armed and not nav.engaged
    assert nav.landed_state == m2.MAV_LANDED_STATE_ON_GROUND
    n = landing_numbers(r)
    print(f"{path} rotor {rotor}: {n}")
    s = nav.settings
    assert n["touchdown_speed_m_s"] == pytest.approx(s.land_speed_m_s, abs=0.1)  # one land speed
    assert n["landed_after_s"] < _landed_within_s(path, s.land_speed_m_s)
    assert n["disarmed_after_s"] == pytest.approx(
        n["landed_after_s"] + s.disarm_after_land_s, abs=0.01
    )
    assert n["max_height_after_m"] < LIFTOFF_M  # no lift-off after the touchdown
    assert plant.on_ground and plant.state_tuple()[2] == 0.0
    where = {"mission_land": (1.0, 1.0), "rtl": (0.0, 0.0)}.get(path, START[:2])
    off = 5.0 if path == "gps_loss" else 2.5  # dead reckoning for 9 s (docs/navigation.md)
    assert math.dist(plant.state_tuple()[:2], where) < off  # here / the LAND item / home


def test_landing_with_the_gps_reading_low_in_process():
    """The reported defect in process: rotor 5 off, the GPS altitude 1.2 m low."""
    r = fly_path("mission_land", 5, gps_bias_m=1.2)
    n = landing_numbers(r)
    assert not r["navigator"].armed and n["max_height_after_m"] < LIFTOFF_M


# -- the MAVLink pair in lockstep ------------------------------------------------------------
class _Watch(Ground):
    """A pymavlink ground station that also keeps the plant's HEARTBEAT system_status and
    EXTENDED_SYS_STATE landed_state with the simulation time of the last SYSTEM_TIME."""

    def __init__(self, script=None):
        super().__init__(script)
        self.t_ms = 0
        self.states: list[tuple[int, str, int]] = []  # (t_ms, what, value)

    def recv(self, timeout_s: float = 0.5):
        m = super().recv(timeout_s)
        if m is None or m.get_srcComponent() != wire.COMPID_PLANT:
            return m
        t = m.get_type()
        if t == "SYSTEM_TIME":
            self.t_ms = m.time_boot_ms
        elif t == "HEARTBEAT":
            armed = bool(m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.states.append((self.t_ms, "armed", int(armed)))
            self.states.append((self.t_ms, "system_status", m.system_status))
        elif t == "EXTENDED_SYS_STATE":
            self.states.append((self.t_ms, "landed_state", m.landed_state))
        return m

    def last(self, what):
        return next(v for _, w, v in reversed(self.states) if w == what)


def _at_sim_time(g, t_s):
    return g.wait_for(lambda m: m.get_type() == "SYSTEM_TIME" and m.time_boot_ms >= t_s * 1000)


def _gcs_land(g):
    if _at_sim_time(g, T_ACTION_S) is not None:
        g.conn.mav.command_long_send(1, 1, m2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, math.nan,
                                     math.nan, math.nan, math.nan)  # fmt: skip


def _gcs_rtl(g):
    if _at_sim_time(g, T_ACTION_S - 1.0) is None:
        return
    mav = g.conn.mav
    mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 4.0, m2.MAV_PARAM_TYPE_REAL32)
    mav.command_long_send(1, 1, m2.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, *HOME)
    if _at_sim_time(g, T_ACTION_S) is not None:
        mav.command_long_send(1, 1, m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)


SCRIPTS = {"land_command": _gcs_land, "rtl": _gcs_rtl}


@pytest.mark.pair
@pytest.mark.slow
@pytest.mark.parametrize("path, rotor, gps_bias_m", LOCKSTEP_CASES)
def test_lockstep_pair_lands_and_disarms(tmp_path, path, rotor, gps_bias_m):
    scen = tmp_path / "land.toml"
    scen.write_text(scenario_text(path, rotor, gps_bias_m))
    with _Watch(SCRIPTS.get(path)) as gcs:
        s, _ = launch(tmp_path / "run", scen, gcs=gcs.url())
        time.sleep(0.5)
    assert not s["crashed"]
    ev = [e for e in s["event_log"] if e["source"] == "plant"]  # the companion's are its own
    kinds = [e["kind"] for e in ev]
    assert "landed" in kinds and "disarmed" in kinds, kinds
    t_landed = next(e["t_s"] for e in ev if e["kind"] == "landed")
    t_disarmed = next(e["t_s"] for e in ev if e["kind"] == "disarmed")
    assert t_disarmed == pytest.approx(t_landed + 2.0, abs=0.01)  # COM_DISARM_LAND
    tr = load_npz(tmp_path / "run")
    t, d, vd = tr["t_s"], tr["pos_true_ned_m"][:, 2], tr["vel_true_ned_m_s"][:, 2]
    t_touch = t[np.argmax((d >= -LIFTOFF_M) & (vd < 0.1))]  # the first row on the ground
    assert t_touch < t_landed < t_touch + 5.0
    h_after = -d[t >= t_touch].min()
    assert h_after < LIFTOFF_M  # no lift-off after the touchdown
    assert np.all(tr["u_bar_applied"][t > t_landed + 0.01] == 0.0)  # motors at idle, held
    # what the ground station sees at the end
    assert gcs.last("landed_state") == m2.MAV_LANDED_STATE_ON_GROUND
    assert gcs.last("system_status") == m2.MAV_STATE_STANDBY and gcs.last("armed") == 0
    # the same landing as the in-process flight (the ground station's commands land within a
    # few periods of their sim time; the scenario's own paths are the same flight)
    r = fly_path(path, rotor, gps_bias_m)
    n = landing_numbers(r)
    t_ref = n["touchdown_s"] + n["landed_after_s"]
    print(
        f"{path} rotor {rotor}: touchdown {t_touch:.2f} s, landed {t_landed:.2f} s "
        f"(in process {n['touchdown_s']:.2f}, {t_ref:.2f} s), disarmed {t_disarmed:.2f} s, "
        f"{h_after * 1000:.3f} mm the highest after touchdown"
    )
    if path in SCRIPTS:  # commanded within a few periods of 3 s: a slightly different flight
        assert t_landed - t_touch == pytest.approx(n["landed_after_s"], abs=0.1)
    else:  # the scenario's own landing: the same flight (up to the float32 wire)
        assert t_landed == pytest.approx(t_ref, abs=0.05)


def test_scenario_text_parses_for_every_path():
    for p in PATHS:
        sc = _scenario(p, 1)
        assert sc.faults[0].rotor == 1
    frame = LocalFrame(*HOME)
    assert frame.to_ned(*HOME) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
