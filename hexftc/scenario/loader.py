"""Scenarios: what to fly and what breaks when, as TOML files (stdlib `tomllib`).

`load_scenario(path)` / `parse_scenario(dict)` give a validated, immutable `Scenario` (the
schema is `hexftc.scenario.config.Scenario`). Every mistake raises `ScenarioError`, one line
naming the field and its value (`faults[2].rotor = 7: must be 1..6`); a file that cannot be
read, is not UTF-8 or is not TOML gives one line too. The file format, with every key, type,
unit and default, is in docs/scenarios.md (generated from the schema by tools/config_docs.py).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from hexftc.model.config import validate
from hexftc.scenario.config import (
    DEFAULT_HOME_LLA,
    FaultEvent,
    PositionCommand,
    Scenario,
    ScenarioError,
    WindConfig,
)

# The shipped scenarios are the simulator's inputs (sitl/scenarios/); a companion installed
# without the simulator is given its scenario file explicitly.
PAPER_SCENARIO = Path(__file__).resolve().parents[2] / "sitl" / "scenarios" / "paper.toml"
MAX_FILE_BYTES = 1 << 20  # a scenario is a few kB; refuse to parse anything larger

__all__ = [
    "DEFAULT_HOME_LLA",
    "PAPER_SCENARIO",
    "FaultEvent",
    "PositionCommand",
    "Scenario",
    "ScenarioError",
    "WindConfig",
    "load_scenario",
    "parse_scenario",
]


def parse_scenario(data: dict, name: str | None = None, source: str | None = None) -> Scenario:
    """A validated Scenario from a TOML-like dict. `name` is used if the data has none."""
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario = {data!r}: must be a table")
    if "source" in data:  # set by the loader, not a key of the file
        raise ScenarioError(f"source = {data['source']!r}: unknown key")
    data = dict(data)
    if "name" not in data and name is not None:
        data["name"] = name
    data["source"] = source
    # an airframe file named in [vehicle] is relative to the scenario file
    context = {"base_dir": str(Path(source).parent)} if source else None
    return validate(Scenario, data, context=context)


def load_scenario(path=None) -> Scenario:
    """Read and validate a scenario TOML file (None: the paper's); the name defaults to the
    file's stem. Every failure is a ScenarioError whose message starts with the path."""
    p = Path(PAPER_SCENARIO if path is None else path)
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ScenarioError(f"{p}: cannot read: {e.strerror or e}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"{p}: larger than {MAX_FILE_BYTES} bytes: not a scenario")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {e.start}): not a scenario") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{p}: not valid TOML: {e}") from None
    try:
        return parse_scenario(data, name=p.stem, source=str(p))
    except ScenarioError as e:
        raise ScenarioError(f"{p}: {e}") from None
