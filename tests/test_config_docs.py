"""The configuration tables in docs/ are generated from the schemas (tools/config_docs.py) and
must be up to date; the checker can fail."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

import config_docs  # noqa: E402

from hexftc.scenario.config import FaultEvent  # noqa: E402


def test_docs_tables_are_up_to_date():
    assert config_docs.stale() == [], "run: .venv/bin/python tools/config_docs.py"


def test_every_table_has_its_marker():
    for name, (_, f) in config_docs.TABLES.items():
        assert f"<!-- config-table: {name} -->" in (ROOT / f).read_text(), (name, f)


def test_a_table_shows_what_the_schema_says():
    rows = {r.split(" | ")[0].strip("| `"): r for r in config_docs.table(FaultEvent).splitlines()}
    assert rows["rotor"] == (
        "| `rotor` | integer |  | **required** | >= 1 | 1..N in the airframe's order (checked "
        "against the vehicle's rotors); the Firefly's: 1 front-right (30 deg), clockwise: "
        "2 right, 3 rear-right, 4 rear-left, 5 left, 6 front-left |"
    )
    assert "| within 0..1 |" in rows["effectiveness"] and "| s |" in rows["t_s"]


def test_the_checker_sees_a_hand_edit():
    text = (ROOT / "docs/scenarios.md").read_text()
    assert config_docs.render(text) == text
    edited = text.replace("| `rotor` | integer |", "| `rotor` | number |")
    assert edited != text and config_docs.render(edited) == text  # rebuilt from the schema
    empty = "<!-- config-table: faults -->\n<!-- /config-table -->"
    assert "| `rotor` |" in config_docs.render(empty)
