"""The plant's message routing: what arrives from the companion and the ground stations, and
where it goes (PX4's mavlink router and its commander's message handlers, by target system and
component).

- From the companion: ACTUATOR_OUTPUT_STATUS is the answer to a sensor sample (the
  `CompanionLink` keeps the books); messages addressed to the plant are handled here; the rest
  (its telemetry) goes on to the ground stations.
- From a ground station: messages for the plant (`LOCAL_TYPES` to component 0 or 1) go to the
  parameter, command, FTP and mission handlers; position targets are taken in Offboard mode only;
  the rest goes on to the companion. An INJECT_FAILURE or SIM_MOTn_EFF never reaches it.
"""

from __future__ import annotations

import math
import select
import time

from hexftc.link import security, transport, wire
from sitl.autopilot import mission as mission_protocol
from sitl.autopilot import modes

m2 = wire.mavlink2
RAW_IDS = frozenset({wire.ACTUATOR_OUTPUT_STATUS_ID})  # from the companion, taken raw
# Messages the plant answers itself (to component 1, or 0); never forwarded to the companion
# (an INJECT_FAILURE or SIM_MOTn_EFF must never reach the controller).
LOCAL_TYPES = frozenset(
    {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "COMMAND_LONG", "COMMAND_INT",
     "SET_MODE", "PING", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
     "FILE_TRANSFER_PROTOCOL"}
    | mission_protocol.MESSAGES
)  # fmt: skip


class Router:
    """Receives and routes every message of a `PlantNode` (its sockets, gates, handlers)."""

    def __init__(self, node) -> None:
        self.node = node

    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for traffic, then handle every waiting datagram."""
        n = self.node
        try:
            r, _, _ = select.select([n.sock_c, n.sock_g], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        if n.sock_c in r:
            self._companion(transport.recv_all(n.sock_c))
        if n.sock_g in r:
            self.poll_gcs()

    def poll_companion(self) -> None:
        """Lockstep: the next datagram of the companion link (the socket blocks in recvfrom up
        to its kernel timeout, `transport.set_blocking_timeout`: one system call), handled."""
        self._companion(transport.recv_one(self.node.sock_c))

    def poll_gcs(self) -> None:
        """Every datagram waiting on the ground-station socket (non-blocking), handled."""
        n = self.node
        peers = n.gcs_peers
        for msg, addr in transport.admitted_messages(n.sock_g, n.parser_g, n.gate_g):
            if addr not in peers and len(peers) < security.MAX_GCS_PEERS:
                peers.append(addr)  # answer whoever talks to us, as PX4 does
            n.stats_g.on_message(msg)
            n.record.log(msg.get_msgbuf())
            self.from_gcs(msg)

    def _companion(self, datagrams) -> None:
        n = self.node
        for msg, _ in transport.admitted(datagrams, n.parser_c, n.gate_c, RAW_IDS):
            if type(msg) is tuple:  # an ACTUATOR_OUTPUT_STATUS, raw (the hot path)
                n.stats_c.on_seq(msg[2], msg[3], msg[4])
                n.record.log(msg[6])
                self.answer(msg[1], msg[2], msg[3])
                continue
            n.stats_c.on_message(msg)
            n.record.log(msg.get_msgbuf())
            self.from_companion(msg)

    def answer(self, values: tuple, sysid: int, compid: int) -> None:
        """`from_companion` of a raw ACTUATOR_OUTPUT_STATUS (payload values in wire order)."""
        n = self.node
        if sysid != wire.SYSID or compid != wire.COMPID_COMPANION:
            n.drop("companion_link_foreign_source")
            return
        n.companion_seen = True
        now = time.perf_counter()
        n.failsafe.on_message(now)
        try:
            u = wire.u_bar_from_values(values, n.n_rotors)
        except wire.MavlinkInputError:
            n.drop("bad_actuator_output")
            return
        self._take(int(values[0]), u, now)

    def _take(self, time_usec: int, u: tuple, now: float) -> None:
        """The u_bar of an ACTUATOR_OUTPUT_STATUS, if it answers a sample sent."""
        n = self.node
        why = n.link.take_answer(time_usec, now)
        if why == "duplicate":
            n.drop("duplicate_actuator_output")  # answer to a resent sample
            return
        if why is not None:  # answers no sample we sent: forged or broken
            n.gate_c.drop(f"actuator_output_{why}")
            return
        n.u_bar = u
        n.failsafe.on_command(now)

    def from_companion(self, msg) -> None:
        n = self.node
        h = msg.get_header()
        if h.srcSystem != wire.SYSID or h.srcComponent != wire.COMPID_COMPANION:
            n.drop("companion_link_foreign_source")
            return
        n.companion_seen = True
        now = time.perf_counter()
        n.failsafe.on_message(now)
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            try:
                u = wire.msg_to_u_bar(msg, n.n_rotors)
            except wire.MavlinkInputError:
                n.drop("bad_actuator_output")
                return
            self._take(int(msg.time_usec), u, now)
            return
        if t == "NAMED_VALUE_FLOAT":
            n.failsafe.note_named_value(msg)  # LAM1..6: the fallback's mixer, if it flies
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts == wire.SYSID and getattr(msg, "target_component", 0) in (0, 1):
            self.local(msg)
            return
        n.send_gcs([bytes(msg.get_msgbuf())])  # companion telemetry -> ground stations

    def from_gcs(self, msg) -> None:
        n = self.node
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            n.drop("gcs_actuator_output")  # motors obey the companion only
            return
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if t == "SET_MODE" and ts in (0, wire.SYSID):  # no target_component in SET_MODE
            self.local(msg)
            return
        if ts is None:  # broadcast message type (HEARTBEAT, ...): pass on
            n.send_companion([bytes(msg.get_msgbuf())])
            return
        if ts not in (0, wire.SYSID):
            n.drop("unknown_target_system")
            return
        if t.startswith("SET_POSITION_TARGET") and tc in (0, 1, wire.COMPID_COMPANION):
            self.position_target(msg)  # the companion is this vehicle's position controller
        elif tc == wire.COMPID_COMPANION:
            n.send_companion([bytes(msg.get_msgbuf())])
        elif tc == wire.COMPID_PLANT:
            self.local(msg)
        elif tc == 0:
            if t in LOCAL_TYPES:
                self.local(msg)
                if t == "PARAM_REQUEST_LIST" or (
                    t in ("PARAM_REQUEST_READ", "PARAM_SET") and companion_param(msg)
                ):
                    n.send_companion([bytes(msg.get_msgbuf())])  # its own parameters
            elif t == "PING" or t.startswith("MISSION"):
                self.local(msg)
            else:
                n.send_companion([bytes(msg.get_msgbuf())])
        else:
            n.drop("unknown_target_component")

    def local(self, msg) -> None:
        """A message addressed to the plant (component 1, or 0 for a LOCAL_TYPES one)."""
        n = self.node
        t = msg.get_type()
        if t.startswith("PARAM_"):
            n.params.handle(msg)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            n.command_handler.handle(msg)
        elif t == "FILE_TRANSFER_PROTOCOL":
            n.ftp.handle(msg)
        elif t in mission_protocol.MESSAGES:
            n.send_gcs([n.pack(m) for m in n.mission.handle(msg, time.monotonic())])
        elif t == "SET_MODE":
            mode = modes.from_custom_mode(msg.base_mode, msg.custom_mode)
            ok, why = n.navigator.set_mode(mode) if mode else (False, "unknown mode")
            if ok:
                n.log_command(f"SET_MODE {mode.name}", msg)
            else:
                n.statustext(f"plant: SET_MODE denied: {why}")
        elif t == "PING":
            h = msg.get_header()
            if msg.target_system == 0 and msg.target_component == 0:  # a request: answer it
                pong = n.mav.ping_encode(msg.time_usec, msg.seq, h.srcSystem, h.srcComponent)
                n.send_gcs([n.pack(pong)])

    def position_target(self, msg) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (forwarded as it is; the companion validates it) or
        _GLOBAL_INT (converted to LOCAL_NED here), in Offboard mode only (as PX4)."""
        n = self.node
        nav = n.navigator
        if nav.mode != modes.OFFBOARD:
            n.drop("position_target_not_offboard")
            return
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            try:
                pos, yaw_rate = wire.msg_to_position_target(msg)
                nav.offboard_target(pos)
                n.failsafe.note_target(pos, yaw_rate)  # in force: resent on a rejoin
            except wire.MavlinkInputError:
                pass  # the companion counts it
            n.send_companion([bytes(msg.get_msgbuf())])
            return
        try:
            pos, yaw_rate = global_target(n.home_frame, nav.home_ned, msg)
        except (wire.MavlinkInputError, ValueError):
            n.drop("bad_set_position_target_global_int")
            return
        nav.offboard_target(pos)
        n.failsafe.note_target(pos, yaw_rate)
        out = wire.position_target_to_msg(
            n.mav_c, msg.time_boot_ms, pos, yaw_rate, wire.COMPID_COMPANION
        )
        n.send_companion([n.pack(out, n.mav_c)])


def companion_param(msg) -> bool:
    """A PARAM_REQUEST_READ / PARAM_SET for the companion's parameters (FTC_*)."""
    pid = msg.param_id
    name = pid.decode(errors="replace") if isinstance(pid, bytes) else pid
    return name.rstrip("\x00").startswith("FTC_")


def global_target(frame, home_ned, msg) -> tuple[tuple[float, float, float], float]:
    """SET_POSITION_TARGET_GLOBAL_INT -> (NED position, yaw rate); validates as LOCAL_NED."""
    if msg.type_mask & (
        m2.POSITION_TARGET_TYPEMASK_X_IGNORE
        | m2.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | m2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    ):
        raise wire.MavlinkInputError("SET_POSITION_TARGET_GLOBAL_INT: position required")
    lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise wire.MavlinkInputError("SET_POSITION_TARGET_GLOBAL_INT: position out of range")
    f = msg.coordinate_frame
    if f in (m2.MAV_FRAME_GLOBAL_INT, m2.MAV_FRAME_GLOBAL):
        n, e, d = frame.to_ned(lat, lon, alt)
    elif f in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT):
        n, e, _ = frame.to_ned(lat, lon, frame.home_alt_m)
        d = home_ned[2] - alt
    else:
        raise wire.MavlinkInputError(f"SET_POSITION_TARGET_GLOBAL_INT.coordinate_frame = {f}")
    if max(abs(n), abs(e), abs(d)) > wire.MAX_TARGET_DISTANCE_M:
        raise wire.MavlinkInputError("SET_POSITION_TARGET_GLOBAL_INT: beyond the target limit")
    r = 0.0
    if not msg.type_mask & m2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        r = msg.yaw_rate
        if not (math.isfinite(r) and abs(r) <= wire.MAX_YAW_RATE_RAD_S):
            raise wire.MavlinkInputError("SET_POSITION_TARGET_GLOBAL_INT.yaw_rate out of range")
    return (n, e, d), r
