"""Every scenario field reaches the object it configures.

For each leaf of the scenario schema (and of the controller schema, for `[controller]`), a
scenario with a non-default valid value is loaded and the objects built from it
(`sitl.build.build_plant`: plant, wind, sensors; `build_controller`: the controller and its
parts) must carry that value. The bug this catches: `wind.min_airspeed_m_s` was validated and
documented but dropped on the way to `Wind` (scenario 5.0, plant 1.0). A new field without a
rule in `carried` fails here until it is wired and checked.
"""

from __future__ import annotations

import argparse
import copy
import math

import numpy as np
import pytest

from hexftc.control.config import ALLOCATOR_OPTIONS, ControllerConfig
from hexftc.control.controller import build_controller
from hexftc.model.config import json_schema, schema_node
from hexftc.model.rotation import quat_to_euler
from hexftc.scenario import parse_scenario
from hexftc.scenario.config import Scenario
from sitl.build import build_plant

BASE = {
    "name": "reach",
    "duration_s": 30.0,
    "initial_position_ned_m": [0.0, 0.0, -10.0],
    # a wind that exists (build_wind gives None in still air), so each wind field can be seen
    "wind": {"mean_ned_m_s": [1.0, 0.5, 0.0], "turbulence_sigma_m_s": 0.5},
    "commands": [{"t_s": 10.0, "position_ned_m": [1.0, 2.0, -11.0], "yaw_rate_deg_s": 2.0}],
    "faults": [{"t_s": 5.0, "rotor": 3, "effectiveness": 0.3}],
    "mission": [{"command": "waypoint", "position_ned_m": [1.0, 2.0, -5.0], "hold_s": 1.0}],
    "sensor_faults": [
        {
            "t_s": 8.0,
            "sensor": "gps",
            "kind": "glitch",
            "offset_ned_m": [5.0, 0.0, 0.0],
            "duration_s": 2.0,
        }
    ],  # fmt: skip
}
# [[sensor_faults]]: a kind's parameters go together, so each key is changed in a whole valid
# entry (key -> the entry whose `key` differs from BASE's).
_SF = BASE["sensor_faults"][0]
SENSOR_FAULT_VARIANTS = {
    "t_s": {**_SF, "t_s": 9.0},
    "sensor": {"t_s": 8.0, "sensor": "baro", "kind": "glitch", "offset_m": 2.0},
    "kind": {"t_s": 8.0, "sensor": "gps", "kind": "noise", "noise_scale": 3.0},
    "duration_s": {**_SF, "duration_s": 3.0},
    "offset_ned_m": {**_SF, "offset_ned_m": [6.0, 1.0, 0.0]},
    "offset_m": {"t_s": 8.0, "sensor": "baro", "kind": "glitch", "offset_m": 2.0},
    "accel_offset_frd_m_s2": {
        "t_s": 8.0,
        "sensor": "imu",
        "kind": "glitch",
        "accel_offset_frd_m_s2": [0.1, 0.0, 0.0],
    },  # fmt: skip
    "gyro_offset_frd_rad_s": {
        "t_s": 8.0,
        "sensor": "imu",
        "kind": "glitch",
        "gyro_offset_frd_rad_s": [0.0, 0.01, 0.0],
    },  # fmt: skip
    "noise_scale": {"t_s": 8.0, "sensor": "gps", "kind": "noise", "noise_scale": 3.0},
    "instance": {"t_s": 8.0, "sensor": "imu", "instance": 1, "kind": "freeze"},
}
# Values the generic rule below would get wrong (cross-field rules, a None default, ...).
SPECIAL = {
    ("controller", "estimator", "lam_hat_init"): 0.8,
    ("controller", "estimator", "band"): [0.1, 1.2],
    ("initial_position_ned_m",): [1.0, -2.0, -12.0],
    ("vehicle", "inertia_kg_m2"): [[0.04, 0.001, 0.0], [0.001, 0.05, 0.0], [0.0, 0.0, 0.1]],
    ("vehicle", "airframe"): "hexa_ppnnpn",
    ("vehicle", "rotors"): [  # PPNNPN at 40 + 60k deg
        {"azimuth_deg": 40.0 + 60.0 * k, "direction": d}
        for k, d in enumerate(["cw", "cw", "ccw", "ccw", "cw", "ccw"])
    ],
    ("vehicle", "rotor_radius_m"): 0.09,  # 0.125 would make the Firefly's discs collide
    ("wind", "turbulence_sigma_m_s"): 0.8,  # BASE has 0.5
}


def _changed(node: dict, root: dict, default):
    """A valid value different from `default` for the schema node."""
    node = schema_node(node, root)
    if "enum" in node:
        return next(v for v in node["enum"] if v != default)
    if "prefixItems" in node:
        items = node["prefixItems"]
        base = default if default is not None else [None] * len(items)
        return [_changed(i, root, d) for i, d in zip(items, base, strict=True)]
    t = node.get("type")
    if t == "boolean":
        return not default
    if t == "integer":
        hi = node.get("maximum")
        return default + 1 if hi is None or default + 1 <= hi else default - 1
    if t == "number":
        lo = node.get("minimum", node.get("exclusiveMinimum"))
        hi = node.get("maximum", node.get("exclusiveMaximum"))
        x = 0.5 if default in (None, 0.0) else default * 1.25
        if hi is not None and x >= hi:
            x = ((lo if lo is not None else 0.0) + default) / 2.0
        if lo is not None and x <= lo:
            x = lo + 0.5 * ((hi if hi is not None else lo + 1.0) - lo)
        return x
    if t == "string":
        return (default or "") + "-changed"
    raise AssertionError(f"no rule for a value of {node}")


def _leaves(cls, prefix: tuple):
    """(path, value) for each leaf field of the schema `cls` (nested tables recursed)."""
    root = json_schema(cls)
    defaults = cls()
    for name, raw in root["properties"].items():
        node = schema_node(raw, root)
        path = (*prefix, name)
        if raw.get("internal") or name == "allocator_options":  # options: per allocator below
            continue
        if "properties" in node:
            yield from _leaves(type(getattr(defaults, name)), path)
        else:
            yield (
                path,
                SPECIAL[path] if path in SPECIAL else _changed(node, root, getattr(defaults, name)),
            )


def _controller_leaves():
    yield from _leaves(ControllerConfig, ("controller",))
    for alloc, cls in ALLOCATOR_OPTIONS.items():
        root = json_schema(cls)
        for key, node in root["properties"].items():
            default = getattr(cls(), key)
            value = [0.4] * 6 if key == "u_pref" else _changed(node, root, default)
            yield ("controller", "allocator_options", alloc, key), value


def _scenario_leaves() -> list:
    """The scenario's leaves: top-level keys, nested tables, the first [[commands]] and
    [[faults]] entry of BASE, and the controller schema's leaves for [controller]."""
    out = []
    root = json_schema(Scenario)
    base = parse_scenario(copy.deepcopy(BASE))
    for name, raw in root["properties"].items():
        node = schema_node(raw, root)
        if raw.get("internal"):
            continue
        if "properties" in node:
            out += list(_leaves(type(getattr(base, name)), (name,)))
        elif name == "sensor_faults":
            item = schema_node(node["items"], root)
            assert set(item["properties"]) == set(SENSOR_FAULT_VARIANTS)
            out += [((name, 0, k), v[k]) for k, v in SENSOR_FAULT_VARIANTS.items()]
        elif node.get("type") == "array" and "prefixItems" not in node:
            item = schema_node(node["items"], root)
            for key, inner in item["properties"].items():
                value = _changed(inner, root, BASE[name][0].get(key))
                out.append(((name, 0, key), value))
        elif name == "controller":
            out += list(_controller_leaves())
        else:
            default = BASE.get(name, getattr(base, name))
            out.append(((name,), SPECIAL.get((name,)) or _changed(node, root, default)))
    return out


LEAVES = _scenario_leaves()


def _with(path: tuple, value) -> dict:
    d = copy.deepcopy(BASE)
    if path == ("armed",) and value is False:  # a disarmed start is on the ground
        d["initial_position_ned_m"] = [0.0, 0.0, 0.0]
    if path[0] == "sensor_faults":
        d["sensor_faults"] = [copy.deepcopy(SENSOR_FAULT_VARIANTS[path[2]])]
        return d
    if path[:2] == ("controller", "allocator_options"):
        d["controller"] = {"allocator": path[2], "allocator_options": {path[3]: value}}
        return d
    node = d
    for k in path[:-1]:
        if isinstance(k, str) and k not in node:
            node[k] = {}
        node = node[k]
    node[path[-1]] = value
    return d


def _rotors_of(B, pos) -> list:
    """[{azimuth_deg, direction}] read back from B_nu_omega (row N's sign) and the positions."""
    return [
        {
            "azimuth_deg": round(math.degrees(math.atan2(p[1], p[0])) % 360.0, 9),
            "direction": "ccw" if B[3, i] > 0 else "cw",
        }
        for i, p in enumerate(pos)
    ]


def _same(a, b) -> bool:
    if isinstance(b, list) and b and isinstance(b[0], dict):  # [[rotors]]
        return a == b
    if isinstance(b, str | bool) or b is None or isinstance(a, str | bool) or a is None:
        return a == b
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def carried(path: tuple, value, sc, plant, sensors, ctrl) -> list:
    """What the built objects carry for `path`: a list of values that must all equal `value`."""
    head = path[0]
    if head == "vehicle" and path[1] == "rotors":  # what the B matrices say of the rotors
        return [_rotors_of(plant.vehicle.B_nu_omega, plant.vehicle.rotor_position_frd_m),
                _rotors_of(ctrl.vehicle.B_nu_omega, ctrl.vehicle.rotor_position_frd_m)]  # fmt: skip
    if head == "vehicle":
        return [getattr(plant.vehicle, path[1]), getattr(ctrl.vehicle, path[1])]
    if head == "sensors":
        return [getattr(sensors.config, path[1])]
    if head == "wind":
        return [getattr(plant._wind, path[1])]
    if head == "home_lla":
        f = sensors.frame
        return [(f.home_lat_deg, f.home_lon_deg, f.home_alt_m), ctrl.home_lla]
    if head == "initial_position_ned_m":
        return [plant.state.position_ned_m]
    if head == "initial_yaw_deg":
        return [math.degrees(quat_to_euler(plant.state.quaternion_wxyz)[2])]
    if head == "seed":
        other = build_plant(parse_scenario(copy.deepcopy(BASE)))[1]
        differs = not np.array_equal(
            sensors.accel_turn_on_bias_frd_m_s2, other.accel_turn_on_bias_frd_m_s2
        )
        return [plant.seed, plant._wind.seed - 7919, value if differs else None]
    if head in ("name", "description", "duration_s"):  # read from the scenario by the loop
        return [getattr(sc, head)]
    if head == "commands":  # the plant process / sim loop read command_at
        t = value if path[2] == "t_s" else BASE["commands"][0]["t_s"]
        cmd = sc.command_at(t)
        return [cmd.t_s if path[2] == "t_s" else getattr(cmd, path[2])]
    if head == "faults":  # the plant applies effectiveness_at
        f = {**BASE["faults"][0], path[2]: value}
        lam = sc.effectiveness_at(f["t_s"])
        before = sc.effectiveness_at(f["t_s"] - 1e-6)[f["rotor"] - 1]
        got = {"t_s": f["t_s"] if before == 1.0 else None, "rotor": None, "effectiveness": None}
        moved = [i + 1 for i in range(6) if lam[i] != 1.0]
        got["rotor"] = moved[0] if moved == [f["rotor"]] else None
        got["effectiveness"] = lam[f["rotor"] - 1]
        return [got[path[2]]]
    if head in ("armed", "mission_start_s"):  # read from the scenario by the plant process
        return [getattr(sc, head)]
    if head == "mission":  # the plant process loads it as MISSION_ITEM_INTs
        from sitl.autopilot.navigator import SUPPORTED_ITEMS
        from sitl.autopilot.scenario_driver import scenario_item

        frame = sensors.frame
        it = scenario_item(frame, 0, sc.mission[0])
        if path[2] == "command":
            return [SUPPORTED_ITEMS[it.command]]
        if path[2] == "hold_s":
            return [it.param1]
        n, e, _ = frame.to_ned(it.x / 1e7, it.y / 1e7, frame.home_alt_m)
        return [[round(n, 2), round(e, 2), -it.z]]  # degE7: ~1 cm on the wire
    if head == "sensor_faults":  # the sensor suite applies its plan at the sample times
        return [getattr(sensors.fault_plan[0], path[2])]
    if head == "controller":
        return _controller_carried(path[1:], ctrl)
    if head == "failsafe":  # the plant process's link supervisor and its fallback controller
        from sitl.autopilot.failsafe import Failsafe
        from sitl.autopilot.node import _failsafe_config

        cfg = _failsafe_config(sc, argparse.Namespace(link_loss_timeout=None))
        fs = Failsafe(None, cfg, plant.vehicle)
        out = [getattr(fs.cfg, path[1])]
        if fs.fallback is not None:
            out.append(getattr(fs.fallback.cfg, path[1]))
        return out
    if head == "navigator":  # the plant process's navigator (its settings: PARAMs, landings)
        from sitl.autopilot.navigator import Navigator
        from sitl.autopilot.scenario_driver import nav_settings

        nav = Navigator(sc.initial_position_ned_m, on_ground=False, settings=nav_settings(sc))
        return [getattr(nav.settings, path[1])]
    raise AssertionError(f"no rule saying which object carries {path}: add one")


def _controller_carried(path: tuple, ctrl) -> list:
    section = path[0]
    parts = {
        "position": ctrl.position.cfg,
        "attitude": ctrl.attitude.cfg,
        "estimator": ctrl.estimator.config,
        "navigation": ctrl.nav.config,
        "sensor_loss": ctrl.cfg.sensor_loss,  # read by the controller's mode logic
    }
    if section in parts:
        out = [getattr(parts[section], path[1])]
        if section == "estimator" and ctrl.shadow is not None:
            out.append(getattr(ctrl.shadow.config, path[1]))
        return out
    if section == "imu_vote":  # the vote's own settings (its kernel buffer is filled from them)
        if path[1] == "enabled":
            return [ctrl.vote is not None]
        return [getattr(ctrl.vote.cfg, path[1])]
    if section == "dt_s":
        return [ctrl.cfg.dt_s, ctrl.estimator.dt_s]
    if section == "allocator":
        return [ctrl.allocator.name]
    if section == "nss":
        return [ctrl.estimator.nss]
    if section == "shadow_estimator":
        return [ctrl.shadow is not None]
    if section == "estimator_mode":  # what learn() and the oracle setter read
        return [ctrl.cfg.estimator_mode]
    if section == "allocator_options":
        alloc, key = ctrl.allocator, path[2]
        if key in ("W", "row_scaling"):
            return [getattr(alloc.problem, key)]
        return [getattr(alloc, key)]
    raise AssertionError(f"no rule saying which object carries controller.{path}: add one")


def test_the_walk_covers_every_section():
    heads = {p[0] for p, _ in LEAVES}
    assert heads >= {"vehicle", "sensors", "wind", "commands", "faults", "controller", "seed"}
    sections = {p[1] for p, _ in LEAVES if p[0] == "controller"}
    assert sections >= {"position", "attitude", "estimator", "navigation", "allocator_options"}
    assert len(LEAVES) > 140


@pytest.mark.parametrize("path, value", LEAVES, ids=[".".join(map(str, p)) for p, _ in LEAVES])
def test_every_scenario_field_reaches_its_object(path, value):
    sc = parse_scenario(_with(path, value))
    plant, sensors = build_plant(sc)
    ctrl = build_controller(sc)
    got = carried(path, value, sc, plant, sensors, ctrl)
    assert got and all(_same(g, value) for g in got), f"{path} = {value!r}, built objects: {got}"
    # and the value differs from what the defaults build (so the check can fail)
    base = copy.deepcopy(BASE)
    if path[:2] == ("controller", "allocator_options"):
        base["controller"] = {"allocator": path[2]}
    base = parse_scenario(base)
    bp, bs = build_plant(base)
    before = carried(path, value, base, bp, bs, build_controller(base))
    assert not all(_same(b, value) for b in before), f"{path}: {value!r} is the default"


def test_a_dropped_field_is_caught(monkeypatch):
    """The bug of 32a5b51: build_wind not passing min_airspeed_m_s. The check sees it."""
    import sitl.build as build
    from sitl.wind import Wind

    def dropping(scenario, seed):
        w = scenario.wind
        return Wind(w.mean_ned_m_s, w.turbulence_sigma_m_s, w.length_scale_m, seed + 7919)

    monkeypatch.setattr(build, "build_wind", dropping)
    sc = parse_scenario(_with(("wind", "min_airspeed_m_s"), 5.0))
    plant, sensors = build.build_plant(sc)
    got = carried(("wind", "min_airspeed_m_s"), 5.0, sc, plant, sensors, None)
    assert got == [1.0]  # dropped: the plant flies the default
