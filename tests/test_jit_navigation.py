"""The navigation filter's one kernel source, compiled (numba, model.jit) against itself in CPython.

Each test builds the same filter twice, with `jit.ENABLED` False (the kernels `_predict`,
`_update_baro`, `_update_gps` run as plain Python on list buffers) and True (compiled, numpy
buffers), feeds both the same calls and requires the same results after every call, bit for bit
and of the same types: return values and raised errors, state, covariance, counters; at the end
both whole buffers. Inputs: random call sequences that reach every line of the kernels (checked
by tracing the pure run: GPS gating and rejection, re-initialisation after rejections and on
request, every kind of stale fix, the barometer queue before the first fix, the vertical channel
on the barometer alone, offset start, gating and re-estimation, queue overflow, latency
compensation off, bad inputs), and the filter's calls recorded from whole flights of the shipped
sensor-fault scenarios. Skipped when numba is not installed or HEXFTC_JIT=0.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import pickle
import sys

import helpers
import numpy as np
import pytest

pytest.importorskip("numba")

from hexftc import sim  # noqa: E402
from hexftc.control import navigation  # noqa: E402
from hexftc.control.controller import Controller  # noqa: E402
from hexftc.control.navigation import NavConfig, NavFilter  # noqa: E402
from hexftc.model import jit  # noqa: E402
from hexftc.model.rotation import euler_to_rot  # noqa: E402
from hexftc.scenario import load_scenario  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")

HOME = (48.0, 11.0, 500.0)
CONFIGS = {
    "default": NavConfig(),
    "no_latency_compensation": NavConfig(latency_compensation=False),
    "tight_gates": NavConfig(
        gate_sigma=2.0, max_consecutive_rejections=3, reinit_after_s=0.5, baro_reinit_after_s=0.2
    ),
    "short_buffer": NavConfig(buffer_s=0.2, baro_delay_s=0.1, gps_timeout_s=0.3),
}
KERNEL_FUNCTIONS = (
    "_predict", "_update_gps", "_update_baro", "_phi_p_phi", "_qd", "_prior", "_set_P", "_entry",
    "_oldest", "_next", "_find", "_load_head", "_apply_correction", "_aided", "_reset",
    "_innovations", "_gain_update", "_gps_rejected", "_q_pop", "_q_push", "_set_offset",
    "_fuse_baro", "_fuse_baro_until", "_init_vertical",
)  # fmt: skip


def pair(monkeypatch, cfg):
    """(pure, compiled) filters of the same config, really on two different paths."""
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = NavFilter(cfg, home_lla=HOME)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = NavFilter(cfg, home_lla=HOME)
    assert pure._predict_k is navigation._predict and type(pure._F) is list
    assert comp._predict_k is navigation._PREDICT_COMPILED and isinstance(comp._F, np.ndarray)
    return pure, comp


def _same(a, b) -> bool:
    """Bit-identical values (NaN equal to NaN) and the same container / element types.

    Decided by `_same_walk`; equal protocol-5 pickles prove it first, cheaply (they are written
    in C): a pickle is a function of the value that keeps each object's type (bool, int, float,
    str, tuple, list, the dataclass and numpy scalar classes each by their own opcodes or class
    reference), every float's 8 bytes (-0.0 differs from 0.0) and the order of the items, so for
    the values compared here (snapshot(), call() results: None, bool, int, float, str, tuples,
    lists and NavStats; no dicts or sets) equal pickles mean `_same_walk` is true. Unequal
    pickles (a NaN of another payload, an object shared on one side only) decide nothing: the
    walk does."""
    return pickle.dumps(a, protocol=5) == pickle.dumps(b, protocol=5) or _same_walk(a, b)


def _same_walk(a, b) -> bool:
    """The recursive comparison `_same` falls back to."""
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and _same_walk(dataclasses.astuple(a), dataclasses.astuple(b))
    if type(a) is not type(b):
        return False
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same_walk(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) ==
                                                     math.copysign(1, b))  # fmt: skip
    return a == b


def snapshot(nav):
    return (nav.position_ned_m, nav.velocity_ned_m_s, nav.accel_bias_ned_m_s2, nav.time_s,
            nav.stats, nav.gps_outcome, nav.last_nis, nav.initialized, nav.vertical_initialized,
            nav.gps_fused_us, nav.gps_rejecting, nav.baro_offset_m, nav.covariance_now(),
            nav.position_std_ned_m)  # fmt: skip


def call(nav, op):
    """Apply one recorded call; its result, or the error it raised (type and message)."""
    kind, args = op[0], op[1:]
    try:
        if kind == "reset":
            return nav.reset_at_next_fix()
        return getattr(nav, kind)(*args)
    except ValueError as exc:
        return (type(exc).__name__, str(exc))


def assert_same_buffers(pure, comp):
    F, I = np.array(pure._F, dtype=float), np.array(pure._I, dtype=np.int64)
    np.testing.assert_array_equal(F.view(np.int64), comp._F.view(np.int64))
    np.testing.assert_array_equal(I, comp._I)


def run_both(monkeypatch, cfg, ops):
    pure, comp = pair(monkeypatch, cfg)
    for k, op in enumerate(ops):
        rp, rc = call(pure, op), call(comp, op)
        assert _same(rp, rc), (k, op, rp, rc)
        sp, sc = snapshot(pure), snapshot(comp)
        assert _same(sp, sc), (k, op, sp, sc)
    assert_same_buffers(pure, comp)
    return pure


def random_ops(seed: int, n_steps: int, no_gps_s: float = 0.0, bad_inputs: bool = True):
    """`_random_ops`, made once per arguments in this process (a fresh list of the same ops:
    tuples of floats, ints and tuples, which no call changes)."""
    return list(_random_ops(seed, n_steps, no_gps_s, bad_inputs))


@functools.cache
def _random_ops(seed: int, n_steps: int, no_gps_s: float, bad_inputs: bool) -> tuple:
    """A vehicle moving at random, its IMU every ~3 ms (dt sometimes 1-6 ms), barometer readings
    (~50 Hz: noise, steps that stay, duplicated and late readings, bursts that overflow the
    queue), GPS fixes every 33 steps after no_gps_s (latency 60-600 ms, jumps of 20 m for 10 to
    3000 steps, duplicates and older fixes, a pause of 2 s), reset requests and bad inputs."""
    rng = np.random.default_rng(seed)
    ops, pending = [], []
    t_us, p, v = 0, np.array([0.0, 0.0, -10.0]), np.zeros(3)
    jump, jump_until, baro_step, lat_us, pause_until = np.zeros(3), -1, 0.0, 100_000, -1
    for k in range(1, n_steps + 1):
        dt_us = 3000 if rng.random() > 0.05 else int(rng.integers(1000, 6000))
        t_us += dt_us
        v = v + rng.normal(0.0, 0.5, 3) * dt_us * 1e-6
        p = p + v * dt_us * 1e-6
        R = euler_to_rot(*(float(x) for x in rng.normal(0.0, 0.2, 3)))
        f = tuple(float(x) for x in rng.normal(0.0, 0.3, 3) + (0.0, 0.0, -9.80665))
        ops.append(("predict", f, R, dt_us * 1e-6))
        if rng.random() < 0.15:
            if rng.random() < 0.003:
                baro_step = float(rng.normal(0.0, 5.0))
            alt = float(HOME[2] - p[2] + baro_step + rng.normal(0.0, 0.15))
            late = rng.random() < 0.03
            tb = t_us - int(rng.integers(0, 200_000)) if late else t_us
            ops.append(("update_baro", alt, tb, t_us))
        if rng.random() < 0.0007:  # a burst of readings 1 us apart: the queue overflows
            ops += [
                ("update_baro", float(HOME[2] - p[2]), t_us + j - 400, t_us) for j in range(400)
            ]
        if k % 33 == 0 and t_us * 1e-6 >= no_gps_s and k > pause_until:
            if rng.random() < 0.02:
                lat_us = int(rng.choice([60_000, 100_000, 150_000, 300_000, 600_000]))
            if rng.random() < 0.01:
                jump, jump_until = rng.normal(0.0, 20.0, 3), k + int(rng.integers(10, 3000))
            if rng.random() < 0.003:
                pause_until = k + 660
            off = jump if k <= jump_until else 0.0
            pz = tuple(float(x) for x in p + off + rng.normal(0.0, 0.3, 3))
            pending.append((t_us + lat_us, t_us, pz, tuple(float(x) for x in v)))
        while pending and pending[0][0] <= t_us:
            _, tv, pz, vz = pending.pop(0)
            ops.append(("update_gps_ned", pz, vz, tv, t_us))
            if rng.random() < 0.05:  # the same fix again, or an older one
                ops.append(("update_gps_ned", pz, vz, tv - int(rng.integers(0, 3)) * 99_000, t_us))
        if rng.random() < 0.0005:
            ops.append(("reset",))
        if bad_inputs and rng.random() < 0.002:
            ops += [
                ("predict", (math.nan, 0.0, 0.0), R, 0.003),
                ("predict", f, R, 0.5),
                ("predict", f, R, 0.0),
                ("update_baro", math.inf, t_us, t_us),
                ("update_baro", 500.0, t_us + 1, t_us),
                ("update_gps_ned", (0.0, math.nan, 0.0), (0.0, 0.0, 0.0), t_us, t_us),
                ("update_gps_ned", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2**62, 2**62),
                ("update_gps_ned", (0.0, 0.0), (0.0, 0.0, 0.0), t_us, t_us),
            ]
    return tuple(ops)


def edge_ops():
    """The corners random calls rarely reach, in three runs of one filter's life each:
    A: no GPS; more readings than the buffer before the first fix (the oldest dropped), then
    the vertical channel started by a reading 0.1 s late (the buffer replayed from it);
    B: the vertical channel started by a reading older than the buffer (from its oldest entry);
    C: a first fix older than the buffer (initialised at its oldest entry)."""
    level = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    hover = (0.01, -0.02, -9.80665)

    def steps(k0, n, baro_every=0, alt=512.0):
        out = []
        for k in range(k0, k0 + n):
            out.append(("predict", hover, level, 0.003))
            if baro_every and k % baro_every == 0:
                out.append(("update_baro", alt, 3000 * k, 3000 * k))
        return out

    a = steps(1, 100, baro_every=6)
    a += [("update_baro", 512.0, 299_800 + j, 300_000) for j in range(1, 200)]
    a += steps(101, 150)  # no readings for 0.45 s, then one 0.1 s late, 0.75 s after the first
    a += [("update_baro", 512.3, 3000 * 250 - 100_000, 3000 * 250)] + steps(251, 100, 6)
    b = (
        [("update_baro", 512.0, 0, 0)]
        + steps(1, 500)
        + [("update_baro", 512.0, 700_000, 1_500_000)]
    )
    b += steps(501, 100, 6)
    c = steps(1, 300, 6) + [
        ("update_gps_ned", (1.0, 2.0, -12.0), (0.1, 0.0, 0.0), 300_000, 900_000)
    ]
    c += steps(301, 100, 6)
    return [a, b, c]


SEQUENCES = [(1, 0.0), (2, 9.0), (3, 0.0), (4, 4.5)]  # (seed, no GPS for the first s)


@pytest.mark.parametrize("run", range(3))
def test_edge_calls_compiled_equal_pure(monkeypatch, run):
    nav = run_both(monkeypatch, CONFIGS["default"], edge_ops()[run])
    assert nav.vertical_initialized and nav.initialized == (run == 2)


# the default settings with every sequence in the fast tier; the other settings `slow`
@pytest.mark.parametrize(
    "name", [n if n == "default" else pytest.param(n, marks=pytest.mark.slow) for n in CONFIGS]
)
@pytest.mark.parametrize("seed, no_gps_s", SEQUENCES)
def test_random_calls_compiled_equal_pure(monkeypatch, name, seed, no_gps_s):
    run_both(monkeypatch, CONFIGS[name], random_ops(seed, 5000, no_gps_s))


def _kernel_lines():
    """{function name: the line numbers of its body that hold code} for every kernel and core."""
    out = {}
    for name in KERNEL_FUNCTIONS:
        code = getattr(navigation, name).__code__
        lines = {ln for _, _, ln in code.co_lines() if ln is not None and ln > code.co_firstlineno}
        out[name] = lines
    return out


@pytest.mark.slow
def test_the_random_calls_reach_every_line_of_the_kernels(monkeypatch):
    # Line coverage of the pure run (the same source the compiled path is built from): a branch
    # the sequences never took would be a branch the bit-for-bit comparison never checked.
    monkeypatch.setattr(jit, "ENABLED", False)
    wanted = _kernel_lines()
    codes = {getattr(navigation, n).__code__: n for n in KERNEL_FUNCTIONS}
    hit = {n: set() for n in KERNEL_FUNCTIONS}

    def tracer(frame, event, arg):  # noqa: ARG001
        name = codes.get(frame.f_code)
        if name is None or hit[name] >= wanted[name]:  # done with this one: no line events
            return None

        def local(frame, event, arg):  # noqa: ARG001
            if event == "line":
                hit[name].add(frame.f_lineno)
            return local

        return local

    old = sys.gettrace()
    sys.settrace(tracer)
    try:
        # the edge runs first, the random ones made as they are needed (the order of a union
        # does not matter; it stops once every line is reached)
        runs = ((cfg, random_ops(seed, 5000, no_gps)) for cfg in CONFIGS.values()
                for seed, no_gps in SEQUENCES)  # fmt: skip
        for cfg, ops in itertools.chain(((CONFIGS["default"], ops) for ops in edge_ops()), runs):
            nav = NavFilter(cfg, home_lla=HOME)
            for k, op in enumerate(ops):
                call(nav, op)
                if k % 200 == 0 and all(hit[n] >= wanted[n] for n in KERNEL_FUNCTIONS):
                    break  # every line reached: the rest of the union adds nothing
    finally:
        sys.settrace(old)
    missed = {n: sorted(wanted[n] - hit[n]) for n in KERNEL_FUNCTIONS if wanted[n] - hit[n]}
    assert not missed, f"kernel lines never run by the random calls: {missed}"


def test_whole_buffers_after_a_long_run_and_no_state_shared(monkeypatch):
    # Two filters of one path share nothing (the buffers are per filter), and the pure run's
    # final buffers equal the compiled ones bit for bit (also checked in run_both).
    cfg = CONFIGS["default"]
    ops = random_ops(7, 3000)
    pure = run_both(monkeypatch, cfg, ops)
    other = NavFilter(cfg, home_lla=HOME)
    assert other.stats.fused == 0 and pure.stats.fused > 10


def _recorded_flight(monkeypatch, scenario: str, duration_s: float):
    """The calls the controller makes on its NavFilter in an in-process flight (compiled)."""
    ops = []
    orig = {n: getattr(NavFilter, n) for n in ("predict", "update_baro", "update_gps_ned")}

    def recorder(name):
        def wrapped(self, *a):
            ops.append((name, *a))
            return orig[name](self, *a)

        return wrapped

    for name in orig:
        monkeypatch.setattr(NavFilter, name, recorder(name))
    # every period through NavFilter's methods (the fast path calls the prediction's kernel
    # directly; the same flight, tests/test_fastpath.py)
    monkeypatch.setattr(Controller, "_fast_ok", lambda self, imu: False)
    reset = NavFilter.reset_at_next_fix
    monkeypatch.setattr(
        NavFilter, "reset_at_next_fix", lambda self: (ops.append(("reset",)), reset(self))[1]
    )
    sim.run(load_scenario(f"sitl/scenarios/{scenario}.toml"), duration_s=duration_s,
            progress=False, warm=False, shadow_estimator=False)  # fmt: skip
    monkeypatch.undo()
    return ops


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario, duration_s",
    [("gps_glitch", 25.0), ("no_gps", 20.0), ("gps_off", 30.0), ("octo_hover", 15.0)],
)
def test_recorded_flights_compiled_equal_pure(monkeypatch, scenario, duration_s):
    ops = _recorded_flight(monkeypatch, scenario, duration_s)
    assert sum(op[0] == "predict" for op in ops) >= int(duration_s / 0.003) - 1
    cfg = load_scenario(f"sitl/scenarios/{scenario}.toml")
    from hexftc.control.config import controller_config

    nav_cfg = controller_config(cfg).navigation
    pure = run_both(monkeypatch, nav_cfg, ops)
    s = pure.stats
    assert s.baro_fused > 100
    if scenario == "gps_glitch":
        assert s.rejected > 10 and s.fused > 100
    if scenario == "no_gps":
        assert s.fused == 0 and pure.vertical_initialized


def test_warm_up_loads_every_kernel_and_leaves_the_state(monkeypatch):
    monkeypatch.setattr(jit, "ENABLED", True)
    nav = NavFilter(home_lla=HOME)
    for op in random_ops(5, 400, bad_inputs=False):
        call(nav, op)
    before = (np.copy(nav._F), np.copy(nav._I))
    nav.warm_up()
    assert np.array_equal(before[0].view(np.int64), nav._F.view(np.int64))
    assert np.array_equal(before[1], nav._I)
    kernels = (navigation._PREDICT_COMPILED, navigation._UPDATE_GPS_COMPILED,
               navigation._UPDATE_BARO_COMPILED)  # fmt: skip
    assert all(len(k.signatures) >= 1 for k in kernels)


@pytest.mark.pair
def test_the_companion_warm_up_loads_the_kernels_a_flight_calls(tmp_path):
    # In a fresh process: the companion's warm-up (synthetic samples, no plant) loads the
    # navigation kernels with the argument types of the real calls, so flying afterwards adds no
    # signature (a missing one would compile, seconds, inside the first 3 ms step).
    code = """
import json
from hexftc import sim
from hexftc.companion.warmup import warm_up_controller
from hexftc.control import navigation as n
from hexftc.scenario import load_scenario
scn = load_scenario("sitl/scenarios/paper.toml")
warm_up_controller(scn)
kernels = (n._PREDICT_COMPILED, n._UPDATE_GPS_COMPILED, n._UPDATE_BARO_COMPILED)
"""
    before, after = helpers.kernel_signatures_around_a_flight(code)
    assert all(len(b) == 1 for b in before), before
    assert after == before


def test_the_fix_the_fast_path_takes_is_update_gps_s_and_so_are_its_refusals(monkeypatch):
    # The controller's fast path converts a fix with NavFilter.gps_z and fuses z in its kernel
    # (`_update_gps`, as update_gps_ned); it takes the component path whenever gps_z raises.
    # Against update_gps on the other path: the same outcome, the same error, the same buffers.
    from hexftc.model.geodesy import ned_to_lla
    from hexftc.model.sensing import GpsSample

    lat, lon, alt = ned_to_lla(1.0, -2.0, -10.0, *HOME)
    nan, inf = float("nan"), float("inf")
    fixes = [
        (GpsSample(100_000, lat, lon, alt, (0.1, 0.0, -0.2)), 150_000),
        (GpsSample(200_000, lat + 1e-6, lon, alt, (0.1, 0.1, 0.0)), 250_000),
        (GpsSample(300_000, nan, lon, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(300_000, lat, inf, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(300_000, lat, lon, -inf, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(300_000, 91.0, lon, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(300_000, lat, lon, alt, (0.0, nan, 0.0)), 350_000),
        (GpsSample(300_000, lat, lon, alt, (0.0, 0.0)), 350_000),
        (GpsSample(300_000, lat, lon, alt, ("x", 0.0, 0.0)), 350_000),
        (GpsSample(300_000.0, lat, lon, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(True, lat, lon, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(400_000, lat, lon, alt, (0.0, 0.0, 0.0)), 350_000),
        (GpsSample(2**62, lat, lon, alt, (0.0, 0.0, 0.0)), 2**62),
        (GpsSample(200_000, lat, lon, alt, (0.0, 0.0, 0.0)), 450_000),  # stale
        (GpsSample(500_000, lat + 2e-4, lon, alt, (0.0, 0.0, 0.0)), 550_000),  # rejected
    ]
    monkeypatch.setattr(jit, "ENABLED", False)
    ref = NavFilter(CONFIGS["default"], home_lla=HOME)
    monkeypatch.setattr(jit, "ENABLED", True)
    fast = NavFilter(CONFIGS["default"], home_lla=HOME)
    R = euler_to_rot(0.0, 0.0, 0.0)
    outcomes, t_us = set(), 0
    for gps, now in fixes:
        while t_us < min(now, 10**6):  # the filter's time at now (3 ms steps)
            t_us += 3000
            for nav in (ref, fast):
                nav.predict((0.0, 0.0, -9.80665), R, 0.003)
        try:
            a = ("ok", ref.update_gps(gps, now), ref.gps_outcome)
        except ValueError as e:
            a = ("error", str(e))
        try:
            z = fast.gps_z(gps, now)
        except ValueError as e:
            b = ("error", str(e))
        else:
            assert type(z) is tuple and len(z) == 6 and all(type(v) is float for v in z)
            r = fast._update_gps_k(fast._F, fast._I, z, gps.time_us, now)
            fast.gps_outcome = r
            fast._updated()
            b = ("ok", r == navigation.GPS_FUSED or r >= navigation.GPS_INITIALISED, r)
        assert a == b, (gps, a, b)
        outcomes.add(a[0] if a[0] == "error" else a[2])
        assert _same(snapshot(ref), snapshot(fast))
    assert_same_buffers(ref, fast)
    assert {"error", navigation.GPS_INITIALISED, navigation.GPS_FUSED} <= outcomes, outcomes
    assert {navigation.GPS_STALE, navigation.GPS_REJECTED} <= outcomes, outcomes
