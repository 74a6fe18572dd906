"""Ground-station services the plant answers itself (never forwarded to the companion):
the PARAM protocol for SIM_MOT1_EFF..SIM_MOT6_EFF and COMMAND_LONG / COMMAND_INT, of which
MAV_CMD_INJECT_FAILURE (PX4 convention: unit motor, types OK / OFF, instance 0 = all; units GPS
and barometer, types OK / OFF / STUCK, applied as sensor faults)."""

from __future__ import annotations

import math

from hexftc.link import wire

m2 = wire.mavlink2
PARAM_NAMES = tuple(f"SIM_MOT{i}_EFF" for i in range(1, wire.N_MOTORS + 1))
# MAV_CMD_INJECT_FAILURE on a sensor unit -> `SensorSuite` faults (instance ignored: one each)
SENSOR_UNITS = {m2.FAILURE_UNIT_SENSOR_GPS: "gps", m2.FAILURE_UNIT_SENSOR_BARO: "baro"}
SENSOR_TYPES = {
    m2.FAILURE_TYPE_OK: "ok",
    m2.FAILURE_TYPE_OFF: "off",
    m2.FAILURE_TYPE_STUCK: "freeze",
}
# Messages the plant answers itself; they are not forwarded to the companion unless addressed
# to it (an INJECT_FAILURE or SIM_MOTn_EFF must never reach the controller).
LOCAL_TYPES = frozenset(
    {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "COMMAND_LONG", "COMMAND_INT"}
)


class Services:
    """PARAM and COMMAND handling for a `PlantNode` (its plant, GCS sender and counters)."""

    def __init__(self, node) -> None:
        self.node = node

    def handle(self, msg) -> None:
        """One message addressed to the plant (component 1, or 0 for a LOCAL_TYPES one)."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            self.node.send_gcs([self._param_value(i) for i in range(wire.N_MOTORS)])
        elif t == "PARAM_REQUEST_READ":
            i = self._param_index(msg.param_id, msg.param_index)
            if i is None:
                self.node.drop("unknown_param")
            else:
                self.node.send_gcs([self._param_value(i)])
        elif t == "PARAM_SET":
            self._param_set(msg)
        elif t == "COMMAND_LONG":
            self._command_long(msg)
        elif t == "COMMAND_INT":
            self._ack(msg, m2.MAV_RESULT_UNSUPPORTED)

    # -- PARAM ---------------------------------------------------------------------------------
    def _param_set(self, msg) -> None:
        node = self.node
        i = self._param_index(msg.param_id, -1)
        v = msg.param_value
        if i is None:
            node.drop("unknown_param")
            return
        ok = math.isfinite(v) and 0.0 <= v <= 1.0
        if ok:
            node.plant.set_effectiveness(i + 1, float(v))
        else:
            node.drop("bad_param_value")
        node.send_gcs([self._param_value(i)])  # the value now in force, as PX4 answers
        if ok:
            node.statustext(f"plant: rotor {i + 1} effectiveness {v:.3f} (param)")

    def _param_index(self, param_id, index: int) -> int | None:
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        name = name.rstrip("\x00")
        if name in PARAM_NAMES:
            return PARAM_NAMES.index(name)
        if name == "" and 0 <= index < wire.N_MOTORS:
            return index
        return None

    def _param_value(self, i: int) -> bytes:
        node = self.node
        msg = node.mav.param_value_encode(
            PARAM_NAMES[i].encode(),
            float(node.plant.effectiveness[i]),
            m2.MAV_PARAM_TYPE_REAL32,
            wire.N_MOTORS,
            i,
        )
        return node.pack(msg)

    # -- COMMAND -------------------------------------------------------------------------------
    def _ack(self, msg, result: int) -> None:
        node = self.node
        h = msg.get_header()
        ack = node.mav.command_ack_encode(msg.command, result, 0, 0, h.srcSystem, h.srcComponent)
        node.send_gcs([node.pack(ack)])

    def _command_long(self, msg) -> None:
        node = self.node
        if msg.command != m2.MAV_CMD_INJECT_FAILURE:
            self._ack(msg, m2.MAV_RESULT_UNSUPPORTED)
            return
        p1, p2, p3 = msg.param1, msg.param2, msg.param3
        if not all(math.isfinite(x) for x in (p1, p2, p3)):
            node.drop("bad_command_param")
            self._ack(msg, m2.MAV_RESULT_DENIED)
            return
        unit, ftype, inst = int(p1), int(p2), int(p3)
        sensor = SENSOR_UNITS.get(unit)
        if sensor is not None:  # GPS / barometer: OK clears, OFF / STUCK set a sensor fault
            sensors = node.sensors
            kind = SENSOR_TYPES.get(ftype)
            if kind is None or not hasattr(sensors, "set_fault"):
                self._ack(msg, m2.MAV_RESULT_UNSUPPORTED)
                return
            if kind == "ok":
                sensors.clear_fault(sensor, source="gcs")
            else:
                sensors.set_fault(sensor, kind, source="gcs")
            self._ack(msg, m2.MAV_RESULT_ACCEPTED)
            node.statustext(f"plant: failure injected, {sensor} {kind}")
            return
        if (
            unit != m2.FAILURE_UNIT_SYSTEM_MOTOR
            or ftype not in (m2.FAILURE_TYPE_OK, m2.FAILURE_TYPE_OFF)
            or not 0 <= inst <= wire.N_MOTORS
        ):
            self._ack(msg, m2.MAV_RESULT_UNSUPPORTED)
            return
        value = 1.0 if ftype == m2.FAILURE_TYPE_OK else 0.0
        rotors = range(1, wire.N_MOTORS + 1) if inst == 0 else (inst,)  # 0: all motors (PX4)
        for r in rotors:
            node.plant.set_effectiveness(r, value)
        self._ack(msg, m2.MAV_RESULT_ACCEPTED)
        node.statustext(f"plant: failure injected, motor {inst} {'OK' if value else 'OFF'}")
