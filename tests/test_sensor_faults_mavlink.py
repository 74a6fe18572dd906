"""Sensor faults through the MAVLink pair (real sockets on 127.0.0.1, `hexftc launch` in
lockstep): a scenario GPS outage reported to a pymavlink ground station, MAV_CMD_INJECT_FAILURE
for the GPS from pymavlink, and duplicated / reordered GPS datagrams that change nothing."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from helpers import SCEN, launch
from helpers import load_npz as load
from test_mavlink_sitl import assert_safe_commands, assert_same_flight

from hexftc.link import transport, wire

pytestmark = [pytest.mark.pair, pytest.mark.slow]

m2 = wire.mavlink2


class Ground:
    """A pymavlink ground station on a free UDP port: collects STATUSTEXT and COMMAND_ACK,
    runs `script(self)` in a thread (the script may send through `self.conn.mav`)."""

    def __init__(self, script=None) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.port = transport.free_port_base(n=1)
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.port}", source_system=255, source_component=190
        )
        self.texts: list[tuple[int, int, str]] = []  # (component, severity, text)
        self.acks: list[tuple[int, int]] = []  # (command, result)
        self.stop = threading.Event()
        self.script = script
        self._th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._th.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self._th.join(10)
        self.conn.close()

    def url(self) -> str:
        return f"udp:127.0.0.1:{self.port}"

    def recv(self, timeout_s: float = 0.5):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None:
            return None
        if m.get_type() == "STATUSTEXT":
            self.texts.append((m.get_srcComponent(), m.severity, m.text))
        elif m.get_type() == "COMMAND_ACK":
            self.acks.append((m.command, m.result))
        return m

    def wait_for(self, pred, timeout_s: float = 120.0):
        t_end = time.time() + timeout_s
        while time.time() < t_end and not self.stop.is_set():
            m = self.recv()
            if m is not None and pred(m):
                return m
        return None

    def _run(self) -> None:
        if self.script is not None:
            self.script(self)
        while not self.stop.is_set():
            self.recv()


def _has_text(texts, needle: str, component: int = wire.COMPID_COMPANION) -> bool:
    return any(c == component and needle in t for c, _, t in texts)


def test_gps_off_in_hover_through_the_pair_reports_gps_lost_to_a_ground_station(
    tmp_path, shipped_flight
):
    """Lockstep; the [[sensor_faults]] window is applied by the plant's sensor suite."""

    with Ground() as gcs:
        s, _ = launch(tmp_path, SCEN / "gps_off.toml", "--gcs", gcs.url())
        time.sleep(0.5)
    assert not s["crashed"]
    assert _has_text(gcs.texts, "companion: GPS lost"), gcs.texts
    assert _has_text(gcs.texts, "companion: GPS regained"), gcs.texts
    sev = [v for c, v, t in gcs.texts if "GPS lost" in t]
    assert sev == [m2.MAV_SEVERITY_CRITICAL]
    (w,) = s["sensor_faults"]
    assert (w["t0_s"], w["t1_s"], w["sensor"], w["kind"]) == (10.0, 20.0, "gps", "off")
    assert w["max_altitude_deviation_m"] < 1.0 and w["reported_after_s"] < 0.62
    tr = load(tmp_path)
    assert_safe_commands(tr)
    # the same flight as `hexftc sim` (up to the float32 commands on the wire), same events
    tr_sim, s_sim = shipped_flight("gps_off.toml")
    assert np.max(np.abs(tr["pos_true_ned_m"] - tr_sim["pos_true_ned_m"])) < 1e-3
    assert [(e["t_s"], e["kind"]) for e in s["failsafes"]] == [
        (e["t_s"], e["kind"]) for e in s_sim["failsafes"]
    ]
    assert s["sensor_faults"][0]["max_altitude_deviation_m"] == pytest.approx(
        s_sim["sensor_faults"][0]["max_altitude_deviation_m"], abs=1e-3
    )


def test_inject_failure_gps_off_and_ok_from_pymavlink(tmp_path):
    def script(g: Ground) -> None:
        flying = g.wait_for(  # 3 s of simulation time into the hover (positions fused)
            lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.time_boot_ms >= 3000
        )
        if flying is None:
            return
        mav = g.conn.mav
        inject = m2.MAV_CMD_INJECT_FAILURE
        gps = m2.FAILURE_UNIT_SENSOR_GPS
        mav.command_long_send(1, 1, inject, 0, gps, m2.FAILURE_TYPE_GARBAGE, 0, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "COMMAND_ACK")
        mav.command_long_send(1, 1, inject, 0, gps, m2.FAILURE_TYPE_OFF, 0, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "GPS lost" in m.text)
        mav.command_long_send(1, 1, inject, 0, gps, m2.FAILURE_TYPE_OK, 0, 0, 0, 0, 0)
        g.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "GPS regained" in m.text)

    with Ground(script) as gcs:
        s, _ = launch(tmp_path, SCEN / "hover.toml", "--gcs", gcs.url())
        time.sleep(0.5)
    assert gcs.acks == [
        (m2.MAV_CMD_INJECT_FAILURE, m2.MAV_RESULT_UNSUPPORTED),  # garbage: not offered
        (m2.MAV_CMD_INJECT_FAILURE, m2.MAV_RESULT_ACCEPTED),
        (m2.MAV_CMD_INJECT_FAILURE, m2.MAV_RESULT_ACCEPTED),
    ], gcs.acks
    assert _has_text(gcs.texts, "plant: failure injected, gps off", wire.COMPID_PLANT)
    assert _has_text(gcs.texts, "companion: GPS lost") and _has_text(gcs.texts, "GPS regained")
    (w,) = s["sensor_faults"]
    assert w["source"] == "gcs" and w["sensor"] == "gps" and w["kind"] == "off"
    assert w["t1_s"] > w["t0_s"] and 0.5 <= w["reported_after_s"] <= 0.62
    assert [e["kind"] for e in s["failsafes"]] == ["gps_lost", "gps_regained"]
    assert not s["crashed"] and w["max_altitude_deviation_m"] < 1.0


def test_duplicated_and_reordered_gps_datagrams_do_not_change_the_lockstep_flight(tmp_path):
    """Every 4th GLOBAL_POSITION_INT is sent again 7, 20 or 130 steps later by the plant (a
    duplicated or late datagram from the right peer): the flight equals the clean run."""
    clean, dup = tmp_path / "clean", tmp_path / "dup"
    launch(clean, SCEN / "hover.toml", "--duration", "6")
    log = tmp_path / "dups.txt"
    os.environ["HEXFTC_TEST_DUP_LOG"] = str(log)
    try:
        launch(dup, SCEN / "hover.toml", "--duration", "6", "--factory", "gps_dup_factory")
    finally:
        del os.environ["HEXFTC_TEST_DUP_LOG"]
    sent = [tuple(map(int, line.split())) for line in log.read_text().split("\n") if line]
    assert len(sent) >= 12
    late = sorted(t - v for t, v in sent)
    assert late[0] < 130_000 < late[-1]  # repeats of the last fix and of much older ones
    assert_same_flight(load(clean), load(dup))
