"""The ground-station services as functional cores, without sockets: modes, the navigator, the
mission protocol, STATUSTEXT chunking, the battery, ArduPilot's SIM_ENGINE_* mapping, the
SYS_STATUS health bits (with a stand-in SensorSuite.health()) and the companion's parameters."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from hexftc.link import wire
from hexftc.model.vehicle import Vehicle
from hexftc.scenario.config import NavSettings
from sitl.autopilot import modes
from sitl.autopilot.mission import MissionProtocol
from sitl.autopilot.navigator import MissionItem, Navigator
from sitl.battery import Battery, cell_ocv_v

m2 = wire.mavlink2
GCS = wire.make_mav(255, 190)


def _parse(mav, msg):
    """Encode `msg` with `mav` and decode it, as it arrives (header included)."""
    (out,) = wire.DatagramParser().parse(wire.pack(mav, msg))
    return out


# -- modes ---------------------------------------------------------------------------------------
def test_modes_px4_encoding_and_arducopter_numbers():
    assert modes.MISSION.custom_mode == (4 << 16) | (4 << 24)  # PX4 AUTO.MISSION
    # MAVSDK (PX4 form): param2 main mode, param3 sub mode
    assert modes.from_set_mode(1, 4, 3) is modes.HOLD
    assert modes.from_set_mode(1 | 128, 6, 0) is modes.OFFBOARD  # armed: MAVSDK's Offboard
    # pymavlink set_mode_apm / MAVProxy `mode NAME` for a generic hexarotor (ArduCopter table)
    assert modes.from_set_mode(1, 5, 0) is modes.HOLD  # LOITER
    assert modes.from_set_mode(1, 3, 0) is modes.MISSION  # AUTO
    assert modes.from_set_mode(1, 6, 0) is modes.RETURN  # RTL (not armed-flagged)
    assert modes.from_set_mode(1, 9, 0) is modes.LAND
    assert modes.from_set_mode(0, 5, 0) is None  # no custom mode flag
    assert modes.from_set_mode(1, 99, 0) is None and modes.from_set_mode(1, math.nan, 0) is None
    assert modes.from_custom_mode(1, modes.LAND.custom_mode) is modes.LAND
    assert {m.standard_mode for m in modes.MODES} >= {
        m2.MAV_STANDARD_MODE_POSITION_HOLD, m2.MAV_STANDARD_MODE_MISSION,
        m2.MAV_STANDARD_MODE_LAND, m2.MAV_STANDARD_MODE_TAKEOFF,
        m2.MAV_STANDARD_MODE_SAFE_RECOVERY,
    }  # fmt: skip
    hb = modes.base_mode(modes.HOLD, armed=True)
    assert hb & m2.MAV_MODE_FLAG_SAFETY_ARMED and hb & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


# -- navigator: a point mass that follows the target with a first-order lag -------------------
def _fly(nav, t0, t1, state, dt=0.1, tau=0.5):
    t = t0
    while t < t1 - 1e-9:
        t += dt
        target = nav.tick(t, state["p"], state["v"], state["p"][2] >= 0.0)
        if target is not None:
            state["goal"] = target
        if nav.engaged and state.get("goal") is not None:
            g = state["goal"]
            p = [x + (gx - x) * dt / tau for x, gx in zip(state["p"], g, strict=True)]
            p[2] = min(p[2], 0.0)  # the ground
            state["v"] = [(a - b) / dt for a, b in zip(p, state["p"], strict=True)]
            state["p"] = p
        else:
            state["v"] = [0.0, 0.0, 0.0]
    return t


def test_navigator_takeoff_hold_land_disarm():
    nav = Navigator((0.0, 0.0, 0.0), on_ground=True, armed=False)
    st = {"p": [0.0, 0.0, 0.0], "v": [0.0, 0.0, 0.0]}
    assert not nav.engaged and nav.landed_state == m2.MAV_LANDED_STATE_ON_GROUND
    assert nav.takeoff(5.0) == (False, "disarmed")
    assert nav.arm()[0] and not nav.engaged  # armed on the ground: motors idle
    assert nav.takeoff(5.0)[0] and nav.engaged
    t = _fly(nav, 0.0, 15.0, st)
    assert nav.mode is modes.HOLD and abs(st["p"][2] + 5.0) < 0.3
    assert nav.disarm() == (False, "in air (param2 = 21196 forces it)")
    assert nav.set_mode(modes.LAND)[0]
    t = _fly(nav, t, 40.0, st)
    kinds = [e["kind"] for e in nav.events]
    assert kinds.index("landed") < kinds.index("disarmed") and not nav.armed
    assert st["p"][2] == 0.0 and nav.landed_state == m2.MAV_LANDED_STATE_ON_GROUND


def _item(seq, cmd, n=0.0, e=0.0, alt=0.0, p1=0.0, frame=m2.MAV_FRAME_LOCAL_NED):
    return MissionItem(seq, frame, cmd, 1 if seq == 0 else 0, 1, p1, 0.0, 0.0, math.nan,
                       round(n * 1e4), round(e * 1e4), -alt)  # fmt: skip


def test_navigator_flies_a_mission_and_reports_each_item():
    nav = Navigator((0.0, 0.0, 0.0), on_ground=True, armed=False)
    nav.set_mission([
        _item(0, m2.MAV_CMD_NAV_TAKEOFF, alt=4.0),
        _item(1, m2.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 4.0, p1=1.0),
        _item(2, m2.MAV_CMD_NAV_LOITER_TIME, 6.0, 6.0, 4.0, p1=2.0),
        _item(3, m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=m2.MAV_FRAME_MISSION),
    ])  # fmt: skip
    assert nav.set_mode(modes.MISSION)[0] and nav.arm()[0] and nav.engaged
    st = {"p": [0.0, 0.0, 0.0], "v": [0.0, 0.0, 0.0]}
    _fly(nav, 0.0, 90.0, st)
    reached = [e["seq"] for e in nav.events if e["kind"] == "item_reached"]
    assert reached == [0, 1, 2, 3], nav.events
    assert nav.mission_state == m2.MISSION_STATE_COMPLETE and not nav.armed
    assert math.hypot(st["p"][0], st["p"][1]) < 0.5 and st["p"][2] == 0.0  # home


class _BiasedAltitude:
    """Navigator and controller both seeing the position `bias_m` higher than it is (GPS
    altitude wander): the vehicle flies `bias_m` below each target."""

    def __init__(self, nav, bias_m):
        self.nav, self.bias_m = nav, bias_m

    @property
    def engaged(self):
        return self.nav.engaged

    def tick(self, t, p, v, on_ground):
        target = self.nav.tick(t, (p[0], p[1], p[2] - self.bias_m), v, on_ground)
        return None if target is None else (target[0], target[1], target[2] + self.bias_m)


def test_touchdown_on_a_ground_level_waypoint_completes_the_mission():
    """MAVSDK sends a LAND item as a waypoint at altitude 0 followed by NAV_LAND; with the GPS
    altitude reading 2 m high the vehicle touches down before it "reaches" that waypoint: the
    touchdown counts, the LAND item after it too, and the mission completes and disarms."""
    nav = Navigator((0.0, 0.0, 0.0), on_ground=True, armed=False)
    nav.set_mission([
        _item(0, m2.MAV_CMD_NAV_TAKEOFF, alt=4.0),
        _item(1, m2.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 4.0),
        _item(2, m2.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0),
        _item(3, m2.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0),
    ])  # fmt: skip
    assert nav.set_mode(modes.MISSION)[0] and nav.arm()[0]
    st = {"p": [0.0, 0.0, 0.0], "v": [0.0, 0.0, 0.0]}
    _fly(_BiasedAltitude(nav, 2.0), 0.0, 90.0, st)
    reached = [e["seq"] for e in nav.events if e["kind"] == "item_reached"]
    assert reached == [0, 1, 2, 3], nav.events  # each once
    started = [e["seq"] for e in nav.events if e["kind"] == "mission_item"]
    assert started == reached  # MISSION_CURRENT passes through every item
    assert nav.mission_state == m2.MISSION_STATE_COMPLETE and not nav.armed


def test_navigator_offboard_targets_only_in_offboard():
    nav = Navigator((0.0, 0.0, -10.0), on_ground=False, armed=True)
    assert nav.engaged and nav.mode is modes.OFFBOARD
    assert nav.offboard_target((1.0, 2.0, -10.0))
    assert nav.tick(0.003, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), False) is None  # sends nothing
    assert nav.set_mode(modes.HOLD)[0]
    assert not nav.offboard_target((5.0, 0.0, -10.0))


# -- mission protocol -----------------------------------------------------------------------------
def _proto():
    nav = Navigator((0.0, 0.0, 0.0), on_ground=True, armed=False)
    return MissionProtocol(wire.make_mav(1, 1), nav), nav


def _send(proto, msg, now=0.0):
    return proto.handle(_parse(GCS, msg), now)


def _wp(seq, lat=47.3977, lon=8.5456, mt=0, cmd=m2.MAV_CMD_NAV_WAYPOINT, frame=6):
    return GCS.mission_item_int_encode(1, 1, seq, frame, cmd, 0, 1, 0, 0, 0, 0,
                                       round(lat * 1e7), round(lon * 1e7), 5.0, mt)  # fmt: skip


def test_mission_upload_download_clear_and_timeouts():
    proto, nav = _proto()
    (r,) = _send(proto, GCS.mission_count_encode(1, 1, 3, 0))
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0 and r.target_system == 255
    (r,) = _send(proto, _wp(0))
    assert r.seq == 1
    (r,) = _send(proto, _wp(0))  # a duplicate: ask for the expected one again
    assert r.seq == 1
    assert proto.poll(1.0) == []  # within the timeout
    (r,) = proto.poll(2.0)  # re-request after TIMEOUT_S
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 1
    _send(proto, _wp(1), 2.1)
    (r,) = _send(proto, _wp(2), 2.2)
    assert r.get_type() == "MISSION_ACK" and r.type == m2.MAV_MISSION_ACCEPTED
    assert len(nav.mission) == 3
    (r,) = _send(proto, GCS.mission_request_list_encode(1, 1, 0))
    assert r.get_type() == "MISSION_COUNT" and r.count == 3
    (r,) = _send(proto, GCS.mission_request_int_encode(1, 1, 2, 0))
    assert r.get_type() == "MISSION_ITEM_INT" and r.seq == 2 and r.x == round(47.3977e7)
    (r,) = _send(proto, GCS.mission_request_encode(1, 1, 1, 0))  # float, older clients
    assert r.get_type() == "MISSION_ITEM" and abs(r.x - 47.3977) < 1e-6
    (r,) = _send(proto, GCS.mission_request_int_encode(1, 1, 7, 0))
    assert r.type == m2.MAV_MISSION_INVALID_SEQUENCE
    for mt in (m2.MAV_MISSION_TYPE_FENCE, m2.MAV_MISSION_TYPE_RALLY):  # answered, empty
        (r,) = _send(proto, GCS.mission_request_list_encode(1, 1, mt))
        assert r.count == 0 and r.mission_type == mt
    (r,) = _send(proto, GCS.mission_clear_all_encode(1, 1, 0))
    assert r.type == m2.MAV_MISSION_ACCEPTED and nav.mission == []
    # a stalled upload is cancelled after the retries
    _send(proto, GCS.mission_count_encode(1, 1, 2, 0), 10.0)
    acks = [m for k in range(1, 12) for m in proto.poll(10.0 + 1.6 * k)]
    assert acks[-1].get_type() == "MISSION_ACK"
    assert acks[-1].type == m2.MAV_MISSION_OPERATION_CANCELLED and proto.upload is None


@pytest.mark.parametrize(
    ("item", "error"),
    [
        (_wp(0, cmd=m2.MAV_CMD_NAV_VTOL_TAKEOFF), m2.MAV_MISSION_UNSUPPORTED),
        (_wp(0, frame=m2.MAV_FRAME_BODY_FRD), m2.MAV_MISSION_UNSUPPORTED_FRAME),
        (_wp(0, lat=95.0), m2.MAV_MISSION_INVALID_PARAM5_X),
        (_wp(0, lon=190.0), m2.MAV_MISSION_INVALID_PARAM6_Y),
    ],
)
def test_mission_upload_errors(item, error):
    proto, nav = _proto()
    _send(proto, GCS.mission_count_encode(1, 1, 1, 0))
    (r,) = _send(proto, item)
    assert r.get_type() == "MISSION_ACK" and r.type == error and nav.mission == []


def test_mission_fence_upload_refused_and_busy_denied():
    proto, _ = _proto()
    (r,) = _send(proto, GCS.mission_count_encode(1, 1, 2, m2.MAV_MISSION_TYPE_FENCE))
    assert r.type == m2.MAV_MISSION_UNSUPPORTED
    (r,) = _send(proto, GCS.mission_count_encode(1, 1, 0, m2.MAV_MISSION_TYPE_RALLY))
    assert r.type == m2.MAV_MISSION_ACCEPTED
    _send(proto, GCS.mission_count_encode(1, 1, 2, 0))
    other = wire.make_mav(254, 190)
    (r,) = proto.handle(_parse(other, other.mission_count_encode(1, 1, 1, 0)), 0.0)
    assert r.type == m2.MAV_MISSION_DENIED and r.target_system == 254


# -- STATUSTEXT ----------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [0, 1, 50, 51, 100, 149, 2000])
def test_statustext_chunks_reassemble(n):
    text = "".join(chr(65 + k % 26) for k in range(n))
    pk = wire.statustext_packets(wire.make_mav(1, 1), 4, text)
    msgs = [m for b in pk for m in wire.DatagramParser().parse(b)]
    if n <= 50:
        assert len(msgs) == 1 and msgs[0].id == 0 and msgs[0].text == text
        return
    assert len({m.id for m in msgs}) == 1 and msgs[0].id != 0
    assert [m.chunk_seq for m in msgs] == list(range(len(msgs)))
    assert len(msgs[-1].text) < 50  # the end of the text is a short (maybe empty) chunk
    joined = "".join(m.text for m in msgs)
    assert joined == text if n < 1000 else joined.endswith("...") and len(joined) == 999


# -- battery ----------------------------------------------------------------------------------
def test_battery_drains_with_rotor_power():
    b = Battery()
    v0 = b.voltage_v
    assert abs(v0 - 4 * 4.20) < 1e-9 and cell_ocv_v(0.5) == pytest.approx(3.80)
    for _ in range(600):  # 60 s at hover of the Firefly (535 rad/s, k_M 1.37e-7)
        b.step([535.0] * 6, 1.368e-7, 0.1)
    p = b.power_w([535.0] * 6, 1.368e-7)
    assert 150 < p < 220  # ~126 W mechanical / 0.7 + avionics
    assert b.current_a == pytest.approx(p / b.voltage_v, rel=1e-9)
    assert b.consumed_mah == pytest.approx(b.current_a * 60 / 3.6, rel=0.02)
    assert 0.9 < b.soc < 0.99 and b.voltage_v < v0 and 60 < b.time_remaining_s() / 60 * 4 < 200


# -- plant parameters and health bits (a stand-in node) ---------------------------------------
class _Plant:
    def __init__(self, vehicle=None):
        self.vehicle = vehicle or Vehicle()
        self.effectiveness = [1.0] * self.vehicle.n_rotors
        self.crashed = False

    def set_effectiveness(self, rotor, v):
        self.effectiveness[rotor - 1] = v


def _node(health=None, vehicle=None):
    sent, events = [], []
    nav = Navigator((0.0, 0.0, 0.0), on_ground=True, armed=False)
    plant = _Plant(vehicle)
    node = SimpleNamespace(
        plant=plant, n_rotors=plant.vehicle.n_rotors, navigator=nav, mav=wire.make_mav(1, 1),
        sent=sent, events=events,
        sensors=SimpleNamespace(health=health) if health else SimpleNamespace(),
        battery=Battery(), companion_seen=True, gps_recent=lambda: True,
    )  # fmt: skip
    node.pack = lambda msg, mav=None: wire.pack(node.mav, msg)
    node.send_gcs = lambda pk: sent.extend(pk)
    node.drop = lambda why: events.append(("drop", why))
    node.statustext = lambda text, sev=6: events.append(("text", text))
    node.log_command = lambda what, msg: events.append(("cmd", what))

    def set_rotor(rotor, value, via, source="gcs"):
        node.plant.set_effectiveness(rotor, value)
        events.append(("rotor", rotor, value, via))

    node.set_rotor = set_rotor
    return node


def test_sim_engine_fail_mask_is_ardupilot_servo_numbering():
    from sitl.autopilot.params import PlantParams

    node = _node()
    params = PlantParams(node)
    AP_TO_PAPER = dict(enumerate(params.engine_order, start=1))
    assert params.engine_order == (2, 5, 6, 3, 1, 4)  # Hexa X motor k where our rotor sits
    mul = GCS.param_set_encode(1, 1, b"SIM_ENGINE_MUL", 0.25, m2.MAV_PARAM_TYPE_REAL32)
    params.handle(_parse(GCS, mul))
    assert node.plant.effectiveness == [1.0] * 6  # no motor in the mask yet
    fail = GCS.param_set_encode(1, 1, b"SIM_ENGINE_FAIL", 1 + 4, m2.MAV_PARAM_TYPE_REAL32)
    params.handle(_parse(GCS, fail))  # servo 1 (MOT_1, +90 deg) and servo 3 (MOT_3, -30 deg)
    lam = node.plant.effectiveness
    assert lam[AP_TO_PAPER[1] - 1] == lam[AP_TO_PAPER[3] - 1] == 0.25
    assert (AP_TO_PAPER[1], AP_TO_PAPER[3]) == (2, 6) and sorted(lam) == [0.25, 0.25, 1, 1, 1, 1]
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_ENGINE_FAIL", 4, 9)))
    assert node.plant.effectiveness[1] == 1.0 and node.plant.effectiveness[5] == 0.25
    bad = GCS.param_set_encode(1, 1, b"SIM_ENGINE_FAIL", 2.5, 9)  # not an integer mask
    params.handle(_parse(GCS, bad))
    assert ("drop", "bad_param_value") in node.events
    last = wire.DatagramParser().parse(node.sent[-1])[0]
    assert last.param_id == "SIM_ENGINE_FAIL" and last.param_value == 4.0  # value in force


def test_sim_engine_and_sim_mot_parameters_follow_the_rotor_count():
    """octo_x: SIM_MOT1..8_EFF (no SIM_MOT9), SIM_ENGINE_FAIL up to 0xff in ArduPilot's Octa X
    order (motor 1 at 22.5 deg, 2 at -157.5, 3 at 67.5, ...: our rotors 1, 5, 2, 4, 8, 6, 7, 3),
    bit 8 refused."""
    from sitl.autopilot.params import PlantParams

    node = _node(vehicle=Vehicle(airframe="octo_x"))
    params = PlantParams(node)
    assert [n for n in params.names if n.startswith("SIM_MOT")] == [
        f"SIM_MOT{i}_EFF" for i in range(1, 9)
    ]
    assert params.engine_order == (1, 5, 2, 4, 8, 6, 7, 3)
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_MOT8_EFF", 0.5, 9)))
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_ENGINE_MUL", 0.0, 9)))
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_ENGINE_FAIL", 2 + 64, 9)))
    lam = node.plant.effectiveness
    assert [i + 1 for i, x in enumerate(lam) if x == 0.0] == [5, 7] and lam[7] == 0.5
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_ENGINE_FAIL", 256, 9)))
    assert ("drop", "bad_param_value") in node.events  # no ninth motor
    params.handle(_parse(GCS, GCS.param_set_encode(1, 1, b"SIM_MOT9_EFF", 0.0, 9)))
    assert ("drop", "unknown_param") in node.events


def test_sys_status_bits_follow_sensor_health():
    from sitl.autopilot.telemetry import Telemetry

    health = {"gyro": True, "accel": True, "mag": True, "baro": True, "gps": True}
    node = _node(lambda: dict(health))
    node.scenario = SimpleNamespace(name="x")
    node.provenance = None
    tel = Telemetry(node)
    present, enabled, ok = tel.sensor_bits()
    assert present == enabled and ok == present
    assert present & m2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    assert tel.prearm_ok() == (True, "")
    health["gps"] = False
    present, _, ok = tel.sensor_bits()
    assert not ok & m2.MAV_SYS_STATUS_SENSOR_GPS and not ok & m2.MAV_SYS_STATUS_PREARM_CHECK
    assert tel.prearm_ok() == (False, "unhealthy: SENSOR_GPS")
    node.sensors = SimpleNamespace()  # no health() yet (before the sensor work): all healthy
    assert tel.sensor_bits()[2] & m2.MAV_SYS_STATUS_PREARM_CHECK


# -- companion parameters ----------------------------------------------------------------------
def test_companion_params_ranges_and_in_flight_rules():
    from hexftc.companion.params import NAMES, CompanionParams
    from hexftc.control.controller import Controller

    sent, texts = [], []
    node = SimpleNamespace(
        ctrl=Controller(), held=False, last_t_us=0, events=[], mav=wire.make_mav(1, 191)
    )
    node.send = lambda pk: sent.extend(pk)
    node.statustext = lambda text, sev=6: texts.append(text)
    params = CompanionParams(node)

    def set_(name, v):
        params.handle(_parse(GCS, GCS.param_set_encode(1, 191, name.encode(), v, 9)))
        return wire.DatagramParser().parse(sent[-1])[0].param_value

    params.handle(_parse(GCS, GCS.param_request_list_encode(1, 191)))
    assert [wire.DatagramParser().parse(b)[0].param_id for b in sent] == list(NAMES)
    x_d = node.ctrl.position.x_d
    assert set_("FTC_POS_KX_XY", 0.8) == pytest.approx(0.8)  # in flight: applied at once
    assert node.ctrl.cfg.position.K_x[:2] == (0.8, 0.8) and node.ctrl.position.x_d == x_d
    assert set_("FTC_POS_KX_XY", -1.0) == pytest.approx(0.8)  # the schema's range refuses
    assert "refused" in texts[-1] and "K_x" in texts[-1]
    assert set_("FTC_NSS", 0.0) == 1.0 and "ground only" in texts[-1]  # not in flight
    node.held = True
    assert set_("FTC_NSS", 0.0) == 0.0 and node.ctrl.cfg.nss is False  # rebuilt on the ground
    assert set_("FTC_ALLOC", 3.0) == 3.0 and node.ctrl.cfg.allocator == "pinv"
    assert set_("FTC_ALLOC", 7.0) == 3.0  # no such allocator
    assert [e["name"] for e in node.events] == ["FTC_POS_KX_XY", "FTC_NSS", "FTC_ALLOC"]


def test_controller_hold_keeps_navigation_and_does_not_learn():
    from hexftc.control.controller import Controller
    from hexftc.model.sensing import AttitudeSample, ImuSample

    c = Controller()
    lam0 = c.lam_hat.copy()
    for k in range(400):  # 1.2 s on the ground, motors held: the command would be ignored
        imu = ImuSample(k * 3000, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0))
        att = AttitudeSample(k * 3000, 0.0, 0.0, 0.0)
        assert c.hold(imu, att) == [0.0] * 6
        c.learn()
    assert (c.lam_hat == lam0).all() and c.x_c is None and not c.position_started
    u = c.command(ImuSample(400 * 3000, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0)),
                  AttitudeSample(400 * 3000, 0.0, 0.0, 0.0))  # fmt: skip
    assert len(u) == 6 and all(0.0 <= x <= 1.0 for x in u)


# -- navigator settings: one schema, one land speed --------------------------------------------
def _param_set(params, name: str, value: float) -> None:
    msg = GCS.param_set_encode(1, 1, name.encode(), value, m2.MAV_PARAM_TYPE_REAL32)
    params.handle(_parse(GCS, msg))


def test_plant_navigator_params_take_their_ranges_from_the_schema():
    from hexftc.model.config import bounds, json_schema
    from sitl.autopilot.params import NAV_PARAMS, PlantParams

    node = _node()
    params = PlantParams(node)
    rows = {row[0]: row for row in params.table}
    props = json_schema(NavSettings)["properties"]
    for name, attr in NAV_PARAMS:
        lo, hi = rows[name][3:]
        assert (lo, hi) == (props[attr]["minimum"], props[attr]["maximum"]), name
        assert (lo, hi) == bounds(NavSettings, attr)
        assert rows[name][1]() == getattr(NavSettings(), attr)  # served: the value in force
    # the ranges the plant served when params.py typed them itself
    assert {name: rows[name][3:] for name, _ in NAV_PARAMS} == {
        "MIS_TAKEOFF_ALT": (0.5, 100.0), "MPC_XY_CRUISE": (0.1, 10.0),
        "MPC_TKO_SPEED": (0.1, 5.0), "MPC_LAND_SPEED": (0.1, 3.0), "NAV_ACC_RAD": (0.1, 50.0),
        "RTL_RETURN_ALT": (1.0, 500.0), "COM_DISARM_LAND": (0.0, 60.0),
    }  # fmt: skip
    _param_set(params, "MPC_LAND_SPEED", 1.2)  # inside: the navigator's settings change
    assert node.navigator.settings.land_speed_m_s == 1.2
    assert node.navigator.settings == NavSettings(land_speed_m_s=1.2)
    _param_set(params, "MPC_LAND_SPEED", 3.5)  # outside: refused, the value in force answered
    assert node.navigator.settings.land_speed_m_s == 1.2
    assert ("text", "plant: MPC_LAND_SPEED = 3.5 refused: must be in 0.1..3") in node.events
    last = wire.DatagramParser().parse(node.sent[-1])[0]
    assert last.param_id == "MPC_LAND_SPEED" and abs(last.param_value - 1.2) < 1e-6


def test_one_land_speed_for_the_navigator_and_the_fallback():
    import dataclasses

    from hexftc.control.config import SensorLossConfig
    from hexftc.model.config import LAND_SPEED_M_S
    from hexftc.model.sensing import AttitudeSample, ImuSample
    from hexftc.model.vehicle import G_M_S2, Vehicle
    from hexftc.scenario import ScenarioError, parse_scenario
    from hexftc.scenario.config import FailsafeConfig
    from sitl.autopilot.failsafe import Failsafe
    from sitl.autopilot.params import PlantParams
    from sitl.fallback import FallbackController

    assert NavSettings().land_speed_m_s == LAND_SPEED_M_S == 0.7  # PX4's MPC_LAND_SPEED default
    assert SensorLossConfig().land_speed_m_s == LAND_SPEED_M_S  # the companion's: same default
    assert "land_speed_m_s" not in {f.name for f in dataclasses.fields(FailsafeConfig)}
    assert FallbackController(Vehicle()).land_speed_m_s == NavSettings().land_speed_m_s
    # a file that sets it where it was ([failsafe]) sets the one setting
    sc = parse_scenario({"duration_s": 1.0, "failsafe": {"land_speed_m_s": 0.9}}, name="x")
    assert sc.navigator.land_speed_m_s == 0.9 and sc.failsafe == FailsafeConfig()
    both = {"failsafe": {"land_speed_m_s": 0.9}, "navigator": {"land_speed_m_s": 0.8}}
    with pytest.raises(ScenarioError, match=r"^failsafe.land_speed_m_s = 0.9: is navigator"):
        parse_scenario({"duration_s": 1.0, **both}, name="x")
    # the navigator's landing descends at it ...
    nav = Navigator((0.0, 0.0, -10.0), on_ground=False, armed=True, settings=sc.navigator)
    assert nav.land()[0]
    for k in (1, 2):
        nav.tick(0.1 * k, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), False)
    assert nav.carrot[2] == pytest.approx(-10.0 + 2 * 0.1 * 0.9)
    # ... and the fallback takes over at the value in force (PARAM_SET MPC_LAND_SPEED) and holds
    # that descent rate: on it, no vertical error, the hover command
    node = _node()
    node.t_us, node.telemetry = 0, SimpleNamespace(next_hb_wall=1.0)
    _param_set(PlantParams(node), "MPC_LAND_SPEED", 1.5)
    veh = Vehicle()
    failsafe = Failsafe(node, None, veh)
    failsafe._declare_loss(0.0, 0.4)
    fb = failsafe.fallback
    assert fb.engaged and fb.land_speed_m_s == 1.5
    fb.v_ned = [0.0, 0.0, 1.5]
    u = fb.command(ImuSample(0, (0.0, 0.0, -G_M_S2), (0.0,) * 3), AttitudeSample(0, 0, 0, 0), 0.003)
    assert u == pytest.approx([veh.u_bar_hover] * 6, abs=1e-12)
    fb.v_ned = [0.0, 0.0, 0.7]  # slower than the setting: more descent asked (less thrust)
    u = fb.command(ImuSample(0, (0.0, 0.0, -G_M_S2), (0.0,) * 3), AttitudeSample(0, 0, 0, 0), 0.003)
    assert max(u) < veh.u_bar_hover


def test_modes_compare_by_identity():
    """The six modes are the only Mode instances: == is identity (no dataclass __eq__ on the
    navigator's every period), and each is its own dict key."""
    all_modes = (modes.HOLD, modes.TAKEOFF, modes.MISSION, modes.RETURN, modes.LAND)
    all_modes += (modes.OFFBOARD,)
    assert modes.Mode.__eq__ is object.__eq__
    assert len({m: m.name for m in all_modes}) == 6
    assert [m == modes.MISSION for m in all_modes] == [m is modes.MISSION for m in all_modes]
