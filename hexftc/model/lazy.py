"""Module attributes imported when first asked for (a factory's heavy objects: the controller,
the plant, their kernels), so that importing the module costs only what its callers use."""

from __future__ import annotations

import importlib
import sys


def attributes(module_name: str, table: dict[str, tuple[str, str]]):
    """A module `__getattr__` for `table` (name -> (module, attribute)): the value imported on
    first access and kept in the module's globals (so tests can monkeypatch it as usual)."""

    def __getattr__(name: str):
        if name not in table:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        module, attr = table[name]
        value = getattr(importlib.import_module(module), attr)
        setattr(sys.modules[module_name], name, value)
        return value

    return __getattr__
