"""Write the configuration tables of the docs from the schemas (their JSON schema).

Each table sits between two markers in a docs file,

    <!-- config-table: scenario -->
    ... generated ...
    <!-- /config-table -->

and is rebuilt from the schema class named in TABLES: key, type, unit, default, range and
meaning of every field, as the schema declares them. Edit the schema, not the table.

    .venv/bin/python tools/config_docs.py           # rewrite the tables in docs/
    .venv/bin/python tools/config_docs.py --check   # exit 1 naming the stale files (the test)
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.campaign import spec as campaign  # noqa: E402
from hexftc.control import config as cc  # noqa: E402
from hexftc.model.airframe import Rotor  # noqa: E402
from hexftc.model.config import (  # noqa: E402
    json_schema,
    num_text,
    range_text,
    schema_node,
    type_text,
)
from hexftc.model.vehicle import Vehicle  # noqa: E402
from hexftc.scenario import config as sc  # noqa: E402

# table name -> (schema class, docs file)
TABLES = {
    "scenario": (sc.Scenario, "docs/scenarios.md"),
    "wind": (sc.WindConfig, "docs/scenarios.md"),
    "commands": (sc.PositionCommand, "docs/scenarios.md"),
    "faults": (sc.FaultEvent, "docs/scenarios.md"),
    "mission": (sc.MissionStep, "docs/scenarios.md"),
    "sensor_faults": (sc.SensorFault, "docs/scenarios.md"),
    "vehicle": (Vehicle, "docs/scenarios.md"),
    "rotors": (Rotor, "docs/airframes.md"),
    "sensors": (sc.SensorConfig, "docs/sensors.md"),
    "failsafe": (sc.FailsafeConfig, "docs/failsafes.md"),
    "navigator": (sc.NavSettings, "docs/mavlink.md"),
    "controller": (cc.ControllerConfig, "docs/configuration.md"),
    "position": (cc.PositionConfig, "docs/configuration.md"),
    "attitude": (cc.AttitudeConfig, "docs/configuration.md"),
    "estimator": (cc.EstimatorConfig, "docs/configuration.md"),
    "navigation": (cc.NavConfig, "docs/configuration.md"),
    "sensor_loss": (cc.SensorLossConfig, "docs/configuration.md"),
    "imu_vote": (cc.ImuVoteConfig, "docs/failsafes.md"),
    "allocator-wls": (cc.WlsOptions, "docs/configuration.md"),
    "allocator-paper": (cc.PaperOptions, "docs/configuration.md"),
    "allocator-newton": (cc.NewtonOptions, "docs/configuration.md"),
    "allocator-pinv": (cc.PinvOptions, "docs/configuration.md"),
    "campaign": (campaign.CampaignTable, "docs/campaigns.md"),
    "grid": (campaign.GridTable, "docs/campaigns.md"),
    "random": (campaign.RandomTable, "docs/campaigns.md"),
}
BLOCK = re.compile(r"(<!-- config-table: ([\w-]+) -->\n)(.*?)(<!-- /config-table -->)", re.DOTALL)


def _value(v) -> str:
    if v is None:
        return "absent"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return num_text(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{}" if not v else str(v)
    return str(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _key(name: str, node: dict, root: dict) -> str:
    kind = type_text(node, root)
    if kind == "table":  # a TOML table ([name] or an inline { ... })
        return f"`[{name}]`"
    if kind == "array of tables":
        return f"`[[{name}]]`"
    return f"`{name}`"


def _range(node: dict, root: dict) -> str:
    node = schema_node(node, root)
    items = node.get("prefixItems")
    if items:
        parts = [(i.get("title"), range_text(schema_node(i, root), unit=False)) for i in items]
        texts = {t for _, t in parts}
        if texts == {""}:
            return ""
        if len(texts) == 1:
            return "each " + parts[0][1]
        return "; ".join(f"{title or i}: {t or 'any'}" for i, (title, t) in enumerate(parts))
    if node.get("type") == "array" and "items" in node:
        items = schema_node(node["items"], root)
        if "enum" in items:
            inner = "one of " + ", ".join(f'"{v}"' for v in items["enum"])
        else:
            inner = _range(items, root)
        return inner if not inner or inner.startswith("each ") else f"each {inner}"
    if "anyOf" in node:  # e.g. a table {min, max} or a list: the bounds they share
        texts = [_range(o, root) for o in node["anyOf"] if o.get("type") != "null"]
        return "; ".join(dict.fromkeys(t.removeprefix("each ") for t in texts if t))
    if node.get("type") == "object" and "properties" in node:  # {min, max}: their common range
        texts = {range_text(schema_node(p, root), unit=False) for p in node["properties"].values()}
        return texts.pop() if len(texts) == 1 else ""
    return range_text(node, unit=False)


def table(cls) -> str:
    """The markdown table of a schema class."""
    root = json_schema(cls)
    required = set(root.get("required", ()))
    rows = ["| key | type | unit | default | range | meaning |", "|---|---|---|---|---|---|"]
    for name, node in root.get("properties", {}).items():
        if node.get("internal"):
            continue
        if "shown_default" in node:
            default = node["shown_default"]
        elif "default" in node:
            default = _value(node["default"])
        elif name in required:
            default = "**required**"
        else:
            default = "see below" if "$ref" in str(node) else "{}"
        kind = type_text(node, root)
        unit = node.get("unit", "")
        meaning = node.get("description", "")
        cells = (_key(name, node, root), kind, unit, default, _range(node, root), meaning)
        rows.append("| " + " | ".join(_cell(str(c)) for c in cells) + " |")
    return "\n".join(rows) + "\n"


def render(text: str) -> str:
    """`text` with every marked table rebuilt; unknown table names raise KeyError."""

    def block(m: re.Match) -> str:
        cls, _ = TABLES[m.group(2)]
        return m.group(1) + table(cls) + m.group(4)

    return BLOCK.sub(block, text)


def _names(text: str) -> set[str]:
    return {m[1] for m in BLOCK.findall(text)}


def files() -> list[Path]:
    return sorted({ROOT / f for _, f in TABLES.values()})


def stale() -> list[str]:
    """Docs files whose tables differ from the schemas, or that lack one of their tables."""
    out = []
    for path in files():
        text = path.read_text() if path.exists() else ""
        names = _names(text)
        wanted = {n for n, (_, f) in TABLES.items() if ROOT / f == path}
        if render(text) != text or not wanted <= names:
            out.append(str(path.relative_to(ROOT)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="only report stale files (exit 1)")
    args = p.parse_args(argv)
    if args.check:
        bad = stale()
        for f in bad:
            print(f"{f}: configuration tables out of date (run tools/config_docs.py)")
        return 1 if bad else 0
    for path in files():
        text = path.read_text()
        new = render(text)
        if new != text:
            path.write_text(new)
            print(f"wrote {path.relative_to(ROOT)}")
    for n in (n for n, (_, f) in TABLES.items() if n not in _names((ROOT / f).read_text())):
        print(f"note: table {n!r} has no marker in {TABLES[n][1]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
