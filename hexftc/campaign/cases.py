"""Cases of a campaign: the grid's full factorial (plus the random samples) over the base
scenario, each one a plain scenario file (`DIR/cases/CASE_ID.toml`, flown by `hexftc sim`).

A case is the base scenario with:
- `faults`: every rotor of the set drops to `effectiveness` at `onset_s`;
- `commands`: from the step time `onset_s - step_before_onset_s` on, every position the base
  commands is moved `step_north_m` north (a command is added at the step time);
- `wind` (if `wind_m_s` is swept): mean wind of that speed, horizontal, towards a direction
  drawn from the seed alone (the same for every case of that seed); `turbulence_m_s` sets the
  Dryden intensity;
- `sensors` (if `gps_noise_scale` != 1): every GPS noise sigma of the base times the scale;
- `vehicle` (with the `airframe` axis): the airframe's vehicle, every field and its rotors
  inlined (the case file is self-contained; the base's [vehicle] is replaced); if
  `mass_scale` != 1: mass and inertia (of the base's vehicle or the airframe's) times the scale;
- `[controller]`: allocator, nss and `estimator_mode` of the case (estimator "arducopter":
  ArduCopter SITL flies the case, `hexftc ardupilot CASE_ID.toml`; the [controller] table is
  the base's, its allocator and nss are the grid's values for the report's pairing only);
- `duration_s` and `seed` of the campaign.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from hexftc.analysis.acai import failure_case
from hexftc.campaign.spec import (
    ARDUCOPTER,
    CONTROLLER_AXES,
    ROUND_DECIMALS,
    SCENARIO_AXES,
    Range,
    Spec,
    SpecError,
)
from hexftc.control.controller import controller_config
from hexftc.model import airframe as af
from hexftc.scenario import ScenarioError, parse_scenario

# GPS noise sigmas that `gps_noise_scale` multiplies (sitl.sensors.SensorConfig fields).
GPS_SIGMAS = (
    "gps_white_sigma_h_m",
    "gps_white_sigma_v_m",
    "gps_markov_sigma_h_m",
    "gps_markov_sigma_v_m",
    "gps_vel_sigma_h_m_s",
    "gps_vel_sigma_v_m_s",
)
# Input columns of results.csv, in order (the extra axes only when the spec names them).
BASE_INPUTS = (
    "rotors",
    "effectiveness",
    "onset_s",
    "step_north_m",
    "wind_m_s",
    "allocator",
    "estimator",
    "nss",
    "seed",
)
EXTRA_INPUTS = ("step_before_onset_s", "turbulence_m_s", "gps_noise_scale", "mass_scale")
# Columns of every row beside the inputs: the airframe, and Du et al.'s ACAI of the case's
# failure (the rotor set at its effectiveness, hexftc.analysis.acai; docs/airframes.md).
AIRFRAME_COLUMNS = ("airframe",)
ACAI_COLUMNS = ("acai_full", "acai_yaw_free")
_ID_KEYS = {  # short names in case ids
    "effectiveness": "e",
    "onset_s": "t",
    "step_north_m": "n",
    "wind_m_s": "w",
    "step_before_onset_s": "b",
    "turbulence_m_s": "u",
    "gps_noise_scale": "g",
    "mass_scale": "m",
}


@dataclass(frozen=True)
class Case:
    """One flight: `case_id`, its `inputs` (the results.csv input columns, effective values),
    the scenario file's text `toml` and its `sha256` (results are kept only for that text)."""

    case_id: str
    inputs: dict
    toml: str
    sha256: str

    @property
    def onset_s(self) -> float:
        return self.inputs["onset_s"]


def rotors_label(rotors) -> str:
    """(1, 2) -> "1+2"."""
    return "+".join(str(r) for r in rotors)


def _num(x: float) -> str:
    """Shortest exact text of a float, without a trailing '.0' (8.0 -> '8', 0.3 -> '0.3')."""
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


def wind_direction_rad(seed: int) -> float:
    """The direction the mean wind blows towards (rad from north, clockwise), from the seed
    alone: cases of one seed share it, so estimators and allocators meet the same wind."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x57494E44]))
    return float(rng.uniform(0.0, 2.0 * math.pi))


def scenario_combos(spec: Spec) -> list[dict]:
    """The scenario-axis values of every case before seeds and controller settings: per
    airframe (the grid's `airframe` axis, else the base's vehicle: key "airframe", None) the
    grid's full factorial with its rotor sets, then the random samples (an airframe drawn
    first when there are several), duplicates of earlier combos dropped."""
    g = spec.grid
    combos = []
    lists = {}
    for i, (label, veh) in enumerate(spec.airframes):
        axes = {a: getattr(g, a) for a in SCENARIO_AXES}
        axes["rotors"] = spec.rotor_sets(veh.n_rotors)
        lists[i] = [axes[a] if axes[a] is not None else [None] for a in SCENARIO_AXES]
        combos += [
            {**dict(zip(SCENARIO_AXES, v, strict=True)), "airframe": label}
            for v in itertools.product(*lists[i])
        ]
    r = spec.random
    if r is not None:
        rng = np.random.default_rng(np.random.SeedSequence([int(r.seed), 0x43414D50]))
        for _ in range(r.samples):
            k = 0 if len(spec.airframes) == 1 else int(rng.integers(len(spec.airframes)))
            label, veh = spec.airframes[k]
            combo = {"airframe": label}
            for a in SCENARIO_AXES:  # fixed order: the same spec draws the same samples
                rv = getattr(r, a)
                if isinstance(rv, Range):
                    combo[a] = round(float(rng.uniform(rv.min, rv.max)), ROUND_DECIMALS)
                else:
                    if a == "rotors":
                        choices = spec.rotor_sets(veh.n_rotors, random=True)
                    else:
                        choices = rv if rv is not None else lists[k][SCENARIO_AXES.index(a)]
                    v = choices[int(rng.integers(len(choices)))]
                    combo[a] = tuple(sorted(v)) if a == "rotors" else v
            combos.append(combo)
    seen, out = set(), []
    for c in combos:
        key = (c["airframe"], *(c[a] for a in SCENARIO_AXES))
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out


def airframe_id(label: str) -> str:
    """The case-id prefix of an airframe: its name, or an airframe file's stem (characters
    other than letters, digits, '.', '-' and '_' replaced by '-')."""
    stem = label if af.is_name(label) else Path(label).stem
    return re.sub(r"[^A-Za-z0-9_.-]", "-", stem)


def vehicle_table(v) -> dict:
    """A vehicle as a scenario's [vehicle] table: every field but `airframe`, the rotors
    inlined as written (their absent keys left out), so a case file needs no airframe file."""
    out = {}
    for name in v.field_names():
        if name == "airframe":
            continue
        x = getattr(v, name)
        if name == "rotors":
            x = [
                {k: list(val) if isinstance(val, tuple) else val
                 for k, val in dataclasses.asdict(r).items() if val is not None}
                for r in x
            ]  # fmt: skip
        elif name == "inertia_kg_m2":
            x = [list(row) for row in x]
        out[name] = x
    return out


_ACAI_CACHE: dict = {}


def case_acai(vehicle, rotors, effectiveness: float) -> dict:
    """acai_full, acai_yaw_free of the case's failure (hexftc.analysis.acai), cached per
    (vehicle effectiveness and mass, rotor set, effectiveness)."""
    v = vehicle
    key = (v.mass_kg, v.B_nu_omega.tobytes(), v.u_min.tobytes(), v.u_max.tobytes(),
           tuple(int(r) for r in rotors), float(effectiveness))  # fmt: skip
    if key not in _ACAI_CACHE:
        c = failure_case(vehicle, key[4], key[5])
        _ACAI_CACHE[key] = {"acai_full": float(c["acai_full"]),
                            "acai_yaw_free": float(c["acai_yaw_free"])}  # fmt: skip
    return dict(_ACAI_CACHE[key])


def _controller_lists(spec: Spec) -> list[list]:
    g = spec.grid
    return [getattr(g, a) if getattr(g, a) is not None else [None] for a in CONTROLLER_AXES]


def _case_id(combo: dict, seed: int, ctl: dict, present: set) -> str:
    parts = ["r" + rotors_label(combo["rotors"])]
    if combo.get("airframe") is not None:
        parts.insert(0, airframe_id(combo["airframe"]))
    for a in ("effectiveness", "onset_s", "step_north_m", "wind_m_s") + EXTRA_INPUTS:
        if combo[a] is not None and (a in present or a not in EXTRA_INPUTS):
            parts.append(_ID_KEYS[a] + _num(combo[a]))
    parts.append(ctl["allocator"])
    parts.append(ctl["estimator"])
    parts.append("nss" if ctl["nss"] else "nonss")
    parts.append(f"s{seed}")
    return "_".join(parts)


def case_scenario(spec: Spec, base_data: dict, combo: dict, seed: int, ctl: dict) -> dict:
    """The scenario dict (TOML tables) of one case; `ctl` holds allocator / estimator / nss
    (None: the base's)."""
    base = spec.base
    d = copy.deepcopy(base_data)
    vehicle = base.vehicle
    if combo.get("airframe") is not None:
        vehicle = dict(spec.airframes)[combo["airframe"]]
        d["vehicle"] = vehicle_table(vehicle)
    onset = float(combo["onset_s"])
    d["duration_s"] = spec.duration_s
    d["seed"] = int(seed)
    d["faults"] = [
        {"t_s": onset, "rotor": int(r), "effectiveness": float(combo["effectiveness"])}
        for r in combo["rotors"]
    ]
    step = float(combo["step_north_m"])
    if step != 0.0:
        t_step = onset - float(combo["step_before_onset_s"])
        cmds = []
        for c in base.commands:
            p = list(c.position_ned_m)
            if c.t_s >= t_step:
                p[0] += step
            cmds.append({"t_s": c.t_s, "position_ned_m": p, "yaw_rate_deg_s": c.yaw_rate_deg_s})
        if all(c.t_s != t_step for c in base.commands):
            held = base.command_at(t_step)
            p = list(held.position_ned_m)
            p[0] += step
            cmds.append({"t_s": t_step, "position_ned_m": p, "yaw_rate_deg_s": held.yaw_rate_deg_s})
        d["commands"] = sorted(cmds, key=lambda c: c["t_s"])
    if combo["wind_m_s"] is not None or combo["turbulence_m_s"] is not None:
        w = dict(d.get("wind", {}))
        if combo["wind_m_s"] is not None:
            speed, a = float(combo["wind_m_s"]), wind_direction_rad(seed)
            w["mean_ned_m_s"] = [speed * math.cos(a) + 0.0, speed * math.sin(a) + 0.0, 0.0]
        if combo["turbulence_m_s"] is not None:
            w["turbulence_sigma_m_s"] = float(combo["turbulence_m_s"])
        d["wind"] = w
    if combo["gps_noise_scale"] != 1.0:
        s = dict(d.get("sensors", {}))
        for key in GPS_SIGMAS:
            s[key] = getattr(base.sensors, key) * float(combo["gps_noise_scale"])
        d["sensors"] = s
    if combo["mass_scale"] != 1.0:
        v = dict(d.get("vehicle", {}))
        k = float(combo["mass_scale"])
        v["mass_kg"] = vehicle.mass_kg * k
        v["inertia_kg_m2"] = [[x * k for x in row] for row in vehicle.inertia_kg_m2]
        d["vehicle"] = v
    c = dict(d.get("controller", {}))
    if ctl["allocator"] is not None:
        c["allocator"] = ctl["allocator"]
    if ctl["nss"] is not None:
        c["nss"] = bool(ctl["nss"])
    if ctl["estimator"] != ARDUCOPTER:
        c["estimator_mode"] = ctl["estimator"]
    d["controller"] = c
    return d


def _describe(combo: dict, inputs: dict) -> str:
    text = (
        f"campaign case: rotors {inputs['rotors']} at {_num(inputs['effectiveness'])} "
        f"from {_num(inputs['onset_s'])} s"
    )
    if combo.get("airframe") is not None:
        text = f"campaign case: airframe {combo['airframe']}, " + text[len("campaign case: ") :]
    if inputs["step_north_m"]:
        text += f", step {_num(inputs['step_north_m'])} m north"
        if combo["step_before_onset_s"]:
            text += f" {_num(combo['step_before_onset_s'])} s before"
    text += f", wind {_num(inputs['wind_m_s'])} m/s"
    return text + f", {inputs['allocator']}, {inputs['estimator']}, nss {inputs['nss']}"


def generate_cases(spec: Spec) -> list[Case]:
    """Every case of the spec, in a fixed order (scenario combos, seeds, controller settings),
    each checked by parsing its scenario file as `hexftc sim` would."""
    base_data = tomllib.loads(spec.base_path.read_text())
    base_data.pop("faults", None)
    cases, ids = [], set()
    present = spec.present
    for combo in scenario_combos(spec):
        for seed in spec.seeds:
            for values in itertools.product(*_controller_lists(spec)):
                raw = dict(zip(CONTROLLER_AXES, values, strict=True))
                d = case_scenario(spec, base_data, combo, seed, raw)
                try:
                    scenario = parse_scenario(d, name="case")
                    cfg = controller_config(scenario)
                except (ScenarioError, ValueError) as exc:
                    raise SpecError(f"a case of the spec is not a valid scenario: {exc}") from None
                est = ARDUCOPTER if raw["estimator"] == ARDUCOPTER else cfg.estimator_mode
                ctl = {"allocator": cfg.allocator, "estimator": est, "nss": cfg.nss}
                case_id = _case_id(combo, seed, ctl, present)
                if case_id in ids:
                    continue  # e.g. a random sample equal to a grid case
                ids.add(case_id)
                w = scenario.wind.mean_ned_m_s
                label = combo.get("airframe")
                inputs = {
                    "airframe": label if label is not None else scenario.vehicle.airframe_name,
                    "rotors": rotors_label(combo["rotors"]),
                    "effectiveness": float(combo["effectiveness"]),
                    "onset_s": float(combo["onset_s"]),
                    "step_north_m": float(combo["step_north_m"]),
                    "wind_m_s": float(math.hypot(w[0], w[1]))
                    if combo["wind_m_s"] is None
                    else float(combo["wind_m_s"]),
                    **ctl,
                    "seed": int(seed),
                    "step_before_onset_s": float(combo["step_before_onset_s"]),
                    "turbulence_m_s": float(scenario.wind.turbulence_sigma_m_s),
                    "gps_noise_scale": float(combo["gps_noise_scale"]),
                    "mass_scale": float(combo["mass_scale"]),
                    **case_acai(scenario.vehicle, combo["rotors"], combo["effectiveness"]),
                }
                d["name"] = case_id
                d["description"] = _describe(combo, inputs)
                fly = "ardupilot" if est == ARDUCOPTER else "sim"
                text = (  # nothing of the spec's file or name: a renamed spec reuses the results
                    f"# A campaign case (hexftc campaign); fly it: hexftc {fly} {case_id}.toml "
                    "--out DIR\n" + tomli_w.dumps(d)
                )
                sha = hashlib.sha256(text.encode()).hexdigest()
                cases.append(Case(case_id, inputs, text, sha))
    return cases
