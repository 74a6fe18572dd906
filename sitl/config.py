"""The plant side's configuration schemas: sensors, wind, commands, faults and the scenario.

Each class is a frozen pydantic dataclass (`hexftc.model.config.schema`): type, unit, range,
default and description of every field in one place; validation, error messages
(`faults[2].rotor = 7: must be 1..6`) and the tables of docs/scenarios.md and docs/sensors.md
(`tools/config_docs.py`) are generated from them. `sitl.scenario.load_scenario` reads a TOML
file into a `Scenario`. The `[controller]` table is kept as a dict: the plant side never imports
the controller; `hexftc.control.config.controller_config` validates it.
"""

from __future__ import annotations

import bisect
import math
from typing import Annotated, Any

from pydantic import Field, Strict, model_validator

from hexftc.model.config import (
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
    fail,
    first_non_finite,
    param,
    schema,
)
from hexftc.model.vehicle import G_M_S2, N_ROTORS, Vehicle
from sitl.fallback import FailsafeConfig

DEFAULT_HOME_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich), deg/deg/m
_D2R = math.pi / 180.0
MAX_YAW_RATE_DEG_S = math.degrees(MAX_YAW_RATE_RAD_S)


class ScenarioError(ConfigError):
    """A scenario file is invalid; the message names the field and the value."""


class SensorConfigError(ConfigError):
    """A sensor configuration field is unknown, of the wrong type or out of range."""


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
    """From `t_s` on (s), rotor `rotor` (1..6, paper numbering) has `effectiveness` in [0, 1]
    (lambda_i of the paper: 1 healthy, 0 failed). Events are absolute, not cumulative."""

    t_s: Time = param(description="from this time on, <= duration_s", unit="s")
    rotor: Integer = param(
        description="paper numbering: 1 front-right (30 deg), clockwise: 2 right, 3 rear-right, "
        "4 rear-left, 5 left, 6 front-left",
        ge=1,
        le=N_ROTORS,
    )
    effectiveness: Number = param(
        description="lambda_i: 1 healthy, 0 total failure (idle); absolute, not cumulative",
        ge=0,
        le=1,
    )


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
    failsafe: FailsafeConfig = param(
        default_factory=FailsafeConfig,
        description="link supervision and the plant's fallback landing (docs/failsafes.md)",
    )
    controller: dict[str, Any] = param(
        default_factory=dict,
        description="controller settings, validated by the controller's schema before any "
        "process starts (docs/configuration.md); NaN / inf refused here",
    )
    source: str | None = param(
        None, "path of the file it was loaded from (set by load_scenario)", internal=True
    )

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
        for i, f in enumerate(self.faults):
            if f.t_s > self.duration_s:
                fail(("faults", i, "t_s"), f.t_s, f"is beyond duration_s = {self.duration_s!r}")
            if (f.t_s, f.rotor) in seen:
                fail(
                    ("faults", i, "t_s"),
                    f.t_s,
                    f"rotor {f.rotor} already has faults[{seen[f.t_s, f.rotor]}]",
                )
            seen[f.t_s, f.rotor] = i
        commands = tuple(sorted(self.commands, key=lambda c: c.t_s))
        faults = tuple(sorted(self.faults, key=lambda f: f.t_s))
        object.__setattr__(self, "commands", commands)
        object.__setattr__(self, "faults", faults)
        # Timeline helpers (not fields: recomputed by every construction, dataclasses.replace too)
        object.__setattr__(self, "_cmd_t", tuple(c.t_s for c in commands))
        object.__setattr__(self, "_hold", PositionCommand(0.0, self.initial_position_ned_m, 0.0))
        lam = [1.0] * N_ROTORS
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
        """True rotor effectiveness (lambda_1..lambda_6) at t_s, after all faults with t <= t_s."""
        k = bisect.bisect_right(self._eff_t, t_s)
        return (1.0,) * N_ROTORS if k == 0 else self._eff[k - 1]
