"""Scenarios: what to fly and what breaks when, as TOML files (stdlib `tomllib`).

`load_scenario(path)` / `parse_scenario(dict)` give a validated, immutable `Scenario`. Every
mistake raises `ScenarioError` naming the field and its value (`faults[2].rotor = 7: must be
1..6`). The file format, with every key, type, unit and default, is in docs/scenarios.md.
"""

from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hexftc.model.vehicle import N_ROTORS, Vehicle, VehicleError
from sitl.sensors import SensorConfig, SensorConfigError

DEFAULT_HOME_LLA = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich), deg/deg/m
PAPER_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.toml"


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class PositionCommand:
    """From `t_s` on (s), track `position_ned_m` (m, NED about home) at `yaw_rate_deg_s`."""

    t_s: float
    position_ned_m: tuple[float, float, float]
    yaw_rate_deg_s: float = 0.0


@dataclass(frozen=True)
class FaultEvent:
    """From `t_s` on (s), rotor `rotor` (1..6, paper numbering) has `effectiveness` in [0, 1]
    (lambda_i of the paper: 1 healthy, 0 failed). Events are absolute, not cumulative."""

    t_s: float
    rotor: int
    effectiveness: float


@dataclass(frozen=True)
class WindConfig:
    """Arguments of `sitl.wind.Wind` (its seed is derived from the scenario seed).

    mean_ned_m_s: mean wind, where the air goes, NED, m/s. turbulence_sigma_m_s: Dryden
    intensity, m/s (0: none). length_scale_m: None for the MIL-F-8785C low-altitude form, or
    a fixed isotropic scale, m. min_airspeed_m_s: floor of the airspeed in the filter time
    constants, m/s.
    """

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_sigma_m_s: float = 0.0
    length_scale_m: float | None = None
    min_airspeed_m_s: float = 1.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Times in s, positions NED about `home_lla` in m, angles in deg."""

    name: str
    duration_s: float
    seed: int = 0
    description: str = ""
    home_lla: tuple[float, float, float] = DEFAULT_HOME_LLA  # lat_deg, lon_deg, alt_m
    initial_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_deg: float = 0.0
    vehicle: Vehicle = field(default_factory=Vehicle)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    commands: tuple[PositionCommand, ...] = ()  # sorted by t_s
    faults: tuple[FaultEvent, ...] = ()  # sorted by t_s (stable)
    controller: dict = field(default_factory=dict)  # passed through to the controller
    source: str | None = None  # path of the file it was loaded from
    _cmd_t: tuple = field(init=False, repr=False, compare=False)
    _eff_t: tuple = field(init=False, repr=False, compare=False)
    _eff: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_cmd_t", tuple(c.t_s for c in self.commands))
        lam = [1.0] * N_ROTORS
        eff_t, eff = [], []
        for f in self.faults:
            lam[f.rotor - 1] = f.effectiveness
            if eff_t and eff_t[-1] == f.t_s:
                eff[-1] = tuple(lam)
            else:
                eff_t.append(f.t_s)
                eff.append(tuple(lam))
        object.__setattr__(self, "_eff_t", tuple(eff_t))
        object.__setattr__(self, "_eff", tuple(eff))

    def command_at(self, t_s: float) -> PositionCommand:
        """The latest command with t <= t_s; before the first one: hold the initial position
        with yaw rate 0 (a command with t_s = 0)."""
        k = bisect.bisect_right(self._cmd_t, t_s)
        if k == 0:
            return PositionCommand(0.0, self.initial_position_ned_m, 0.0)
        return self.commands[k - 1]

    def effectiveness_at(self, t_s: float) -> tuple[float, ...]:
        """True rotor effectiveness (lambda_1..lambda_6) at t_s, after all faults with t <= t_s."""
        k = bisect.bisect_right(self._eff_t, t_s)
        return (1.0,) * N_ROTORS if k == 0 else self._eff[k - 1]


# -- parsing ------------------------------------------------------------------------------------
_TOP_KEYS = (
    "name",
    "description",
    "duration_s",
    "seed",
    "home_lla",
    "initial_position_ned_m",
    "initial_yaw_deg",
    "vehicle",
    "sensors",
    "wind",
    "commands",
    "faults",
    "controller",
)
_WIND_KEYS = ("mean_ned_m_s", "turbulence_sigma_m_s", "length_scale_m", "min_airspeed_m_s")
_COMMAND_KEYS = ("t_s", "position_ned_m", "yaw_rate_deg_s")
_FAULT_KEYS = ("t_s", "rotor", "effectiveness")


def _fail(path: str, value, why: str):
    raise ScenarioError(f"{path} = {value!r}: {why}")


def _check_finite_everywhere(value, path: str) -> None:
    """NaN / inf anywhere in the raw data (TOML allows nan and inf literals)."""
    if isinstance(value, float) and not math.isfinite(value):
        _fail(path, value, "must be finite")
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_finite_everywhere(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite_everywhere(v, f"{path}[{i}]")


def _no_unknown_keys(table: dict, known: tuple, path: str) -> None:
    for k in table:
        if k not in known:
            where = f"{path}.{k}" if path else k
            raise ScenarioError(f"{where} = {table[k]!r}: unknown key (known: {', '.join(known)})")


def _table(value, path: str) -> dict:
    if not isinstance(value, dict):
        _fail(path, value, "must be a table")
    return value


def _number(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, value, "must be a number")
    return float(value)


def _time(value, path: str, duration_s: float) -> float:
    t = _number(value, path)
    if t < 0.0:
        _fail(path, value, "must be >= 0 s")
    if t > duration_s:
        _fail(path, value, f"is beyond duration_s = {duration_s!r}")
    return t


def _vec3(value, path: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        _fail(path, value, "must be a list of 3 numbers")
    return tuple(_number(x, f"{path}[{i}]") for i, x in enumerate(value))


def parse_scenario(data: dict, name: str | None = None, source: str | None = None) -> Scenario:
    """A validated Scenario from a TOML-like dict. `name` is used if the data has none."""
    data = _table(data, "scenario")
    _check_finite_everywhere(data, "")
    _no_unknown_keys(data, _TOP_KEYS, "")

    name = data.get("name", name)
    if not isinstance(name, str) or not name:
        _fail("name", name, "must be a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        _fail("description", description, "must be a string")

    if "duration_s" not in data:
        raise ScenarioError("duration_s: missing (required, s)")
    duration_s = _number(data["duration_s"], "duration_s")
    if duration_s <= 0.0:
        _fail("duration_s", data["duration_s"], "must be > 0 s")

    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        _fail("seed", seed, "must be a non-negative integer")

    home = _vec3(data.get("home_lla", list(DEFAULT_HOME_LLA)), "home_lla")
    if not -90.0 <= home[0] <= 90.0:
        _fail("home_lla[0]", data["home_lla"][0], "latitude must be within +-90 deg")
    if not -180.0 <= home[1] <= 180.0:
        _fail("home_lla[1]", data["home_lla"][1], "longitude must be within +-180 deg")

    p0 = _vec3(data.get("initial_position_ned_m", [0.0, 0.0, 0.0]), "initial_position_ned_m")
    yaw0 = _number(data.get("initial_yaw_deg", 0.0), "initial_yaw_deg")

    try:
        vehicle = Vehicle.from_overrides(_table(data.get("vehicle", {}), "vehicle"))
    except VehicleError as e:
        raise ScenarioError(str(e)) from e
    try:
        sensors = SensorConfig.from_overrides(_table(data.get("sensors", {}), "sensors"))
    except SensorConfigError as e:
        raise ScenarioError(str(e)) from e

    wind = _parse_wind(_table(data.get("wind", {}), "wind"))
    commands = _parse_commands(data.get("commands", []), duration_s)
    faults = _parse_faults(data.get("faults", []), duration_s)
    controller = _table(data.get("controller", {}), "controller")

    return Scenario(
        name=name,
        duration_s=duration_s,
        seed=seed,
        description=description,
        home_lla=home,
        initial_position_ned_m=p0,
        initial_yaw_deg=yaw0,
        vehicle=vehicle,
        sensors=sensors,
        wind=wind,
        commands=commands,
        faults=faults,
        controller=dict(controller),
        source=source,
    )


def _parse_wind(w: dict) -> WindConfig:
    _no_unknown_keys(w, _WIND_KEYS, "wind")
    mean = _vec3(w.get("mean_ned_m_s", [0.0, 0.0, 0.0]), "wind.mean_ned_m_s")
    sigma = _number(w.get("turbulence_sigma_m_s", 0.0), "wind.turbulence_sigma_m_s")
    if sigma < 0.0:
        _fail("wind.turbulence_sigma_m_s", w["turbulence_sigma_m_s"], "must be >= 0")
    length = w.get("length_scale_m")
    if length is not None:
        length = _number(length, "wind.length_scale_m")
        if length <= 0.0:
            _fail("wind.length_scale_m", w["length_scale_m"], "must be > 0 (or absent)")
    v_min = _number(w.get("min_airspeed_m_s", 1.0), "wind.min_airspeed_m_s")
    if v_min <= 0.0:
        _fail("wind.min_airspeed_m_s", w["min_airspeed_m_s"], "must be > 0")
    return WindConfig(mean, sigma, length, v_min)


def _list_of_tables(value, path: str) -> list:
    if not isinstance(value, list):
        _fail(path, value, "must be an array of tables ([[" + path + "]])")
    for i, item in enumerate(value):
        _table(item, f"{path}[{i}]")
    return value


def _parse_commands(raw, duration_s: float) -> tuple[PositionCommand, ...]:
    out, seen = [], {}
    for i, c in enumerate(_list_of_tables(raw, "commands")):
        path = f"commands[{i}]"
        _no_unknown_keys(c, _COMMAND_KEYS, path)
        for key in ("t_s", "position_ned_m"):
            if key not in c:
                raise ScenarioError(f"{path}.{key}: missing")
        t = _time(c["t_s"], f"{path}.t_s", duration_s)
        if t in seen:
            _fail(f"{path}.t_s", c["t_s"], f"same time as commands[{seen[t]}]")
        seen[t] = i
        pos = _vec3(c["position_ned_m"], f"{path}.position_ned_m")
        rate = _number(c.get("yaw_rate_deg_s", 0.0), f"{path}.yaw_rate_deg_s")
        out.append(PositionCommand(t, pos, rate))
    return tuple(sorted(out, key=lambda c: c.t_s))


def _parse_faults(raw, duration_s: float) -> tuple[FaultEvent, ...]:
    out, seen = [], {}
    for i, f in enumerate(_list_of_tables(raw, "faults")):
        path = f"faults[{i}]"
        _no_unknown_keys(f, _FAULT_KEYS, path)
        for key in _FAULT_KEYS:
            if key not in f:
                raise ScenarioError(f"{path}.{key}: missing")
        t = _time(f["t_s"], f"{path}.t_s", duration_s)
        rotor = f["rotor"]
        if isinstance(rotor, bool) or not isinstance(rotor, int):
            _fail(f"{path}.rotor", rotor, "must be an integer 1..6")
        if not 1 <= rotor <= N_ROTORS:
            _fail(f"{path}.rotor", rotor, "must be 1..6")
        eff = _number(f["effectiveness"], f"{path}.effectiveness")
        if not 0.0 <= eff <= 1.0:
            _fail(f"{path}.effectiveness", f["effectiveness"], "must be within 0..1")
        if (t, rotor) in seen:
            _fail(f"{path}.t_s", f["t_s"], f"rotor {rotor} already has faults[{seen[t, rotor]}]")
        seen[t, rotor] = i
        out.append(FaultEvent(t, rotor, eff))
    return tuple(sorted(out, key=lambda f: f.t_s))


def load_scenario(path=None) -> Scenario:
    """Read and validate a scenario TOML file (None: the paper's); the name defaults to the
    file's stem."""
    p = Path(PAPER_SCENARIO if path is None else path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{p}: not valid TOML: {e}") from e
    except OSError as e:
        raise ScenarioError(f"{p}: cannot read: {e.strerror}") from e
    try:
        return parse_scenario(data, name=p.stem, source=str(p))
    except ScenarioError as e:
        raise ScenarioError(f"{p}: {e}") from e
