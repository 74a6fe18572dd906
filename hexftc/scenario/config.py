"""The plant side's configuration schemas: sensors, wind, commands, faults, failsafe, navigator
and the scenario.

Each class is a frozen pydantic dataclass (`hexftc.model.config.schema`): type, unit, range,
default and description of every field in one place; validation, error messages
(`faults[2].rotor = 7: must be 1..6`) and the tables of docs/scenarios.md and docs/sensors.md
(`tools/config_docs.py`) are generated from them. `hexftc.scenario.load_scenario` reads a TOML
file into a `Scenario`. The `[controller]` table is kept as a dict: the plant side never imports
the controller; `hexftc.control.config.controller_config` validates it.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Annotated, Any, Literal

from pydantic import Field, Strict, ValidationError, model_validator

from hexftc.model.config import (
    LAND_SPEED_M_S,
    MAX_DURATION_S,
    MAX_TARGET_DISTANCE_M,
    MAX_YAW_RATE_RAD_S,
    ConfigError,
    Flag,
    Integer,
    NonNegative,
    Number,
    Positive,
    Text,
    Vec3,
    adapter,
    bounds,
    fail,
    first_non_finite,
    nest,
    param,
    schema,
)
from hexftc.model.vehicle import G_M_S2, Vehicle

DEFAULT_HOME_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich), deg/deg/m
_D2R = math.pi / 180.0
MAX_YAW_RATE_DEG_S = math.degrees(MAX_YAW_RATE_RAD_S)


class ScenarioError(ConfigError):
    """A scenario file is invalid; the message names the field and the value."""


class SensorConfigError(ConfigError):
    """A sensor configuration field is unknown, of the wrong type or out of range."""


# -- the plant's link supervision and fallback landing (docs/failsafes.md) ---------------
class FailsafeConfigError(ConfigError):
    """A `[failsafe]` field is unknown, of the wrong type or out of range."""


@schema(FailsafeConfigError, "failsafe")
class FailsafeConfig:
    """Link supervision and the fallback landing (docs/failsafes.md). Times are wall clock."""

    action: Literal["land", "report"] = param(
        "land",
        'real time, on link loss: "land" (the fallback takes over) or "report" (STATUSTEXT '
        "only; the plant holds the last command)",
    )
    link_loss_timeout_s: Number = param(
        0.3,
        "real time: no valid companion command for longer than this is a link loss "
        "(PX4: COM_OF_LOSS_T)",
        unit="s",
        gt=0,
        le=60,
    )
    recovery_s: Number = param(
        0.5,
        "control returns to the companion after its commands arrived in order, without a gap "
        "over recovery_gap_s, for this long",
        unit="s",
        gt=0,
        le=60,
    )
    recovery_gap_s: Number = param(
        0.1, "largest gap between two commands of a healthy stream", unit="s", gt=0, le=10
    )
    land_detect_s: Number = param(
        1.0,
        "the land detector of every landing (LAND, mission, RTL, this fallback, GPS loss): "
        "ground contact, maybe landed, landed, each held a third of this (PX4 LNDMC_TRIG_TIME)",
        unit="s",
        gt=0,
        le=30,
    )
    land_detect_speed_m_s: Number = param(
        0.25,
        "land detector: vertical speed under this (PX4 LNDMC_Z_VEL_MAX)",
        unit="m/s",
        gt=0,
        le=3,
    )
    lockstep_report_s: Number = param(
        2.0,
        "lockstep: a STATUSTEXT this often while the plant waits for the companion's answer "
        "(then --link-timeout ends the run)",
        unit="s",
        gt=0,
        le=3600,
    )
    target_resend_s: Number = param(
        1.0,
        "real time: the position target in force is resent to the companion this often (and at "
        "once when the companion is heard again after a link loss)",
        unit="s",
        gt=0,
        le=3600,
    )


# -- the plant's navigator (sitl.autopilot.navigator; docs/mavlink.md) -----------------------
class NavSettingsError(ConfigError):
    """A `[navigator]` field is unknown, of the wrong type or out of range."""


@schema(NavSettingsError, "navigator")
class NavSettings:
    """The plant's navigator: speeds, distances and times of takeoffs, missions, returns and
    landings (the PX4 parameter of each is named; the plant serves them over MAVLink PARAM_*
    within these ranges, sitl.autopilot.params)."""

    takeoff_alt_m: Number = param(
        2.5, "takeoff altitude above home (PX4 MIS_TAKEOFF_ALT)", unit="m", ge=0.5, le=100
    )
    cruise_speed_m_s: Number = param(
        2.0,
        "horizontal speed of the carrot (PX4 MPC_XY_CRUISE; 5 on PX4, the FTC controller is "
        "gentler); DO_CHANGE_SPEED sets it",
        unit="m/s",
        ge=0.1,
        le=10,
    )
    climb_speed_m_s: Number = param(
        1.0, "climb speed of the carrot (PX4 MPC_TKO_SPEED)", unit="m/s", ge=0.1, le=5
    )
    descend_speed_m_s: Number = param(
        1.0,
        "descent speed of the carrot outside a landing (PX4 MPC_Z_VEL_MAX_DN)",
        unit="m/s",
        ge=0.1,
        le=5,
    )
    land_speed_m_s: Number = param(
        LAND_SPEED_M_S,
        "descent rate of every landing: the navigator's (LAND, a mission's LAND item, RTL) and "
        "the plant's fallback after a link loss (PX4 MPC_LAND_SPEED, default 0.7); "
        "[failsafe] land_speed_m_s of older files is read as this",
        unit="m/s",
        ge=0.1,
        le=3,
    )
    acceptance_radius_m: Number = param(
        1.0, "a waypoint is reached within this distance (PX4 NAV_ACC_RAD)", unit="m", ge=0.1, le=50
    )
    altitude_acceptance_m: Number = param(
        1.0, "... and this altitude error (PX4 NAV_MC_ALT_RAD)", unit="m", ge=0.1, le=50
    )
    rtl_alt_m: Number = param(
        10.0, "return altitude above home (PX4 RTL_RETURN_ALT)", unit="m", ge=1, le=500
    )
    land_lead_m: Number = param(
        3.0,
        "a landing's target is at most this far below the vehicle (the descent never stops "
        'at a height the navigation may misjudge; docs/failsafes.md "Landing")',
        unit="m",
        ge=0.5,
        le=20,
    )
    disarm_after_land_s: Number = param(
        2.0, "disarm this long after landing (PX4 COM_DISARM_LAND)", unit="s", ge=0, le=60
    )
    target_period_s: Number = param(
        0.1, "the carrot is sent to the companion this often (sim time)", unit="s", ge=0.01, le=10
    )

    def clipped(self, **values) -> NavSettings:
        """A copy with `values` (field -> number) set, each clipped to its field's range (a
        DO_CHANGE_SPEED above the maximum flies at the maximum)."""
        changes = {}
        for key, value in values.items():
            lo, hi = bounds(NavSettings, key)
            changes[key] = min(max(float(value), lo), hi)
        return dataclasses.replace(self, **changes)


# -- sensors ------------------------------------------------------------------------------------
def _sigma(default: float, description: str, unit: str):
    return param(default, description, unit=unit, ge=0)


@schema(SensorConfigError, "sensors")
class SensorConfig:
    """Sensor noise configuration. Sigmas are 1-sigma per axis; units in the names.

    Switches: `noise` (all noise), then per component. A component is active only if `noise`
    and its own switch are both true. Sources of the defaults: docs/sensors.md.
    """

    noise: Flag = param(True, "master switch: false gives exact quantised truth")
    # --- IMU (body FRD) ---
    imu_count: Integer = param(
        2,
        "IMUs on board: 2 (a second, independent one with its own noise draws, sent as "
        "HIGHRES_IMU id 1; the companion votes) or 1 (IMU 0 alone, no vote)",
        ge=1,
        le=2,
    )
    imu_white_noise: Flag = param(True, "IMU white noise on")
    imu_bias_random_walk: Flag = param(True, "IMU bias random walk on")
    imu_turn_on_bias: Flag = param(True, "IMU turn-on bias (drawn once) on")
    accel_noise_density_ug_rthz: NonNegative = _sigma(
        100.0, "accelerometer noise density; ICM-20602 (MPU-6000: 400)", "ug/sqrt(Hz)"
    )
    gyro_noise_density_mdps_rthz: NonNegative = _sigma(
        4.0, "gyro noise density; ICM-20602 (MPU-6000: 5)", "mdps/sqrt(Hz)"
    )
    imu_noise_bandwidth_hz: Positive = param(
        1.0 / (2.0 * 0.003),
        "noise-equivalent bandwidth: half the 333 Hz read rate (a DLPF near Nyquist)",
        unit="Hz",
    )
    accel_bias_random_walk_m_s3_rthz: NonNegative = _sigma(
        6.0e-3, "accelerometer bias random walk (RotorS / PX4 SITL default)", "m/s^3/sqrt(Hz)"
    )
    gyro_bias_random_walk_rad_s2_rthz: NonNegative = _sigma(
        3.8785e-5, "gyro bias random walk (RotorS / PX4 SITL default)", "rad/s^2/sqrt(Hz)"
    )
    accel_turn_on_bias_sigma_m_s2: NonNegative = _sigma(
        0.003 * G_M_S2, "accelerometer turn-on bias left after calibration (3 mg)", "m/s^2"
    )
    gyro_turn_on_bias_sigma_rad_s: NonNegative = _sigma(
        0.1 * _D2R, "gyro turn-on bias left after calibration (0.1 deg/s)", "rad/s"
    )
    # --- AHRS attitude (ZYX Euler) ---
    ahrs_white_noise: Flag = param(True, "AHRS white noise on")
    ahrs_yaw_random_walk: Flag = param(True, "AHRS yaw random walk on")
    ahrs_roll_pitch_sigma_deg: NonNegative = _sigma(0.2, "AHRS roll and pitch white noise", "deg")
    ahrs_yaw_sigma_deg: NonNegative = _sigma(0.5, "AHRS yaw white noise", "deg")
    ahrs_yaw_random_walk_deg_rt_s: NonNegative = _sigma(
        0.05, "AHRS yaw random walk (~0.6 deg after 140 s)", "deg/sqrt(s)"
    )
    # --- GPS ---
    gps_rate_hz: Positive = param(10.0, "GPS fix rate (u-blox M8N/M9N)", unit="Hz")
    gps_latency_s: NonNegative = _sigma(0.1, "delivery time - time of validity", "s")
    gps_white_noise: Flag = param(True, "GPS position white noise on")
    gps_markov_noise: Flag = param(True, "GPS position Gauss-Markov wander on")
    gps_velocity_noise: Flag = param(True, "GPS velocity noise on")
    gps_white_sigma_h_m: NonNegative = _sigma(0.2, "GPS fix-to-fix noise, north and east", "m")
    gps_white_sigma_v_m: NonNegative = _sigma(0.4, "GPS fix-to-fix noise, down", "m")
    gps_markov_sigma_h_m: NonNegative = _sigma(
        0.5, "stationary sigma of the horizontal Gauss-Markov wander", "m"
    )
    gps_markov_sigma_v_m: NonNegative = _sigma(
        1.0, "stationary sigma of the vertical Gauss-Markov wander", "m"
    )
    gps_markov_tau_h_s: Positive = param(200.0, "horizontal wander correlation time", unit="s")
    gps_markov_tau_v_s: Positive = param(200.0, "vertical wander correlation time", unit="s")
    gps_markov_stationary_start: Flag = param(
        True, "the wander starts at a draw of its stationary law (false: at 0)"
    )
    gps_vel_sigma_h_m_s: NonNegative = _sigma(0.05, "GPS velocity noise, horizontal", "m/s")
    gps_vel_sigma_v_m_s: NonNegative = _sigma(0.1, "GPS velocity noise, vertical", "m/s")
    # --- barometer (MS5611-01BA03 at OSR 4096, the Pixhawk barometer) ---
    baro_present: Flag = param(
        True, "barometer on board (false: HIGHRES_IMU carries no pressure, as before)"
    )
    baro_rate_hz: Positive = param(
        50.0, "reading rate (pressure + temperature conversions, 2 x 8.22 ms)", unit="Hz"
    )
    baro_white_noise: Flag = param(True, "barometer white noise on")
    baro_turn_on_bias: Flag = param(True, "barometer offset (drawn once) on")
    baro_drift: Flag = param(True, "barometer offset random walk on")
    baro_noise_pa: NonNegative = _sigma(
        1.2, "pressure white noise: RMS resolution 0.012 mbar at OSR 4096 (~0.10 m)", "Pa"
    )
    baro_turn_on_bias_sigma_pa: NonNegative = _sigma(
        75.0, "offset vs the ISA: datasheet accuracy +-1.5 mbar at 25 C as 2 sigma (~6.5 m)", "Pa"
    )
    baro_drift_pa_rt_s: NonNegative = _sigma(
        0.3,
        "offset random walk: thermal drift (error band +-2.5 mbar over -20..85 C), "
        "~3 Pa (0.26 m) after 100 s",
        "Pa/sqrt(s)",
    )
    baro_resolution_pa: NonNegative = _sigma(
        1.0, "output quantum: compensated pressure in 0.01 mbar (0: none)", "Pa"
    )

    def active(self, switch: str) -> bool:
        """True if noise component `switch` (e.g. 'gps_white_noise') is on."""
        return self.noise and getattr(self, switch)


# -- wind ---------------------------------------------------------------------------------------
@schema(ScenarioError, "wind")
class WindConfig:
    """Arguments of `sitl.wind.Wind` (its seed is derived from the scenario seed)."""

    mean_ned_m_s: Vec3 = param((0.0, 0.0, 0.0), "mean wind, where the air goes, NED", unit="m/s")
    turbulence_sigma_m_s: NonNegative = param(0.0, "Dryden intensity (0: none)", unit="m/s")
    length_scale_m: Positive | None = param(
        None, "absent: MIL-F-8785C low-altitude scales; else a fixed isotropic scale", unit="m"
    )
    min_airspeed_m_s: Positive = param(
        1.0, "floor of the airspeed in the Dryden filter time constants", unit="m/s"
    )


# -- commands and faults ------------------------------------------------------------------------
Coordinate = Annotated[
    float,
    Strict(),
    Field(ge=-MAX_TARGET_DISTANCE_M, le=MAX_TARGET_DISTANCE_M, json_schema_extra={"unit": "m"}),
]
PositionNed = tuple[Coordinate, Coordinate, Coordinate]
Time = Annotated[float, Strict(), Field(ge=0, json_schema_extra={"unit": "s"})]


@schema(ScenarioError)
class PositionCommand:
    """From `t_s` on (s), track `position_ned_m` (m, NED about home) at `yaw_rate_deg_s`."""

    t_s: Time = param(description="from this time on, <= duration_s", unit="s")
    position_ned_m: PositionNed = param(
        description="position to track, NED about home; |n|, |e|, |d| <= MAX_TARGET_DISTANCE_M "
        "(as on the wire)",
        unit="m",
    )
    yaw_rate_deg_s: Number = param(
        0.0,
        "yaw rate command (|r| <= MAX_YAW_RATE_RAD_S, as on the wire)",
        unit="deg/s",
        ge=-MAX_YAW_RATE_DEG_S,
        le=MAX_YAW_RATE_DEG_S,
    )


@schema(ScenarioError)
class FaultEvent:
    """From `t_s` on (s), rotor `rotor` (1..N, the airframe's numbering) has `effectiveness` in
    [0, 1] (lambda_i of the paper: 1 healthy, 0 failed). Events are absolute, not cumulative."""

    t_s: Time = param(description="from this time on, <= duration_s", unit="s")
    rotor: Integer = param(
        description="1..N in the airframe's order (checked against the vehicle's rotors); the "
        "Firefly's: 1 front-right (30 deg), clockwise: 2 right, 3 rear-right, 4 rear-left, "
        "5 left, 6 front-left",
        ge=1,
    )
    effectiveness: Number = param(
        description="lambda_i: 1 healthy, 0 total failure (idle); absolute, not cumulative",
        ge=0,
        le=1,
    )


@schema(ScenarioError)
class MissionStep:
    """One item of the vehicle's mission (uploaded to the plant at start, as a ground station
    would: MISSION_ITEM_INT, altitude above home; `wp list` shows it)."""

    command: Literal["takeoff", "waypoint", "loiter_time", "land", "return"] = param(
        description="NAV_TAKEOFF (climb to -d at the current n, e), NAV_WAYPOINT, "
        "NAV_LOITER_TIME, NAV_LAND (at n, e), NAV_RETURN_TO_LAUNCH"
    )
    position_ned_m: PositionNed = param(
        (0.0, 0.0, 0.0), "position, NED about home (d = -altitude above home)", unit="m"
    )
    hold_s: NonNegative = param(
        0.0, "waypoint: hold time after arrival; loiter_time: loiter time", unit="s", le=86400
    )


SensorName = Literal["gps", "imu", "baro"]
FaultKind = Literal["off", "glitch", "noise", "freeze"]
# kind -> what it needs, per sensor ("off" of the IMU is refused: HIGHRES_IMU paces the loop)
_FAULT_PARAMS = {
    ("gps", "glitch"): ("offset_ned_m",),
    ("baro", "glitch"): ("offset_m",),
    ("imu", "glitch"): ("accel_offset_frd_m_s2", "gyro_offset_frd_rad_s"),  # one or both
    ("gps", "noise"): ("noise_scale",),
    ("baro", "noise"): ("noise_scale",),
    ("imu", "noise"): ("noise_scale",),
}
FAULT_PARAM_NAMES = (
    "offset_ned_m",
    "offset_m",
    "accel_offset_frd_m_s2",
    "gyro_offset_frd_rad_s",
    "noise_scale",
)
Offset = Annotated[float, Strict(), Field(ge=-1000.0, le=1000.0)]
AccelOffset = Annotated[float, Strict(), Field(ge=-100.0, le=100.0)]
GyroOffset = Annotated[float, Strict(), Field(ge=-10.0, le=10.0)]


@schema(ScenarioError)
class SensorFault:
    """From `t_s` (s) for `duration_s` (absent: to the end), sensor `sensor` has fault `kind`.

    Kinds: "off" (gps: no fixes; baro: no readings; not for the imu, whose HIGHRES_IMU paces
    the loop), "glitch" (an offset added to what the sensor reports: gps `offset_ned_m`, baro
    `offset_m`, imu `accel_offset_frd_m_s2` and/or `gyro_offset_frd_rad_s`), "noise" (white
    noise times `noise_scale`), "freeze" (the last values repeated with new time stamps).
    Applied by `sitl.sensors.SensorSuite` at its sample times; two windows of one sensor (one
    IMU instance) must not overlap."""

    t_s: Time = param(description="start, <= duration_s", unit="s")
    sensor: SensorName = param(description='"gps", "imu" or "baro"')
    kind: FaultKind = param(description='"off", "glitch", "noise" or "freeze" (see below)')
    instance: Integer = param(
        0, "imu: which IMU, 0 (the primary) or 1 (the second); other sensors: 0", ge=0, le=1
    )
    duration_s: Positive | None = param(None, "length of the window; absent: to the end", unit="s")
    offset_ned_m: tuple[Offset, Offset, Offset] | None = param(
        None, "gps glitch: added to the position of every fix taken in the window", unit="m"
    )
    offset_m: Offset | None = param(
        None, "baro glitch: added to the pressure altitude (+ reads higher)", unit="m"
    )
    accel_offset_frd_m_s2: tuple[AccelOffset, AccelOffset, AccelOffset] | None = param(
        None, "imu glitch: added to the specific force", unit="m/s^2"
    )
    gyro_offset_frd_rad_s: tuple[GyroOffset, GyroOffset, GyroOffset] | None = param(
        None, "imu glitch: added to the angular rate", unit="rad/s"
    )
    noise_scale: NonNegative | None = param(
        None, "noise: factor on the sensor's white-noise sigmas", le=1000
    )

    @model_validator(mode="after")
    def _kind_params(self):
        if self.instance != 0 and self.sensor != "imu":
            fail(("instance",), self.instance, f"{self.sensor} has one instance (0)")
        if self.sensor == "imu" and self.kind == "off":
            fail(("kind",), self.kind, "not for the imu (HIGHRES_IMU paces the loop): use freeze")
        need = _FAULT_PARAMS.get((self.sensor, self.kind), ())
        for name in FAULT_PARAM_NAMES:
            v = getattr(self, name)
            if v is not None and name not in need:
                fail((name,), v, f"not a parameter of {self.sensor} {self.kind}")
        if need and all(getattr(self, n) is None for n in need):
            what = " and/or ".join(need)
            fail(("kind",), self.kind, f"{self.sensor} {self.kind} needs {what}")
        return self

    @property
    def params(self) -> dict:
        """The kind's parameters that are set (name -> value)."""
        return {n: getattr(self, n) for n in FAULT_PARAM_NAMES if getattr(self, n) is not None}

    def end_s(self, run_end_s: float = math.inf) -> float:
        """End of the window (s): t_s + duration_s, or run_end_s when it lasts to the end."""
        return run_end_s if self.duration_s is None else self.t_s + self.duration_s


# -- the scenario -------------------------------------------------------------------------------
Latitude = Annotated[
    float, Strict(), Field(ge=-90, le=90, json_schema_extra={"unit": "deg"}, title="lat")
]
Longitude = Annotated[
    float, Strict(), Field(ge=-180, le=180, json_schema_extra={"unit": "deg"}, title="lon")
]
Altitude = Annotated[float, Strict(), Field(json_schema_extra={"unit": "m"}, title="alt")]


@schema(ScenarioError)
class Scenario:
    """A validated scenario. Times in s, positions NED about `home_lla` in m, angles in deg.

    `commands` and `faults` are sorted by time (faults stably: events at one time keep file
    order); indices in error messages are positions in the file, before sorting.
    """

    name: Text = param(description="scenario name", min_length=1, shown_default="file stem")
    duration_s: Number = param(description="simulated time", unit="s", gt=0, le=MAX_DURATION_S)
    seed: Integer = param(0, "master seed (plant, wind and sensors derive theirs from it)", ge=0)
    description: Text = param("", "free text")
    home_lla: tuple[Latitude, Longitude, Altitude] = param(
        DEFAULT_HOME_LLA,
        "WGS-84 origin of NED [lat, lon, alt above the ellipsoid] (PX4 SITL's home)",
        unit="deg, deg, m",
    )
    initial_position_ned_m: PositionNed = param(
        (0.0, 0.0, 0.0), "start position; d = -height above home", unit="m"
    )
    initial_yaw_deg: Number = param(0.0, "start heading, clockwise from north", unit="deg")
    vehicle: Vehicle = param(
        default_factory=Vehicle, description="overrides of the vehicle (table below)"
    )
    sensors: SensorConfig = param(
        default_factory=SensorConfig, description="overrides of the sensor models (docs/sensors.md)"
    )
    wind: WindConfig = param(default_factory=WindConfig, description="wind (table below)")
    commands: tuple[PositionCommand, ...] = param(
        (), "position commands ([[commands]], table below); two at one time are refused"
    )
    faults: tuple[FaultEvent, ...] = param(
        (),
        "rotor effectiveness events ([[faults]], table below); one rotor twice at one time "
        "is refused",
    )
    armed: Flag = param(
        True,
        "start armed (motors follow the companion); false: disarmed on the ground "
        "(initial d = 0), motors at zero until a ground station or mission_start_s arms",
    )
    mission: tuple[MissionStep, ...] = param(
        (), "the vehicle's mission ([[mission]], table below); flown in Mission mode"
    )
    mission_start_s: Time | None = param(
        None,
        "at this time arm and start the mission (no mission: take off to MIS_TAKEOFF_ALT); "
        "absent: a ground station does it",
        unit="s",
    )
    sensor_faults: tuple[SensorFault, ...] = param(
        (),
        "sensor fault windows ([[sensor_faults]], table below); overlapping windows of one "
        "sensor (one IMU) are refused",
    )
    failsafe: FailsafeConfig = param(
        default_factory=FailsafeConfig,
        description="link supervision and the plant's fallback landing (docs/failsafes.md)",
    )
    navigator: NavSettings = param(
        default_factory=NavSettings,
        description="the plant's navigator: takeoff, cruise, climb and land speeds, "
        "acceptance radii (docs/mavlink.md)",
    )
    controller: dict[str, Any] = param(
        default_factory=dict,
        description="controller settings, validated by the controller's schema before any "
        "process starts (docs/configuration.md); NaN / inf refused here",
    )
    source: str | None = param(
        None, "path of the file it was loaded from (set by load_scenario)", internal=True
    )

    @model_validator(mode="before")
    @classmethod
    def _one_land_speed(cls, data):
        """`[failsafe] land_speed_m_s` (files written before the one land speed) is
        `[navigator] land_speed_m_s`: the same setting, named once."""
        failsafe = data.get("failsafe") if isinstance(data, dict) else None
        if not (isinstance(failsafe, dict) and "land_speed_m_s" in failsafe):
            return data
        nav = data.get("navigator", {})
        if not isinstance(nav, dict):
            return data  # refused as "must be a table" below
        value = failsafe["land_speed_m_s"]
        if "land_speed_m_s" in nav and nav["land_speed_m_s"] != value:
            fail(
                ("failsafe", "land_speed_m_s"),
                value,
                f"is navigator.land_speed_m_s (one land speed) = {nav['land_speed_m_s']!r}; "
                "set it there only",
            )
        try:
            adapter(NavSettings).validate_python({"land_speed_m_s": value})
        except ValidationError as exc:
            nest(exc, NavSettings, ("failsafe",))
        rest = {k: v for k, v in failsafe.items() if k != "land_speed_m_s"}
        return {**data, "failsafe": rest, "navigator": {**nav, "land_speed_m_s": value}}

    @model_validator(mode="after")
    def _timeline(self):
        hit = first_non_finite(self.controller, ("controller",))
        if hit is not None:
            fail(*hit, "must be finite")
        if self.initial_position_ned_m[2] > 0.0:  # the plant's ground is d = 0
            d = self.initial_position_ned_m[2]
            fail(("initial_position_ned_m", 2), d, "must be <= 0 (above the ground; NED d is down)")
        seen: dict = {}
        for i, c in enumerate(self.commands):
            if c.t_s > self.duration_s:
                fail(("commands", i, "t_s"), c.t_s, f"is beyond duration_s = {self.duration_s!r}")
            if c.t_s in seen:
                fail(("commands", i, "t_s"), c.t_s, f"same time as commands[{seen[c.t_s]}]")
            seen[c.t_s] = i
        seen = {}
        n = self.vehicle.n_rotors
        for i, f in enumerate(self.faults):
            if not 1 <= f.rotor <= n:
                fail(("faults", i, "rotor"), f.rotor, f"must be 1..{n} (the vehicle's rotors)")
            if f.t_s > self.duration_s:
                fail(("faults", i, "t_s"), f.t_s, f"is beyond duration_s = {self.duration_s!r}")
            if (f.t_s, f.rotor) in seen:
                fail(
                    ("faults", i, "t_s"),
                    f.t_s,
                    f"rotor {f.rotor} already has faults[{seen[f.t_s, f.rotor]}]",
                )
            seen[f.t_s, f.rotor] = i
        if not self.armed and self.initial_position_ned_m[2] != 0.0:
            fail(
                ("armed",),
                self.armed,
                "a disarmed start needs initial_position_ned_m on the ground (d = 0)",
            )
        if self.mission_start_s is not None and self.mission_start_s > self.duration_s:
            fail(("mission_start_s",), self.mission_start_s, "is beyond duration_s")
        last: dict = {}
        order = sorted(range(len(self.sensor_faults)), key=lambda i: self.sensor_faults[i].t_s)
        for i in order:
            f = self.sensor_faults[i]
            if f.t_s > self.duration_s:
                where = ("sensor_faults", i, "t_s")
                fail(where, f.t_s, f"is beyond duration_s = {self.duration_s!r}")
            if f.sensor == "imu" and f.instance >= self.sensors.imu_count:
                where = ("sensor_faults", i, "instance")
                fail(where, f.instance, f"sensors.imu_count = {self.sensors.imu_count}")
            unit = (f.sensor, f.instance)
            j = last.get(unit)
            if j is not None and self.sensor_faults[j].end_s() > f.t_s:
                what = f"{f.sensor} {f.instance}" if f.sensor == "imu" else f.sensor
                fail(
                    ("sensor_faults", i, "t_s"),
                    f.t_s,
                    f"{what} already has sensor_faults[{j}] then",
                )
            last[unit] = i
        commands = tuple(sorted(self.commands, key=lambda c: c.t_s))
        faults = tuple(sorted(self.faults, key=lambda f: f.t_s))
        object.__setattr__(self, "commands", commands)
        object.__setattr__(self, "faults", faults)
        object.__setattr__(self, "sensor_faults", tuple(self.sensor_faults[i] for i in order))
        # Timeline helpers (not fields: recomputed by every construction, dataclasses.replace too)
        object.__setattr__(self, "_cmd_t", tuple(c.t_s for c in commands))
        object.__setattr__(self, "_hold", PositionCommand(0.0, self.initial_position_ned_m, 0.0))
        lam = [1.0] * n
        eff_t, eff = [], []
        for f in faults:
            lam[f.rotor - 1] = f.effectiveness
            if eff_t and eff_t[-1] == f.t_s:
                eff[-1] = tuple(lam)
            else:
                eff_t.append(f.t_s)
                eff.append(tuple(lam))
        object.__setattr__(self, "_eff_t", tuple(eff_t))
        object.__setattr__(self, "_eff", tuple(eff))
        return self

    def command_at(self, t_s: float) -> PositionCommand:
        """The latest command with t <= t_s; before the first one: hold the initial position
        with yaw rate 0 (a command with t_s = 0)."""
        k = bisect.bisect_right(self._cmd_t, t_s)
        return self._hold if k == 0 else self.commands[k - 1]

    def effectiveness_at(self, t_s: float) -> tuple[float, ...]:
        """True rotor effectiveness (lambda_1..lambda_N) at t_s, after all faults with t <= t_s."""
        k = bisect.bisect_right(self._eff_t, t_s)
        return (1.0,) * self.vehicle.n_rotors if k == 0 else self._eff[k - 1]
