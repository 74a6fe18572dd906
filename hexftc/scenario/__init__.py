"""The scenario: what to fly and what breaks when (shared by the plant, the companion and the
in-process loop; imports only `hexftc.model`). `config` holds the schemas, `loader` reads TOML
files; the names a caller needs are re-exported here."""

from hexftc.scenario.loader import (
    DEFAULT_HOME_LLA,
    PAPER_SCENARIO,
    FaultEvent,
    PositionCommand,
    Scenario,
    ScenarioError,
    WindConfig,
    load_scenario,
    parse_scenario,
)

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
