"""The ground station that flies ArduCopter through a scenario (pymavlink, public API only).

`GroundStation` listens on udp 127.0.0.1:PORT (ArduCopter's SERIAL0 is a UDP client of it),
as system 255 / component 190 (MAV_COMP_ID_MISSIONPLANNER), and keeps what the vehicle said:
heartbeat (mode, armed), EKF_STATUS_REPORT, SYS_STATUS (pre-arm checks), AUTOPILOT_VERSION,
GLOBAL_POSITION_INT, ATTITUDE, STATUSTEXT, COMMAND_ACK. `Flight` is the procedure, one
`tick(t_s)` per 10 ms of physics time (the driver's loop calls it between physics
exchanges, so everything happens at known simulation times):

  boot     wait for the autopilot's heartbeat; ask AUTOPILOT_VERSION; check type and version
  ekf      wait until the EKF has attitude, velocities and an absolute position (not in
           constant-position mode) and the pre-arm checks pass
  guided   set GUIDED (resent until the heartbeat shows it)
  arm      arm (resent until armed; a refusal's reason comes as a PreArm STATUSTEXT)
  takeoff  MAV_CMD_NAV_TAKEOFF to the scenario's initial altitude
  hover    the scenario's initial position as a GUIDED position target; wait until the true
           position stays within HOVER_TOL_M (speed < HOVER_SPEED_M_S) for HOVER_SETTLE_S
  scenario t = 0 of the scenario is that moment (t0): its commands go out as GUIDED position
           targets at t0 + t_s, its rotor faults are the plant's at t0 + t_s (ArduCopter is
           not told), until t0 + duration_s (or a crash + CRASH_GRACE_S)

Position targets: SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
latitude and longitude from the scenario's NED offset about its home by ArduPilot's own
flat-earth offset (`Location::offset`: 1e-7 deg = 0.011131884502145034 m north, east scaled
by cos(latitude)), the way its SITL turns our NED position into its GPS; altitude = -d above
home (the take-off point on the ground, d = 0). Yaw is left to ArduCopter (WP_YAW_BEHAVIOR 0:
it holds its heading) unless a command has a yaw rate.
"""

from __future__ import annotations

import math
import re

from pymavlink import mavutil

from hexftc.scenario.timeline import CrashClock, Timeline

mav = mavutil.mavlink
GCS_SYSID, GCS_COMPID = 255, mav.MAV_COMP_ID_MISSIONPLANNER
AP_SYSID, AP_COMPID = 1, 1
COPTER_MODES = mavutil.mode_mapping_acm  # number -> name
GUIDED = 4

LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 deg of latitude (ArduPilot)
EKF_READY = (
    mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_ABS
    | mav.EKF_POS_VERT_ABS
)  # fmt: skip
POS_ONLY = 0b0000_1101_1111_1000  # type_mask: position; no velocity, acceleration, yaw (rate)
POS_YAW_RATE = 0b0000_0101_1111_1000  # position and yaw rate
THRUST_LOSS = re.compile(r"Potential Thrust Loss \((\d+)\)")

# Telemetry asked for with MAV_CMD_SET_MESSAGE_INTERVAL (message id -> interval, us): the
# stream-rate parameters changed names across versions (SR0_* -> MAV1_*), the command did not.
STREAMS = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 500_000,  # pre-arm checks
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 500_000,  # the EKF's position
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 100_000,  # the trace's estimate
    mav.MAVLINK_MSG_ID_ATTITUDE: 100_000,
}
TICK_S = 0.01  # Flight.tick period, physics time
RESEND_S = 2.0  # a request not answered is sent again after this
HOVER_TOL_M = 0.15
HOVER_SPEED_M_S = 0.1
HOVER_SETTLE_S = 3.0
TAKEOFF_TOL_M = 0.5
PHASE_TIMEOUT_S = {  # physics time allowed per phase
    "boot": 60.0,
    "ekf": 180.0,
    "guided": 20.0,
    "arm": 60.0,
    "takeoff": 60.0,
    "hover": 60.0,
}
# Versions this driver is tested with: ArduCopter 4.x from 4.3 on (the JSON backend with
# quaternions and no_time_sync, thrust-loss check and motor-loss handling).
MIN_VERSION = (4, 3)


def longitude_scale(lat_e7: float) -> float:
    return max(math.cos(math.radians(lat_e7 * 1e-7)), 0.01)


def offset_lat_lon(lat_deg: float, lon_deg: float, dn_m: float, de_m: float):
    """(lat, lon) deg dn north and de east of (lat, lon): ArduPilot's flat earth."""
    lat_e7, lon_e7 = lat_deg * 1e7, lon_deg * 1e7
    dlat = dn_m / LOCATION_SCALING_FACTOR
    dlon = de_m / LOCATION_SCALING_FACTOR / longitude_scale(lat_e7 + 0.5 * dlat)
    return (lat_e7 + dlat) * 1e-7, (lon_e7 + dlon) * 1e-7


def ned_of_lat_lon(home_lat_deg, home_lon_deg, lat_deg, lon_deg) -> tuple[float, float]:
    """(north, east) m of (lat, lon) from home: the inverse of `offset_lat_lon`."""
    dlat = (lat_deg - home_lat_deg) * 1e7
    dn = dlat * LOCATION_SCALING_FACTOR
    de = (lon_deg - home_lon_deg) * 1e7 * LOCATION_SCALING_FACTOR
    return dn, de * longitude_scale(home_lat_deg * 1e7 + 0.5 * dlat)


def version_tuple(flight_sw_version: int) -> tuple[int, int, int]:
    v = int(flight_sw_version)
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF


class FlightError(RuntimeError):
    """The flight could not go on (a phase timed out, ArduCopter refused); one line."""


class GroundStation:
    """pymavlink's connection and the latest of what the vehicle said (module docstring)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{int(port)}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="ardupilotmega",
        )
        self.heartbeat = None
        self.ekf_flags = 0
        self.sensors_health = 0
        self.version = None
        self.global_position = None
        self.attitude = None
        self.acks: list = []
        self.texts: list[tuple[int, str]] = []  # new STATUSTEXTs since the last take_texts()
        self.received = 0
        self.sys_status_count = 0

    def poll(self) -> None:
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            self._handle(m)

    def _handle(self, m) -> None:
        if m.get_srcSystem() != AP_SYSID or m.get_srcComponent() != AP_COMPID:
            return
        self.received += 1
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.autopilot != mav.MAV_AUTOPILOT_INVALID:
                self.heartbeat = m
        elif t == "EKF_STATUS_REPORT":
            self.ekf_flags = m.flags
        elif t == "SYS_STATUS":
            self.sensors_health = m.onboard_control_sensors_health
            self.sys_status_count += 1
        elif t == "AUTOPILOT_VERSION":
            self.version = m
        elif t == "GLOBAL_POSITION_INT":
            self.global_position = m
        elif t == "ATTITUDE":
            self.attitude = m
        elif t == "STATUSTEXT":
            self.texts.append((m.severity, m.text))
        elif t == "COMMAND_ACK":
            self.acks.append(m)

    def take_texts(self) -> list[tuple[int, str]]:
        out, self.texts = self.texts, []
        return out

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return hb is not None and bool(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> int | None:
        return None if self.heartbeat is None else int(self.heartbeat.custom_mode)

    @property
    def prearm_ok(self) -> bool:
        return bool(self.sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK)

    @property
    def ekf_ready(self) -> bool:
        f = self.ekf_flags
        return (f & EKF_READY) == EKF_READY and not f & mav.EKF_CONST_POS_MODE

    # -- sending ---------------------------------------------------------------------------
    def command(self, cmd: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(AP_SYSID, AP_COMPID, cmd, 0, *p)

    def heartbeat_send(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def position_target(self, lat_deg, lon_deg, alt_rel_m, yaw_rate_rad_s: float = 0.0) -> None:
        mask = POS_ONLY if yaw_rate_rad_s == 0.0 else POS_YAW_RATE
        self.conn.mav.set_position_target_global_int_send(
            0, AP_SYSID, AP_COMPID, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
            int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(alt_rel_m),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(yaw_rate_rad_s),
        )  # fmt: skip

    def close(self) -> None:
        self.conn.close()


class Flight:
    """The procedure of the module docstring, on a `GroundStation` and the plant (truth for
    the hover check and the crash), one `tick(t_s)` per TICK_S of physics time.

    After `tick`: `phase` ("boot" ... "scenario", then "done"), `t0_s` (physics time of the
    scenario's t = 0, or None), `events` (dicts t_s (physics time), source "arducopter" or
    "gcs", kind, detail; see `scenario_events`), `x_c` (the position command in force, NED)."""

    def __init__(self, scenario, plant, gcs: GroundStation, motor_map, frame, on_start=None):
        self.scenario = scenario
        self.plant = plant
        self.gcs = gcs
        self.motor_map = motor_map
        self.frame = frame
        self.on_start = on_start  # called with t0_s when the scenario starts
        self.home = tuple(scenario.home_lla)
        self.phase = "boot"
        self.phase_t = 0.0
        self.t0_s: float | None = None
        self.events: list[dict] = []
        self.timeline: dict[str, float] = {}
        self._last_send = -math.inf
        self._settled_since: float | None = None
        n, e, d = scenario.initial_position_ned_m
        self.x_c = (float(n), float(e), float(d))
        self.yaw_rate_c = 0.0
        self._timeline = Timeline(scenario)  # its commands (the faults are the physics')
        self._crash = CrashClock()
        self._mode = None
        self._armed = None
        self._hb_t = -math.inf
        self.version = None

    # -- helpers -----------------------------------------------------------------------------
    def _event(self, t_s, source, kind, detail="", record=True, **extra) -> None:
        e = {"t_s": t_s, "source": source, "kind": kind, "detail": detail, **extra}
        if record:
            e["record"] = True
        self.events.append(e)

    def _enter(self, phase: str, t_s: float) -> None:
        self.timeline[phase] = t_s
        self.phase, self.phase_t = phase, t_s
        self._last_send = -math.inf

    def _due(self, t_s: float) -> bool:
        if t_s - self._last_send >= RESEND_S:
            self._last_send = t_s
            return True
        return False

    def send_target(self, x_ned, yaw_rate_rad_s: float = 0.0) -> None:
        lat, lon = offset_lat_lon(self.home[0], self.home[1], x_ned[0], x_ned[1])
        self.gcs.position_target(lat, lon, -x_ned[2], yaw_rate_rad_s)

    def _watch(self, t_s: float) -> None:
        """Mode and arming changes, STATUSTEXTs: into `events`."""
        g = self.gcs
        during = self.t0_s is not None  # ArduCopter's answers in the scenario are not records
        for sev, text in g.take_texts():
            m = THRUST_LOSS.search(text)
            if m:
                motor = int(m.group(1))
                rotors = self.motor_map.rotor_of_motor
                rotor = rotors[motor - 1] if 1 <= motor <= len(rotors) else None
                self._event(
                    t_s, "arducopter", "thrust_loss", text, record=not during, motor=motor,
                    rotor=rotor, severity=sev,
                )  # fmt: skip
            else:
                self._event(t_s, "arducopter", "statustext", text, record=not during, severity=sev)
        if g.heartbeat is not None:
            if g.mode != self._mode:
                name = COPTER_MODES.get(g.mode, str(g.mode))
                if self._mode is not None:
                    self._event(t_s, "arducopter", "mode", name, record=not during)
                self._mode = g.mode
            if g.armed != self._armed:
                if self._armed is not None or g.armed:
                    what = "armed" if g.armed else "disarmed"
                    self._event(t_s, "arducopter", what, what, record=not during)
                self._armed = g.armed

    def _timeout(self, t_s: float) -> None:
        limit = PHASE_TIMEOUT_S.get(self.phase)
        if limit is not None and t_s - self.phase_t > limit:
            why = {
                "boot": "no heartbeat from ArduCopter",
                "ekf": "its EKF never had a GPS position / pre-arm checks never passed",
                "guided": "it did not enter GUIDED",
                "arm": "it did not arm",
                "takeoff": "it did not reach the take-off altitude",
                "hover": "it did not settle in the hover",
            }[self.phase]
            last = [e["detail"] for e in self.events if e["kind"] == "statustext"][-3:]
            raise FlightError(
                f"{why} within {limit:g} s (phase {self.phase}; last messages: {last})"
            )

    # -- the procedure -----------------------------------------------------------------------
    def tick(self, t_s: float) -> None:
        g = self.gcs
        g.poll()
        self._watch(t_s)
        if t_s - self._hb_t >= 1.0:
            g.heartbeat_send()
            self._hb_t = t_s
        getattr(self, "_" + self.phase)(t_s)
        self._timeout(t_s)

    def _boot(self, t_s: float) -> None:
        g = self.gcs
        if g.heartbeat is None:
            return
        hb = g.heartbeat
        if hb.autopilot != mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise VersionError(f"autopilot {hb.autopilot} is not ArduPilot")
        if g.version is None:
            if self._due(t_s):
                g.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return
        ver = version_tuple(g.version.flight_sw_version)
        self.version = ".".join(map(str, ver))
        if hb.type != self.frame.mav_type:
            raise VersionError(
                f"ArduPilot {self.version} reports MAV_TYPE {hb.type}, not {self.frame.mav_type} "
                f"(FRAME_CLASS {self.frame.frame_class} {self.frame.name}): not ArduCopter, or "
                "a build without this frame"
            )
        if ver[:2] < MIN_VERSION or ver[0] != MIN_VERSION[0]:
            raise VersionError(
                f"ArduCopter {self.version}: need {MIN_VERSION[0]}.x from "
                f"{'.'.join(map(str, MIN_VERSION))} on"
            )
        self._event(t_s, "gcs", "version", f"ArduCopter {self.version}")
        self._enter("ekf", t_s)
        self._streams()

    def _streams(self) -> None:
        for msg_id, interval_us in STREAMS.items():
            self.gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def _ekf(self, t_s: float) -> None:
        if self.gcs.sys_status_count == 0 and t_s - self.phase_t > 5.0 and self._due(t_s):
            self._streams()  # not answered: ask again
        if self.gcs.ekf_ready and self.gcs.prearm_ok:
            self._event(t_s, "gcs", "ekf_ready", "EKF position and pre-arm checks ok")
            self._enter("guided", t_s)

    def _guided(self, t_s: float) -> None:
        if self.gcs.mode == GUIDED:
            self._enter("arm", t_s)
        elif self._due(t_s):
            self.gcs.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)

    def _arm(self, t_s: float) -> None:
        if self.gcs.armed:
            self._enter("takeoff", t_s)
            self.gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -self.x_c[2])
            self._last_send = t_s
        elif self._due(t_s):
            self.gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def _takeoff(self, t_s: float) -> None:
        z = self.plant.state_tuple()[2]
        if z <= self.x_c[2] + TAKEOFF_TOL_M:
            self.send_target(self.x_c)
            self._enter("hover", t_s)
        elif not self.gcs.armed:
            raise FlightError("ArduCopter disarmed during the take-off")

    def _hover(self, t_s: float) -> None:
        s = self.plant.state_tuple()
        err = math.dist(s[0:3], self.x_c)
        speed = math.hypot(s[3], s[4], s[5])
        if err < HOVER_TOL_M and speed < HOVER_SPEED_M_S:
            if self._settled_since is None:
                self._settled_since = t_s
            if t_s - self._settled_since >= HOVER_SETTLE_S:
                self.t0_s = t_s
                self._enter("scenario", t_s)
                self._event(t_s, "gcs", "scenario_start", f"hover settled, t = 0 at {t_s:.2f} s")
                if self.on_start is not None:
                    self.on_start(t_s)
                self._scenario(t_s)
        else:
            self._settled_since = None

    def _scenario(self, t_s: float) -> None:
        t = t_s - self.t0_s
        for c in self._timeline.due(t).commands:
            self.x_c = tuple(float(x) for x in c.position_ned_m)
            self.yaw_rate_c = math.radians(c.yaw_rate_deg_s)
            self.send_target(self.x_c, self.yaw_rate_c)
            self._event(t_s, "gcs", "position_target", f"{list(self.x_c)}")
        crashed_out = self._crash.ended(t_s, self.plant.crashed)
        if t >= self.scenario.duration_s - 1e-9 or crashed_out:
            self._enter("done", t_s)

    def _done(self, t_s: float) -> None:  # noqa: ARG002
        return


class VersionError(FlightError):
    """The binary is not an ArduCopter this driver can fly (exit 2)."""
