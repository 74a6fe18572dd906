"""The scenario's timeline driven in the plant process, period by period as `hexftc sim` drives
it (`hexftc.scenario.timeline`): rotor faults (the plant's effectiveness; never told to the
companion), commands (SET_POSITION_TARGET_LOCAL_NED to the companion), the mission start, then
the navigator's period (its target, its events to the ground stations, the state the motors and
the companion obey latched), and the crash grace period."""

from __future__ import annotations

import math

from hexftc.link import wire
from hexftc.scenario.config import NavSettings
from hexftc.scenario.timeline import CrashClock, Timeline
from sitl.autopilot import modes
from sitl.autopilot.navigator import MissionItem

m2 = wire.mavlink2


class ScenarioDriver:
    """Steps a `PlantNode`'s scenario timeline and navigator (`tick`) and its crash clock."""

    def __init__(self, node, scenario) -> None:
        self.node = node
        self.timeline = Timeline(scenario)  # rotor faults, commands, mission start
        self.crash = CrashClock()

    def crash_ended(self, t_s: float) -> bool:
        """STATUSTEXT at the crash; True CRASH_GRACE_S after it."""
        plant = self.node.plant
        if plant.crashed and self.crash.crash_t_s is None:
            self.node.statustext("plant: crashed", m2.MAV_SEVERITY_CRITICAL)
        return self.crash.ended(t_s, plant.crashed)

    def tick(self, t_s: float, packets: list[bytes]) -> None:
        """The period at t_s: scenario faults and commands due, the navigator; what the
        companion must get before this period's samples is appended to `packets`."""
        n = self.node
        due = self.timeline.due(t_s)
        for f in due.faults:
            n.set_rotor(f.rotor, f.effectiveness, "scenario", source="scenario")
            n.statustext(f"plant: scenario fault rotor {f.rotor} eff {f.effectiveness:.2f}")
        if due.mission_start:
            nav = n.navigator
            nav.arm()
            nav.set_mode(modes.MISSION) if nav.mission else nav.takeoff(None)
        for c in due.commands:
            if not n.navigator.offboard_target(tuple(c.position_ned_m)):
                continue  # a ground station took the vehicle out of Offboard
            msg = wire.position_target_to_msg(
                n.mav_c,
                round(t_s * 1000),
                tuple(c.position_ned_m),
                math.radians(c.yaw_rate_deg_s),
                wire.COMPID_COMPANION,
            )
            packets.append(n.pack(msg, n.mav_c))
            n.failsafe.note_target(c.position_ned_m, math.radians(c.yaw_rate_deg_s))
        self._navigate(t_s, packets)

    def _navigate(self, t_s: float, packets: list[bytes]) -> None:
        """The navigator's period: its target (to the companion), what happened (to the ground
        stations and the events), then the state the motors and the companion obey latched."""
        n = self.node
        nav = n.navigator
        # What the vehicle knows: its GPS (as PX4's navigator uses its estimate; the companion
        # holds its GPS-based estimate at the target) and its land detector (`_landing_tick`);
        # the true position only before the first fix.
        pos = n.gps_ned
        if pos is None:
            if hasattr(n.plant, "state_tuple"):
                pos = n.plant.state_tuple()[0:3]
            else:
                pos = tuple(n.plant.state.position_ned_m)
        target = nav.tick(t_s, pos, n.landing.velocity_ned_m_s(), n.landing.landed)
        if target is not None:
            msg = wire.position_target_to_msg(
                n.mav_c, round(t_s * 1000), target, 0.0, wire.COMPID_COMPANION
            )
            packets.append(n.pack(msg, n.mav_c))
            n.failsafe.note_target(target, 0.0)
        if nav.events:
            self._navigator_events(nav.events)
            nav.events = []
        eng = nav.engaged
        if eng != n.engaged_tick or nav.armed != n.armed_tick or nav.mode != n.mode_tick:
            n.engaged_tick, n.armed_tick, n.mode_tick = eng, nav.armed, nav.mode
            packets.append(n.telemetry.heartbeat(n.mav_c))  # before the IMU sample
            n.send_gcs([n.telemetry.heartbeat(n.mav)])

    def _navigator_events(self, events: list[dict]) -> None:
        n = self.node
        out = []
        for e in events:
            kind = e["kind"]
            extra = {k: v for k, v in e.items() if k not in ("t_s", "kind")}
            n.event(kind, "plant", **extra, record=True)  # flight record, not a failsafe
            if kind == "item_reached":
                out.append(n.mav.mission_item_reached_encode(e["seq"]))
            if kind in ("item_reached", "mission_item", "mission_start", "mission_complete",
                        "mission_paused"):  # fmt: skip
                out.append(n.mission.mission_current())
            if kind == "mode":
                out += n.telemetry.message(436)
            if kind == "home":
                out += n.telemetry.message(242)
            if kind in ("armed", "disarmed"):
                n.telemetry.on_armed(kind == "armed")
            if kind == "takeoff":
                n.telemetry.on_takeoff()
            if kind in ("armed", "disarmed", "takeoff", "landed", "liftoff", "mode",
                        "mission_start", "mission_complete", "mission_paused"):  # fmt: skip
                why = " ".join(f"{k} {v}" for k, v in extra.items())
                n.statustext(f"plant: {kind} {why}".rstrip())
        if out:
            n.send_gcs([n.pack(m) for m in out])


def scenario_item(frame, seq: int, it) -> MissionItem:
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


def nav_settings(scenario) -> NavSettings:
    """The scenario's [navigator] table (defaults for a stand-in scenario without one)."""
    return getattr(scenario, "navigator", None) or NavSettings()


def mission_items(frame, scenario) -> list[MissionItem]:
    """The scenario's [[mission]] items as MISSION_ITEM_INTs (none: an empty list)."""
    return [
        scenario_item(frame, k, it) for k, it in enumerate(getattr(scenario, "mission", None) or ())
    ]
