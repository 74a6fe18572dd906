"""Campaign spec: a TOML file, validated by schemas on the project's base (hexftc.model.config).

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
estimator = ["adaptive", "oracle", "nominal"]  # and "arducopter": ArduCopter SITL flies it
nss = [true]
[random]                          # optional: random samples, flown in addition to the grid
samples = 50                      # number of draws of the scenario axes
seed = 0                          # draw seed
effectiveness = {min = 0.0, max = 0.9}  # a table: uniform in [min, max]; a list: a choice
```

Every mistake raises `SpecError` with one line naming the field path and its value
(`grid.effectiveness[2] = 1.5: must be within 0..1`), made by the schema base like every other
configuration error. Each axis' item type holds its bounds once: the grid's lists and the
random draws' ranges and lists are checked against it. The tables of docs/campaigns.md are
generated from these schemas (tools/config_docs.py). What the schemas cannot know is checked
against the base scenario after it is loaded (`_check_against_base`): the fault onsets against
the flight's duration, and a base without faults.
"""

from __future__ import annotations

import itertools
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    AfterValidator,
    BeforeValidator,
    Field,
    PlainValidator,
    Strict,
    ValidationError,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import PydanticCustomError

from hexftc.control.config import DEFAULT_ALLOCATOR, AllocatorName, EstimatorMode
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.config import (
    ConfigError,
    Flag,
    Number,
    Text,
    adapter,
    fail,
    first_non_finite,
    nest,
    param,
    path_text,
    schema,
    validate,
)

# What flies a case: the paper's controller with its estimator mode (hexftc sim), or
# ArduCopter SITL on the same plant (hexftc ardupilot; docs/ardupilot.md).
ARDUCOPTER = "arducopter"
ESTIMATORS: tuple[str, ...] = (*get_args(EstimatorMode), ARDUCOPTER)
CaseEstimator = Literal[ESTIMATORS]  # the estimator modes and "arducopter"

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


class SpecError(ConfigError):
    """A campaign spec is invalid; the message is one line naming the field and the value."""


# -- the values of one axis (each bound written once) --------------------------------------------
def _bounded(lo: float, hi: float):
    return Annotated[float, Strict(), Field(ge=lo, le=hi)]


Effectiveness = _bounded(0.0, 1.0)
Onset = _bounded(1.0, 3600.0)  # >= 1 s: the metrics use the second before the fault
StepNorth = _bounded(-50.0, 50.0)
StepLead = _bounded(0.0, 60.0)
Wind = _bounded(0.0, 20.0)
Turbulence = _bounded(0.0, 5.0)
GpsScale = _bounded(0.0, 20.0)
MassScale = _bounded(0.5, 2.0)
Seed = Annotated[int, Strict(), Field(ge=0, lt=2**32)]
Rotor = Annotated[int, Strict(), Field(ge=1, le=MAX_ROTORS)]
# `rotors` shorthands, expanded per airframe: every single rotor, every pair
SHORTHANDS = ("all_single", "all_pairs")


def _rotor_set(v):
    """3, [1, 2] or "1+2" -> a list of rotor numbers (checked by the item type)."""
    if isinstance(v, str):
        try:
            return [int(p) for p in v.split("+")]
        except ValueError:
            raise PydanticCustomError("config", f"{v!r} is not a rotor set like '1+2'") from None
    if isinstance(v, int) and not isinstance(v, bool):
        return [v]
    return v


def _rotor_sets(v):
    """`rotors`: 3 or "1+2" or [1, 2] is ONE set; [[1], [2]] or [1, "2+3"]... is a list of sets
    when any item is a list or string; a flat list of integers is one set. "all_single" and
    "all_pairs" (alone or as items) stand for every single rotor / every pair of the airframe."""
    if not isinstance(v, list):
        return [v]
    if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
        return [v]
    return v


def _one_set(s: list) -> list:
    if len(set(s)) != len(s):
        raise PydanticCustomError("config", "a rotor appears twice in the set")
    return sorted(s)


_ExplicitSet = Annotated[
    list[Rotor],
    Field(min_length=1, max_length=MAX_ROTORS),
    BeforeValidator(_rotor_set),
    AfterValidator(_one_set),
]


def _set_or_shorthand(v):
    """One item of `rotors`: a shorthand kept as its string, else an explicit set."""
    if isinstance(v, str) and v in SHORTHANDS:
        return v
    try:
        return adapter(_ExplicitSet).validate_python(v)
    except ValidationError as exc:
        nest(exc, _ExplicitSet, ())


RotorSet = Annotated[
    Any,
    PlainValidator(_set_or_shorthand),
    WithJsonSchema({"anyOf": [adapter(_ExplicitSet).json_schema(), {"enum": list(SHORTHANDS)}]}),
]


def expand_rotor_sets(items, n_rotors: int) -> list[tuple[int, ...]]:
    """The rotor sets of `rotors` items for an airframe of n_rotors: the shorthands expanded
    (all_single: (1,), ..., (n,); all_pairs: (1, 2), (1, 3), ...), duplicates dropped (first
    kept), each set sorted."""
    out: list[tuple[int, ...]] = []
    for it in items:
        if it == "all_single":
            sets = [(r,) for r in range(1, n_rotors + 1)]
        elif it == "all_pairs":
            sets = list(itertools.combinations(range(1, n_rotors + 1), 2))
        else:
            sets = [tuple(sorted(it))]
        out += [s for s in sets if s not in out]
    return out


def _listify(v):
    """A scalar is one value."""
    return v if isinstance(v, list) else [v]


def _distinct(values: list) -> list:
    seen = []
    for x in values:
        if x in seen:
            raise PydanticCustomError("config", f"duplicate value {x!r}")
        seen.append(x)
    return values


def _axis(item, normalise=_listify):
    """A [grid] axis: a list of distinct values (a scalar is one value)."""
    return Annotated[
        list[item], Field(min_length=1), BeforeValidator(normalise), AfterValidator(_distinct)
    ]


@schema(SpecError)
class Range:
    """A uniform draw in [min, max] (random axes)."""

    min: Number = param(description="lower end")
    max: Number = param(description="upper end, >= min")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.min <= self.max:
            fail((), {"min": self.min, "max": self.max}, "needs min <= max")
        return self


def _random_axis(item, name: str):
    """A [random] axis: a table {min, max} (uniform in it, both within the item's bounds) or a
    list of values to choose from (a scalar is one value)."""
    bounded = {"__annotations__": {"min": item, "max": item}}
    bounded.update(min=param(description="lower end"), max=param(description="upper end"))
    rng = schema(SpecError)(type(name, (Range,), bounded))
    choices = Annotated[list[item], Field(min_length=1)]

    def check(v):
        kind = rng if isinstance(v, dict) else choices
        try:
            return adapter(kind).validate_python(v if isinstance(v, dict | list) else [v])
        except ValidationError as exc:
            nest(exc, kind, ())

    shown = {"anyOf": [adapter(rng).json_schema(), adapter(choices).json_schema()]}
    return Annotated[Any, PlainValidator(check), WithJsonSchema(shown)]


# -- the tables --------------------------------------------------------------------------------
@schema(SpecError, "campaign")
class CampaignTable:
    """`[campaign]`: the base scenario and the flights' duration and seeds."""

    base: Text = param(
        description="every case starts from this scenario file (relative to the spec); it "
        "must not have faults"
    )
    duration_s: Annotated[float, Strict(), Field(gt=0.0, le=3600.0)] | None = param(
        None, "length of every flight", unit="s", shown_default="the base's"
    )
    seeds: _axis(Seed) | None = param(
        None, "every case is flown with each seed", shown_default="[the base's seed]"
    )
    name: Text | None = param(None, "the report's title", shown_default="the file's stem")
    description: Text = param("", "free text")


@schema(SpecError, "grid")
class GridTable:
    """`[grid]`: the cases are the full factorial of these axes, times the seeds."""

    airframe: _axis(Text) | None = param(
        None,
        "airframes flown (shipped names or airframe files relative to the spec): each case's "
        "[vehicle] is the airframe's, inlined; the base's [vehicle] is replaced",
        shown_default="the base's vehicle",
    )
    rotors: _axis(RotorSet, _rotor_sets) = param(
        default_factory=lambda: ["all_single"],
        description="rotor sets failing together (1..N, the airframe's numbering, checked "
        'per airframe): [[1], [2, 5]]; one set: 3, [1, 4] or "1+4" (a flat list of integers '
        'is ONE set); "all_single", "all_pairs": every single rotor / every pair, per airframe',
        shown_default='"all_single"',
    )
    effectiveness: _axis(Effectiveness) = param(
        [0.0], "their effectiveness from the onset on (lambda_i: 0 failed, 1 healthy)"
    )
    onset_s: _axis(Onset) = param(
        [DEFAULT_ONSET_S],
        "fault time, <= duration_s - 2 s (the metrics use the second before it and need 2 s "
        "after it)",
        unit="s",
    )
    step_north_m: _axis(StepNorth) = param(
        [0.0],
        "position step: from the step time on, every commanded position of the base moves "
        "this far north (0: hover)",
        unit="m",
    )
    step_before_onset_s: _axis(StepLead) = param(
        [0.0],
        "the step is commanded this long before the fault, <= onset_s (0: at the fault; > 0: "
        "the fault hits during the step)",
        unit="s",
    )
    wind_m_s: _axis(Wind) | None = param(
        None,
        "horizontal mean wind of this speed towards a direction drawn from the seed alone "
        "(every case of a seed meets the same wind)",
        unit="m/s",
        shown_default="the base's wind",
    )
    turbulence_m_s: _axis(Turbulence) | None = param(
        None, "Dryden turbulence intensity", unit="m/s", shown_default="the base's"
    )
    gps_noise_scale: _axis(GpsScale) = param(
        [1.0], "factor on every GPS noise sigma of the base (white, Gauss-Markov, velocity)"
    )
    mass_scale: _axis(MassScale) = param(
        [1.0],
        "factor on the vehicle's mass and inertia (a heavier build of the same frame; same rotors)",
    )
    allocator: _axis(AllocatorName) | None = param(
        None,
        "control allocation (docs/allocation.md)",
        shown_default=f"the base's [controller] ({DEFAULT_ALLOCATOR})",
    )
    estimator: _axis(CaseEstimator) = param(
        ["adaptive"],
        'what drives the allocation (Estimators, below); "arducopter": ArduCopter SITL flies '
        "the case (docs/ardupilot.md)",
    )
    nss: _axis(Flag) | None = param(
        None, "null-space shaping (21)-(23)", shown_default="the base's (true)"
    )


@schema(SpecError, "random")
class RandomTable:
    """`[random]`: random draws of the scenario axes, flown in addition to the grid."""

    samples: Annotated[int, Strict(), Field(ge=1, le=MAX_CASES)] = param(
        description="number of draws of the scenario axes"
    )
    seed: Seed = param(0, "draw seed: the same spec draws the same samples")
    rotors: Annotated[list[RotorSet], Field(min_length=1), BeforeValidator(_rotor_sets)] | None = (
        param(None, "rotor sets to choose from", shown_default="the grid's")
    )
    effectiveness: _random_axis(Effectiveness, "EffectivenessRange") | None = param(
        None,
        "a table {min, max}: uniform in it; a list: one of its values",
        shown_default="the grid's",
    )
    onset_s: _random_axis(Onset, "OnsetRange") | None = param(
        None, "as effectiveness", unit="s", shown_default="the grid's"
    )
    step_north_m: _random_axis(StepNorth, "StepNorthRange") | None = param(
        None, "as effectiveness", unit="m", shown_default="the grid's"
    )
    step_before_onset_s: _random_axis(StepLead, "StepLeadRange") | None = param(
        None, "as effectiveness", unit="s", shown_default="the grid's"
    )
    wind_m_s: _random_axis(Wind, "WindRange") | None = param(
        None, "as effectiveness", unit="m/s", shown_default="the grid's"
    )
    turbulence_m_s: _random_axis(Turbulence, "TurbulenceRange") | None = param(
        None, "as effectiveness", unit="m/s", shown_default="the grid's"
    )
    gps_noise_scale: _random_axis(GpsScale, "GpsScaleRange") | None = param(
        None, "as effectiveness", shown_default="the grid's"
    )
    mass_scale: _random_axis(MassScale, "MassScaleRange") | None = param(
        None, "as effectiveness", shown_default="the grid's"
    )


def _extreme(values, pick):
    """min / max of a random axis' possible draws (a Range's end or a list's extreme)."""
    if isinstance(values, Range):
        return values.min if pick is min else values.max
    return pick(values)


@schema(SpecError)
class SpecModel:
    """A campaign spec file: `[campaign]`, `[grid]`, `[random]`."""

    campaign: CampaignTable = param(description="the base scenario, duration and seeds")
    grid: GridTable = param(default_factory=GridTable, description="the grid's axes")
    random: RandomTable | None = param(None, "random draws in addition to the grid")

    @model_validator(mode="after")
    def _step_after_start(self):
        """The step is commanded at onset - lead >= 0 for every combination."""
        g, r = self.grid, self.random
        leads, onsets = list(g.step_before_onset_s), list(g.onset_s)
        if r is not None and r.step_before_onset_s is not None:
            leads.append(_extreme(r.step_before_onset_s, max))
        if r is not None and r.onset_s is not None:
            onsets.append(_extreme(r.onset_s, min))
        if max(leads) > min(onsets):
            fail(
                ("grid", "step_before_onset_s"),
                max(leads),
                f"is more than onset_s = {min(onsets):g} s",
            )
        return self


class Spec:
    """A validated campaign spec: `model` (the tables), the base scenario path and its parsed
    `base` scenario, `duration_s`, `seeds`, and `present` (the axes the file names)."""

    def __init__(
        self, model: SpecModel, path: Path, base, text: str, data: dict, airframes=None
    ) -> None:
        self.model, self.path, self.base, self.text = model, path, base, text
        # (label, Vehicle) per airframe of the grid; [(None, the base's vehicle)] without it
        self.airframes = airframes or [(None, base.vehicle)]
        c = model.campaign
        self.base_path = (path.parent / c.base).resolve()
        self.name = c.name or path.stem
        self.duration_s = float(c.duration_s if c.duration_s is not None else base.duration_s)
        self.seeds = list(c.seeds) if c.seeds is not None else [int(base.seed)]
        grid, rnd = data.get("grid", {}), data.get("random", {})
        self.present = set(grid) | (set(rnd) - {"samples", "seed"})

    @property
    def grid(self) -> GridTable:
        return self.model.grid

    @property
    def random(self) -> RandomTable | None:
        return self.model.random

    def rotor_sets(self, n_rotors: int, random: bool = False) -> list[tuple[int, ...]]:
        """The grid's (or [random]'s) rotor sets for an airframe of n_rotors."""
        r = self.random
        items = r.rotors if random and r is not None and r.rotors is not None else self.grid.rotors
        return expand_rotor_sets(items, n_rotors)


def _check_against_base(model: SpecModel, data: dict, duration_s: float, base) -> None:
    """What the schemas cannot know: the onsets against the flight's duration (the base's when
    the spec gives none), and a base without faults."""
    latest = duration_s - SURVIVAL_TAIL_S
    given = "onset_s" in data.get("grid", {})
    for i, t in enumerate(model.grid.onset_s):
        if t > latest:
            raise SpecError(
                f"grid.onset_s{f'[{i}]' if given else ''} = {t!r}: must be <= duration_s - "
                f"{SURVIVAL_TAIL_S:g} s = {latest:g} s"
                + ("" if given else " (the default; set grid.onset_s)")
            )
    r = model.random
    if r is not None and r.onset_s is not None and _extreme(r.onset_s, max) > latest:
        top = _extreme(r.onset_s, max)
        raise SpecError(
            f"random.onset_s = {top!r}: must be <= duration_s - {SURVIVAL_TAIL_S:g} s = "
            f"{latest:g} s"
        )
    if base.faults:
        raise SpecError(
            f"campaign.base = {model.campaign.base!r}: has faults; a campaign adds its own"
        )


def _check_rotor_sets(model: SpecModel, airframes) -> None:
    """Every explicit rotor set against every airframe's rotor count (one line naming the set,
    the rotor and the airframe)."""
    r = model.random
    sets = [("grid.rotors", model.grid.rotors)]
    if r is not None and r.rotors is not None:
        sets.append(("random.rotors", r.rotors))
    for label, vehicle in airframes:
        n = vehicle.n_rotors
        whose = "the base vehicle's" if label is None else f"airframe {label!r} has {n}"
        for where, rotor_sets in sets:
            for i, rs in enumerate(rotor_sets):
                for j, rotor in enumerate([] if isinstance(rs, str) else rs):
                    if rotor > n:
                        raise SpecError(
                            f"{where}[{i}][{j}] = {rotor}: must be 1..{n} ({whose} rotors)"
                        )


def resolve_airframes(model: SpecModel, spec_dir: Path) -> list | None:
    """[(label, Vehicle)] of the grid's airframe axis (names, or files relative to the spec),
    None without it; SpecError (one line) naming the entry that is not a valid vehicle."""
    from hexftc.model.vehicle import Vehicle

    names = model.grid.airframe
    if names is None:
        return None
    out = []
    for i, name in enumerate(names):
        try:
            v = validate(Vehicle, {"airframe": name}, context={"base_dir": spec_dir})
        except ConfigError as exc:
            why = str(exc)
            lead = f"vehicle.airframe = {name!r}: "
            why = why[len(lead) :] if why.startswith(lead) else why
            raise SpecError(f"grid.airframe[{i}] = {name!r}: {why}") from None
        out.append((name, v))
    return out


def parse_spec(data: dict, path: Path, text: str = "") -> Spec:
    """A validated Spec from the TOML dict of the file at `path` (for relative paths)."""
    from hexftc.scenario import ScenarioError, load_scenario

    model = validate(SpecModel, data)
    base_path = (path.parent / model.campaign.base).resolve()
    try:
        base = load_scenario(base_path)
    except ScenarioError as exc:
        raise SpecError(f"campaign.base = {model.campaign.base!r}: {exc}") from None
    duration = model.campaign.duration_s or base.duration_s
    _check_against_base(model, data, duration, base)
    airframes = resolve_airframes(model, path.parent)
    _check_rotor_sets(model, airframes or [(None, base.vehicle)])
    spec = Spec(model, path, base, text, data, airframes)
    n = count_cases(spec)
    if n > MAX_CASES:
        raise SpecError(f"spec: {n} cases: more than {MAX_CASES}")
    return spec


def count_cases(spec: Spec) -> int:
    """The number of cases before duplicates are dropped (for the size check)."""
    n = len(spec.seeds)
    for a in SCENARIO_AXES + CONTROLLER_AXES:
        if a == "rotors":  # per airframe, the shorthands expanded
            n *= sum(len(spec.rotor_sets(v.n_rotors)) for _, v in spec.airframes)
            continue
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
    try:
        hit = first_non_finite(data)  # named as written (a scalar axis is not yet a list)
        if hit is not None:
            raise SpecError(f"{path_text(hit[0])} = {hit[1]!r}: must be finite")
        return parse_spec(data, p.resolve(), text)
    except SpecError as exc:
        raise SpecError(f"{p}: {exc}") from None
