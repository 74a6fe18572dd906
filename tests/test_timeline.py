"""The scenario timeline that `hexftc sim` and the plant process both step."""

from __future__ import annotations

from types import SimpleNamespace as NS

from hexftc.scenario.timeline import NOTHING, TIME_EPS_S, CrashClock, Timeline


def _scenario(faults=(), commands=(), mission_start_s=None):
    return NS(
        faults=[NS(t_s=t, rotor=r) for t, r in faults],
        commands=[NS(t_s=t, name=n) for t, n in commands],
        mission_start_s=mission_start_s,
    )


def test_each_event_is_due_once_in_time_order_ties_in_file_order():
    tl = Timeline(
        _scenario(faults=[(5.0, 3), (1.0, 1), (5.0, 2)], commands=[(0.0, "a"), (2.0, "b")])
    )
    seen = []
    dt = 0.003
    for k in range(int(round(6.0 / dt)) + 1):
        due = tl.due(k * dt)
        seen += [("f", k, f.rotor) for f in due.faults] + [("c", k, c.name) for c in due.commands]
    assert [x[2] for x in seen] == ["a", 1, "b", 3, 2]
    steps = {x[2]: x[1] for x in seen}
    assert steps == {"a": 0, 1: 334, "b": 667, 3: 1667, 2: 1667}  # first step with k dt >= t
    assert tl.due(100.0) is NOTHING  # nothing twice


def test_an_event_is_due_at_a_step_time_that_rounds_just_below_it():
    tl = Timeline(_scenario(faults=[(0.3, 1)]))
    t = 0.1 * 3  # 0.30000000000000004 > 0.3, and 3 * 0.1 - 2 * TIME_EPS_S just below
    assert not tl.due(0.3 - 2 * TIME_EPS_S)
    assert len(tl.due(0.3 - TIME_EPS_S / 2).faults) == 1 and not tl.due(t)


def test_mission_start_once():
    tl = Timeline(_scenario(mission_start_s=1.0))
    assert not tl.due(0.999).mission_start
    assert tl.due(1.0).mission_start
    assert not tl.due(1.003)


def test_crash_clock_ends_after_the_grace_period():
    c = CrashClock(grace_s=1.0)
    assert not c.ended(0.0, False)
    assert not c.ended(2.0, True) and c.crash_t_s == 2.0
    assert not c.ended(3.0, True)  # exactly the grace period: not yet
    assert c.ended(3.003, False)  # the crash time holds even if the flag drops
