"""Campaign spec: a TOML file, validated by pydantic v2 models (self-contained here).

```toml
[campaign]
base = "../scenarios/hover.toml"  # every case starts from it (path relative to this file)
duration_s = 30.0                 # default: the base's
seeds = [1, 2, 3]                 # default: the base's seed
[grid]                            # every key optional; a scalar is one value
rotors = [[1], [2], [1, 2]]       # rotor sets failing together (also 3, [1, 2], "1+2")
effectiveness = [0.0, 0.3]        # their effectiveness after the fault
onset_s = [8.0]                   # fault time, s
step_north_m = [0.0, 2.5]         # position step commanded at the step time (0: hover)
step_before_onset_s = [0.0]       # the step is commanded this long before the onset
wind_m_s = [0.0, 5.0]             # mean wind speed at a per-seed random direction
turbulence_m_s = [0.0]            # Dryden turbulence intensity, m/s
gps_noise_scale = [1.0]           # factor on every GPS noise sigma of the base
mass_scale = [1.0]                # factor on the vehicle's mass and inertia
allocator = ["wls", "pinv"]
estimator = ["adaptive", "oracle", "nominal"]
nss = [true]
[random]                          # optional: random samples, flown in addition to the grid
samples = 50                      # number of draws of the scenario axes
seed = 0                          # draw seed
effectiveness = {min = 0.0, max = 0.9}  # a table: uniform in [min, max]; a list: a choice
```

Every mistake raises `SpecError` with one line naming the field path and its value
(`grid.effectiveness[2] = 1.5: must be <= 1`). Reference: docs/campaigns.md.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from hexftc.control.allocation import ALLOCATORS
from hexftc.control.controller import ESTIMATOR_MODES

N_ROTORS = 6
DEFAULT_ONSET_S = 8.0
SURVIVAL_TAIL_S = 2.0  # onset_s must leave at least this much flight after the fault
MAX_CASES = 200_000
ROUND_DECIMALS = 3  # random draws of continuous axes are rounded to this many decimals

# The axes of the scenario (drawn by [random]) and of the controller (always crossed).
SCENARIO_AXES = (
    "rotors",
    "effectiveness",
    "onset_s",
    "step_north_m",
    "step_before_onset_s",
    "wind_m_s",
    "turbulence_m_s",
    "gps_noise_scale",
    "mass_scale",
)
CONTROLLER_AXES = ("allocator", "estimator", "nss")
CONTINUOUS_AXES = tuple(a for a in SCENARIO_AXES if a != "rotors")


class SpecError(ValueError):
    """A campaign spec is invalid; the message is one line naming the field and the value."""


def _listify(v):
    """A scalar is one value."""
    return v if isinstance(v, list) else [v]


def _rotor_set(v):
    """3, [1, 2] or "1+2" -> a list of rotor numbers (checked by the item type)."""
    if isinstance(v, str):
        try:
            return [int(p) for p in v.split("+")]
        except ValueError:
            raise ValueError(f"{v!r} is not a rotor set like '1+2'") from None
    if isinstance(v, int) and not isinstance(v, bool):
        return [v]
    return v


def _rotor_sets(v):
    """`rotors`: 3 or "1+2" or [1, 2] is ONE set; [[1], [2]] or [1, "2+3"]... is a list of sets
    when any item is a list or string; a flat list of integers is one set."""
    if not isinstance(v, list):
        return [_rotor_set(v)]
    if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        return [v]
    return [_rotor_set(x) for x in v]


def _unique(values: list, what: str) -> list:
    seen = []
    for x in values:
        if x in seen:
            raise ValueError(f"duplicate value {x!r} in {what}")
        seen.append(x)
    return values


Rotor = Annotated[int, Field(ge=1, le=N_ROTORS)]


def _check_set(s: list) -> list:
    if len(set(s)) != len(s):
        raise ValueError("a rotor appears twice in the set")
    return sorted(s)


RotorSet = Annotated[
    list[Rotor], Field(min_length=1, max_length=N_ROTORS), BeforeValidator(_rotor_set)
]


def _axis(item_type, normalise=_listify):
    return Annotated[list[item_type], Field(min_length=1), BeforeValidator(normalise)]


Effectiveness = Annotated[float, Field(ge=0.0, le=1.0)]
Onset = Annotated[float, Field(ge=1.0, le=3600.0)]  # >= 1 s: the metrics use the second before
StepNorth = Annotated[float, Field(ge=-50.0, le=50.0)]
StepLead = Annotated[float, Field(ge=0.0, le=60.0)]
Wind = Annotated[float, Field(ge=0.0, le=20.0)]
Turbulence = Annotated[float, Field(ge=0.0, le=5.0)]
GpsScale = Annotated[float, Field(ge=0.0, le=20.0)]
MassScale = Annotated[float, Field(ge=0.5, le=2.0)]
Seed = Annotated[int, Field(ge=0, lt=2**32)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class CampaignTable(_Strict):
    base: str
    duration_s: Annotated[float, Field(gt=0.0, le=3600.0)] | None = None
    seeds: _axis(Seed) | None = None
    name: str | None = None
    description: str = ""


class GridTable(_Strict):
    rotors: _axis(RotorSet, _rotor_sets) = [[r] for r in range(1, N_ROTORS + 1)]
    effectiveness: _axis(Effectiveness) = [0.0]
    onset_s: _axis(Onset) = [DEFAULT_ONSET_S]
    step_north_m: _axis(StepNorth) = [0.0]
    step_before_onset_s: _axis(StepLead) = [0.0]
    wind_m_s: _axis(Wind) | None = None  # None: the base's wind
    turbulence_m_s: _axis(Turbulence) | None = None  # None: the base's
    gps_noise_scale: _axis(GpsScale) = [1.0]
    mass_scale: _axis(MassScale) = [1.0]
    allocator: _axis(str) | None = None  # None: the base's [controller] (default wls)
    estimator: _axis(str) = ["adaptive"]
    nss: _axis(bool) | None = None  # None: the base's [controller] (default true)


class Range(_Strict):
    min: float
    max: float


def _range_or_list(v):
    return v if isinstance(v, dict | list) else [v]


def _random_axis(item_type):
    return Annotated[
        Range | Annotated[list[item_type], Field(min_length=1)], BeforeValidator(_range_or_list)
    ]


class RandomTable(_Strict):
    samples: Annotated[int, Field(ge=1, le=MAX_CASES)]
    seed: Seed = 0
    rotors: Annotated[list[RotorSet], Field(min_length=1), BeforeValidator(_rotor_sets)] | None = (
        None
    )
    effectiveness: _random_axis(Effectiveness) | None = None
    onset_s: _random_axis(Onset) | None = None
    step_north_m: _random_axis(StepNorth) | None = None
    step_before_onset_s: _random_axis(StepLead) | None = None
    wind_m_s: _random_axis(Wind) | None = None
    turbulence_m_s: _random_axis(Turbulence) | None = None
    gps_noise_scale: _random_axis(GpsScale) | None = None
    mass_scale: _random_axis(MassScale) | None = None


class SpecModel(_Strict):
    campaign: CampaignTable
    grid: GridTable = GridTable()
    random: RandomTable | None = None


# Bounds per axis, for the ranges of [random] (the lists are checked by their item types).
_BOUNDS = {
    "effectiveness": (0.0, 1.0),
    "onset_s": (1.0, 3600.0),
    "step_north_m": (-50.0, 50.0),
    "step_before_onset_s": (0.0, 60.0),
    "wind_m_s": (0.0, 20.0),
    "turbulence_m_s": (0.0, 5.0),
    "gps_noise_scale": (0.0, 20.0),
    "mass_scale": (0.5, 2.0),
}


class Spec:
    """A validated campaign spec: `model` (the pydantic tables), the base scenario path and its
    parsed `base` scenario, `duration_s`, `seeds`, and `present` (the axes the file names)."""

    def __init__(self, model: SpecModel, path: Path, base, text: str) -> None:
        self.model, self.path, self.base, self.text = model, path, base, text
        c = model.campaign
        self.base_path = (path.parent / c.base).resolve()
        self.name = c.name or path.stem
        self.duration_s = float(c.duration_s if c.duration_s is not None else base.duration_s)
        self.seeds = list(c.seeds) if c.seeds is not None else [int(base.seed)]
        grid = model.grid.model_dump(exclude_unset=True)
        rnd = model.random.model_dump(exclude_unset=True) if model.random else {}
        self.present = set(grid) | (set(rnd) - {"samples", "seed"})

    @property
    def grid(self) -> GridTable:
        return self.model.grid

    @property
    def random(self) -> RandomTable | None:
        return self.model.random


def _path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("list[int]", "Range") or "[" in str(part) or "function-" in str(part):
            continue  # pydantic's union-branch names are not part of the field path
        else:
            out += f".{part}" if out else str(part)
    return out


def _known(loc) -> str:
    model = SpecModel
    for part in loc[:-1]:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        ann = getattr(field, "annotation", None)
        ann = next((a for a in getattr(ann, "__args__", ()) if isinstance(a, type)), ann)
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return ""
        model = ann
    return ", ".join(model.model_fields)


def _message(err: dict) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "extra_forbidden":
        known = _known(err["loc"])
        return f"unknown key (known: {known})" if known else "unknown key"
    if kind == "missing":
        return "missing (required)"
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix) :]
    return {
        "Input should be a valid number": "must be a number",
        "Input should be a valid integer": "must be an integer",
        "Input should be a valid boolean": "must be true or false",
        "Input should be a valid string": "must be a string",
        "Input should be a valid list": "must be a list",
        "Input should be a finite number": "must be finite",
    }.get(msg, msg.replace("Input should be ", "must be "))


def _first_error(exc: ValidationError) -> str:
    errs = exc.errors()
    # Union branches give one error per branch: prefer the deepest location (the real item).
    err = max(errs, key=lambda e: len([p for p in e["loc"] if _path([p])]))
    path = _path(err["loc"]) or "spec"
    if err["type"] == "missing":
        return f"{path}: {_message(err)}"
    return f"{path} = {err['input']!r}: {_message(err)}"


def _fail(path: str, value, why: str):
    raise SpecError(f"{path} = {value!r}: {why}")


def _check(model: SpecModel, duration_s: float, base) -> None:
    """Checks across fields and against the base scenario (pydantic checked each value)."""
    g, r = model.grid, model.random
    for i, s in enumerate(g.rotors):
        if len(set(s)) != len(s):
            _fail(f"grid.rotors[{i}]", list(s), "a rotor appears twice in the set")
    for name in SCENARIO_AXES + CONTROLLER_AXES:
        values = getattr(g, name)
        if values is None:
            continue
        if name == "rotors":
            values = [_check_set(list(s)) for s in values]
        try:
            _unique(values, f"grid.{name}")
        except ValueError as exc:
            raise SpecError(f"grid.{name} = {getattr(g, name)!r}: {exc}") from None
    if model.campaign.seeds is not None:
        try:
            _unique(list(model.campaign.seeds), "campaign.seeds")
        except ValueError as exc:
            raise SpecError(f"campaign.seeds = {model.campaign.seeds!r}: {exc}") from None
    for i, a in enumerate(g.allocator or []):
        if a not in ALLOCATORS:
            _fail(f"grid.allocator[{i}]", a, f"unknown (known: {', '.join(ALLOCATORS)})")
    for i, e in enumerate(g.estimator):
        if e not in ESTIMATOR_MODES:
            _fail(f"grid.estimator[{i}]", e, f"unknown (known: {', '.join(ESTIMATOR_MODES)})")
    latest = duration_s - SURVIVAL_TAIL_S
    for i, t in enumerate(g.onset_s):
        where = f"grid.onset_s[{i}]" if "onset_s" in g.model_fields_set else "grid.onset_s"
        if t > latest:
            _fail(
                where,
                t,
                f"must be <= duration_s - {SURVIVAL_TAIL_S:g} s = {latest:g} s"
                + ("" if "onset_s" in g.model_fields_set else " (the default; set grid.onset_s)"),
            )
    if r is not None:
        for name in SCENARIO_AXES:
            v = getattr(r, name)
            if isinstance(v, Range):
                lo, hi = _BOUNDS[name]
                if not v.min <= v.max:
                    _fail(f"random.{name}", v.model_dump(), "needs min <= max")
                if v.min < lo or v.max > hi:
                    _fail(f"random.{name}", v.model_dump(), f"must be within [{lo:g}, {hi:g}]")
            if name == "onset_s" and v is not None:
                top = v.max if isinstance(v, Range) else max(v)
                if top > latest:
                    _fail("random.onset_s", top, f"must be <= duration_s - 2 s = {latest:g} s")
            if name == "rotors" and v is not None:
                for i, s in enumerate(v):
                    if len(set(s)) != len(s):
                        _fail(f"random.rotors[{i}]", list(s), "a rotor appears twice in the set")
    # The step must happen at t >= 0.
    leads = list(g.step_before_onset_s)
    if r is not None and r.step_before_onset_s is not None:
        v = r.step_before_onset_s
        leads.append(v.max if isinstance(v, Range) else max(v))
    onsets = list(g.onset_s)
    if r is not None and r.onset_s is not None:
        v = r.onset_s
        onsets.append(v.min if isinstance(v, Range) else min(v))
    if max(leads) > min(onsets):
        _fail("grid.step_before_onset_s", max(leads), f"is more than onset_s = {min(onsets):g} s")
    if base.faults:
        _fail("campaign.base", model.campaign.base, "has faults; a campaign adds its own")


def parse_spec(data: dict, path: Path, text: str = "") -> Spec:
    """A validated Spec from the TOML dict of the file at `path` (for relative paths)."""
    from hexftc.scenario import ScenarioError, load_scenario

    try:
        model = SpecModel.model_validate(data)
    except ValidationError as exc:
        raise SpecError(_first_error(exc)) from None
    base_path = (path.parent / model.campaign.base).resolve()
    try:
        base = load_scenario(base_path)
    except ScenarioError as exc:
        raise SpecError(f"campaign.base = {model.campaign.base!r}: {exc}") from None
    duration = model.campaign.duration_s or base.duration_s
    _check(model, duration, base)
    spec = Spec(model, path, base, text)
    n = count_cases(spec)
    if n > MAX_CASES:
        raise SpecError(f"spec: {n} cases: more than {MAX_CASES}")
    return spec


def count_cases(spec: Spec) -> int:
    """The number of cases before duplicates are dropped (for the size check)."""
    n = len(spec.seeds)
    for a in SCENARIO_AXES + CONTROLLER_AXES:
        values = getattr(spec.grid, a)
        n *= len(values) if values is not None else 1
    if spec.random is not None:
        per = len(spec.seeds)
        for a in CONTROLLER_AXES:
            values = getattr(spec.grid, a)
            per *= len(values) if values is not None else 1
        n += spec.random.samples * per
    return n


def load_spec(path) -> Spec:
    """Read and validate a campaign spec file; SpecError names the file, field and value."""
    p = Path(path)
    try:
        text = p.read_text()
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{p}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{p}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    _no_nan(data, "")
    try:
        return parse_spec(data, p.resolve(), text)
    except SpecError as exc:
        raise SpecError(f"{p}: {exc}") from None


def _no_nan(value: Any, path: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{path} = {value!r}: must be finite")
    if isinstance(value, dict):
        for k, v in value.items():
            _no_nan(v, f"{path}.{k}" if path else k)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _no_nan(v, f"{path}[{i}]")
