"""Two IMUs through the MAVLink pair (real sockets on 127.0.0.1, `hexftc launch` in lockstep):
HIGHRES_IMU id 0 and 1 on the wire (read back from the tlog with pymavlink), a stuck IMU 0
reported to a pymavlink ground station and flown as `hexftc sim` flies it, and
MAV_CMD_INJECT_FAILURE for an IMU by instance (PX4's convention) from pymavlink."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from helpers import SCEN, launch
from helpers import load_npz as load
from test_mavlink_sitl import assert_safe_commands
from test_sensor_faults_mavlink import Ground, _has_text

from hexftc.link import wire

pytestmark = [pytest.mark.pair, pytest.mark.slow]
m2 = wire.mavlink2

STUCK_IMU0 = """
[[sensor_faults]]
t_s = 6.0
sensor = "imu"
instance = 0
kind = "freeze"
duration_s = 4.0
"""


def test_a_stuck_imu_0_through_the_pair_is_reported_and_flown_as_in_process(tmp_path):
    from pymavlink import mavutil

    from hexftc import sim
    from hexftc.scenario import load_scenario

    scen = tmp_path / "stuck.toml"
    scen.write_text((SCEN / "hover.toml").read_text().replace("20.0", "12.0") + STUCK_IMU0)
    out = tmp_path / "run"
    with Ground() as gcs:
        s, _ = launch(out, scen, "--gcs", gcs.url())
        time.sleep(0.5)
    assert not s["crashed"]
    sev = [v for c, v, t in gcs.texts if "IMU 0 stale: flying IMU 1" in t]
    assert sev == [m2.MAV_SEVERITY_CRITICAL], gcs.texts
    assert _has_text(gcs.texts, "companion: IMU 0 healthy again") is False  # 5 s: not yet
    (w,) = s["sensor_faults"]
    assert (w["sensor"], w["instance"], w["kind"]) == ("imu", 0, "freeze")
    assert 0.0 < w["reported_after_s"] < 0.07
    tr = load(out)
    assert_safe_commands(tr)
    tr_sim, s_sim = sim.run(load_scenario(scen), progress=False)
    assert np.max(np.abs(tr["pos_true_ned_m"] - tr_sim["pos_true_ned_m"])) < 1e-3
    assert [(e["t_s"], e["kind"], e["detail"]) for e in s["failsafes"]] == [
        (e["t_s"], e["kind"], e["detail"]) for e in s_sim["failsafes"]
    ]
    # the wire: one HIGHRES_IMU of each instance per period, id 1 first, each its own noise
    os.environ["MAVLINK20"] = "1"
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"), dialect="common")
    order, per = [], {0: 0, 1: 0}
    while (m := log.recv_match(type="HIGHRES_IMU")) is not None:
        per[m.id] += 1
        if len(order) < 6:
            order.append((m.id, m.time_usec, m.zgyro))
    assert per[0] == per[1] == round(12.0 / 0.003) + 1, per
    assert [i for i, _, _ in order] == [1, 0, 1, 0, 1, 0]
    assert order[0][1] == order[1][1] and order[0][2] != order[1][2]


def test_inject_failure_stuck_imu_by_instance_from_pymavlink(tmp_path):
    """param3 = 2: IMU 1 (PX4: 0 all, 1 the first, ...). SYS_STATUS health loses GYRO2 and
    ACCEL2 while it is stuck."""
    inject = m2.MAV_CMD_INJECT_FAILURE
    gyro, stuck, ok = m2.FAILURE_UNIT_SENSOR_GYRO, m2.FAILURE_TYPE_STUCK, m2.FAILURE_TYPE_OK
    health = []

    def script(g: Ground) -> None:
        flying = g.wait_for(
            lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.time_boot_ms >= 3000
        )
        if flying is None:
            return
        mav = g.conn.mav
        mav.command_long_send(1, 1, inject, 0, gyro, stuck, 3, 0, 0, 0, 0)  # no IMU 2
        g.wait_for(lambda m: m.get_type() == "COMMAND_ACK")
        mav.command_long_send(1, 1, inject, 0, gyro, m2.FAILURE_TYPE_OFF, 2, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "COMMAND_ACK")
        mav.command_long_send(1, 1, inject, 0, gyro, stuck, 2, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "IMU 1 stale" in m.text)
        st = g.wait_for(lambda m: m.get_type() == "SYS_STATUS")
        health.append(st)
        mav.command_long_send(1, 1, inject, 0, gyro, ok, 2, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "IMU 1 healthy" in m.text)
        st = g.wait_for(lambda m: m.get_type() == "SYS_STATUS")
        health.append(st)

    with Ground(script) as gcs:
        s, _ = launch(tmp_path, SCEN / "hover.toml", "--gcs", gcs.url())
        time.sleep(0.5)
    assert gcs.acks == [
        (inject, m2.MAV_RESULT_DENIED),  # instance 3: there are two IMUs
        (inject, m2.MAV_RESULT_UNSUPPORTED),  # OFF: HIGHRES_IMU paces the loop
        (inject, m2.MAV_RESULT_ACCEPTED),
        (inject, m2.MAV_RESULT_ACCEPTED),
    ], gcs.acks
    assert _has_text(gcs.texts, "plant: failure injected, IMU 1 freeze", wire.COMPID_PLANT)
    sev = [v for c, v, t in gcs.texts if "IMU 1 stale: flying IMU 0" in t]
    assert sev == [m2.MAV_SEVERITY_WARNING], gcs.texts
    assert _has_text(gcs.texts, "companion: IMU 1 healthy again (standby)")
    bits = m2.MAV_SYS_STATUS_SENSOR_3D_GYRO2 | m2.MAV_SYS_STATUS_SENSOR_3D_ACCEL2
    stuck_st, ok_st = health
    assert stuck_st.onboard_control_sensors_present & bits == bits
    assert stuck_st.onboard_control_sensors_health & bits == 0
    assert ok_st.onboard_control_sensors_health & bits == bits
    (w,) = s["sensor_faults"]
    assert (w["source"], w["sensor"], w["instance"], w["kind"]) == ("gcs", "imu", 1, "freeze")
    assert 0.0 < w["reported_after_s"] < 0.07
    assert not s["crashed"]
