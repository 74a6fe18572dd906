"""Declarative configuration: the shared base of every schema (vehicle, sensors, wind, scenario,
controller) and the one-line error message.

A schema is a frozen pydantic dataclass made with `@schema(ErrorClass, "prefix")` whose fields
say type, unit, range, default and description in one place (`param(...)`). From it pydantic
generates the validation (unknown keys refused, no bool for a number, no NaN or inf), the JSON
schema that `tools/config_docs.py` turns into the docs tables, and the field path of every
error. Every error is one line naming the path and the value,

    faults[2].rotor = 7: must be 1..6

made by `error_line` from the ValidationError; construction (`Cls(...)`, `dataclasses.replace`)
and `Cls.from_overrides(dict)` raise the schema's own error class (a `ConfigError`, a
ValueError) with that line. Schemas stay dataclasses: `dataclasses.replace`, `fields` and
`asdict` work on them, and they compare by their fields.

Limits shared with the wire (`hexftc.link.wire` imports them): `MAX_DURATION_S`,
`MAX_TARGET_DISTANCE_M`, `MAX_YAW_RATE_RAD_S`; the default shared by the plant's and the
companion's landings: `LAND_SPEED_M_S`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Annotated, Any

from pydantic import ConfigDict, Field, Strict, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass as _pydantic_dataclass
from pydantic_core import InitErrorDetails, PydanticCustomError

MAX_DURATION_S = 1e6  # longest run, s (~11.6 days): a scenario's duration_s and --duration
MAX_TARGET_DISTANCE_M = 10000.0  # accepted |x|, |y|, |z| of a position target, m (NED)
MAX_YAW_RATE_RAD_S = 10.0  # accepted |yaw rate| of a position target, rad/s
# Default descent rate of a landing, m/s: PX4's MPC_LAND_SPEED default. The plant's navigator
# and fallback share one setting ([navigator] land_speed_m_s); the companion's landing without
# GPS ([controller.sensor_loss]) is its own setting with the same default.
LAND_SPEED_M_S = 0.7

# The common model settings: unknown keys refused, NaN / inf refused in every float.
SETTINGS = ConfigDict(extra="forbid", allow_inf_nan=False)

# Strict scalar types: a bool is not a number, a number is not a bool, "30" is not a number;
# an int is accepted for a float (TOML writes `1` for 1.0) and converted.
Number = Annotated[float, Strict()]
Integer = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Text = Annotated[str, Strict()]
Positive = Annotated[float, Strict(), Field(gt=0)]
NonNegative = Annotated[float, Strict(), Field(ge=0)]
Vec3 = tuple[Number, Number, Number]


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range; the message is one
    line `path = value: reason`."""


def param(
    default: Any = dataclasses.MISSING,
    description: str = "",
    *,
    unit: str | None = None,
    default_factory=None,
    internal: bool = False,
    shown_default: str | None = None,
    **constraints,
) -> Any:
    """A schema field: default, description, unit and range (gt/ge/lt/le, ...) in one place.

    `internal`: set by code, not a key of a configuration file (left out of docs and of the
    known keys). `shown_default`: the docs' default column where the value is not a constant
    (e.g. "file stem")."""
    pairs = (("unit", unit), ("internal", internal), ("shown_default", shown_default))
    extra = {k: v for k, v in pairs if v}
    kw = {"description": description, "json_schema_extra": extra or None, **constraints}
    if default_factory is not None:
        return Field(default_factory=default_factory, **kw)
    if default is dataclasses.MISSING:
        return Field(**kw)
    return Field(default, **kw)


def schema(error: type[ConfigError] = ConfigError, prefix: str = ""):
    """Class decorator: a frozen pydantic dataclass with the common settings whose construction
    raises `error(one line)`; adds `from_overrides(overrides, base=None)`. `prefix` starts the
    path of its messages (`vehicle` -> `vehicle.mass_kg = ...`)."""

    def wrap(cls):
        cls = _pydantic_dataclass(frozen=True, config=SETTINGS)(cls)
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            try:
                init(self, *args, **kwargs)
            except ValidationError as exc:
                raise error(error_line(exc, type(self), prefix)) from None

        cls.__init__ = __init__
        cls.config_error = error
        cls.config_prefix = prefix
        cls.from_overrides = classmethod(_from_overrides)
        return cls

    return wrap


def _from_overrides(cls, overrides: dict | None = None, base=None):
    """`base` (default: the defaults) with `overrides` (field name -> value, nested tables for
    nested schemas) applied and validated; errors name the field (`prefix.field = value`)."""
    if base is None:
        return validate(cls, dict(overrides or {}))
    return _replace(base, overrides or {})


def _replace(obj, overrides: dict):
    """dataclasses.replace with nested tables applied to nested schemas (validated)."""
    changes = {}
    for key, value in overrides.items():
        current = getattr(obj, key, None)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            value = _replace(current, value)
        changes[key] = value
    return dataclasses.replace(obj, **changes)


def validate(cls, data, prefix: str | None = None, context: dict | None = None):
    """`data` (a dict, e.g. a TOML table) validated into `cls`; raises cls's error, one line.
    `context` reaches the validators (`base_dir`: where a scenario's relative paths start)."""
    prefix = cls.config_prefix if prefix is None else prefix
    try:
        return adapter(cls).validate_python(data, context=context)
    except ValidationError as exc:
        raise cls.config_error(error_line(exc, cls, prefix)) from None


@functools.cache
def adapter(cls) -> TypeAdapter:
    """The (cached) pydantic TypeAdapter of a schema class: `adapter(C).validate_python(d)`."""
    return TypeAdapter(cls)


@functools.cache
def json_schema(cls) -> dict:
    """The JSON schema of a schema class (validation mode): what the docs tables are made of."""
    return adapter(cls).json_schema()


def bounds(cls, name: str) -> tuple[float, float]:
    """(lo, hi) of the schema field `name` declared with ge= and le= (both inclusive): for a
    shell that checks a value against the schema's range itself (a MAVLink PARAM_SET)."""
    root = json_schema(cls)
    node = schema_node(root["properties"][name], root)
    if "minimum" not in node or "maximum" not in node:
        raise ValueError(f"{cls.__name__}.{name} has no inclusive range (ge=, le=)")
    return float(node["minimum"]), float(node["maximum"])


def fail(loc: tuple, value, reason: str, title: str = "config"):
    """Raise from a validator: an error at `loc` (relative to the schema being validated, so a
    nested schema's path is prefixed by where it sits) whose reason is `reason`."""
    err = PydanticCustomError("config", reason)
    raise ValidationError.from_exception_data(
        title, [InitErrorDetails(type=err, loc=tuple(loc), input=value)]
    )


# -- the one-line message -------------------------------------------------------------------------
def path_text(loc, prefix: str = "") -> str:
    """('faults', 2, 'rotor') -> 'faults[2].rotor' (after `prefix.`)."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def error_line(exc: ValidationError, cls=None, prefix: str = "") -> str:
    """The first error of `exc` as one line `path = value: reason` (`path: missing` for a
    missing key); `cls` (the validated schema) supplies ranges, units and known keys."""
    errors = exc.errors(include_url=False)
    line = _one(errors[0], cls, prefix)
    if len(errors) > 1:
        line += f" (and {len(errors) - 1} more)"
    return line


def _one(e: dict, cls, prefix: str) -> str:
    loc, value, reason = _parts(e, cls)
    path = path_text(loc, prefix) or "value"
    return f"{path}: missing" if reason is None else f"{path} = {value!r}: {reason}"


def _parts(e: dict, cls) -> tuple[tuple, Any, str | None]:
    """(loc, value, reason) of one pydantic error; reason None for a missing key."""
    kind, loc, value = e["type"], tuple(e["loc"]), e.get("input")
    if loc and isinstance(loc[0], int) and dataclasses.is_dataclass(cls):  # a positional arg
        names = [f.name for f in dataclasses.fields(cls) if f.init]
        loc = (names[loc[0]] if loc[0] < len(names) else "args", *loc[1:])
    if kind in ("missing", "missing_argument") and loc and isinstance(loc[-1], int):
        loc = loc[:-1]  # a short vector: the vector is wrong, not its element
        kind = "too_short"
    if kind in ("missing", "missing_argument", "missing_keyword_only_argument", "config_missing"):
        return loc, value, None
    root = json_schema(cls) if cls is not None else {}
    node, parent = _lookup(root, loc)
    return loc, value, _reason(kind, e, node, parent, root)


def nest(exc: ValidationError, cls, at: tuple):
    """Re-raise the first error of `exc` (from validating `cls`) as if it sat at `at` + its
    location in an enclosing schema (for a table validated by a schema chosen at run time, as
    the options of the chosen allocator)."""
    loc, value, reason = _parts(exc.errors(include_url=False)[0], cls)
    if reason is None:
        err = PydanticCustomError("config_missing", "missing")
    else:
        err = PydanticCustomError("config", reason)
    raise ValidationError.from_exception_data(
        "config", [InitErrorDetails(type=err, loc=(*at, *loc), input=value)]
    ) from None


def _reason(kind: str, e: dict, node: dict, parent: dict, root: dict) -> str:
    ctx = e.get("ctx") or {}
    if kind in ("extra_forbidden", "unexpected_keyword_argument", "unexpected_positional_argument"):
        props = parent.get("properties", {})
        known = ", ".join(k for k, v in props.items() if not v.get("internal"))
        return f"unknown key (known: {known})" if known else "unknown key"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return "must be " + range_text(node, violated=kind) if node else e["msg"]
    if kind == "finite_number":
        return "must be finite"
    if kind in ("int_type", "int_from_float", "int_parsing"):
        rng = range_text(node, integer=True) if node else ""
        return "must be an integer" + (f" {rng}" if rng else "")
    if kind in ("float_type", "float_parsing"):
        return "must be a number"
    if kind in ("bool_type", "bool_parsing"):
        return "must be true/false"
    if kind == "string_type":
        return "must be a string"
    if kind == "string_too_short":
        return "must be a non-empty string"
    if kind in ("dict_type", "dataclass_type", "dataclass_args_type", "model_type"):
        return "must be a table"
    if kind in ("tuple_type", "list_type", "too_short", "too_long", "iterable_type"):
        return "must be " + type_text(node, root, long=True) if node else e["msg"]
    if kind in ("literal_error", "enum"):
        return f"must be one of {ctx.get('expected', '?')}"
    if kind == "value_error":
        return str(ctx.get("error", e["msg"]))
    return e["msg"]


def _resolve(node: dict, root: dict) -> dict:
    while "$ref" in node:
        node = root["$defs"][node["$ref"].rsplit("/", 1)[-1]]
    return node


def schema_node(node: dict, root: dict) -> dict:
    """A JSON-schema node with `$ref` resolved and an optional (`anyOf` X or null) unwrapped."""
    node = _resolve(node, root)
    options = [o for o in node.get("anyOf", ()) if o.get("type") != "null"]
    if len(options) == 1 and len(node["anyOf"]) == 2:
        merged = {k: v for k, v in node.items() if k != "anyOf"}
        return {**_resolve(options[0], root), **merged}
    return node


def _lookup(root: dict, loc: tuple) -> tuple[dict, dict]:
    """(schema node at loc, its parent) in the JSON schema `root` ({} where it ends)."""
    node, parent = schema_node(root, root) if root else {}, {}
    for part in loc:
        parent = node
        if isinstance(part, int):
            items = node.get("prefixItems")
            if items is not None:
                nxt = items[part] if part < len(items) else {}
            else:
                nxt = node.get("items", {})
        else:
            nxt = node.get("properties", {}).get(part, {})
        node = schema_node(nxt, root) if nxt else {}
    return node, parent


# -- texts shared by the messages and the docs tables ---------------------------------------
def num_text(x) -> str:
    """1.0 -> '1', 1e-06 -> '1e-06', 0.25 -> '0.25'."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e16:
        return str(int(x))
    return repr(x)


def range_text(
    node: dict, violated: str | None = None, integer: bool = False, unit: bool = True
) -> str:
    """The range of a schema node: '1..6' (integers), 'within 0..1', '> 0 s', '>= 0', ...

    With `violated` (the pydantic error type of a range error) a one-sided bound is named alone
    ('> 0 s' when the lower bound of (0, 1e6] failed); both bounds inclusive give the range."""
    lo, hi = node.get("minimum"), node.get("maximum")
    xlo, xhi = node.get("exclusiveMinimum"), node.get("exclusiveMaximum")
    tail = f" {node['unit']}" if unit and node.get("unit") else ""
    integer = integer or node.get("type") == "integer"
    if lo is not None and hi is not None:
        text = f"{num_text(lo)}..{num_text(hi)}"
        return (text if integer else f"within {text}") + tail
    lower = (
        f">= {num_text(lo)}"
        if lo is not None
        else (f"> {num_text(xlo)}" if xlo is not None else None)
    )
    upper = (
        f"<= {num_text(hi)}"
        if hi is not None
        else (f"< {num_text(xhi)}" if xhi is not None else None)
    )
    if violated in ("greater_than", "greater_than_equal") and lower:
        return lower + tail
    if violated in ("less_than", "less_than_equal") and upper:
        return upper + tail
    if lower and upper:
        return f"{lower} and {upper}{tail}"
    return (lower or upper or "") + (tail if (lower or upper) else "")


_SCALAR = {"number": "number", "integer": "integer", "boolean": "true/false", "string": "string"}


def type_text(node: dict, root: dict, long: bool = False) -> str:
    """A schema node's type in words: 'number', '[3 numbers]', '3x3 matrix', 'table', ...;
    `long` for messages ('a list of 3 numbers', 'an array of tables')."""
    node = schema_node(node, root)
    t = node.get("type")
    if "prefixItems" in node:
        items = [schema_node(i, root) for i in node["prefixItems"]]
        n = len(items)
        if all("prefixItems" in i and len(i["prefixItems"]) == n for i in items):
            return f"a {n}x{n} matrix" if long else f"{n}x{n} matrix"
        kind = _SCALAR.get(items[0].get("type"), "value") if items else "value"
        return f"a list of {n} {kind}s" if long else f"[{n} {kind}s]"
    if t == "array":
        items = schema_node(node.get("items", {}), root)
        if items.get("type") == "object" or "properties" in items:
            return "an array of tables" if long else "array of tables"
        if items.get("type") == "array" and not long:  # a list of lists: [[integers]]
            return f"[{type_text(items, root)}]"
        kind = _SCALAR.get(items.get("type"), "value")
        plural = kind if kind == "true/false" else f"{kind}s"
        return f"a list of {plural}" if long else f"[{plural}]"
    if t == "object":
        return "a table" if long else "table"
    if "anyOf" in node:  # null (absent) is the default column's business
        options = [o for o in node["anyOf"] if o.get("type") != "null"]
        return " or ".join(type_text(o, root, long) for o in options)
    if "enum" in node or "const" in node:
        vals = node.get("enum", [node.get("const")])
        return "one of " + ", ".join(f'"{v}"' for v in vals)
    word = _SCALAR.get(t, t or "value")
    if long:
        return {"integer": "an integer", "true/false": "true/false"}.get(word, f"a {word}")
    return word


def first_non_finite(value, loc: tuple = ()):
    """(loc, value) of the first NaN / inf in nested dicts and lists, else None: for tables
    passed through unvalidated (a scenario's [controller], validated later by the controller)."""
    if isinstance(value, float) and not math.isfinite(value):
        return loc, value
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list | tuple):
        items = enumerate(value)
    else:
        return None
    for k, v in items:
        hit = first_non_finite(v, (*loc, k))
        if hit is not None:
            return hit
    return None
