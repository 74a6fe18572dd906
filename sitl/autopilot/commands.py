"""COMMAND_LONG / COMMAND_INT the plant answers (component 1, or 0): one handler per MAV_CMD,
each returning a MAV_RESULT (and the messages to send after the COMMAND_ACK, as
REQUEST_MESSAGE does). Unknown commands: MAV_RESULT_UNSUPPORTED. Non-finite parameters where
a number is needed: MAV_RESULT_DENIED. Every accepted command is logged (`node.log_command`:
stderr, the run's events; the tlog has the message itself).

`inject_failure` (MAV_CMD_INJECT_FAILURE, PX4's convention) is a function of its own so that
other failure units (the sensor work's GPS) add a branch there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexftc.link import wire
from hexftc.model.config import bounds
from hexftc.scenario.config import NavSettings
from sitl.autopilot import modes

m2 = wire.mavlink2
FORCE_MAGIC = 21196  # param2 of COMPONENT_ARM_DISARM: force (PX4 / ArduPilot)


@dataclass
class Cmd:
    """A command's parameters, COMMAND_LONG and COMMAND_INT alike (lat / lon in deg, NaN when
    not given; alt in m, with the frame of COMMAND_INT, None for COMMAND_LONG)."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    lat: float
    lon: float
    alt: float
    frame: int | None
    raw5: float
    raw6: float


def parse(msg) -> Cmd:
    if msg.get_type() == "COMMAND_INT":
        x, y = msg.x, msg.y
        lat = x / 1e7 if x != 0 or y != 0 else math.nan
        lon = y / 1e7 if x != 0 or y != 0 else math.nan
        return Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, lat, lon,
                   msg.z, int(msg.frame), float(x), float(y))  # fmt: skip
    p5, p6 = msg.param5, msg.param6
    ok = math.isfinite(p5) and math.isfinite(p6) and (p5 != 0 or p6 != 0)
    lat, lon = (p5, p6) if ok else (math.nan, math.nan)
    return Cmd(msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
               lat, lon, msg.param7, None, p5, p6)  # fmt: skip


# MAV_CMD_INJECT_FAILURE on a sensor unit -> `SensorSuite` faults. GPS and barometer: one each
# (instance ignored). Gyro and accelerometer: the IMU (one chip: a fault takes both) by
# instance, PX4's convention: 0 = all, 1 = IMU 0, 2 = IMU 1.
SENSOR_UNITS = {
    m2.FAILURE_UNIT_SENSOR_GPS: "gps",
    m2.FAILURE_UNIT_SENSOR_BARO: "baro",
    m2.FAILURE_UNIT_SENSOR_GYRO: "imu",
    m2.FAILURE_UNIT_SENSOR_ACCEL: "imu",
}
SENSOR_TYPES = {
    m2.FAILURE_TYPE_OK: "ok",
    m2.FAILURE_TYPE_OFF: "off",
    m2.FAILURE_TYPE_STUCK: "freeze",
}


def inject_failure(node, c: Cmd) -> int | tuple[int, int]:
    """MAV_CMD_INJECT_FAILURE: param1 unit, param2 type, param3 instance (0 = all).
    FAILURE_UNIT_SYSTEM_MOTOR with FAILURE_TYPE_OK (effectiveness 1) / OFF (0); units GPS and
    barometer with OK (clears) / OFF / STUCK (sensor faults of `SensorSuite`); units gyro and
    accelerometer (the IMU, instance 1 or 2, 0 = both) with OK / STUCK (freeze). A motor number
    outside 0..N (the vehicle's rotors) is refused (`motor_refused`)."""
    if not all(math.isfinite(x) for x in (c.p1, c.p2, c.p3)):
        node.drop("bad_command_param")
        return m2.MAV_RESULT_DENIED
    unit, ftype, inst = int(c.p1), int(c.p2), int(c.p3)
    sensor = SENSOR_UNITS.get(unit)
    if sensor == "imu":
        return _inject_imu_failure(node, SENSOR_TYPES.get(ftype), inst)
    if sensor is not None:
        return _inject_sensor_failure(node, sensor, SENSOR_TYPES.get(ftype))
    motor_types = (m2.FAILURE_TYPE_OK, m2.FAILURE_TYPE_OFF)
    if unit != m2.FAILURE_UNIT_SYSTEM_MOTOR or ftype not in motor_types:
        return m2.MAV_RESULT_UNSUPPORTED
    n = node.n_rotors
    if not 0 <= inst <= n:
        return motor_refused(node, inst, n)
    value = 1.0 if ftype == m2.FAILURE_TYPE_OK else 0.0
    rotors = range(1, n + 1) if inst == 0 else (inst,)  # 0: all motors (PX4)
    for r in rotors:
        node.set_rotor(r, value, f"INJECT_FAILURE motor {inst} {'OK' if value else 'OFF'}")
    node.statustext(f"plant: failure injected, motor {inst} {'OK' if value else 'OFF'}")
    return m2.MAV_RESULT_ACCEPTED


MOTOR_PARAM = 3  # COMMAND_ACK.result_param2 of a refused motor number: param3 is wrong


def motor_refused(node, motor: int, n: int) -> tuple[int, int]:
    """A motor this vehicle does not have (INJECT_FAILURE motor 9 on an octorotor): COMMAND_ACK
    MAV_RESULT_DENIED naming param3 (result_param2 = 3, as MAVLink's COMMAND_ACK says: the
    parameter that caused the denial) and a STATUSTEXT saying why; nothing changes."""
    kind = node.vehicle_kind
    node.statustext(
        f"plant: INJECT_FAILURE motor {motor} refused: {kind}, motors 1..{n}",
        m2.MAV_SEVERITY_WARNING,
    )
    node.drop("inject_failure_no_such_motor")
    return m2.MAV_RESULT_DENIED, MOTOR_PARAM


def _inject_sensor_failure(node, sensor: str, kind: str | None) -> int:
    sensors = node.sensors
    if kind is None or not hasattr(sensors, "set_fault"):
        return m2.MAV_RESULT_UNSUPPORTED
    if kind == "ok":
        sensors.clear_fault(sensor, source="gcs")
    else:
        sensors.set_fault(sensor, kind, source="gcs")
    node.statustext(f"plant: failure injected, {sensor} {kind}")
    return m2.MAV_RESULT_ACCEPTED


def _inject_imu_failure(node, kind: str | None, inst: int) -> int:
    """An IMU: instance 1 / 2 (PX4 numbering from 1) or 0 (every IMU); OK clears, STUCK
    freezes; OFF is refused (HIGHRES_IMU paces the loop)."""
    sensors = node.sensors
    count = getattr(sensors, "imu_count", 1)
    if kind not in ("ok", "freeze") or not hasattr(sensors, "set_fault"):
        return m2.MAV_RESULT_UNSUPPORTED
    if not 0 <= inst <= count:
        return m2.MAV_RESULT_DENIED
    for i in range(count) if inst == 0 else (inst - 1,):
        if kind == "ok":
            sensors.clear_fault("imu", source="gcs", instance=i)
        else:
            sensors.set_fault("imu", kind, source="gcs", instance=i)
    which = "all IMUs" if inst == 0 else f"IMU {inst - 1}"
    node.statustext(f"plant: failure injected, {which} {kind}")
    return m2.MAV_RESULT_ACCEPTED


class Commands:
    """COMMAND_LONG / COMMAND_INT handling of a `PlantNode`."""

    def __init__(self, node) -> None:
        self.node = node
        self.handlers = {
            m2.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            m2.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            m2.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            m2.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            m2.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            m2.MAV_CMD_NAV_LAND: self._land,
            m2.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._rtl,
            m2.MAV_CMD_DO_REPOSITION: self._reposition,
            m2.MAV_CMD_DO_SET_MODE: self._set_mode,
            m2.MAV_CMD_DO_SET_STANDARD_MODE: self._set_standard_mode,
            m2.MAV_CMD_DO_SET_HOME: self._set_home,
            m2.MAV_CMD_MISSION_START: self._mission_start,
            m2.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_current,
            m2.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            m2.MAV_CMD_INJECT_FAILURE: lambda c: (inject_failure(self.node, c), []),
        }

    def handle(self, msg) -> None:
        node = self.node
        c = parse(msg)
        fn = self.handlers.get(c.command)
        result, after = (m2.MAV_RESULT_UNSUPPORTED, []) if fn is None else fn(c)
        param2 = 0  # COMMAND_ACK.result_param2: which parameter a denial is about, if any
        if isinstance(result, tuple):
            result, param2 = result
        h = msg.get_header()
        ack = node.mav.command_ack_encode(c.command, result, 0, param2, h.srcSystem, h.srcComponent)
        node.send_gcs([node.pack(ack)] + [node.pack(m) for m in after])
        if result == m2.MAV_RESULT_ACCEPTED and c.command not in _QUIET:
            node.log_command(_name(c.command), msg)

    # -- messages ------------------------------------------------------------------------------
    def _request_message(self, c: Cmd):
        if not math.isfinite(c.p1):
            return m2.MAV_RESULT_DENIED, []
        out = self.node.telemetry.message(int(c.p1), c.p2)
        if out is None:
            return m2.MAV_RESULT_UNSUPPORTED, []
        return m2.MAV_RESULT_ACCEPTED, out

    def _capabilities(self, c: Cmd):
        if c.p1 != 1:
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, self.node.telemetry.message(148)

    def _set_interval(self, c: Cmd):
        if not math.isfinite(c.p1):
            return m2.MAV_RESULT_DENIED, []
        return self.node.telemetry.set_interval(int(c.p1), c.p2), []

    def _get_interval(self, c: Cmd):
        if not math.isfinite(c.p1):
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, [self.node.telemetry.message_interval(int(c.p1))]

    # -- arming, modes, navigation -------------------------------------------------------------
    def _arm_disarm(self, c: Cmd):
        node, nav = self.node, self.node.navigator
        force = math.isfinite(c.p2) and int(c.p2) == FORCE_MAGIC
        if c.p1 == 1.0:
            if node.plant.crashed:
                node.statustext("plant: arming denied: crashed", m2.MAV_SEVERITY_CRITICAL)
                return m2.MAV_RESULT_DENIED, []
            ok, why = node.telemetry.prearm_ok()
            if not ok and not force:
                node.statustext(f"plant: arming denied: {why}", m2.MAV_SEVERITY_CRITICAL)
                return m2.MAV_RESULT_DENIED, []
            ok, why = nav.arm(force)
        elif c.p1 == 0.0:
            ok, why = nav.disarm(force)
        else:
            return m2.MAV_RESULT_DENIED, []
        if not ok:
            node.statustext(f"plant: {'arm' if c.p1 else 'disarm'} denied: {why}")
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, []

    def _result(self, ok_why) -> tuple:
        ok, why = ok_why
        if not ok:
            self.node.statustext(f"plant: denied: {why}", m2.MAV_SEVERITY_WARNING)
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, []

    def _takeoff(self, c: Cmd):
        nav = self.node.navigator
        alt = c.alt
        if c.frame in (m2.MAV_FRAME_GLOBAL, m2.MAV_FRAME_GLOBAL_INT) and math.isfinite(alt):
            alt = alt - self.node.home_amsl_m()  # AMSL -> above home
        return self._result(nav.takeoff(alt if math.isfinite(alt) else None))

    def _land(self, c: Cmd):
        ned = None
        if math.isfinite(c.lat) and math.isfinite(c.lon):
            ned = self.node.home_frame.to_ned(c.lat, c.lon, self.node.home_lla[2])
        return self._result(self.node.navigator.land(ned))

    def _rtl(self, c: Cmd):
        return self._result(self.node.navigator.set_mode(modes.RETURN))

    def _reposition(self, c: Cmd):
        node, nav = self.node, self.node.navigator
        p = nav.pos
        n, e = p[0], p[1]
        if math.isfinite(c.lat) and math.isfinite(c.lon):
            if not (-90.0 <= c.lat <= 90.0 and -180.0 <= c.lon <= 180.0):
                return m2.MAV_RESULT_DENIED, []
            n, e, _ = node.home_frame.to_ned(c.lat, c.lon, node.home_lla[2])
        d = p[2]
        if math.isfinite(c.alt):
            if c.frame in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                d = nav.home_ned[2] - c.alt
            else:  # AMSL (COMMAND_LONG: as PX4 reads it)
                d = node.home_frame.to_ned(node.home_lla[0], node.home_lla[1], c.alt)[2]
        if max(abs(n), abs(e), abs(d)) > wire.MAX_TARGET_DISTANCE_M:
            return m2.MAV_RESULT_DENIED, []
        if math.isfinite(c.p1) and c.p1 > 0:
            nav.settings = nav.settings.clipped(cruise_speed_m_s=c.p1)
        return self._result(nav.reposition((n, e, d)))

    def _set_mode(self, c: Cmd):
        mode = modes.from_set_mode(c.p1, c.p2, c.p3)
        if mode is None:
            return m2.MAV_RESULT_UNSUPPORTED, []
        return self._result(self.node.navigator.set_mode(mode))

    def _set_standard_mode(self, c: Cmd):
        mode = modes.BY_STANDARD.get(int(c.p1)) if math.isfinite(c.p1) else None
        if mode is None:
            return m2.MAV_RESULT_UNSUPPORTED, []
        return self._result(self.node.navigator.set_mode(mode))

    def _set_home(self, c: Cmd):
        node, nav = self.node, self.node.navigator
        if c.p1 == 1.0:
            p = nav.pos
            nav.set_home((p[0], p[1], p[2]))
        elif math.isfinite(c.lat) and math.isfinite(c.lon) and math.isfinite(c.alt):
            if not (-90.0 <= c.lat <= 90.0 and -180.0 <= c.lon <= 180.0):
                return m2.MAV_RESULT_DENIED, []
            ned = node.home_frame.to_ned(c.lat, c.lon, c.alt)
            if max(abs(x) for x in ned) > wire.MAX_TARGET_DISTANCE_M:
                return m2.MAV_RESULT_DENIED, []
            nav.set_home(ned)
        else:
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, node.telemetry.message(242)

    def _mission_start(self, c: Cmd):
        nav = self.node.navigator
        if math.isfinite(c.p1) and 0 < int(c.p1) < len(nav.mission):
            nav.set_current(int(c.p1))
        return self._result(nav.set_mode(modes.MISSION))

    def _set_current(self, c: Cmd):
        nav = self.node.navigator
        if not math.isfinite(c.p1) or not nav.set_current(int(c.p1)):
            return m2.MAV_RESULT_DENIED, []
        return m2.MAV_RESULT_ACCEPTED, [self.node.mission.mission_current()]

    def _change_speed(self, c: Cmd):
        nav = self.node.navigator
        if not (math.isfinite(c.p2) and 0.0 < c.p2 <= bounds(NavSettings, "cruise_speed_m_s")[1]):
            return m2.MAV_RESULT_DENIED, []
        nav.settings = nav.settings.clipped(cruise_speed_m_s=c.p2)
        return m2.MAV_RESULT_ACCEPTED, []


_QUIET = {  # accepted requests that change nothing: not logged as commands
    m2.MAV_CMD_REQUEST_MESSAGE,
    m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    m2.MAV_CMD_GET_MESSAGE_INTERVAL,
    m2.MAV_CMD_SET_MESSAGE_INTERVAL,
}


def _name(cmd: int) -> str:
    e = m2.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else str(cmd)
