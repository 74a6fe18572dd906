"""Flight modes of the vehicle: names, the HEARTBEAT custom_mode, MAV_STANDARD_MODE and what a
ground station sends to change them. Functional core: no sockets, no clocks.

custom_mode uses PX4's encoding (main mode in bits 16-23, sub mode in bits 24-31): MAVSDK
decodes and sets the modes of every non-ArduPilot autopilot that way, and pymavlink/MAVProxy
name them for MAV_AUTOPILOT_PX4. The standard mode microservice (AVAILABLE_MODES, CURRENT_MODE,
MAV_CMD_DO_SET_STANDARD_MODE) names them for any ground station.

`MAV_CMD_DO_SET_MODE` / `SET_MODE` are accepted in two forms (docs/mavlink.md):
- PX4: param2 = main mode, param3 = sub mode (MAVSDK, QGroundControl's PX4 plugin);
- ArduCopter mode numbers in param2 with param3 = 0: what pymavlink's `set_mode_apm` and
  MAVProxy's `mode NAME` send for a vehicle that is not PX4 (they map a MAV_AUTOPILOT_GENERIC
  hexarotor to ArduCopter's table): LOITER / POSHOLD -> Hold, AUTO -> Mission, GUIDED ->
  Offboard, RTL -> Return, LAND -> Land.
The one collision, param2 = 6 with param3 = 0 (PX4 OFFBOARD, ArduCopter RTL), is told apart by
the MAV_MODE_FLAG_SAFETY_ARMED bit of param1: MAVSDK sets it when armed (Offboard), pymavlink's
set_mode_apm never does (RTL).
"""

from __future__ import annotations

from dataclasses import dataclass

from hexftc.link import wire

m2 = wire.mavlink2

# PX4 px4_custom_mode.h
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL, PX4_SUB_LAND = 2, 3, 4, 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True, eq=False)
class Mode:
    """One flight mode: its name, HEARTBEAT custom_mode, MAV_STANDARD_MODE and base_mode flags.
    The six modes below are the only instances: they compare by identity (the navigator
    compares its mode every period; a dataclass __eq__ built two tuples each time)."""

    name: str
    custom_mode: int
    standard_mode: int
    flags: int  # MAV_MODE_FLAG_* besides CUSTOM_MODE_ENABLED and SAFETY_ARMED


_AUTO_FLAGS = (
    m2.MAV_MODE_FLAG_AUTO_ENABLED
    | m2.MAV_MODE_FLAG_GUIDED_ENABLED
    | m2.MAV_MODE_FLAG_STABILIZE_ENABLED
)
HOLD = Mode(
    "Hold",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER),
    m2.MAV_STANDARD_MODE_POSITION_HOLD,
    _AUTO_FLAGS,
)
TAKEOFF = Mode(
    "Takeoff",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    m2.MAV_STANDARD_MODE_TAKEOFF,
    _AUTO_FLAGS,
)
MISSION = Mode(
    "Mission",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_MISSION),
    m2.MAV_STANDARD_MODE_MISSION,
    _AUTO_FLAGS,
)
RETURN = Mode(
    "Return",
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_RTL),
    m2.MAV_STANDARD_MODE_SAFE_RECOVERY,
    _AUTO_FLAGS,
)
LAND = Mode(
    "Land", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND), m2.MAV_STANDARD_MODE_LAND, _AUTO_FLAGS
)
# Position targets from the scenario timeline or a ground station (SET_POSITION_TARGET_*).
OFFBOARD = Mode(
    "Offboard",
    px4_custom_mode(PX4_MAIN_OFFBOARD),
    m2.MAV_STANDARD_MODE_NON_STANDARD,
    _AUTO_FLAGS,
)
MODES = (HOLD, TAKEOFF, MISSION, RETURN, LAND, OFFBOARD)  # AVAILABLE_MODES order (index 1..6)
BY_CUSTOM = {m.custom_mode: m for m in MODES}
BY_STANDARD = {m.standard_mode: m for m in MODES if m.standard_mode}
BY_NAME = {m.name.upper(): m for m in MODES}
# ArduCopter mode numbers (pymavlink mode_mapping_acm) a non-PX4 client sends as custom mode.
ARDUCOPTER = {5: HOLD, 16: HOLD, 3: MISSION, 4: OFFBOARD, 6: RETURN, 9: LAND}


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode: custom mode enabled, the mode's flags, armed."""
    flags = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mode.flags
    return flags | (m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


def from_set_mode(p1: float, p2: float, p3: float = 0.0) -> Mode | None:
    """The mode MAV_CMD_DO_SET_MODE(param1 base mode, param2 custom / main mode, param3 sub
    mode) asks for (SET_MODE: custom_mode split the same way), None if none of ours."""
    try:
        base, main, sub = int(p1), int(p2), int(p3)
    except (ValueError, OverflowError):  # NaN / inf
        return None
    if not base & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    if main == PX4_MAIN_AUTO and sub:
        return BY_CUSTOM.get(px4_custom_mode(main, sub))
    if main == PX4_MAIN_OFFBOARD and sub == 0 and base & m2.MAV_MODE_FLAG_SAFETY_ARMED:
        return OFFBOARD  # MAVSDK's Offboard (armed); unarmed (6, 0) is ArduCopter RTL
    if sub == 0:
        return ARDUCOPTER.get(main)
    return None


def from_custom_mode(base: int, custom_mode: int) -> Mode | None:
    """SET_MODE(base_mode, custom_mode): a 32-bit custom mode, PX4-encoded or ArduCopter."""
    if custom_mode in BY_CUSTOM and base & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return BY_CUSTOM[custom_mode]
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main or sub:
        return from_set_mode(base, main, sub)
    return from_set_mode(base, custom_mode & 0xFFFF, 0)
