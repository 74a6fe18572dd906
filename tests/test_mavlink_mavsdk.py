"""A real ground station: MAVSDK (the native binding, `mavsdk` 4.x) flies the vehicle.

Real-time launch of a scenario that starts disarmed on the ground; MAVSDK connects over UDP on
127.0.0.1, reads the version and product (info plugin), home and health (all OK with the GPS),
uploads a 4-waypoint mission (takeoff, 4 waypoints, land), downloads it back, arms, starts it;
at waypoint 2 the failure plugin switches motor 3 off (MAV_CMD_INJECT_FAILURE); the mission
goes on, lands and disarms. The run's summary.json carries the injected fault (source gcs) with
the metrics of a scenario fault.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import helpers
import numpy as np
import pytest

from hexftc.link import transport
from hexftc.model.geodesy import LocalFrame
from hexftc.outputs.trace import load_trace, row_sources

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.failure import Failure, FailureType, FailureUnit  # noqa: E402
from mavsdk.plugins.info import Info  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import LandedState, Telemetry  # noqa: E402

pytestmark = [pytest.mark.pair, pytest.mark.realtime, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent
HOME = (47.397742, 8.545594, 488.0)
SCENARIO = f"""
name = "mavsdk_ground"
duration_s = 75.0
seed = 3
home_lla = [{HOME[0]}, {HOME[1]}, {HOME[2]}]
initial_position_ned_m = [0.0, 0.0, 0.0]
armed = false
"""
SQUARE_NE = [(5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0)]
ALT_M = 3.0


def _wait(pred, timeout_s: float, what: str, step_s: float = 0.2):
    t_end = time.time() + timeout_s
    while time.time() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(step_s)
    raise AssertionError(f"timed out waiting for {what}")


def _try(fn):
    try:
        return fn()
    except Exception:  # noqa: BLE001 - not there yet
        return None


def test_mavsdk_info_health_mission_failure_landing(tmp_path):
    gcs_port = transport.free_port_base(n=1)
    scen = tmp_path / "ground.toml"
    scen.write_text(SCENARIO)
    out = tmp_path / "run"
    launch = helpers.launch_realtime_bg(tmp_path, scen, gcs_port)
    drone = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    log = {}
    try:
        assert drone.add_any_connection(f"udpin://127.0.0.1:{gcs_port}") is not None
        system = drone.first_autopilot(90.0)
        assert system is not None, (tmp_path / "launch.err").read_text()[-2000:]
        info, tel = Info(system), Telemetry(system)
        action, mission, failure = Action(system), Mission(system), Failure(system)
        version = _wait(lambda: _try(info.get_version), 30, "AUTOPILOT_VERSION")
        product = _try(info.get_product)
        assert (version.flight_sw_major, version.flight_sw_minor) == (0, 1)
        assert product is not None
        log["version"] = (
            f"{version.flight_sw_major}.{version.flight_sw_minor}.{version.flight_sw_patch}"
        )
        health = _wait(lambda: (lambda h: h if h.is_armable else None)(tel.health()), 40, "health")
        for k in ("is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok",
                  "is_magnetometer_calibration_ok", "is_local_position_ok",
                  "is_global_position_ok", "is_home_position_ok", "is_armable"):  # fmt: skip
            assert getattr(health, k), (k, vars(health))
        assert tel.health_all_ok()
        home = tel.home()
        assert abs(home.latitude_deg - HOME[0]) < 1e-4 and abs(home.longitude_deg - HOME[1]) < 1e-4
        assert not tel.armed()

        frame = LocalFrame(*HOME)
        items = [MissionItem(latitude_deg=HOME[0], longitude_deg=HOME[1], relative_altitude_m=ALT_M,
                             vehicle_action=MissionItem.VehicleAction.TAKEOFF)]  # fmt: skip
        for n, e in SQUARE_NE:
            lat, lon, _ = frame.to_lla(n, e, 0.0)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                                     acceptance_radius_m=1.0, is_fly_through=False))  # fmt: skip
        land = MissionItem.VehicleAction.LAND
        items.append(MissionItem(latitude_deg=HOME[0], longitude_deg=HOME[1],
                                 relative_altitude_m=0.0, vehicle_action=land))  # fmt: skip
        mission.upload_mission(MissionPlan(items))
        back = mission.download_mission()
        assert len(back.mission_items) == len(items)
        action.arm()
        _wait(tel.armed, 10, "armed")
        mission.start_mission()
        t_start = time.time()
        # Waypoint 2 is mission item 2 (item 0 is the takeoff): inject when it is reached.
        _wait(lambda: mission.mission_progress().current >= 3 or None, 60, "waypoint 2")
        failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 3)
        log["failure_wall_s"] = time.time() - t_start
        _wait(lambda: _try(mission.is_mission_finished), 60, "mission finished")
        _wait(lambda: not tel.armed(), 30, "auto-disarm after landing")
        log["mission_wall_s"] = time.time() - t_start
        launch.send_signal(signal.SIGINT)  # landed and disarmed: the rest of the 75 s is idle
        launch.wait(timeout=120)
        assert launch.returncode == 130, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        drone.destroy()
        if launch.poll() is None:
            launch.terminate()
            launch.wait(30)
    print(json.dumps(log))
    s = json.loads((out / "summary.json").read_text())
    assert not s["crashed"]
    (ev,) = s["events"]  # the GCS-injected fault, with the metrics of a scenario fault
    assert ev["source"] == "gcs" and ev["rotor"] == 3 and ev["effectiveness"] == 0.0
    assert "INJECT_FAILURE" in ev["detail"]
    for k in ("max_altitude_loss_m", "max_horizontal_drift_m", "lambda_hat_settle_time_s"):
        assert ev[k] is not None, k
    kinds = [e["kind"] for e in s["event_log"]]
    for k in ("armed", "takeoff" if "takeoff" in kinds else "mission_start", "landed", "disarmed"):
        assert k in kinds, (k, kinds)
    # MAVSDK sends a LAND item with a position as NAV_WAYPOINT + NAV_LAND: 7 MAVLink items
    started = [e["seq"] for e in s["event_log"] if e["kind"] == "mission_item"]
    reached = [e["seq"] for e in s["event_log"] if e["kind"] == "item_reached"]
    assert reached == started == list(range(len(started))) and len(started) >= len(items)
    tr = load_trace(out / "trace.npz")
    p, lam_hat, lam = tr["pos_true_ned_m"], tr["lam_hat"], tr["lambda_true"]
    ctrl = row_sources(tr)[1]  # real time: a sample the companion skipped is a NaN row
    assert p[:, 2].min() < -ALT_M + 1.5  # it flew
    assert abs(p[-1, 2]) < 0.05 and np.hypot(*p[-1, :2]) < 2.5  # landed near home
    off = lam[:, 2] == 0.0
    assert off.any() and lam_hat[off & ctrl, 2].min() < 0.3  # the estimator found motor 3 off
    for n, e in SQUARE_NE:  # every waypoint was flown through, motor 3 off for the last two
        assert np.min(np.hypot(p[:, 0] - n, p[:, 1] - e)) < 1.5, (n, e)


GOTO_NE = (12.0, 12.0)  # 17 m from home
LIFTOFF_M = 0.001  # no lift-off: as tests/test_landing.py (a controller hop was 1.3-3.8 cm)
HOP_M = 0.01  # real time, loaded machine, before the land detector decides: below that hop
TAKEOFF_M = 6.0


def test_mavsdk_action_takeoff_goto_motor_off_rtl_lands_and_disarms(tmp_path):
    """Issue 17's flight, Action plugin only: arm, takeoff to 6 m, goto a point 17 m away,
    motor 5 off on the way (failure plugin), return to launch (RTL_RETURN_ALT 6 m, by the
    param plugin): it comes home, lands, MAVSDK sees ON_GROUND and disarmed, and it never rises
    again after the touchdown (it used to hover at 0.45-0.7 m, armed, LANDING)."""
    gcs_port = transport.free_port_base(n=1)
    scen = tmp_path / "ground.toml"
    # seed 6: the GPS altitude reads 0.3-2.2 m low (1.1 m mean) from 55 to 95 s, where this
    # flight lands; on main at 3eb24ce it then hovered 0.06-0.8 m up, armed, LANDING
    scen.write_text(
        SCENARIO.replace("duration_s = 75.0", "duration_s = 120.0").replace("seed = 3", "seed = 6")
    )
    out = tmp_path / "run"
    launch = helpers.launch_realtime_bg(tmp_path, scen, gcs_port)
    drone = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    log = {}
    landed_states = []
    try:
        assert drone.add_any_connection(f"udpin://127.0.0.1:{gcs_port}") is not None
        system = drone.first_autopilot(90.0)
        assert system is not None, (tmp_path / "launch.err").read_text()[-2000:]
        tel, action, failure = Telemetry(system), Action(system), Failure(system)
        _wait(lambda: tel.health().is_armable, 40, "armable")
        frame = LocalFrame(*HOME)
        action.set_takeoff_altitude(TAKEOFF_M)
        # Action's set_return_to_launch_altitude is PX4 / ArduPilot only in MAVSDK: the param
        Param(system).set_param_float("RTL_RETURN_ALT", TAKEOFF_M)
        action.arm()
        t0 = time.time()
        action.takeoff()
        _wait(lambda: tel.position().relative_altitude_m > TAKEOFF_M - 0.5, 30, "at altitude")
        lat, lon, _ = frame.to_lla(*GOTO_NE, 0.0)
        action.goto_location(lat, lon, HOME[2] + TAKEOFF_M, 0.0)

        def away_m():
            p = tel.position()
            n, e, _ = frame.to_ned(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
            return math.hypot(n, e)

        _wait(lambda: away_m() > 9.0, 30, "half way")
        failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 5)
        log["motor_off_wall_s"] = round(time.time() - t0, 1)
        _wait(lambda: away_m() > 15.0, 30, "near the goto point")
        action.return_to_launch()
        log["rtl_wall_s"] = round(time.time() - t0, 1)

        def disarmed():
            landed_states.append(tel.landed_state())
            return not tel.armed()

        _wait(disarmed, 60, "landed and disarmed after RTL")
        log["disarmed_wall_s"] = round(time.time() - t0, 1)
        time.sleep(1.0)  # what the ground station sees now
        log["landed_state"] = str(tel.landed_state())
        assert tel.landed_state() == LandedState.ON_GROUND
        assert not tel.armed() and away_m() < 2.5
        launch.send_signal(signal.SIGINT)
        launch.wait(timeout=120)
        assert launch.returncode == 130, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        drone.destroy()
        if launch.poll() is None:
            launch.terminate()
            launch.wait(30)
    assert LandedState.LANDING in landed_states  # it was seen landing, then on the ground
    s = json.loads((out / "summary.json").read_text())
    assert not s["crashed"]
    (ev,) = s["events"]
    assert ev["source"] == "gcs" and ev["rotor"] == 5 and ev["effectiveness"] == 0.0
    plant_ev = [e for e in s["event_log"] if e["source"] == "plant"]
    t_landed = next(e["t_s"] for e in plant_ev if e["kind"] == "landed")
    disarm = next(e for e in plant_ev if e["kind"] == "disarmed")
    assert disarm["reason"] == "landed" and disarm["t_s"] == pytest.approx(t_landed + 2.0, abs=0.01)
    with np.load(out / "trace.npz") as z:
        t, p, vd = z["t_s"], z["pos_true_ned_m"], z["vel_true_ned_m_s"][:, 2]
    top = np.argmin(p[:, 2])
    assert p[top, 2] < -TAKEOFF_M + 1.0  # it flew
    touch = top + np.argmax((p[top:, 2] >= -LIFTOFF_M) & (vd[top:] < 0.1))  # on the ground
    assert p[touch, 2] >= -LIFTOFF_M  # and touched down again
    t_touch = t[touch]
    assert t_touch < t_landed < t_touch + 5.0
    after = p[t >= t_touch, 2]
    # never rose again: once landed not even 1 mm; between the touchdown and the land detector's
    # decision at most a hop (5.5 mm measured once in `make test`, the decision 2.6 s late)
    assert -p[t >= t_landed, 2].min() < LIFTOFF_M
    assert -after.min() < HOP_M
    log.update(touchdown_s=round(float(t_touch), 2), landed_s=round(t_landed, 2))
    log.update(disarmed_s=round(disarm["t_s"], 2), height_after_touchdown_m=float(-after.min()))
    print(json.dumps(log))
