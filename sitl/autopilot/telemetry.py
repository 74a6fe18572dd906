"""HEARTBEAT (1 Hz wall clock, to the ground stations and the companion) and the ground-station
messages: one interval per message id (simulation time; SET_MESSAGE_INTERVAL changes it), and
the builders REQUEST_MESSAGE uses (AUTOPILOT_VERSION, AVAILABLE_MODES, ... on request only).
"""

from __future__ import annotations

import hashlib
import math
import time
import uuid

from hexftc.link import mavlink_compat, wire
from hexftc.model.rotation import quat_to_euler
from hexftc.model.vehicle import MAV_TYPES
from sitl.autopilot import modes

m2 = wire.mavlink2
dev = mavlink_compat.mavlink2_dev  # the standard-mode messages (loaded here, by the plant)
S = m2  # MAV_SYS_STATUS_* bits
VERSION = (0, 1, 0)  # hexftc's version (pyproject), in AUTOPILOT_VERSION.flight_sw_version
CAPABILITIES = (
    m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | m2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | m2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | m2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | m2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | m2.MAV_PROTOCOL_CAPABILITY_FTP  # sitl/autopilot/ftp.py
)
# Default intervals of the streamed messages, simulation time, us (-1: off until requested).
DEFAULT_INTERVAL_US = {
    30: 40_000,  # ATTITUDE
    31: -1,  # ATTITUDE_QUATERNION
    32: 40_000,  # LOCAL_POSITION_NED
    33: 100_000,  # GLOBAL_POSITION_INT
    74: 100_000,  # VFR_HUD
    375: 100_000,  # ACTUATOR_OUTPUT_STATUS
    24: 100_000,  # GPS_RAW_INT
    1: 1_000_000,  # SYS_STATUS
    147: 1_000_000,  # BATTERY_STATUS
    245: 500_000,  # EXTENDED_SYS_STATE
    242: 5_000_000,  # HOME_POSITION
    42: 1_000_000,  # MISSION_CURRENT
    436: 1_000_000,  # CURRENT_MODE
    437: 5_000_000,  # AVAILABLE_MODES_MONITOR
    2: 1_000_000,  # SYSTEM_TIME
    264: -1,  # FLIGHT_INFORMATION
}
MIN_INTERVAL_US = wire.PERIOD_US  # one control period: nothing is sent faster
ON_REQUEST = (148, 435, 244)  # AUTOPILOT_VERSION, AVAILABLE_MODES, MESSAGE_INTERVAL (via GET)
BATTERY_STEP_US = 100_000


def _uid(seed: str) -> tuple[int, bytes]:
    h = hashlib.sha256(seed.encode()).digest()
    return int.from_bytes(h[:8], "little"), h[8:26]


class Telemetry:
    """Telemetry of a `PlantNode` (its plant, navigator, encoders, senders and statistics)."""

    def __init__(self, node) -> None:
        self.node = node
        self.interval_us = dict(DEFAULT_INTERVAL_US)
        self.next_us = dict.fromkeys(self.interval_us, 0)
        self._next_any = 0
        self.next_hb_wall = 0.0
        self.next_flush_wall = 0.0
        self.builders = {
            30: self._attitude, 31: self._attitude_q, 32: self._local, 33: self._global,
            74: self._vfr_hud, 375: self._actuators, 24: self._gps_raw, 1: self._sys_status,
            147: self._battery, 245: self._ext_state, 242: self._home, 42: self._mission_current,
            436: self._current_mode, 437: self._modes_monitor, 2: self._system_time,
            264: self._flight_info, 148: self._autopilot_version, 435: self._available_modes,
        }  # fmt: skip
        self.uid, self.uid2 = _uid(f"hexftc-sitl:{wire.SYSID}:{node.scenario.name}")
        commit = (node.provenance.get("code") or {}).get("commit") if node.provenance else None
        self.git8 = bytes.fromhex(commit[:16]) if commit and len(commit) >= 16 else bytes(8)
        self._cpu = (time.process_time(), time.perf_counter())
        self.load_permille = 0
        self._battery_us = 0
        self.flight_uuid = 0
        self.arming_time_us = 0
        self.takeoff_time_us = 0
        # What the vehicle is: HEARTBEAT.type by its rotor count (MAV_TYPE_HEXAROTOR for the
        # Firefly, OCTOROTOR, QUADROTOR, ...); AUTOPILOT_VERSION.product_id the same MAV_TYPE,
        # board_version the rotor count, middleware_custom_version the airframe's name (8 bytes).
        n = self.n_rotors = int(getattr(node, "n_rotors", 6))
        self.mav_type = getattr(m2, "MAV_TYPE_" + MAV_TYPES.get(n, "GENERIC_MULTIROTOR"))
        vehicle = getattr(node.plant, "vehicle", None)
        self.airframe = vehicle.airframe_name if vehicle is not None else "stand-in"
        self.airframe8 = self.airframe.encode()[:8].ljust(8, b"\0")

    # -- heartbeat -----------------------------------------------------------------------------
    def system_status(self) -> int:
        node = self.node
        if node.plant.crashed:
            return m2.MAV_STATE_EMERGENCY
        fs = getattr(node, "failsafe", None)
        if fs is not None and getattr(fs, "active", False) and not getattr(fs, "motors_cut", 0):
            return m2.MAV_STATE_CRITICAL  # the failsafe flies (landed by it: STANDBY / ACTIVE)
        return m2.MAV_STATE_ACTIVE if node.engaged_tick else m2.MAV_STATE_STANDBY

    def heartbeat(self, mav) -> bytes:
        """HEARTBEAT of the state latched at the last control period (what the companion was
        told): base_mode armed / custom mode flags, custom_mode (PX4 encoding), status."""
        node = self.node
        mode, armed = node.mode_tick, node.armed_tick
        hb = mav.heartbeat_encode(
            self.mav_type,
            m2.MAV_AUTOPILOT_GENERIC,
            modes.base_mode(mode, armed),
            mode.custom_mode,
            self.system_status(),
        )
        return node.pack(hb, mav)

    def heartbeat_if_due(self) -> None:
        node = self.node
        now = time.monotonic()
        if now < self.next_hb_wall:
            return
        self.next_hb_wall = now + 1.0
        node.send_gcs([self.heartbeat(node.mav)])
        node.send_companion([self.heartbeat(node.mav_c)])
        if node.tlog is not None and now >= self.next_flush_wall:
            node.tlog.flush()
            self.next_flush_wall = now + 0.5

    # -- intervals -----------------------------------------------------------------------------
    def set_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 us (at least one period)."""
        if msg_id not in self.interval_us or not math.isfinite(interval_us):
            return (
                m2.MAV_RESULT_UNSUPPORTED
                if msg_id not in self.interval_us
                else m2.MAV_RESULT_DENIED
            )
        iv = int(interval_us)
        if iv == 0:
            iv = DEFAULT_INTERVAL_US[msg_id]
        elif iv < 0:
            iv = -1
        else:
            iv = max(MIN_INTERVAL_US, iv)
        self.interval_us[msg_id] = iv
        self.next_us[msg_id] = self.node.t_us
        self._next_any = 0
        return m2.MAV_RESULT_ACCEPTED

    def message_interval(self, msg_id: int):
        """MESSAGE_INTERVAL (GET_MESSAGE_INTERVAL): -1 off, 0 not available."""
        iv = self.interval_us.get(msg_id, 0)
        return self.node.mav.message_interval_encode(msg_id, iv)

    def message(self, msg_id: int, param2: float = 0.0) -> list | None:
        """The message(s) `msg_id` now (REQUEST_MESSAGE), None if this vehicle has none."""
        if msg_id == 244:
            return None
        b = self.builders.get(msg_id)
        if b is None:
            return None
        if msg_id == 435:
            return self._available_modes(int(param2) if math.isfinite(param2) else 0)
        return b(self.node.t_us)

    def tick(self, t_us: int) -> None:
        """Send the messages due at simulation time t_us."""
        node = self.node
        if t_us >= self._battery_us:
            self._step_battery(t_us)
        if t_us < self._next_any or not node.gcs_peers:
            return
        out = []
        nxt, ivs = self.next_us, self.interval_us
        soonest = t_us + 10_000_000
        for mid, due in nxt.items():
            iv = ivs[mid]
            if iv < 0:
                continue
            if t_us >= due:
                nxt[mid] = due = t_us + iv
                out += self.builders[mid](t_us)
            soonest = min(soonest, due)
        self._next_any = soonest
        node.send_gcs([node.pack(m) for m in out])

    # -- builders (each returns a list of messages) --------------------------------------------
    def _attitude(self, t_us: int) -> list:
        s, ms = self.node.plant.state, t_us // 1000
        r, pi, y = quat_to_euler(tuple(s.quaternion_wxyz))
        w = tuple(s.omega_body_rad_s)
        return [self.node.mav.attitude_encode(ms, r, pi, y, w[0], w[1], w[2])]

    def _attitude_q(self, t_us: int) -> list:
        s = self.node.plant.state
        q, w = [float(x) for x in s.quaternion_wxyz], tuple(s.omega_body_rad_s)
        return [self.node.mav.attitude_quaternion_encode(t_us // 1000, *q, *w, [0.0] * 4)]

    def _local(self, t_us: int) -> list:
        s = self.node.plant.state
        p, v = tuple(s.position_ned_m), tuple(s.velocity_ned_m_s)
        return [self.node.mav.local_position_ned_encode(t_us // 1000, *p, *v)]

    def _global(self, t_us: int) -> list:
        node = self.node
        s = node.plant.state
        p, v = tuple(s.position_ned_m), tuple(s.velocity_ned_m_s)
        lat, lon, alt = node.home_frame.to_lla(*p)  # as the GPS model's geodesy
        hdg = round(math.degrees(quat_to_euler(tuple(s.quaternion_wxyz))[2]) % 360.0 * 100)
        vi = [max(-32768, min(32767, round(x * 100))) for x in v]
        rel = round((node.navigator.home_ned[2] - p[2]) * 1000)  # above home
        return [
            node.mav.global_position_int_encode(
                t_us // 1000, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), rel,
                vi[0], vi[1], vi[2], hdg % 36000,
            )
        ]  # fmt: skip

    def _vfr_hud(self, t_us: int) -> list:
        node = self.node
        s = node.plant.state
        p, v = tuple(s.position_ned_m), tuple(s.velocity_ned_m_s)
        hdg = round(math.degrees(quat_to_euler(tuple(s.quaternion_wxyz))[2]) % 360.0)
        gs = math.hypot(v[0], v[1])
        thr = round(100 * sum(node.u_applied) / self.n_rotors)
        _, _, alt = node.home_frame.to_lla(*p)
        return [node.mav.vfr_hud_encode(gs, gs, hdg % 360, thr, alt, -v[2])]

    def _actuators(self, t_us: int) -> list:
        n = self.n_rotors
        u = list(self.node.u_applied) + [0.0] * (wire.MAX_MOTORS - n)
        return [self.node.mav.actuator_output_status_encode(t_us, wire.active_mask(n), u)]

    def _gps_raw(self, t_us: int) -> list:
        g, mav = self.node.last_gps, self.node.mav
        if g is None or not self._health().get("gps", True):
            return [mav.gps_raw_int_encode(t_us, m2.GPS_FIX_TYPE_NO_FIX, 0, 0, 0,
                                           65535, 65535, 65535, 65535, 0)]  # fmt: skip
        vel = math.hypot(g.vel_ned_m_s[0], g.vel_ned_m_s[1])
        cog = round(math.degrees(math.atan2(g.vel_ned_m_s[1], g.vel_ned_m_s[0])) % 360 * 100)
        return [
            mav.gps_raw_int_encode(
                g.time_us, m2.GPS_FIX_TYPE_3D_FIX, round(g.lat_deg * 1e7), round(g.lon_deg * 1e7),
                round(g.alt_m * 1000), 100, 150, round(vel * 100), cog % 36000, 12,
            )
        ]  # fmt: skip

    def _health(self) -> dict:
        """SensorSuite.health() (the sensors' contract), all healthy when it has none."""
        h = getattr(self.node.sensors, "health", None)
        if not callable(h):
            return {"gyro": True, "accel": True, "mag": True, "gps": True}
        try:
            return dict(h())
        except Exception:  # noqa: BLE001 - telemetry must not stop the loop
            return {}

    def sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS present / enabled / health: the sensors' health, a GPS fix in the last
        second, the battery above 10 %, motors not crashed; PREARM_CHECK healthy when all
        of those are."""
        node, h = self.node, self._health()
        bits = {
            S.MAV_SYS_STATUS_SENSOR_3D_GYRO: h.get("gyro", False),
            S.MAV_SYS_STATUS_SENSOR_3D_ACCEL: h.get("accel", False),
            S.MAV_SYS_STATUS_SENSOR_3D_MAG: h.get("mag", False),
            S.MAV_SYS_STATUS_SENSOR_GPS: h.get("gps", False) and node.gps_recent(),
            S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS: not node.plant.crashed,
            # the companion's loops (rate, attitude, altitude, position): there when it talks
            S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL: node.companion_seen,
            S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION: node.companion_seen,
            S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL: node.companion_seen,
            S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL: node.companion_seen,
            S.MAV_SYS_STATUS_SENSOR_BATTERY: node.battery.soc > 0.1,
        }
        if "baro" in h:
            bits[S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE] = h["baro"]
        if "gyro2" in h:  # the second IMU
            bits[S.MAV_SYS_STATUS_SENSOR_3D_GYRO2] = h["gyro2"]
            bits[S.MAV_SYS_STATUS_SENSOR_3D_ACCEL2] = h["accel2"]
        bits[S.MAV_SYS_STATUS_AHRS] = bool(h.get("gyro") and h.get("accel") and h.get("mag"))
        bits[S.MAV_SYS_STATUS_PREARM_CHECK] = all(bits.values())
        present = 0
        health = 0
        for b, ok in bits.items():
            present |= b
            health |= b if ok else 0
        return present, present, health

    def prearm_ok(self) -> tuple[bool, str]:
        present, _, health = self.sensor_bits()
        bad = present & ~health
        if not bad:
            return True, ""
        names = [k[len("MAV_SYS_STATUS_"):] for k in dir(m2) if k.startswith("MAV_SYS_STATUS_")
                 and not k.endswith("ENUM_END") and getattr(m2, k) & bad
                 and k != "MAV_SYS_STATUS_PREARM_CHECK"]  # fmt: skip
        return False, "unhealthy: " + ", ".join(sorted(names))

    def _sys_status(self, t_us: int) -> list:
        node = self.node
        c, w = time.process_time(), time.perf_counter()
        if w - self._cpu[1] > 0.5:
            self.load_permille = min(1000, round(1000 * (c - self._cpu[0]) / (w - self._cpu[1])))
            self._cpu = (c, w)
        rx = node.stats_c.received
        drop = min(10000, round(10000 * node.stats_c.lost / rx)) if rx else 0
        b = node.battery
        present, enabled, health = self.sensor_bits()
        errors = min(65535, node.parser_c.bad + node.parser_g.bad)
        return [
            node.mav.sys_status_encode(
                present, enabled, health, self.load_permille, round(b.voltage_v * 1000),
                max(-1, min(32767, round(b.current_a * 100))), b.remaining_pct, drop, errors,
                0, 0, 0, 0,
            )
        ]  # fmt: skip

    def _step_battery(self, t_us: int) -> None:
        node = self.node
        dt = (t_us - self._battery_us + BATTERY_STEP_US) * 1e-6 if self._battery_us else 0.0
        self._battery_us = t_us + BATTERY_STEP_US
        v = node.plant.vehicle if hasattr(node.plant, "vehicle") else None
        k_M = getattr(v, "k_M_N_m_s2", 0.0) if v is not None else 0.0
        if dt > 0:
            node.battery.step(node.rotor_speeds(), k_M, dt)

    def _battery(self, t_us: int) -> list:
        b, n = self.node.battery, self.node.battery.cfg.cells
        cells = [round(b.cell_voltage_v * 1000)] * n + [65535] * (10 - n)
        soc = b.soc
        state = (
            m2.MAV_BATTERY_CHARGE_STATE_OK if soc > 0.3
            else m2.MAV_BATTERY_CHARGE_STATE_LOW if soc > 0.15
            else m2.MAV_BATTERY_CHARGE_STATE_CRITICAL
        )  # fmt: skip
        return [
            self.node.mav.battery_status_encode(
                0, m2.MAV_BATTERY_FUNCTION_ALL, m2.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                max(-1, min(32767, round(b.current_a * 100))), round(b.consumed_mah),
                round(b.energy_j / 100), b.remaining_pct, b.time_remaining_s(), state,
            )
        ]  # fmt: skip

    def _ext_state(self, t_us: int) -> list:
        landed = self.node.navigator.landed_state
        return [self.node.mav.extended_sys_state_encode(m2.MAV_VTOL_STATE_UNDEFINED, landed)]

    def _home(self, t_us: int) -> list:
        node = self.node
        h = node.navigator.home_ned
        lat, lon, alt = node.home_frame.to_lla(*h)
        return [
            node.mav.home_position_encode(
                round(lat * 1e7), round(lon * 1e7), round(alt * 1000), *h, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, t_us,
            )
        ]  # fmt: skip

    def _mission_current(self, t_us: int) -> list:
        return [self.node.mission.mission_current()]

    def _current_mode(self, t_us: int) -> list:
        m = self.node.navigator.mode
        return [dev.MAVLink_current_mode_message(m.standard_mode, m.custom_mode, m.custom_mode)]

    def _modes_monitor(self, t_us: int) -> list:
        return [dev.MAVLink_available_modes_monitor_message(0)]  # the set never changes

    def _available_modes(self, index: int = 0) -> list:
        n = len(modes.MODES)
        out = []
        for i, m in enumerate(modes.MODES, start=1):
            if index in (0, i):
                out.append(
                    dev.MAVLink_available_modes_message(
                        n, i, m.standard_mode, m.custom_mode, 0, m.name.encode()
                    )
                )
        return out

    def _system_time(self, t_us: int) -> list:
        return [self.node.mav.system_time_encode(time.time_ns() // 1000, t_us // 1000)]

    def _flight_info(self, t_us: int) -> list:
        return [
            self.node.mav.flight_information_encode(
                t_us // 1000, self.arming_time_us, self.takeoff_time_us, self.flight_uuid, 0
            )
        ]

    def on_armed(self, armed: bool) -> None:
        if armed:
            self.arming_time_us = time.time_ns() // 1000
            self.flight_uuid = uuid.uuid4().int & ((1 << 64) - 1)
            self.takeoff_time_us = 0
        else:
            self.arming_time_us = 0

    def on_takeoff(self) -> None:
        self.takeoff_time_us = time.time_ns() // 1000

    def _autopilot_version(self, t_us: int = 0) -> list:
        major, minor, patch = VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | m2.FIRMWARE_VERSION_TYPE_DEV
        return [
            self.node.mav.autopilot_version_encode(
                CAPABILITIES, sw, 0, 0, self.n_rotors, list(self.git8), list(self.airframe8),
                [0] * 8, 0, self.mav_type, self.uid, list(self.uid2),
            )
        ]  # fmt: skip
