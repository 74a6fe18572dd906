"""The scenario: what to fly and what breaks when (shared by the plant, the companion and the
in-process loop; imports only `hexftc.model`). `config` holds the schemas, `loader` reads TOML
files, `timeline` says which events are due when; the loader's names are re-exported here."""

from hexftc.scenario import loader
from hexftc.scenario.loader import *  # noqa: F403 - the loader's public names

__all__ = loader.__all__
