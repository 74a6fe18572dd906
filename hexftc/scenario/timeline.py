"""The scenario's timeline: which events are due when, for every runner alike.

`hexftc sim`, the plant process and the ArduCopter bridge step the same `Timeline`, so they
cannot disagree on when a rotor fault or a position command takes effect: an event at t_s is
due at the first control step whose time is >= t_s - TIME_EPS_S (step times are k * dt in
floating point, so 5.0 s may come out as 4.999999999). A runner goes on CRASH_GRACE_S of
simulated time after a crash, then stops (`CrashClock`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TIME_EPS_S = 1e-9
CRASH_GRACE_S = 1.0  # simulated time a run goes on after a crash (the crash on the record)


@dataclass(frozen=True, slots=True)
class Due:
    """What became due at one step: rotor faults and position commands in time order (ties in
    file order), and whether the mission starts now."""

    faults: tuple = ()
    commands: tuple = ()
    mission_start: bool = False

    def __bool__(self) -> bool:
        return bool(self.faults or self.commands or self.mission_start)


NOTHING = Due()


class Timeline:
    """The scenario's rotor faults (`[[faults]]`), position commands (`[[commands]]`) and
    mission start (`mission_start_s`), each handed out once by `due(t_s)` as time advances.
    Works on any object with `faults`, `commands` (items with `t_s`) and optionally
    `mission_start_s` (the test factories' scenarios too)."""

    def __init__(self, scenario) -> None:
        self.faults = tuple(sorted(scenario.faults, key=lambda e: e.t_s))
        self.commands = tuple(sorted(scenario.commands, key=lambda e: e.t_s))
        self.mission_start_s = getattr(scenario, "mission_start_s", None)
        self._fi = self._ci = 0
        self._next_s = self._next()

    def _next(self) -> float:
        """The time of the next event not handed out (inf: none left)."""
        times = [math.inf]
        if self._fi < len(self.faults):
            times.append(self.faults[self._fi].t_s)
        if self._ci < len(self.commands):
            times.append(self.commands[self._ci].t_s)
        if self.mission_start_s is not None:
            times.append(self.mission_start_s)
        return min(times)

    def due(self, t_s: float) -> Due:
        """The events due at step time t_s (s) not handed out before; NOTHING if none."""
        t = t_s + TIME_EPS_S
        if t < self._next_s:  # every step but an event's: one comparison
            return NOTHING
        fi, ci = self._fi, self._ci
        faults, commands = self.faults, self.commands
        while fi < len(faults) and faults[fi].t_s <= t:
            fi += 1
        while ci < len(commands) and commands[ci].t_s <= t:
            ci += 1
        start = self.mission_start_s is not None and t >= self.mission_start_s
        if fi == self._fi and ci == self._ci and not start:
            return NOTHING
        due = Due(faults[self._fi : fi], commands[self._ci : ci], start)
        self._fi, self._ci = fi, ci
        if start:
            self.mission_start_s = None
        self._next_s = self._next()
        return due


class CrashClock:
    """`ended(t_s, crashed)` -> True once CRASH_GRACE_S of simulated time has passed since the
    first step that saw `crashed`."""

    def __init__(self, grace_s: float = CRASH_GRACE_S) -> None:
        self.grace_s = grace_s
        self.crash_t_s: float | None = None

    def ended(self, t_s: float, crashed: bool) -> bool:
        if crashed and self.crash_t_s is None:
            self.crash_t_s = t_s
        return self.crash_t_s is not None and t_s - self.crash_t_s > self.grace_s
