"""The vehicle's navigator: arming, flight modes and missions turned into position targets for
the companion (the only controller). Functional core: fed with the time and the vehicle's
state each control period, it returns the position target to send (or None), keeps the armed /
engaged / landed state and queues what happened (`events`). No sockets, no clocks.

- engaged: the motors follow the companion. Disarmed, or armed on the ground before a takeoff,
  the plant holds the motors at u_bar = 0 and tells the companion to hold its loops (PX4's
  "ready for takeoff" state; the companion's controller must not wind up on the ground).
- targets: in Offboard the scenario's [[commands]] and a ground station's
  SET_POSITION_TARGET_* go to the companion unchanged (the navigator only watches them). In
  the other modes a "carrot" moves toward the goal at the cruise / climb / land speeds and is
  sent every `target_period_s`; the controller's reference model eq. (6) smooths it.
- landing: a LAND leg (LAND command or mode, a mission's LAND item, RTL's last leg) moves the
  carrot down at `land_speed_m_s` with no floor, as PX4 flies a landing on a velocity
  setpoint: the vehicle descends until it stops on the ground, wherever its estimate puts the
  ground (a GPS altitude error of a metre or two must not leave it hovering above a target it
  believes is below the ground). The carrot never moves up during a landing, and never more
  than `land_lead_m` below the vehicle.
- landed: the plant's land detector (`sitl.autopilot.landing`, fed with the vehicle's own
  sensors and the applied command) says so; the navigator tells it whether a descent is
  commanded (`descending`). Landed, the motors idle and the vehicle disarms after
  `disarm_after_land_s` (PX4 COM_DISARM_LAND, 2 s). Nothing lifts it again but a command (a
  takeoff, a mission (re)started, an arm, an Offboard target above the ground); a lift-off the
  detector sees without one is ignored (the motors are at idle anyway).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hexftc.link import wire
from hexftc.scenario.config import NavSettings  # the settings schema ([navigator])
from sitl.autopilot import modes
from sitl.autopilot.modes import HOLD, LAND, MISSION, OFFBOARD, RETURN, TAKEOFF, Mode

m2 = wire.mavlink2
SUPPORTED_ITEMS = {
    m2.MAV_CMD_NAV_WAYPOINT: "waypoint",
    m2.MAV_CMD_NAV_TAKEOFF: "takeoff",
    m2.MAV_CMD_NAV_LAND: "land",
    m2.MAV_CMD_NAV_LOITER_TIME: "loiter_time",
    m2.MAV_CMD_NAV_RETURN_TO_LAUNCH: "return",
    m2.MAV_CMD_NAV_DELAY: "delay",
    m2.MAV_CMD_DO_CHANGE_SPEED: "change_speed",
}
SUBMERGE_M = 0.5  # an Offboard target this far above the ground lifts a landed vehicle
DESCENT_M = 0.3  # the carrot this far below the vehicle: a descent is commanded


@dataclass
class MissionItem:
    """A mission item as stored (MISSION_ITEM_INT fields; x, y degE7 or local, z m)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass
class _Leg:
    """What the carrot does now: go to `goal` (None: stay), land at the end, wait `wait_s`."""

    goal: tuple | None
    land: bool = False
    wait_s: float = 0.0
    climb_first: bool = False
    arrived_t: float | None = None


@dataclass
class Navigator:
    """State machine of one vehicle; see the module docstring."""

    position_ned_m: tuple
    on_ground: bool
    armed: bool = True
    ground_z_m: float = 0.0
    settings: NavSettings = field(default_factory=NavSettings)
    to_ned: object = None  # (lat, lon, alt_amsl) -> NED; set by the shell (geodesy)
    home_alt_amsl_m: float = 0.0

    def __post_init__(self) -> None:
        p = tuple(float(x) for x in self.position_ned_m)
        self.pos = p
        self.vel = (0.0, 0.0, 0.0)
        self.mode: Mode = OFFBOARD
        self.landed = bool(self.on_ground)
        self.flying = not self.landed and self.armed  # intent to be in the air
        self.home_ned = (p[0], p[1], self.ground_z_m if self.landed else 0.0)
        self.carrot = p
        self.offboard = p  # last offboard target
        self.leg: _Leg | None = None
        self.rtl_phase = 0
        self.mission: list[MissionItem] = []
        self.current = 0
        self.mission_state = m2.MISSION_STATE_NO_MISSION
        self.events: list[dict] = []
        self._t = 0.0
        self._next_send = 0.0
        self._sent = None
        self._disarm_at = None

    # -- state ---------------------------------------------------------------------------------
    @property
    def engaged(self) -> bool:
        """True when the motors follow the companion."""
        return self.armed and (self.flying or not self.landed)

    @property
    def landed_state(self) -> int:
        if self.landed and not (self.flying and self.armed):
            return m2.MAV_LANDED_STATE_ON_GROUND
        if self.landed or (self.leg is not None and self.mode == TAKEOFF):
            return m2.MAV_LANDED_STATE_TAKEOFF
        if self.leg is not None and self.leg.land:
            return m2.MAV_LANDED_STATE_LANDING
        return m2.MAV_LANDED_STATE_IN_AIR

    def _event(self, kind: str, **detail) -> None:
        self.events.append({"t_s": self._t, "kind": kind, **detail})

    # -- commands (each returns (ok, reason)) --------------------------------------------------
    def arm(self, force: bool = False) -> tuple[bool, str]:
        if self.armed:
            return True, "already armed"
        self.armed = True
        self._disarm_at = None
        self.flying = False
        self._event("armed")
        if self.landed:
            self.home_ned = (self.pos[0], self.pos[1], self.ground_z_m)
            self._event("home", position_ned_m=list(self.home_ned))
        if self.mode == MISSION and self.mission:
            self._start_mission()
        return True, "armed"

    def disarm(self, force: bool = False, reason: str = "command") -> tuple[bool, str]:
        if not self.armed:
            return True, "already disarmed"
        if self.engaged and not self.landed and not force:
            return False, "in air (param2 = 21196 forces it)"
        self.armed = False
        self.flying = False
        self.leg = None
        self._disarm_at = None
        self._event("disarmed", reason=reason)
        return True, "disarmed"

    def set_mode(self, mode: Mode) -> tuple[bool, str]:
        if mode == self.mode and mode not in (TAKEOFF, LAND, RETURN):
            return True, "already in " + mode.name
        if mode == HOLD:
            self.leg = _Leg(self.pos if self.engaged and not self.landed else None)
        elif mode == TAKEOFF:
            if not self.armed:
                return False, "disarmed"
            return self.takeoff(None)
        elif mode == MISSION:
            if not self.mission:
                return False, "no mission"
            self.mode = MISSION
            self._event("mode", mode=mode.name)
            if self.armed:
                self._start_mission()
            return True, "mission"
        elif mode == RETURN:
            if self.landed and not self.flying:
                return False, "landed"
            self._start_rtl()
        elif mode == LAND:
            if self.landed and not self.flying:
                self.mode = LAND
                return True, "landed"
            self.leg = _Leg((self.pos[0], self.pos[1], self.ground_z_m), land=True)
        elif mode == OFFBOARD:
            self.offboard = self.pos if self.engaged else self.offboard
            self.leg = None
        self.mode = mode
        self._event("mode", mode=mode.name)
        return True, mode.name

    def takeoff(self, altitude_rel_m: float | None) -> tuple[bool, str]:
        """Climb to `altitude_rel_m` above home (None / NaN: takeoff_alt_m) at the current
        horizontal position, then hold (MAV_CMD_NAV_TAKEOFF, Takeoff mode)."""
        if not self.armed:
            return False, "disarmed"
        alt = self.settings.takeoff_alt_m
        if altitude_rel_m is not None and math.isfinite(altitude_rel_m):
            alt = float(altitude_rel_m)
        if not 0.5 <= alt <= wire.MAX_TARGET_DISTANCE_M:
            return False, f"altitude {alt!r} m out of range"
        z = self.home_ned[2] - alt
        self.leg = _Leg((self.pos[0], self.pos[1], min(z, self.pos[2])))
        self._lift()
        self.mode = TAKEOFF
        self._event("takeoff", altitude_m=alt)
        return True, "takeoff"

    def land(self, ned: tuple | None = None) -> tuple[bool, str]:
        if ned is not None:
            self.leg = _Leg((ned[0], ned[1], self.ground_z_m), land=True)
            self.mode = LAND
            self._event("mode", mode=LAND.name)
            return True, "land"
        return self.set_mode(LAND)

    def reposition(self, ned: tuple) -> tuple[bool, str]:
        """Go to `ned` and hold there (MAV_CMD_DO_REPOSITION: PX4 loiters at the point)."""
        if not self.armed or (self.landed and not self.flying):
            return False, "not flying"
        self.mode = HOLD
        self.leg = _Leg(tuple(ned))
        self._event("reposition", position_ned_m=list(ned))
        return True, "reposition"

    def offboard_target(self, ned: tuple) -> bool:
        """A position target for the companion (scenario or ground station): True if it may be
        sent on (Offboard mode)."""
        if self.mode != OFFBOARD:
            return False
        self.offboard = tuple(ned)
        if self.armed and self.landed and ned[2] < self.ground_z_m - SUBMERGE_M:
            self._lift()
        return True

    def set_home(self, ned: tuple) -> None:
        self.home_ned = tuple(ned)
        self._event("home", position_ned_m=list(ned))

    # -- missions ------------------------------------------------------------------------------
    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.current = 0
        for it in self.mission:
            if it.current:
                self.current = it.seq
        self.mission_state = (
            m2.MISSION_STATE_NOT_STARTED if self.mission else m2.MISSION_STATE_NO_MISSION
        )
        if self.mode == MISSION:
            self.leg = None
            if self.mission and self.armed:
                self._start_mission()

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.mission):
            return False
        self.current = seq
        if self.mode == MISSION and self.armed:
            self._begin_item()
        return True

    def _start_mission(self) -> None:
        if self.mission_state == m2.MISSION_STATE_COMPLETE:
            self.current = 0
        self.mission_state = m2.MISSION_STATE_ACTIVE
        self._event("mission_start", seq=self.current)
        self._begin_item()

    def _begin_item(self) -> None:
        s = self.settings
        for _ in range(len(self.mission) + 1):  # DO items take no time
            if self.current >= len(self.mission):
                self._mission_done()
                return
            it = self.mission[self.current]
            kind = SUPPORTED_ITEMS.get(it.command)
            if kind == "change_speed":
                if math.isfinite(it.param2) and it.param2 > 0:
                    self.settings = s = s.clipped(cruise_speed_m_s=it.param2)
                self._reached(it.seq)
                self.current += 1
                continue
            break
        p = self.pos
        here = self._item_ned(it)
        if kind == "takeoff":
            alt_z = here[2] if here is not None else self.home_ned[2] - s.takeoff_alt_m
            self.leg = _Leg((p[0], p[1], min(alt_z, p[2])))
            self._lift()
        elif kind == "land":
            n, e = (here[0], here[1]) if here is not None and it.x != 0 else (p[0], p[1])
            self.leg = _Leg((n, e, self.ground_z_m), land=True)
        elif kind == "return":
            self._start_rtl(in_mission=True)
        elif kind == "delay":
            self.leg = _Leg(self.carrot, wait_s=max(0.0, it.param1))
        else:  # waypoint, loiter_time
            goal = here if here is not None else self.carrot
            wait = it.param1 if math.isfinite(it.param1) and it.param1 > 0 else 0.0
            self.leg = _Leg(goal, wait_s=wait, climb_first=self.landed or self._low())
            if self.landed:
                self._lift()
        self._event("mission_item", seq=it.seq, command=kind)

    def _item_ned(self, it: MissionItem) -> tuple | None:
        """NED of an item's position (None: no position, e.g. x = y = 0 in a global frame)."""
        f = it.frame
        if f in (m2.MAV_FRAME_LOCAL_NED, m2.MAV_FRAME_LOCAL_OFFSET_NED):
            return (it.x / 1e4, it.y / 1e4, it.z)  # local int frames: x, y in 1e-4 m
        if it.x == 0 and it.y == 0:
            if f in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                return None if not math.isfinite(it.z) else (*self.pos[:2], self.home_ned[2] - it.z)
            return None
        lat, lon = it.x / 1e7, it.y / 1e7
        if f in (m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            n, e, _ = self.to_ned(lat, lon, self.home_alt_amsl_m)
            return (n, e, self.home_ned[2] - it.z)
        return self.to_ned(lat, lon, it.z)

    def _reached(self, seq: int) -> None:
        self._event("item_reached", seq=seq)

    def _mission_done(self) -> None:
        self.mission_state = m2.MISSION_STATE_COMPLETE
        self.current = max(0, len(self.mission) - 1)
        self._event("mission_complete")
        if self.engaged and not self.landed:
            self.mode = HOLD
            self.leg = _Leg(self.carrot)
            self._event("mode", mode=HOLD.name)

    def _start_rtl(self, in_mission: bool = False) -> None:
        s, p, h = self.settings, self.pos, self.home_ned
        z = min(p[2], h[2] - s.rtl_alt_m)
        self.rtl_phase = 1
        self.leg = _Leg((p[0], p[1], z))
        if not in_mission:
            self.mode = RETURN

    # -- the periodic step ---------------------------------------------------------------------
    def tick(self, t_s: float, pos, vel, landed: bool):
        """One period at t_s with the vehicle's position / velocity (NED, its estimate) and the
        land detector's verdict. Returns the position target to send to the companion now, or
        None."""
        dt = max(0.0, t_s - self._t)
        self._t = t_s
        self.pos = tuple(pos)
        self.vel = tuple(vel)
        self._landed_input(t_s, landed)
        if self._disarm_at is not None and t_s >= self._disarm_at:
            self.disarm(reason="landed")
        if self.mode == OFFBOARD or not self.engaged or self.leg is None:
            self.carrot = self.pos if not self.engaged else self.carrot
            return None
        self._advance(dt)
        self._leg_done(t_s)
        if t_s + 1e-9 >= self._next_send and self.carrot != self._sent:
            self._next_send = t_s + self.settings.target_period_s
            self._sent = self.carrot
            return self.carrot
        return None

    def _landed_input(self, t_s: float, landed: bool) -> None:
        """The land detector's verdict this period."""
        if not landed:
            if self.landed and self.flying:  # a takeoff that left the ground
                self.landed = False
                self._event("liftoff")
            return
        if self.landed:
            return
        self.landed = True
        self.flying = False
        self._event("landed")
        leg, self.leg = self.leg, None
        active = self.mode == MISSION and self.mission_state == m2.MISSION_STATE_ACTIVE
        if active and leg is not None and (leg.land or self._on_ground(leg.goal)):
            if self._touchdown_items(leg):  # items left that need flight
                if not leg.land:  # touched down on a ground-level waypoint: the plan goes on
                    self._begin_item()
                    return
                # after a LAND item the vehicle stays down: an arm or MISSION_START resumes
                self.mission_state = m2.MISSION_STATE_PAUSED
                self._event("mission_paused", seq=self.mission[self.current].seq)
        if self.armed:
            self._disarm_at = t_s + self.settings.disarm_after_land_s

    @property
    def descending(self) -> bool:
        """A descent is commanded (the land detector's condition for a touchdown in flight):
        a landing leg, or the target this period well below the vehicle."""
        if not self.engaged or self.landed:
            return False
        if self.leg is not None and self.leg.land:
            return True
        target = self.offboard if self.mode == OFFBOARD else self.carrot
        return target[2] > self.pos[2] + DESCENT_M

    def _on_ground(self, goal) -> bool:
        """A goal at or below the ground (within the altitude acceptance): reached by touching
        down (e.g. MAVSDK's LAND item is a waypoint at altitude 0, then NAV_LAND)."""
        return goal is not None and goal[2] >= self.ground_z_m - self.settings.altitude_acceptance_m

    def _touchdown_items(self, leg) -> bool:
        """Touchdown during a mission: the current item (unless already reported on arrival)
        and the LAND items right after it are reached. True if items that need flight remain,
        else the mission is complete."""
        if leg.arrived_t is None:
            self._reached(self.mission[self.current].seq)
        self.current += 1
        while self.current < len(self.mission):
            it = self.mission[self.current]
            if SUPPORTED_ITEMS.get(it.command) != "land":
                return True
            self._event("mission_item", seq=it.seq, command="land")  # begun and done on the ground
            self._reached(it.seq)
            self.current += 1
        self.current = len(self.mission) - 1
        self.mission_state = m2.MISSION_STATE_COMPLETE
        self._event("mission_complete")
        return False

    def _lift(self) -> None:
        self.flying = True
        self._disarm_at = None
        if self.landed:
            self.carrot = self.pos

    def _low(self) -> bool:
        return self.pos[2] > self.home_ned[2] - 1.0

    def _advance(self, dt: float) -> None:
        leg, s = self.leg, self.settings
        goal = leg.goal
        if goal is None:
            return
        c = self.carrot
        if leg.climb_first and c[2] - goal[2] > 0.5:
            goal = (c[0], c[1], goal[2])
        dn, de, dd = goal[0] - c[0], goal[1] - c[1], goal[2] - c[2]
        h = math.hypot(dn, de)
        step_h = s.cruise_speed_m_s * dt
        f = 1.0 if h <= step_h else step_h / h
        if leg.land:  # down at the land speed until the detector says landed; never up
            z = max(c[2], min(c[2] + s.land_speed_m_s * dt, self.pos[2] + s.land_lead_m))
            self.carrot = (c[0] + f * dn, c[1] + f * de, z)
            return
        step_d = max(-s.climb_speed_m_s * dt, min(s.descend_speed_m_s * dt, dd))
        self.carrot = (c[0] + f * dn, c[1] + f * de, c[2] + step_d)
        if leg.climb_first and abs(self.carrot[2] - leg.goal[2]) <= 0.5:
            leg.climb_first = False

    def _leg_done(self, t_s: float) -> None:
        leg, s = self.leg, self.settings
        if leg.goal is None or leg.land:
            return  # holding, or landing (finished by the landing detector)
        if self.carrot != leg.goal:
            return
        p, g = self.pos, leg.goal
        if math.hypot(p[0] - g[0], p[1] - g[1]) > s.acceptance_radius_m:
            return
        if abs(p[2] - g[2]) > s.altitude_acceptance_m:
            return
        if leg.arrived_t is None:
            leg.arrived_t = t_s
            active = self.mode == MISSION and self.mission_state == m2.MISSION_STATE_ACTIVE
            if active and not self.rtl_phase:  # an RTL item is reached on the ground
                self._reached(self.mission[self.current].seq)
        if t_s - leg.arrived_t + 1e-9 < leg.wait_s:
            return
        if self.rtl_phase:
            self._rtl_next()
        elif self.mode == MISSION and self.mission_state == m2.MISSION_STATE_ACTIVE:
            self.current += 1
            self._begin_item()
        elif self.mode == TAKEOFF:
            self.mode = HOLD
            self._event("mode", mode=HOLD.name)
            self.leg = _Leg(g)
        else:
            leg.goal = g  # hold there
            leg.wait_s = math.inf

    def _rtl_next(self) -> None:
        h = self.home_ned
        if self.rtl_phase == 1:
            self.rtl_phase = 2
            self.leg = _Leg((h[0], h[1], self.carrot[2]))
        else:
            self.rtl_phase = 0
            self.leg = _Leg((h[0], h[1], self.ground_z_m), land=True)


__all__ = ["MissionItem", "NavSettings", "Navigator", "SUPPORTED_ITEMS", "modes"]
