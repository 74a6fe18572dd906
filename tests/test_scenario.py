"""Scenario files: parsing, validation messages, timeline helpers, the shipped scenarios."""

import copy
import math
from pathlib import Path

import pytest

from hexftc.model.vehicle import Vehicle
from hexftc.scenario import (
    FaultEvent,
    PositionCommand,
    ScenarioError,
    load_scenario,
    parse_scenario,
)
from sitl.sensors import SensorConfig

SCENARIOS = Path(__file__).resolve().parent.parent / "sitl" / "scenarios"

BASE = {
    "name": "t",
    "duration_s": 30.0,
    "seed": 3,
    "home_lla": [48.0, 11.0, 600.0],
    "initial_position_ned_m": [0.0, 0.0, -10.0],
    "initial_yaw_deg": 30.0,
    "vehicle": {"mass_kg": 1.6},
    "sensors": {"gps_rate_hz": 5.0},
    "wind": {"mean_ned_m_s": [1.0, 0.0, 0.0], "turbulence_sigma_m_s": 0.5},
    "controller": {"allocator": "paper", "nested": {"x": 1}},
    "commands": [
        {"t_s": 20.0, "position_ned_m": [3.0, 0.0, -10.0]},
        {"t_s": 10.0, "position_ned_m": [0.0, 2.0, -12.0], "yaw_rate_deg_s": 5.0},
    ],
    "faults": [
        {"t_s": 15.0, "rotor": 3, "effectiveness": 1.0},
        {"t_s": 5.0, "rotor": 3, "effectiveness": 0.3},
        {"t_s": 5.0, "rotor": 6, "effectiveness": 0.5},
    ],
}


def with_change(path, value):
    """BASE with data[path] = value (path a tuple of keys / indices); value DELETE removes."""
    d = copy.deepcopy(BASE)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


DELETE = object()


def test_parse_full_scenario():
    s = parse_scenario(copy.deepcopy(BASE))
    assert s.name == "t" and s.duration_s == 30.0 and s.seed == 3
    assert s.home_lla == (48.0, 11.0, 600.0)
    assert s.initial_position_ned_m == (0.0, 0.0, -10.0) and s.initial_yaw_deg == 30.0
    assert isinstance(s.vehicle, Vehicle) and s.vehicle.mass_kg == 1.6
    assert s.vehicle.arm_length_m == Vehicle().arm_length_m
    assert isinstance(s.sensors, SensorConfig) and s.sensors.gps_rate_hz == 5.0
    assert s.wind.mean_ned_m_s == (1.0, 0.0, 0.0) and s.wind.turbulence_sigma_m_s == 0.5
    assert s.controller == {"allocator": "paper", "nested": {"x": 1}}  # untouched
    assert [c.t_s for c in s.commands] == [10.0, 20.0]  # sorted
    assert [(f.t_s, f.rotor) for f in s.faults] == [(5.0, 3), (5.0, 6), (15.0, 3)]  # stable
    assert s.source is None


def test_defaults():
    s = parse_scenario({"duration_s": 1}, name="x")
    assert s.name == "x" and s.duration_s == 1.0 and isinstance(s.duration_s, float)
    assert s.seed == 0 and s.commands == () and s.faults == () and s.controller == {}
    assert s.sensors == SensorConfig() and s.vehicle == Vehicle()
    assert s.command_at(0.5) == PositionCommand(0.0, (0.0, 0.0, 0.0), 0.0)


def test_command_at():
    s = parse_scenario(copy.deepcopy(BASE))
    hold = s.command_at(9.999)
    assert hold.position_ned_m == s.initial_position_ned_m and hold.yaw_rate_deg_s == 0.0
    assert s.command_at(10.0) == PositionCommand(10.0, (0.0, 2.0, -12.0), 5.0)
    assert s.command_at(19.9).t_s == 10.0
    assert s.command_at(20.0).position_ned_m == (3.0, 0.0, -10.0)
    assert s.command_at(1e9).t_s == 20.0


def test_effectiveness_at():
    s = parse_scenario(copy.deepcopy(BASE))
    assert s.effectiveness_at(4.99) == (1.0,) * 6
    assert s.effectiveness_at(5.0) == (1.0, 1.0, 0.3, 1.0, 1.0, 0.5)
    assert s.effectiveness_at(15.0) == (1.0, 1.0, 1.0, 1.0, 1.0, 0.5)  # events are absolute


@pytest.mark.parametrize(
    "path, value, message",
    [
        # unknown keys at every level
        (("colour",), "red", "colour = 'red': unknown key"),
        (("wind", "gust"), 3.0, "wind.gust = 3.0: unknown key"),
        (("commands", 1, "yaw"), 0.0, "commands[1].yaw = 0.0: unknown key"),
        (("faults", 2, "motor"), 3, "faults[2].motor = 3: unknown key"),
        (("vehicle", "mass"), 1.0, "vehicle.mass = 1.0: unknown key (known: mass_kg, "),
        (("sensors", "gps_hz"), 5.0, "sensors.gps_hz = 5.0: unknown key"),
        # wrong types (bool is not a number)
        (("duration_s",), True, "duration_s = True: must be a number"),
        (("duration_s",), "30", "duration_s = '30': must be a number"),
        (("seed",), 1.5, "seed = 1.5: must be an integer >= 0"),
        (("seed",), -1, "seed = -1: must be >= 0"),
        (("faults", 0, "rotor"), 3.0, "faults[0].rotor = 3.0: must be an integer >= 1"),
        (("faults", 0, "rotor"), True, "faults[0].rotor = True: must be an integer"),
        (("faults", 1, "effectiveness"), False, "faults[1].effectiveness = False: must be a num"),
        (("initial_yaw_deg",), [30], "initial_yaw_deg = [30]: must be a number"),
        (("vehicle", "mass_kg"), True, "vehicle.mass_kg = True: must be a number"),
        (("sensors", "noise"), 0, "sensors.noise = 0: must be true/false"),
        (("wind",), 3.0, "wind = 3.0: must be a table"),
        (("controller",), "paper", "controller = 'paper': must be a table"),
        (("commands",), {"t_s": 1}, "commands = {'t_s': 1}: must be an array of tables"),
        (("name",), 5, "name = 5: must be a string"),
        # rotor and effectiveness ranges
        (("faults", 2, "rotor"), 7, "faults[2].rotor = 7: must be 1..6"),
        (("faults", 2, "rotor"), 0, "faults[2].rotor = 0: must be >= 1"),
        (("faults", 1, "effectiveness"), 1.5, "faults[1].effectiveness = 1.5: must be within 0..1"),
        (("faults", 1, "effectiveness"), -0.1, "faults[1].effectiveness = -0.1: must be within"),
        # times
        (("faults", 0, "t_s"), -1.0, "faults[0].t_s = -1.0: must be >= 0 s"),
        (("commands", 0, "t_s"), 31.0, "commands[0].t_s = 31.0: is beyond duration_s = 30.0"),
        (("faults", 0, "t_s"), math.inf, "faults[0].t_s = inf: must be finite"),
        (("commands", 1, "t_s"), 20.0, "commands[1].t_s = 20.0: same time as commands[0]"),
        (("faults", 0, "t_s"), 5.0, "faults[1].t_s = 5.0: rotor 3 already has faults[0]"),
        (("faults", 0, "t_s"), DELETE, "faults[0].t_s: missing"),
        (("commands", 0, "position_ned_m"), DELETE, "commands[0].position_ned_m: missing"),
        # NaN / inf anywhere
        (("home_lla", 2), math.nan, "home_lla[2] = nan: must be finite"),
        (("vehicle", "mass_kg"), math.inf, "vehicle.mass_kg = inf: must be finite"),
        (("controller", "nested", "x"), -math.inf, "controller.nested.x = -inf: must be finite"),
        (("commands", 1, "position_ned_m", 0), math.nan, "commands[1].position_ned_m[0] = nan"),
        (("wind", "turbulence_sigma_m_s"), math.nan, "wind.turbulence_sigma_m_s = nan"),
        # duration
        (("duration_s",), 0.0, "duration_s = 0.0: must be > 0 s"),
        (("duration_s",), -5, "duration_s = -5: must be > 0 s"),
        (("duration_s",), DELETE, "duration_s: missing"),
        # 3-vectors
        (("initial_position_ned_m",), [0.0, -10.0], "initial_position_ned_m = [0.0, -10.0]: must"),
        (("commands", 0, "position_ned_m"), 3.0, "commands[0].position_ned_m = 3.0: must be a li"),
        (("commands", 0, "position_ned_m", 2), "up", "commands[0].position_ned_m[2] = 'up': must"),
        (("wind", "mean_ned_m_s"), [1, 2, 3, 4], "wind.mean_ned_m_s = [1, 2, 3, 4]: must be a li"),
        # latitude / longitude
        (("home_lla", 0), 91.0, "home_lla[0] = 91.0: must be within -90..90 deg"),
        (("home_lla", 0), -90.5, "home_lla[0] = -90.5: must be within -90..90 deg"),
        (("home_lla", 1), 181.0, "home_lla[1] = 181.0: must be within -180..180 deg"),
        # other ranges
        (("sensors", "gps_rate_hz"), 0.0, "sensors.gps_rate_hz = 0.0: must be > 0"),
        (("vehicle", "mass_kg"), -1.0, "vehicle.mass_kg = -1.0: must be > 0 kg"),
        (("wind", "turbulence_sigma_m_s"), -1.0, "wind.turbulence_sigma_m_s = -1.0: must be >= 0"),
        (("wind", "length_scale_m"), 0.0, "wind.length_scale_m = 0.0: must be > 0"),
        (("name",), "", "name = '': must be a non-empty string"),
        (("source",), "x.toml", "source = 'x.toml': unknown key"),
        # the limits shared with the wire (hexftc.model.config, hexftc.link.wire)
        (("duration_s",), 1e300, "duration_s = 1e+300: must be <= 1000000 s"),
        (
            ("commands", 0, "position_ned_m", 0),
            1e6,
            "commands[0].position_ned_m[0] = 1000000.0: must be within -10000..10000 m",
        ),
        (("commands", 0, "position_ned_m", 2), -10000.5, "position_ned_m[2] = -10000.5: must be"),
        (("initial_position_ned_m", 1), 2e4, "initial_position_ned_m[1] = 20000.0: must be within"),
        (
            ("commands", 0, "yaw_rate_deg_s"),
            600.0,
            "commands[0].yaw_rate_deg_s = 600.0: must be within -572.9577951308232..572.95",
        ),
        # a fault beyond the end, an element of [[faults]] that is not a table
        (("faults", 2, "t_s"), 30.5, "faults[2].t_s = 30.5: is beyond duration_s = 30.0"),
        (("faults", 1), 3, "faults[1] = 3: must be a table"),
        (("faults",), [], None),
    ],
)
def test_refuses_mistakes_naming_field_and_value(path, value, message):
    if message is None:  # the control case: the change is valid
        parse_scenario(with_change(path, value))
        return
    with pytest.raises(ScenarioError) as e:
        parse_scenario(with_change(path, value))
    assert message in str(e.value)
    assert "\n" not in str(e.value)  # one line


def test_load_names_file_and_field(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("duration_s = 10.0\n[[faults]]\nt_s = 1.0\nrotor = 7\neffectiveness = 0.0\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml: faults\[0\]\.rotor = 7: must be 1\.\.6"):
        load_scenario(f)
    f.write_text("duration_s = nan\n")  # TOML has nan literals
    with pytest.raises(ScenarioError, match="duration_s = nan: must be finite"):
        load_scenario(f)
    f.write_text("duration_s = [\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    f.write_bytes(b"duration_s = 10\nname = '\xff\xfe'\n")  # not UTF-8
    with pytest.raises(ScenarioError, match=r"bad\.toml: not UTF-8 text \(byte 24\)"):
        load_scenario(f)
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")  # binary
    with pytest.raises(ScenarioError, match=r"bad\.toml: not UTF-8"):
        load_scenario(f)
    f.write_text("duration_s = 1e300\n")  # 2 GB of trace in 25 s before this was refused
    with pytest.raises(ScenarioError, match=r"bad\.toml: duration_s = 1e\+300: must be <= "):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path)  # a directory
    f.write_text("duration_s = 10\n")
    s = load_scenario(f)
    assert s.name == "bad" and s.source == str(f)


SHIPPED = ["paper", "hover", "rotor_fail", "gps_off", "gps_glitch", "no_gps"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load(name):
    s = load_scenario(SCENARIOS / f"{name}.toml")
    assert s.name == name
    assert s.initial_position_ned_m == (0.0, 0.0, -10.0)
    assert all(c.yaw_rate_deg_s == 0.0 for c in s.commands)
    assert all(0.0 <= c.t_s <= s.duration_s for c in s.commands + s.faults)


def test_paper_timeline_matches_section_5():
    s = load_scenario(SCENARIOS / "paper.toml")
    assert 130.0 <= s.duration_s <= 150.0
    assert s.initial_yaw_deg == pytest.approx(30.0, abs=5.0)
    # Rotor 3 (azimuth 150 deg from body x) points south at the failure: heading + 150 = 180.
    az3 = math.degrees(math.atan2(*Vehicle().rotor_position_frd_m[2][1::-1]))
    assert (s.initial_yaw_deg + az3) % 360.0 == pytest.approx(180.0, abs=5.0)
    lam3 = lambda t: s.effectiveness_at(t)[2]
    assert all(s.effectiveness_at(t)[i] == 1.0 for t in range(141) for i in (0, 1, 3, 4, 5))
    assert lam3(4.9) == 1.0 and lam3(5.0) == pytest.approx(0.3) and lam3(21.9) == 0.3
    assert lam3(22.0) == 1.0 and lam3(69.9) == 1.0
    assert lam3(70.0) == 0.0 and lam3(114.9) == 0.0
    assert [lam3(t) for t in (115, 120, 125, 130, 139)] == [0.25, 0.5, 0.75, 1.0, 1.0]
    # Position commands change during the total failure, from ~10 s after it, ~10 s apart.
    during = [c for c in s.commands if 70.0 < c.t_s < 115.0]
    assert len(during) >= 3 and during[0].t_s >= 75.0
    assert all(8.0 <= b.t_s - a.t_s <= 15.0 for a, b in zip(during, during[1:], strict=False))
    steps = [max(abs(x - y) for x, y in zip(a.position_ned_m, b.position_ned_m, strict=True))
             for a, b in zip(s.commands, s.commands[1:], strict=False)]  # fmt: skip
    assert all(1.5 <= d <= 3.5 for d in steps)
    assert s.command_at(0.0).position_ned_m == (0.0, 0.0, -10.0)
    assert s.command_at(69.0).position_ned_m == (0.0, 0.0, -10.0)
    assert any(c.position_ned_m[2] < -11.5 for c in during)  # the climb


def test_rotor_fail_and_hover():
    f = load_scenario(SCENARIOS / "rotor_fail.toml")
    assert f.duration_s == 25.0 and f.faults == (FaultEvent(5.0, f.faults[0].rotor, 0.0),)
    assert min(f.effectiveness_at(24.9)) == 0.0 and min(f.effectiveness_at(4.9)) == 1.0
    h = load_scenario(SCENARIOS / "hover.toml")
    assert h.duration_s == 20.0 and h.faults == ()


def test_scenario_is_immutable_and_replace_recomputes():
    import dataclasses

    s = parse_scenario(copy.deepcopy(BASE))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.duration_s = 1.0
    s2 = dataclasses.replace(s, faults=(FaultEvent(1.0, 2, 0.0),))
    assert s2.effectiveness_at(2.0) == (1.0, 0.0, 1.0, 1.0, 1.0, 1.0)
    assert s.effectiveness_at(2.0) == (1.0,) * 6
