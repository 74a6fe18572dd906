"""hexftc.model.startup: a program's start-up without cyclic GC, nothing changed elsewhere."""

from __future__ import annotations

import gc
import importlib
import sys
from types import SimpleNamespace

import pytest

from hexftc.model import startup


@pytest.fixture
def fresh_startup(monkeypatch):
    """startup re-run as if a given module were the process's program; gc and the module's
    state restored after."""
    was = gc.isenabled()

    def run(main_name: str | None, argv0: str = "x"):
        main = SimpleNamespace(__spec__=None if main_name is None else SimpleNamespace(
            name=main_name))  # fmt: skip
        monkeypatch.setitem(sys.modules, "__main__", main)
        monkeypatch.setattr(sys, "argv", [argv0])
        gc.enable()
        return importlib.reload(startup)

    yield run
    monkeypatch.undo()
    importlib.reload(startup)  # as imported under pytest: holding nothing
    (gc.enable if was else gc.disable)()


@pytest.mark.parametrize("name", ["sitl.autopilot.node", "hexftc.companion.process",
                                  "hexftc.launch", "hexftc.cli"])  # fmt: skip
def test_a_program_starts_without_gc_and_done_turns_it_back_on(fresh_startup, name):
    s = fresh_startup(name)
    assert s.holding() and not gc.isenabled()
    s.done()
    assert not s.holding() and gc.isenabled()
    s.done()  # twice: nothing more
    assert gc.isenabled()


def test_the_console_script_is_a_program(fresh_startup):
    s = fresh_startup(None, "/some/venv/bin/hexftc")
    assert s.holding() and not gc.isenabled()
    s.done()
    assert gc.isenabled()


@pytest.mark.parametrize("main", [None, "pytest", "sitl.autopilot", "hexftc.sim"])
def test_anything_else_keeps_the_collector(fresh_startup, main):
    s = fresh_startup(main, "/usr/bin/python")
    assert not s.holding() and gc.isenabled()
    s.done()
    assert gc.isenabled()


def test_a_disabled_collector_is_left_off(fresh_startup):
    """A program that switched gc off itself keeps it off: done() only undoes its own."""
    fresh_startup("hexftc.launch")  # a first run switches it off
    s = importlib.reload(startup)  # gc already off: nothing held
    assert not s.holding()
    s.done()
    assert not gc.isenabled()


def test_importing_the_programs_here_changes_nothing():
    import hexftc.companion.process  # noqa: F401
    import hexftc.launch  # noqa: F401
    import sitl.autopilot.node  # noqa: F401

    assert gc.isenabled() and not startup.holding()
