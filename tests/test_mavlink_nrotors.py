"""An octorotor through the MAVLink pair (issue 16 item 2): real sockets on 127.0.0.1,
`hexftc launch` in lockstep and in real time, a pymavlink ground station. HEARTBEAT and
AUTOPILOT_VERSION say what the vehicle is; ACTUATOR_OUTPUT_STATUS carries eight commands;
INJECT_FAILURE switches motor 7 off and the companion's estimator finds it (LAM7, STATUSTEXT);
motor 9 is refused with a COMMAND_ACK naming its parameter, and nothing changes."""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import SCEN, launch
from helpers import load_npz as load
from test_sensor_faults_mavlink import Ground

from hexftc.link import wire

pytestmark = [pytest.mark.pair, pytest.mark.slow]

m2 = wire.mavlink2
OCTO = SCEN / "octo_hover.toml"


def _script(after_ms: int, log: dict):
    """The ground station: at `after_ms` of simulation time ask AUTOPILOT_VERSION, inject
    motor 9 (refused), then motor 7 off, then wait for the companion's detection."""

    def script(g: Ground) -> None:
        hb = g.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        log["heartbeat_type"] = None if hb is None else hb.type
        start = g.wait_for(
            lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.time_boot_ms >= after_ms
        )
        if start is None:
            return
        mav = g.conn.mav
        mav.command_long_send(1, 1, m2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        av = g.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 30)
        log["version"] = None if av is None else (av.product_id, av.board_version,
                                                  bytes(av.middleware_custom_version))  # fmt: skip
        inject, motor = m2.MAV_CMD_INJECT_FAILURE, m2.FAILURE_UNIT_SYSTEM_MOTOR
        mav.command_long_send(1, 1, inject, 0, motor, m2.FAILURE_TYPE_OFF, 9, 0, 0, 0, 0)
        ack = g.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == inject, 30)
        log["ack9"] = None if ack is None else (ack.result, ack.result_param2)
        mav.command_long_send(1, 1, inject, 0, motor, m2.FAILURE_TYPE_OFF, 7, 0, 0, 0, 0)
        ack = g.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == inject, 30)
        log["ack7"] = None if ack is None else (ack.result, ack.result_param2)
        log["t_inject_ms"] = start.time_boot_ms
        det = g.wait_for(
            lambda m: m.get_type() == "STATUSTEXT" and "rotor 7 below lambda_TH" in m.text, 60
        )
        log["detected"] = det is not None
        names, actuators = set(), []
        t_end = time.time() + 5.0
        while time.time() < t_end:
            m = g.recv()
            if m is None:
                continue
            if m.get_type() == "NAMED_VALUE_FLOAT":
                names.add(m.name)
            elif m.get_type() == "ACTUATOR_OUTPUT_STATUS" and m.get_srcComponent() == 1:
                actuators.append((m.active, list(m.actuator)))
        log["names"], log["actuators"] = names, actuators

    return script


def _check(s: dict, tr: dict, log: dict, gcs: Ground) -> None:
    assert log["heartbeat_type"] == m2.MAV_TYPE_OCTOROTOR
    assert log["version"] == (m2.MAV_TYPE_OCTOROTOR, 8, b"octo_x\0\0")
    # motor 9: refused, param3 named, a STATUSTEXT says why; nothing changed on the plant
    assert log["ack9"] == (m2.MAV_RESULT_DENIED, 3)
    plant_text = "".join(t for c, _, t in gcs.texts if c == wire.COMPID_PLANT)  # chunks joined
    assert "INJECT_FAILURE motor 9 refused: octorotor octo_x, motors 1..8" in plant_text
    assert log["ack7"] == (m2.MAV_RESULT_ACCEPTED, 0)
    assert log["detected"], gcs.texts[-10:]
    assert {f"LAM{i}" for i in range(1, 9)} <= log["names"] and "LAM9" not in log["names"]
    assert log["actuators"] and all(a == 0xFF and not any(u[8:]) for a, u in log["actuators"])
    (ev,) = [e for e in s["events"] if e.get("rotor") is not None]
    assert ev["rotor"] == 7 and ev["effectiveness"] == 0.0 and ev["source"] == "gcs"
    assert not s["crashed"]
    assert tr["lambda_true"].shape[1] == tr["lam_hat"].shape[1] == tr["u_bar_cmd"].shape[1] == 8
    lam = tr["lam_hat"][np.all(np.isfinite(tr["lam_hat"]), axis=1)][-1]
    assert lam[6] < 0.1 and np.all(np.delete(lam, 6) > 0.9), lam
    assert ev["max_altitude_loss_m"] < 1.5 and ev["max_horizontal_drift_m"] < 1.5


def test_octorotor_motor_7_off_from_a_ground_station_in_lockstep(tmp_path):
    log: dict = {}
    with Ground(_script(5000, log)) as gcs:
        s, _ = launch(tmp_path, OCTO, "--gcs", gcs.url(), "--duration", "25", timeout_s=400)
        time.sleep(0.5)
    _check(s, load(tmp_path), log, gcs)


@pytest.mark.realtime
def test_octorotor_motor_7_off_from_a_ground_station_in_real_time(tmp_path):
    log: dict = {}
    with Ground(_script(4000, log)) as gcs:
        s, _ = launch(tmp_path, OCTO, "--gcs", gcs.url(), "--realtime", "--duration", "17",
                      timeout_s=200)  # fmt: skip
        time.sleep(0.5)
    _check(s, load(tmp_path), log, gcs)
    assert 0.8 < s["link"]["plant"]["realtime_factor"] < 1.05  # on the wall clock
