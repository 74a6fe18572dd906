"""`hexftc plant`: the plant + sensors as a MAVLink 2 vehicle (sysid 1, compid 1; HEARTBEAT type
by its rotor count: HEXAROTOR for the Firefly, OCTOROTOR, QUADROTOR, ...).

Thin shell around `sitl.plant.Plant` and `sitl.sensors.SensorSuite` (built by the same
`build_plant` as `hexftc sim`). Every 3 ms of simulation time it sends GLOBAL_POSITION_INT (when
the GPS yields a fix), ATTITUDE and HIGHRES_IMU (the second IMU's, `id` 1, then the primary's,
`id` 0, last) to the companion in one datagram, and applies the u_bar of the
ACTUATOR_OUTPUT_STATUS it gets back.

- lockstep (default): time advances one period only when the ACTUATOR_OUTPUT_STATUS whose
  time_usec equals the last HIGHRES_IMU time_usec has arrived (the sensor datagram is resent if
  the answer is lost), so a run is deterministic and the loop is identical to `hexftc sim`;
- real time: a 1 ms wall-clock loop steps the plant with the latest command (zero-order hold).

Also the vehicle's MAVLink face: ground-station telemetry (ports as PX4/ArduPilot SITL:
udp:127.0.0.1:14550 by default), routing GCS <-> companion by target system/component, the
PARAM protocol (`params`), commands (`commands`: arming, modes, takeoff, land, return,
reposition, MAV_CMD_INJECT_FAILURE, REQUEST_MESSAGE, ...), the mission protocol (`mission`),
the navigator (`navigator`: modes and missions turned into position targets for the companion;
disarmed or landed, the motors are held at zero), scenario faults and commands (commands are
sent to the companion as SET_POSITION_TARGET_LOCAL_NED, faults never: the companion must find
them itself), and a .tlog of every message both ways.
"""

from __future__ import annotations

import argparse
import importlib
import math
import select
import sys
import time

import numpy as np

from hexftc import args as cli_args
from hexftc.link import security, transport, wire
from hexftc.link.gcpacer import GcPacer
from hexftc.link.runstats import RunningStats
from hexftc.model.geodesy import LocalFrame
from hexftc.outputs import provenance
from hexftc.outputs.files import close_all, write_json_atomic
from hexftc.scenario.config import FailsafeConfig, NavSettings
from hexftc.scenario.timeline import CRASH_GRACE_S, CrashClock, Timeline
from sitl.autopilot import mission as mission_protocol
from sitl.autopilot import modes
from sitl.autopilot.commands import Commands
from sitl.autopilot.failsafe import Failsafe
from sitl.autopilot.ftp import PlantFtp
from sitl.autopilot.landing import LandingMonitor
from sitl.autopilot.navigator import MissionItem, Navigator
from sitl.autopilot.params import PlantParams
from sitl.autopilot.telemetry import Telemetry
from sitl.battery import Battery

m2 = wire.mavlink2
PERIOD_S = wire.PERIOD_US * 1e-6
SUBSTEP_US = 1000  # real-time plant step, us
RESEND_AFTER_S = 0.2  # lockstep: resend the sensor datagram if unanswered this long (wall)
# Messages the plant answers itself (to component 1, or 0); never forwarded to the companion
# (an INJECT_FAILURE or SIM_MOTn_EFF must never reach the controller).
LOCAL_TYPES = frozenset(
    {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "COMMAND_LONG", "COMMAND_INT",
     "SET_MODE", "PING", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
     "FILE_TRANSFER_PROTOCOL"}
    | mission_protocol.MESSAGES
)  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    cli_args.add_scenario(p)
    cli_args.add_mode(p)
    cli_args.add_port_base(p)
    cli_args.add_gcs(p, transport.DEFAULT_GCS_URL)
    cli_args.add_run_overrides(p)
    p.add_argument("--tlog", default=None, help="write every message both ways here")
    p.add_argument("--trace", default=None, help="stream plant trace rows (.npy) here")
    p.add_argument("--stats", default=None, help="write link statistics (.json) here")
    p.add_argument("--start-timeout", type=float, default=60.0, help="wait for companion, s")
    p.add_argument("--link-timeout", type=float, default=20.0, help="lockstep: give up, s")
    cli_args.add_signing_key(p)
    cli_args.add_failsafe(p)
    cli_args.add_factory(p)


def _gcs_addresses(urls) -> list[tuple[str, int]]:
    if urls is None:
        urls = [transport.DEFAULT_GCS_URL]
    return [transport.parse_udp_url(u) for u in urls if u.lower() != "none"]


class PlantNode:
    """Plant process state: sockets, plant, routing, statistics. `run()` is the main loop."""

    def __init__(self, args, factory=None) -> None:
        self.f = factory or importlib.import_module(args.factory or "sitl.factory")
        self.scenario = self.f.load_scenario(args.scenario)
        sc = self.scenario
        self.seed = sc.seed if args.seed is None else int(args.seed)
        self.plant, self.sensors = self.f.build_plant(sc, self.seed)
        self.n_rotors = _rotor_count(self.plant, sc)
        v = getattr(self.plant, "vehicle", None)
        self.vehicle_kind = v.kind if v is not None else f"{self.n_rotors}-rotor stand-in"
        self.zero_u = (0.0,) * self.n_rotors  # disarmed / landed: idle, whatever the companion says
        self.provenance = provenance.plant_part(sc, self.seed)
        warm = getattr(self.f, "warm_up", None)  # kernels loaded before the first period
        self.warm_up_s = warm(sc) if warm is not None else 0.0
        self.lockstep = bool(args.lockstep)
        self.duration_s = float(sc.duration_s if args.duration is None else args.duration)
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"--duration = {self.duration_s!r} must be >= 0")
        self.home_lla = tuple(sc.home_lla)
        self.home_frame = LocalFrame(*self.home_lla)  # ground-station position telemetry
        self.timeline = Timeline(sc)  # rotor faults, commands, mission start (as `hexftc sim`)
        self.crash = CrashClock()
        # One encoder per link, so each receiver sees a gap-free sequence (loss counting).
        self.mav = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # ground-station link
        self.mav_c = wire.make_mav(wire.SYSID, wire.COMPID_PLANT)  # companion link
        base = int(args.port_base)
        self.sock_c = transport.udp_socket(base)  # companion link
        self.sock_g = transport.udp_socket(base + 2)  # ground stations
        self.companion_addr = ("127.0.0.1", base + 1)
        self.gcs_peers = _gcs_addresses(args.gcs)
        self.parser_c, self.parser_g = wire.DatagramParser(), wire.DatagramParser()
        # Peer, ids, signing, command times (hexftc.link.security); drops counted per link.
        key = security.load_signing_key(getattr(args, "signing_key", None))
        security.sign_outgoing(self.mav, key, security.LINK_ID_PLANT_GCS)
        security.sign_outgoing(self.mav_c, key, security.LINK_ID_PLANT_COMPANION)
        self.gate_c = security.plant_companion_gate(base, key, self._security_report)
        self.gate_g = security.plant_gcs_gate(key, self._security_report)
        self.stats_c, self.stats_g = transport.LinkStats(), transport.LinkStats()
        self.tlog = transport.TlogWriter(args.tlog) if args.tlog else None
        self.trace = self.f.TraceRecorder(args.trace) if args.trace else None  # streamed
        self.args = args
        self.stop = False
        self.dropped: dict[str, int] = {}
        self.u_bar = tuple(float(x) for x in _hover_u_bar(self.plant))
        self.answer_time_us = -1  # time_usec of the latest ACTUATOR_OUTPUT_STATUS taken
        self.sent_wall: dict[int, float] = {}  # sensor time_us -> wall send time
        self.rtt_s = RunningStats()  # bounded: statistics only, not the samples
        self.tick_late_s = RunningStats(over=(1e-3,))
        self.resends = 0
        self.unanswered = 0
        self.companion_seen = False
        self.last_gps = None
        self.gps_ned = None  # the last fix, NED about the origin (the navigator's position)
        self.t_us = 0
        self.events: list[dict] = []  # {t_s, source, kind, detail, ...} (summary.json)
        self.battery = Battery()
        p0 = tuple(float(x) for x in sc.initial_position_ned_m)
        self.navigator = Navigator(
            p0,
            on_ground=bool(getattr(self.plant, "on_ground", False)),
            armed=bool(getattr(sc, "armed", True)),
            ground_z_m=float(getattr(self.plant, "ground_z_m", 0.0)),
            to_ned=self.home_frame.to_ned,
            home_alt_amsl_m=self.home_lla[2],
            settings=_nav_settings(sc),
        )
        self.mission = mission_protocol.MissionProtocol(self.mav, self.navigator, self.home_frame)
        items = (
            [_scenario_item(self.home_frame, k, it) for k, it in enumerate(sc.mission)]
            if (getattr(sc, "mission", None))
            else []
        )
        if items:
            self.navigator.set_mission(items)
        self.params = PlantParams(self)
        self.ftp = PlantFtp(self)  # MAVLink FTP: @PARAM/param.pck, NAKs for the rest
        self.command_handler = Commands(self)
        self.telemetry = Telemetry(self)
        vehicle = getattr(self.plant, "vehicle", None)  # None: a stand-in plant, report only
        self.failsafe = Failsafe(self, _failsafe_config(sc, args), vehicle)
        # The one land detector of every landing path (sensors and the applied command only).
        self.landing = LandingMonitor(
            vehicle, self.failsafe.land_detector_settings(), landed=self.navigator.landed
        )
        # State latched at the last control period (what the companion and the motors obey).
        self.armed_tick = self.navigator.armed
        self.engaged_tick = True  # the companion's initial assumption: told at t = 0 if not
        self.mode_tick = self.navigator.mode
        self.u_applied = self.u_bar
        self.wall0 = time.perf_counter()
        self.gc = None  # GcPacer while the loop runs
        self.exit_reason = "running"

    # ------------------------------------------------------------ sending / logging

    def _log(self, packet: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(time.time_ns() // 1000, packet)

    def pack(self, msg, mav=None) -> bytes:
        buf = wire.pack(mav or self.mav, msg)
        self._log(buf)
        return buf

    def send_companion(self, packets: list[bytes]) -> None:
        try:
            self.sock_c.sendto(b"".join(packets), self.companion_addr)
        except OSError:
            self.drop("send_companion_error")

    def send_gcs(self, packets: list[bytes]) -> None:
        if not packets:
            return
        data = b"".join(packets)
        for addr in self.gcs_peers:
            try:
                self.sock_g.sendto(data, addr)
            except OSError:
                self.drop("send_gcs_error")

    def statustext(self, text: str, severity: int = m2.MAV_SEVERITY_INFO) -> None:
        """To the ground stations only (never to the companion); chunked beyond 50 bytes."""
        pk = wire.statustext_packets(self.mav, severity, text)
        for b in pk:
            self._log(b)
        self.send_gcs(pk)

    @property
    def armed(self) -> bool:
        """Armed (contract with the failsafe work): disarmed = motors at zero."""
        return self.navigator.armed

    def event(self, kind: str, source: str = "plant", detail: str = "", **extra) -> None:
        self.events.append(
            {"t_s": self.t_us * 1e-6, "source": source, "kind": kind, "detail": detail, **extra}
        )

    def log_command(self, what: str, msg) -> None:
        """An accepted ground-station command: a log line and an event (the tlog has it)."""
        h = msg.get_header()
        src = f"{h.srcSystem}:{h.srcComponent}"
        print(f"plant: t={self.t_us * 1e-6:.3f} s gcs {src}: {what}", file=sys.stderr)
        self.event("command", "gcs", what, sender=src, record=True)

    def set_rotor(self, rotor: int, value: float, via: str, source: str = "gcs") -> None:
        """Rotor effectiveness lambda (a fault, or its end) from a ground station or the
        scenario; recorded as an event when it changes."""
        value = float(value)
        if float(self.plant.effectiveness[rotor - 1]) == value:
            return
        self.plant.set_effectiveness(rotor, value)
        self.event("rotor_fault", source, via, rotor=int(rotor), effectiveness=value, record=True)
        if source == "gcs":
            self.statustext(f"plant: rotor {rotor} effectiveness {value:.3f} ({via})")

    def gps_recent(self) -> bool:
        g = self.last_gps
        return g is not None and self.t_us - g.time_us < 1_000_000

    def home_amsl_m(self) -> float:
        return self.home_frame.to_lla(*self.navigator.home_ned)[2]

    def rotor_speeds(self) -> tuple:
        tt = getattr(self.plant, "trace_tuple", None)
        if tt is not None:
            L = self.plant.trace_layout
            return tuple(tt()[L.rotor : L.nu])
        return tuple(getattr(self.plant.state, "rotor_speed_rad_s", ()))

    def drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def _security_report(self, text: str) -> None:
        print(f"plant: {text}", file=sys.stderr)
        self.statustext(f"plant: {text}", m2.MAV_SEVERITY_WARNING)

    # ------------------------------------------------------------ receiving / routing

    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for traffic, then handle every waiting datagram."""
        try:
            r, _, _ = select.select([self.sock_c, self.sock_g], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        if self.sock_c in r:
            for data, addr in transport.recv_all(self.sock_c):
                if not self.gate_c.admit(addr):
                    continue
                for msg in self.parser_c.parse(data):
                    if not self.gate_c.accept(msg, addr):
                        continue
                    self.stats_c.on_message(msg)
                    self._log(msg.get_msgbuf())
                    self.from_companion(msg)
        if self.sock_g in r:
            for data, addr in transport.recv_all(self.sock_g):
                if not self.gate_g.admit(addr):
                    continue
                for msg in self.parser_g.parse(data):
                    if not self.gate_g.accept(msg, addr):
                        continue
                    if addr not in self.gcs_peers and len(self.gcs_peers) < security.MAX_GCS_PEERS:
                        self.gcs_peers.append(addr)  # answer whoever talks to us, as PX4 does
                    self.stats_g.on_message(msg)
                    self._log(msg.get_msgbuf())
                    self.from_gcs(msg)

    def from_companion(self, msg) -> None:
        h = msg.get_header()
        if h.srcSystem != wire.SYSID or h.srcComponent != wire.COMPID_COMPANION:
            self.drop("companion_link_foreign_source")
            return
        self.companion_seen = True
        now = time.perf_counter()
        self.failsafe.on_message(now)
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            try:
                u = wire.msg_to_u_bar(msg, self.n_rotors)
            except wire.MavlinkInputError:
                self.drop("bad_actuator_output")
                return
            tu = int(msg.time_usec)
            why = security.answer_problem(tu, self.answer_time_us, self.sent_wall)
            if why == "duplicate":
                self.drop("duplicate_actuator_output")  # answer to a resent sample
                return
            if why is not None:  # answers no sample we sent: forged or broken
                self.gate_c.drop(f"actuator_output_{why}")
                return
            self.answer_time_us = tu
            self.u_bar = u
            self.failsafe.on_command(now)
            sent = self.sent_wall.pop(tu, None)
            if sent is not None:
                self.rtt_s.append(now - sent)
            return
        if t == "NAMED_VALUE_FLOAT":
            self.failsafe.note_named_value(msg)  # LAM1..6: the fallback's mixer, if it flies
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts == wire.SYSID and getattr(msg, "target_component", 0) in (0, 1):
            self.local(msg)
            return
        self.send_gcs([bytes(msg.get_msgbuf())])  # companion telemetry -> ground stations

    def from_gcs(self, msg) -> None:
        t = msg.get_type()
        if t == "ACTUATOR_OUTPUT_STATUS":
            self.drop("gcs_actuator_output")  # motors obey the companion only
            return
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if t == "SET_MODE" and ts in (0, wire.SYSID):  # no target_component in SET_MODE
            self.local(msg)
            return
        if ts is None:  # broadcast message type (HEARTBEAT, ...): pass on
            self.send_companion([bytes(msg.get_msgbuf())])
            return
        if ts not in (0, wire.SYSID):
            self.drop("unknown_target_system")
            return
        if t.startswith("SET_POSITION_TARGET") and tc in (0, 1, wire.COMPID_COMPANION):
            self.position_target(msg)  # the companion is this vehicle's position controller
        elif tc == wire.COMPID_COMPANION:
            self.send_companion([bytes(msg.get_msgbuf())])
        elif tc == wire.COMPID_PLANT:
            self.local(msg)
        elif tc == 0:
            if t in LOCAL_TYPES:
                self.local(msg)
                if t == "PARAM_REQUEST_LIST" or (
                    t in ("PARAM_REQUEST_READ", "PARAM_SET") and _companion_param(msg)
                ):
                    self.send_companion([bytes(msg.get_msgbuf())])  # its own parameters
            elif t == "PING" or t.startswith("MISSION"):
                self.local(msg)
            else:
                self.send_companion([bytes(msg.get_msgbuf())])
        else:
            self.drop("unknown_target_component")

    def local(self, msg) -> None:
        """A message addressed to the plant (component 1, or 0 for a LOCAL_TYPES one)."""
        t = msg.get_type()
        if t.startswith("PARAM_"):
            self.params.handle(msg)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self.command_handler.handle(msg)
        elif t == "FILE_TRANSFER_PROTOCOL":
            self.ftp.handle(msg)
        elif t in mission_protocol.MESSAGES:
            self.send_gcs([self.pack(m) for m in self.mission.handle(msg, time.monotonic())])
        elif t == "SET_MODE":
            mode = modes.from_custom_mode(msg.base_mode, msg.custom_mode)
            ok, why = self.navigator.set_mode(mode) if mode else (False, "unknown mode")
            if ok:
                self.log_command(f"SET_MODE {mode.name}", msg)
            else:
                self.statustext(f"plant: SET_MODE denied: {why}")
        elif t == "PING":
            h = msg.get_header()
            if msg.target_system == 0 and msg.target_component == 0:  # a request: answer it
                pong = self.mav.ping_encode(msg.time_usec, msg.seq, h.srcSystem, h.srcComponent)
                self.send_gcs([self.pack(pong)])

    def position_target(self, msg) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (forwarded as it is; the companion validates it) or
        _GLOBAL_INT (converted to LOCAL_NED here), in Offboard mode only (as PX4)."""
        nav = self.navigator
        if nav.mode != modes.OFFBOARD:
            self.drop("position_target_not_offboard")
            return
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            try:
                pos, yaw_rate = wire.msg_to_position_target(msg)
                nav.offboard_target(pos)
                self.failsafe.note_target(pos, yaw_rate)  # in force: resent on a rejoin
            except wire.MavlinkInputError:
                pass  # the companion counts it
            self.send_companion([bytes(msg.get_msgbuf())])
            return
        try:
            pos, yaw_rate = _global_target(self.home_frame, nav.home_ned, msg)
        except (wire.MavlinkInputError, ValueError):
            self.drop("bad_set_position_target_global_int")
            return
        nav.offboard_target(pos)
        self.failsafe.note_target(pos, yaw_rate)
        out = wire.position_target_to_msg(
            self.mav_c, msg.time_boot_ms, pos, yaw_rate, wire.COMPID_COMPANION
        )
        self.send_companion([self.pack(out, self.mav_c)])

    # ------------------------------------------------------------ scenario

    def _scenario_events(self, t_s: float, packets: list[bytes]) -> None:
        due = self.timeline.due(t_s)
        for f in due.faults:
            self.set_rotor(f.rotor, f.effectiveness, "scenario", source="scenario")
            self.statustext(f"plant: scenario fault rotor {f.rotor} eff {f.effectiveness:.2f}")
        if due.mission_start:
            nav = self.navigator
            nav.arm()
            nav.set_mode(modes.MISSION) if nav.mission else nav.takeoff(None)
        for c in due.commands:
            if not self.navigator.offboard_target(tuple(c.position_ned_m)):
                continue  # a ground station took the vehicle out of Offboard
            msg = wire.position_target_to_msg(
                self.mav_c,
                round(t_s * 1000),
                tuple(c.position_ned_m),
                math.radians(c.yaw_rate_deg_s),
                wire.COMPID_COMPANION,
            )
            packets.append(self.pack(msg, self.mav_c))
            self.failsafe.note_target(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
        self._navigate(t_s, packets)

    def _navigate(self, t_s: float, packets: list[bytes]) -> None:
        """The navigator's period: its target (to the companion), what happened (to the ground
        stations and the events), then the state the motors and the companion obey latched."""
        nav = self.navigator
        st = self.plant.state_tuple() if hasattr(self.plant, "state_tuple") else None
        if st is None:
            s = self.plant.state
            st = (*s.position_ned_m, *s.velocity_ned_m_s)
        # What the vehicle knows: its GPS (as PX4's navigator uses its estimate; the companion
        # holds its GPS-based estimate at the target) and its land detector (`_landing_tick`).
        pos = self.gps_ned if self.gps_ned is not None else st[0:3]
        target = nav.tick(t_s, pos, self.landing.velocity_ned_m_s(), self.landing.landed)
        if target is not None:
            msg = wire.position_target_to_msg(
                self.mav_c, round(t_s * 1000), target, 0.0, wire.COMPID_COMPANION
            )
            packets.append(self.pack(msg, self.mav_c))
            self.failsafe.note_target(target, 0.0)
        if nav.events:
            self._navigator_events(nav.events)
            nav.events = []
        eng = nav.engaged
        if eng != self.engaged_tick or nav.armed != self.armed_tick or nav.mode != self.mode_tick:
            self.engaged_tick, self.armed_tick, self.mode_tick = eng, nav.armed, nav.mode
            packets.append(self.telemetry.heartbeat(self.mav_c))  # before the IMU sample
            self.send_gcs([self.telemetry.heartbeat(self.mav)])

    def _navigator_events(self, events: list[dict]) -> None:
        out = []
        for e in events:
            kind = e["kind"]
            extra = {k: v for k, v in e.items() if k not in ("t_s", "kind")}
            self.event(kind, "plant", **extra, record=True)  # flight record, not a failsafe
            if kind == "item_reached":
                out.append(self.mav.mission_item_reached_encode(e["seq"]))
            if kind in ("item_reached", "mission_item", "mission_start", "mission_complete",
                        "mission_paused"):  # fmt: skip
                out.append(self.mission.mission_current())
            if kind == "mode":
                out += self.telemetry.message(436)
            if kind == "home":
                out += self.telemetry.message(242)
            if kind in ("armed", "disarmed"):
                self.telemetry.on_armed(kind == "armed")
            if kind == "takeoff":
                self.telemetry.on_takeoff()
            if kind in ("armed", "disarmed", "takeoff", "landed", "liftoff", "mode",
                        "mission_start", "mission_complete", "mission_paused"):  # fmt: skip
                why = " ".join(f"{k} {v}" for k, v in extra.items())
                self.statustext(f"plant: {kind} {why}".rstrip())
        if out:
            self.send_gcs([self.pack(m) for m in out])

    def _landing_tick(self, samples: tuple) -> None:
        """The land detector on this period's samples and the command applied now (whoever
        flies: the companion, or the fallback), with the effectiveness that command assumes."""
        imu, att, gps = samples
        fs = self.failsafe
        self.landing.observe(imu, att, gps, self.u_applied, fs.lam_in_force())
        self.landing.update(PERIOD_S, self.navigator.descending or fs.flying)

    def _sensor_packets(self, t_us: int, packets: list[bytes]) -> tuple:
        imu, att, gps = self.sensors.sample(self.plant, t_us)
        mav = self.mav_c
        if gps is not None:
            self.last_gps = gps
            self.gps_ned = self.home_frame.to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m)
            packets.append(self.pack(wire.gps_to_msg(mav, gps, self.home_lla[2]), mav))
        a = wire.pack_attitude(mav, att, imu.gyro_frd_rad_s)
        packets.append(a)
        imu1 = getattr(self.sensors, "imu1", None)
        if imu1 is not None:  # the second IMU (HIGHRES_IMU id 1) before the primary
            packets.append(wire.pack_imu(mav, imu1, 1))
        b = wire.pack_imu(mav, imu)  # last: id 0, the primary, triggers the step
        packets.append(b)
        if self.tlog is not None:
            for pkt in packets[-3 if imu1 is not None else -2 :]:
                self._log(pkt)
        return imu, att, gps

    # ------------------------------------------------------------ main loops

    def wait_for_companion(self) -> bool:
        deadline = time.monotonic() + self.args.start_timeout
        while not self.companion_seen and not self.stop:
            if time.monotonic() > deadline:
                return False
            self.telemetry.heartbeat_if_due()
            self.poll(0.05)
        return self.companion_seen

    def run(self) -> int:
        self.statustext("plant: waiting for companion")
        if not self.wait_for_companion():
            self.exit_reason = "interrupted" if self.stop else "no companion"
            print(f"plant: {self.exit_reason}", file=sys.stderr)
            return 0 if self.stop else 3
        self.statustext(f"plant: start ({'lockstep' if self.lockstep else 'real time'})")
        self.gc = GcPacer()
        self.wall0 = time.perf_counter()
        self.failsafe.start(self.wall0)
        try:
            rc = self._run_lockstep() if self.lockstep else self._run_realtime()
        finally:
            self.gc.close()
        self.statustext(f"plant: end ({self.exit_reason}) t={self.t_us * 1e-6:.3f} s")
        return rc

    def outputs_tick(self, t_us: int) -> None:
        """Idle point: one slice of trace streaming, the tlog flushed once per simulated or wall
        second (a kill -9 loses at most the last second of either)."""
        if self.trace is not None:
            self.trace.tick()
        if self.tlog is not None:
            self.tlog.tick(t_us)

    def outputs_flush(self) -> None:
        if self.trace is not None:
            self.trace.flush()
        if self.tlog is not None:
            self.tlog.flush()

    def _row(self, t_s: float, u_bar) -> dict:
        sensors = self.sensors if hasattr(self.sensors, "gps_error_ned_m") else None
        return self.f.plant_row(self.plant, t_s, u_bar, sensors)

    def _record(self, t_s: float, u_bar) -> None:
        self.trace.append(self._row(t_s, u_bar))

    def _run_lockstep(self) -> int:
        n_steps = int(round(self.duration_s / PERIOD_S))
        for k in range(n_steps + 1):
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = k * wire.PERIOD_US
            t_s = t_us * 1e-6
            self.t_us = t_us
            packets: list[bytes] = []
            self._scenario_events(t_s, packets)
            self._landing_tick(self._sensor_packets(t_us, packets))
            self.sent_wall[t_us] = time.perf_counter()
            self.send_companion(packets)
            # While the companion computes: the trace row of this instant (its u_bar filled in
            # below), ground-station telemetry, heartbeat, a GC slice.
            row = self._row(t_s, self.u_bar) if self.trace is not None else None
            self.telemetry.tick(t_us)
            self.telemetry.heartbeat_if_due()
            self.gc.tick()
            self.outputs_tick(t_us)
            if not self._await_answer(t_us, packets):
                return 0 if self.stop else 4
            u = self.u_applied = self.u_bar if self.engaged_tick else self.zero_u
            if row is not None:
                row["u_bar_applied"] = tuple(u)
                self.trace.append(row)
            if k == n_steps:
                break
            self.plant.step(u, PERIOD_S)  # a tuple of 6 floats: no array needed
            if self._crash_ended(t_s):
                return 0
        self.exit_reason = "completed"
        return 0

    def _crash_ended(self, t_s: float) -> bool:
        """STATUSTEXT at the crash; True (exit reason set) CRASH_GRACE_S after it."""
        if self.plant.crashed and self.crash.crash_t_s is None:
            self.statustext("plant: crashed", m2.MAV_SEVERITY_CRITICAL)
        if not self.crash.ended(t_s, self.plant.crashed):
            return False
        self.exit_reason = "crashed"
        return True

    def _await_answer(self, t_us: int, packets: list[bytes]) -> bool:
        t_sent = time.monotonic()
        t_resend = t_sent + RESEND_AFTER_S
        while self.answer_time_us != t_us:
            now = time.monotonic()
            self.failsafe.lockstep_waiting(time.perf_counter(), now - t_sent)
            if self.stop:
                self.exit_reason = "interrupted"
                return False
            if now - t_sent > self.args.link_timeout:
                self.exit_reason = "link timeout"
                print(
                    f"plant: no answer to t={t_us} us for {self.args.link_timeout} s",
                    file=sys.stderr,
                )
                return False
            if now >= t_resend:  # same messages (re-signed if signing): the companion answers
                # duplicates; after a long wait the target in force first (a new companion?)
                self.send_companion(
                    security.fresh(self.mav_c, self.failsafe.resend_prefix() + packets)
                )
                self.resends += 1
                t_resend = now + RESEND_AFTER_S
                self.telemetry.heartbeat_if_due()
                self.outputs_flush()  # stalled: nothing is left only in memory
            self.poll(min(0.05, max(0.0, t_resend - now)))
        self.failsafe.lockstep_answered(time.monotonic() - t_sent)
        return True

    def _run_realtime(self) -> int:
        n_sub = int(round(self.duration_s * 1e6 / SUBSTEP_US))
        t0 = time.perf_counter()
        per_sensor = wire.PERIOD_US // SUBSTEP_US
        for j in range(n_sub + 1):
            due = t0 + j * SUBSTEP_US * 1e-6
            while True:  # serve the links until this substep is due
                now = time.perf_counter()
                if now >= due or self.stop:
                    break
                self.poll(due - now)
            if self.stop:
                self.exit_reason = "interrupted"
                return 0
            t_us = j * SUBSTEP_US
            self.t_us = t_us
            if j % per_sensor == 0:
                t_s = t_us * 1e-6
                self.tick_late_s.append(time.perf_counter() - due)
                packets: list[bytes] = []
                self._scenario_events(t_s, packets)
                samples = self._sensor_packets(t_us, packets)
                self._landing_tick(samples)
                self.failsafe.realtime_tick(time.perf_counter(), *samples, packets)
                self.sent_wall[t_us] = time.perf_counter()
                self.send_companion(packets)
                if len(self.sent_wall) > 300:  # unanswered for ~1 s: count as lost
                    for key in sorted(self.sent_wall)[:-300]:
                        del self.sent_wall[key]
                        self.unanswered += 1
                if self.trace is not None:
                    self._record(
                        t_s, self.failsafe.applied(self.u_bar if self.engaged_tick else self.zero_u)
                    )
                self.telemetry.tick(t_us)
                self.telemetry.heartbeat_if_due()
            if j == n_sub:
                break
            self.poll(0.0)  # take a command that arrived meanwhile
            self.u_applied = self.failsafe.applied(self.u_bar if self.engaged_tick else self.zero_u)
            self.plant.step(self.u_applied, SUBSTEP_US * 1e-6)
            self.gc.tick()  # before waiting for the next substep
            self.outputs_tick(t_us)
            if self._crash_ended(t_us * 1e-6):
                return 0
            after = self.navigator.settings.disarm_after_land_s + CRASH_GRACE_S
            if self.failsafe.landed_for_s(t_us * 1e-6) > after and not self.navigator.armed:
                self.exit_reason = "failsafe landed"  # landed, disarmed: nothing more will fly
                break
        self.unanswered += len(self.sent_wall)
        if self.exit_reason == "running":
            self.exit_reason = "completed"
        return 0

    # ------------------------------------------------------------ outputs

    def stats(self) -> dict:
        wall = time.perf_counter() - self.wall0
        d = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "warm_up_s": self.warm_up_s,
            "exit_reason": self.exit_reason,
            "sim_time_s": self.t_us * 1e-6,
            "wall_time_s": wall,
            "realtime_factor": self.t_us * 1e-6 / wall if wall > 0 else None,
            "from_companion": self.stats_c.as_dict(),
            "from_gcs": self.stats_g.as_dict(),
            "bad_packets": self.parser_c.bad + self.parser_g.bad,
            "dropped": dict(self.dropped),
            "security": {
                "companion_link": self.gate_c.as_dict(),
                "gcs_link": self.gate_g.as_dict(),
            },
            "lockstep_resends": self.resends,
            "unanswered_samples": self.unanswered,
            "tlog_records": self.tlog.records if self.tlog is not None else 0,
            "tlog_flushes": self.tlog.flushes if self.tlog is not None else 0,
            "gcs_peers": [f"{h}:{p}" for h, p in self.gcs_peers],
            "crashed": bool(self.plant.crashed),
            "contacts": list(getattr(self.plant, "events", ())),  # touchdowns, crash (launch)
            "gc_collections": list(self.gc.collections) if self.gc is not None else None,
            "round_trip_ms": self.rtt_s.summary_ms(),
            "failsafe": self.failsafe.stats(),
            "provenance": self.provenance,  # launch moves it into summary.json's provenance
            # the plant's events and the sensor-fault windows (scenario and ground station)
            "events": [*self.events, *getattr(self.sensors, "events", ())],
            "mission_protocol": dict(self.mission.counts),
            "ftp": self.ftp.counts,
            "final_state": {
                "armed": self.navigator.armed,
                "mode": self.navigator.mode.name,
                "landed": self.navigator.landed,
                "battery_remaining_pct": self.battery.remaining_pct,
            },
        }
        if not self.lockstep:
            d["sensor_tick_lateness_ms"] = self.tick_late_s.summary_ms()
            d["sensor_ticks_late_over_1ms"] = self.tick_late_s.count_over(1e-3)
        return d

    def close(self) -> None:
        """Complete files whatever stopped the run: each step runs even if one before failed
        (trace: the rows held in memory; stats: atomically; tlog: the buffered records)."""
        steps = [self._close_trace, self._close_stats, self._close_tlog]
        steps += [self.sock_c.close, self.sock_g.close]
        close_all(steps, "plant")

    def _close_trace(self) -> None:
        if self.trace is not None:
            self.trace.close()

    def _close_stats(self) -> None:
        if self.args.stats:
            write_json_atomic(self.args.stats, self.stats())

    def _close_tlog(self) -> None:
        if self.tlog is not None:
            self.tlog.close()


def _companion_param(msg) -> bool:
    """A PARAM_REQUEST_READ / PARAM_SET for the companion's parameters (FTC_*)."""
    pid = msg.param_id
    name = pid.decode(errors="replace") if isinstance(pid, bytes) else pid
    return name.rstrip("\x00").startswith("FTC_")


def _global_target(frame, home_ned, msg) -> tuple[tuple[float, float, float], float]:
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


def _scenario_item(frame, seq: int, it) -> MissionItem:
    """A scenario [[mission]] item as a MISSION_ITEM_INT (global, altitude above home)."""
    cmd = {
        "waypoint": m2.MAV_CMD_NAV_WAYPOINT,
        "takeoff": m2.MAV_CMD_NAV_TAKEOFF,
        "land": m2.MAV_CMD_NAV_LAND,
        "loiter_time": m2.MAV_CMD_NAV_LOITER_TIME,
        "return": m2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    }[it.command]
    n, e, d = it.position_ned_m
    lat, lon, _ = frame.to_lla(n, e, 0.0)
    x, y = (0, 0) if it.command in ("takeoff", "return") else (round(lat * 1e7), round(lon * 1e7))
    return MissionItem(
        seq, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 1 if seq == 0 else 0, 1,
        float(it.hold_s), 0.0, 0.0, math.nan, x, y, float(-d),
    )  # fmt: skip


def _nav_settings(scenario) -> NavSettings:
    """The scenario's [navigator] table (defaults for a stand-in scenario without one)."""
    return getattr(scenario, "navigator", None) or NavSettings()


def _failsafe_config(scenario, args):
    """The scenario's [failsafe] table (defaults if it has none) with the CLI override."""
    cfg = getattr(scenario, "failsafe", None)
    timeout = getattr(args, "link_loss_timeout", None)
    if timeout is None:
        return cfg
    return FailsafeConfig.from_overrides({"link_loss_timeout_s": timeout}, base=cfg)


def _rotor_count(plant, scenario) -> int:
    """The rotors the plant flies: its own count, else its vehicle's or the scenario's (a
    stand-in plant), else six."""
    for obj in (plant, getattr(plant, "vehicle", None), getattr(scenario, "vehicle", None)):
        n = getattr(obj, "n_rotors", None)
        if isinstance(n, int):
            return n
    return 6


def _hover_u_bar(plant) -> np.ndarray:
    """Command held until the companion's first answer (real time only): hover for the model."""
    v = getattr(plant, "vehicle", None)
    n = _rotor_count(plant, None)
    hover = getattr(v, "u_bar_hover_rotors", getattr(v, "u_bar_hover", None))
    if hover is None:
        return np.zeros(n)
    return np.clip(np.broadcast_to(np.asarray(hover, dtype=float), (n,)), 0.0, 1.0)


def run_cli(args) -> int:
    """0 scenario done (or crashed), 2 bad input (one line), 3 no companion, 4 lockstep link
    timeout, 128 + signal when stopped by SIGINT / SIGTERM."""
    paths = (args.trace, args.stats, args.tlog)
    return transport.run_shell("hexftc plant", args, PlantNode, paths, security.refuse_bad_key)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="hexftc plant", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
