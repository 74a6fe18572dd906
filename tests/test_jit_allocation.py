"""The wls kernel compiled (numba, hexftc.model.jit) against the same source run by CPython.

Each test builds the same allocator twice, with `jit.ENABLED` False (`wls._allocate` as plain
Python on a list buffer) and True (compiled, on a numpy buffer), feeds both the same inputs and
requires the same outputs bit for bit and the same counters. Skipped when numba is not installed.
"""

from __future__ import annotations

import json
import math
import operator
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

import alloc_quality as aq  # noqa: E402  (the bench's seeded case set)
import allocation_reference  # noqa: E402

from hexftc.control.allocation import barrier, make_allocator, newton, paper, wls  # noqa: E402
from hexftc.model import jit  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")

V = Vehicle()
# The allocator variants of the recorded reference (defaults, SI, other gamma/u_pref, max_iter).
VARIANTS = [opts for name, opts in allocation_reference.VARIANTS if name == "wls"]


def pair(monkeypatch, **options):
    """(pure, compiled) wls allocators with the same options."""
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = make_allocator("wls", V, **options)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = make_allocator("wls", V, **options)
    assert pure._kernel is None and comp._kernel is not None  # really two different paths
    return pure, comp


def same(a: list[float], b: list[float]) -> bool:
    """Bit-identical lists of floats (also distinguishes 0.0 from -0.0)."""
    return [x.hex() for x in a] == [x.hex() for x in b]


def _flat(x) -> list[float]:
    return [float(v) for v in x]


@pytest.fixture(scope="module")
def cases():
    return aq.case_set(1, 40, 4, 100, V)  # as tools/bench.py (full): 760 cold, 7600 warm calls


@pytest.mark.parametrize("options", VARIANTS, ids=json.dumps)
def test_cold_case_set_equal(monkeypatch, cases, options):
    pure, comp = pair(monkeypatch, **options)
    cold, _ = cases
    for lam, nu in cold:
        pure.reset()
        comp.reset()
        nu_t, lam_l = tuple(_flat(nu)), _flat(lam)
        a = pure.allocate_fast(nu_t, lam_l, None)
        b = comp.allocate_fast(nu_t, lam_l, None)
        assert same(a, b), (lam, nu, a, b)
        assert pure.stats == comp.stats


@pytest.mark.parametrize("options", VARIANTS, ids=json.dumps)
def test_warm_ramps_equal_over_consecutive_steps(monkeypatch, cases, options):
    # 76 ramps of 100 calls, warm-started from the last output (u_prev) as the controller does,
    # and from the allocator's own last output (u_prev None) every 3rd call.
    pure, comp = pair(monkeypatch, **options)
    _, warm = cases
    n = 0
    for lam, seq in warm:
        pure.reset()
        comp.reset()
        ua = ub = None
        lam_l = _flat(lam)
        for k, nu in enumerate([seq[0]] * 20 + list(seq)):
            nu_t = tuple(_flat(nu))
            own = k % 3 == 2
            ua = pure.allocate_fast(nu_t, lam_l, None if own else ua)
            ub = comp.allocate_fast(nu_t, lam_l, None if own else ub)
            assert same(ua, ub), (lam, nu, k, ua, ub)
            n += 1
        assert pure.stats == comp.stats
    assert n == 76 * 120
    assert comp.stats["iterations"] > 0


def test_allocate_and_numpy_inputs_equal(monkeypatch, cases):
    # `allocate` (arrays in and out) and numpy lam_hat/u_prev through allocate_fast
    pure, comp = pair(monkeypatch)
    _, warm = cases
    for lam, seq in warm[::7]:
        ua = ub = None
        for nu in seq:
            ua = pure.allocate(nu, lam, ua)
            ub = comp.allocate(nu, lam, ub)
            assert np.array_equal(ua, ub)
            fa = pure.allocate_fast(tuple(nu), lam, ua)
            fb = comp.allocate_fast(tuple(nu), lam, ub)
            assert same(fa, fb)
    assert pure.stats == comp.stats


@pytest.mark.parametrize("options", VARIANTS, ids=json.dumps)
@pytest.mark.parametrize("fast", [False, True], ids=["allocate", "allocate_fast"])
def test_recorded_reference_sequence_equal(monkeypatch, options, fast):
    # cold, controller ramps with a rotor failing, own-last starts, u_prev and lam outside the
    # box, absurd demands (1e300), all-zero and integer lam
    calls = allocation_reference.calls()
    monkeypatch.setattr(jit, "ENABLED", False)
    out_p, st_p = allocation_reference.replay("wls", options, calls, fast=fast)
    monkeypatch.setattr(jit, "ENABLED", True)
    out_c, st_c = allocation_reference.replay("wls", options, calls, fast=fast)
    assert all(same(a, b) for a, b in zip(out_p, out_c, strict=True))
    assert st_p == st_c


def test_random_single_calls_equal(monkeypatch):
    # wide random inputs: lam and u_prev partly outside [0, 1], demands up to 3x the hover range
    pure, comp = pair(monkeypatch)
    rng = np.random.default_rng(11)
    mg = V.mass_kg * 9.80665
    for _ in range(2000):
        nu = (rng.uniform(-1.0, 3.0) * mg, *rng.uniform(-4.0, 4.0, 2), rng.uniform(-0.8, 0.8))
        lam = rng.uniform(-0.2, 1.2, 6)
        lam[rng.random(6) < 0.2] = 0.0
        u_prev = None if rng.random() < 0.3 else rng.uniform(-0.3, 1.3, 6).tolist()
        a = pure.allocate_fast(nu, lam.tolist(), u_prev)
        b = comp.allocate_fast(nu, lam.tolist(), u_prev)
        assert same(a, b), (nu, lam, u_prev)
    assert pure.stats == comp.stats
    assert pure.stats["max_iter_hits"] == 0


def test_max_iter_hits_counted_equally(monkeypatch, cases):
    pure, comp = pair(monkeypatch, max_iter=1)
    cold, _ = cases
    for lam, nu in cold[:200]:
        a = pure.allocate_fast(tuple(nu), lam, None)
        b = comp.allocate_fast(tuple(nu), lam, None)
        assert same(a, b)
    assert pure.stats == comp.stats
    assert comp.stats["max_iter_hits"] > 50


def test_nonfinite_inputs_give_the_same_finite_fallback(monkeypatch):
    # allocate_fast's contract excludes them; both paths must still keep NaN off the motors and
    # agree (the output guard falls back to the start and counts it)
    pure, comp = pair(monkeypatch)
    start = [0.1, 0.9, 0.5, 1.5, -0.2, 0.3]
    for nu, lam in (
        ((math.nan, 0.0, 0.0, 0.0), [1.0] * 6),
        ((10.0, math.inf, -math.inf, 0.0), [1.0] * 6),
        ((10.0, 0.1, 0.0, 0.0), [1.0, math.nan, 1.0, 1.0, 1.0, 1.0]),
        ((10.0, 0.1, 0.0, 0.0), [math.inf, -math.inf, 1.0, 1.0, 0.5, 1.0]),
    ):
        a = pure.allocate_fast(nu, lam, start)
        b = comp.allocate_fast(nu, lam, start)
        assert same(a, b), (nu, lam, a, b)
        assert all(0.0 <= x <= 1.0 for x in b)
    assert pure.stats == comp.stats
    assert comp.stats["nonfinite_fallbacks"] >= 2
    with pytest.raises(ValueError):  # allocate keeps rejecting them before the kernel
        comp.allocate([math.nan, 0.0, 0.0, 0.0], np.ones(6))


def test_output_is_a_fresh_list_and_state_is_kept(monkeypatch):
    _, comp = pair(monkeypatch)
    u = comp.allocate_fast((V.mass_kg * 9.80665, 0.0, 0.0, 0.0), [1.0] * 6, None)
    assert type(u) is list and type(u[0]) is float
    u[0] = 99.0  # the caller's list: not the warm start
    assert comp._last[0] != 99.0
    v = comp.allocate_fast((V.mass_kg * 9.80665, 0.0, 0.0, 0.0), [1.0] * 6, None)
    assert v == comp._last and v is not comp._last


def neumaier_sum(iterable, start=0):
    """CPython >= 3.12 sum() of floats (Python/bltinmodule.c, Neumaier compensation)."""
    it = iter(iterable)
    for x in it:
        f, c = start + x, 0.0
        break
    else:
        return start
    for x in it:
        t = f + x
        if abs(f) >= abs(x):
            c += (f - t) + x
        else:
            c += (x - t) + f
        f = t
    if c and math.isfinite(c):
        f += c
    return f


def test_neumaier_transcription():
    # equal to this Python's sum() from 3.12 on; before, at least as accurate as the naive sum
    rng = np.random.default_rng(3)
    exact = 0
    for _ in range(2000):
        xs = (rng.standard_normal(6) * 10.0 ** rng.integers(-8, 9, 6)).tolist()
        ref = math.fsum(xs)
        got = neumaier_sum(xs)
        if sys.version_info >= (3, 12):
            assert got.hex() == sum(xs).hex()
        assert abs(got - ref) <= abs(_naive_sum(xs) - ref)
        exact += got == ref
    assert exact >= 1990
    assert wls._NEUMAIER_SUM == (sys.version_info >= (3, 12))


@pytest.mark.parametrize("compensated", [False, True])
def test_kkt_row_sum_is_bit_identical_to_both_sum_flavours(compensated):
    # the multiplier test's H[i] . u: rarely decisive on real data, so checked directly
    rng = np.random.default_rng(4)
    ref = neumaier_sum if compensated else _naive_sum
    differ = 0
    for _ in range(3000):
        H = rng.standard_normal((6, 6)) * 10.0 ** rng.integers(-3, 7, (6, 6))
        u = rng.uniform(0.0, 1.0, 6)
        u[rng.random(6) < 0.3] = rng.integers(0, 2)
        i = int(rng.integers(0, 6))
        want = ref(map(operator.mul, H[i].tolist(), u.tolist()))
        got = jit.sumprod(H[i], u, 6, compensated)
        assert got.hex() == want.hex()
        differ += neumaier_sum(H[i] * u) != _naive_sum(H[i] * u)
    assert differ > 100  # the flavours are distinguishable on this data


@pytest.mark.parametrize("compensated", [False, True])
def test_kernel_copies_both_sum_flavours(monkeypatch, cases, compensated):
    # The KKT sums follow this interpreter's sum() (compensated from CPython 3.12 on) through a
    # buffer flag; here both flavours are forced on both paths, whatever this Python is.
    pure, comp = pair(monkeypatch)
    for alloc in (pure, comp):
        alloc._b[wls._L.neumaier] = 1.0 if compensated else 0.0
    _, warm = cases
    for lam, seq in warm[::3]:
        ua = ub = None
        for nu in seq:
            ua = pure.allocate_fast(tuple(nu), lam, ua)
            ub = comp.allocate_fast(tuple(nu), lam, ub)
            assert same(ua, ub)
    assert pure.stats == comp.stats


def test_kkt_sum_with_offsets_is_pythons_sum():
    # jit.sumprod_at (offsets into one flat buffer, as the kernel calls it) against this
    # interpreter's sum() of the products, pure and compiled
    rng = np.random.default_rng(5)
    buf = (rng.standard_normal(48) * 10.0 ** rng.integers(-6, 7, 48)).tolist()
    arr = np.array(buf)
    kern = jit.njit(_sumprod_at_kernel)
    for ia in range(0, 36, 6):
        want = sum(map(operator.mul, buf[ia : ia + 6], buf[42:48]))
        for flag in (False, True):
            ref = (neumaier_sum if flag else _naive_sum)(
                map(operator.mul, buf[ia : ia + 6], buf[42:48])
            )
            assert jit.sumprod_at(buf, ia, buf, 42, 6, flag).hex() == ref.hex()
            assert kern(arr, ia, flag).hex() == ref.hex()
        assert jit.sumprod_at(buf, ia, buf, 42, 6, jit.PY_SUM_NEUMAIER).hex() == want.hex()


def _sumprod_at_kernel(a, ia, flag):
    return jit.sumprod_at(a, ia, a, 42, 6, flag)


def _naive_sum(it):
    s = 0
    for x in it:
        s = s + x
    return s


# -- the `paper` allocator: its kernel (paper._solve_kernel) against its pure path (_solve_pure) --
PAPER_VARIANTS = [
    {},
    {"row_scaling": False},
    {"i_max": 10},
    {"i_max": 10, "row_scaling": False},
    {"k_max": 1, "i_max": 1},
    {"k_max": 0},
    {"k_max": 20, "i_max": 60, "eps": 100.0},
    {"g_tol": 1e-3, "margin": 0.05, "alpha": 0.7, "c": 0.01, "mu": 1e-4},
]


def paper_pair(monkeypatch, vehicle=V, name="paper", **options):
    """(pure, compiled) `name` allocators (paper, newton) with the same options."""
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = make_allocator(name, vehicle, **options)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = make_allocator(name, vehicle, **options)
    assert pure._kernel is None and comp._kernel is not None  # really two different paths
    return pure, comp


def _paper_inputs(rng, n, mg):
    """Random (nu_d, lam_hat, u_prev) of n rotors with the edge cases mixed in: saturating and
    absurd demands, lam exactly 0 or 1 (or outside [0, 1]), starts at and beyond the box edges,
    None (the allocator's own last output)."""
    kind = rng.integers(0, 6)
    if kind == 0:  # absurd: clipped to DEMAND_CLIP_RANGES ranges
        nu = (rng.choice([-1.0, 1.0]) * 1e300, *rng.uniform(-1e6, 1e6, 3))
    elif kind == 1:  # far outside the attainable set
        nu = (rng.uniform(-1.0, 4.0) * mg, *rng.uniform(-20.0, 20.0, 2), rng.uniform(-3.0, 3.0))
    else:  # near hover
        nu = (rng.uniform(0.5, 1.6) * mg, *rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.3, 0.3))
    lam = rng.uniform(-0.2, 1.2, n)
    lam[rng.random(n) < 0.25] = 0.0
    lam[rng.random(n) < 0.25] = 1.0
    r = rng.random()
    if r < 0.2:
        u_prev = None
    elif r < 0.5:  # box edges, the margin's edges and beyond
        u_prev = rng.choice([0.0, 1.0, 1e-3, 1.0 - 1e-3, -0.5, 1.5, 0.5], n).tolist()
    else:
        u_prev = rng.uniform(-0.1, 1.1, n).tolist()
    return tuple(float(x) for x in nu), lam.tolist(), u_prev


@pytest.mark.parametrize("options", PAPER_VARIANTS, ids=json.dumps)
def test_paper_random_calls_equal(monkeypatch, options):
    pure, comp = paper_pair(monkeypatch, **options)
    rng = np.random.default_rng(21)
    mg = V.mass_kg * 9.80665
    for k in range(400):
        if k % 50 == 0:
            pure.reset()
            comp.reset()
        nu, lam, u_prev = _paper_inputs(rng, 6, mg)
        a = pure.allocate_fast(nu, lam, u_prev)
        b = comp.allocate_fast(nu, lam, u_prev)
        assert same(a, b), (nu, lam, u_prev, a, b)
    assert pure.stats == comp.stats
    if options.get("k_max", 5) == 0:
        assert comp.stats["iterations"] == 0
    else:
        assert comp.stats["line_search_trials"] > 0
    if options.get("row_scaling", True) and options.get("i_max", 30) > 1 and "k_max" not in options:
        assert comp.stats["accepted_steps"] > 0  # (unscaled, Fig. 5 never accepts: module doc)


BARRIER_ALLOCATORS = [("paper", 22), ("newton", 32)]  # (name, its seed)


@pytest.mark.parametrize("airframe", ["quad_x", "octo_x"])
@pytest.mark.parametrize("name, seed", BARRIER_ALLOCATORS)
def test_barrier_allocators_other_airframes_equal(monkeypatch, airframe, name, seed):
    v = Vehicle(airframe=airframe)
    pure, comp = paper_pair(monkeypatch, vehicle=v, name=name)
    rng = np.random.default_rng(seed)
    mg = v.mass_kg * 9.80665
    for _ in range(150):
        nu, lam, u_prev = _paper_inputs(rng, v.n_rotors, mg)
        assert same(pure.allocate_fast(nu, lam, u_prev), comp.allocate_fast(nu, lam, u_prev))
    assert pure.stats == comp.stats


@pytest.mark.parametrize("name", ["paper", "newton"])
def test_barrier_allocators_warm_ramps_equal(monkeypatch, cases, name):
    # the bench's ramps, warm-started as the controller does (and from the own last output)
    pure, comp = paper_pair(monkeypatch, name=name)
    _, warm = cases
    for lam, seq in warm[::6]:
        pure.reset()
        comp.reset()
        ua = ub = None
        for k, nu in enumerate(seq):
            own = k % 3 == 2
            ua = pure.allocate_fast(tuple(_flat(nu)), _flat(lam), None if own else ua)
            ub = comp.allocate_fast(tuple(_flat(nu)), _flat(lam), None if own else ub)
            assert same(ua, ub), (lam, nu, k)
    assert pure.stats == comp.stats
    if name == "paper":
        assert comp.stats["calls_with_an_accepted_step"] > 0.9 * comp.stats["calls"]


@pytest.mark.parametrize(
    "name, options", [(n, o) for n, o in allocation_reference.VARIANTS if n in ("paper", "newton")]
)
def test_barrier_allocators_recorded_reference_sequence_equal(monkeypatch, name, options):
    calls = allocation_reference.calls()
    monkeypatch.setattr(jit, "ENABLED", False)
    out_p, st_p = allocation_reference.replay(name, options, calls, fast=True)
    monkeypatch.setattr(jit, "ENABLED", True)
    out_c, st_c = allocation_reference.replay(name, options, calls, fast=True)
    assert all(same(a, b) for a, b in zip(out_p, out_c, strict=True))
    assert st_p == st_c


@pytest.mark.parametrize("compensated", [False, True])
@pytest.mark.parametrize("name, module, seed", [("paper", paper, 23), ("newton", newton, 33)])
def test_barrier_allocators_kernels_copy_both_sum_flavours(monkeypatch, compensated, name, module,
                                                           seed):  # fmt: skip
    # the pure path's sum() is this interpreter's; forced to both flavours (the builtin replaced
    # in the module) with the kernel's flag set to match, whatever this Python is
    pure, comp = paper_pair(monkeypatch, name=name)
    monkeypatch.setattr(module, "sum", neumaier_sum if compensated else _naive_sum, raising=False)
    comp._b[module._L.neumaier] = 1.0 if compensated else 0.0
    rng = np.random.default_rng(seed)
    mg = V.mass_kg * 9.80665
    for _ in range(300):
        nu, lam, u_prev = _paper_inputs(rng, 6, mg)
        assert same(pure.allocate_fast(nu, lam, u_prev), comp.allocate_fast(nu, lam, u_prev))
    assert pure.stats == comp.stats


def test_paper_barrier_sum_and_powers_are_pythons():
    # the kernel's pieces against CPython: x ** 2 and x ** 3 (C pow(), not x * x) and sum()
    rng = np.random.default_rng(24)
    xs = rng.uniform(0.0, 1.0, 6000)
    buf = np.zeros(paper._L.size)
    kern = jit.njit(_paper_barrier_kernel)
    differ = 0
    for k in range(0, xs.size, 6):
        x = xs[k : k + 6].tolist()
        buf[paper._L.u : paper._L.u + 6] = x
        buf[paper._L.two] = 2.0
        want = sum([1.0 / (1.0 - v) ** 2 + 1.0 / v**2 for v in x])
        got, ok = kern(buf, paper._L.u, 6, jit.PY_SUM_NEUMAIER)
        assert ok and got.hex() == want.hex()
        differ += any(v**2 != v * v or v**3 != v * v * v for v in x)
    assert differ > 10  # products would not do


def _paper_barrier_kernel(b, off, nr, neumaier):
    return barrier.barrier_at(b, off, paper._L.terms, b[paper._L.two], nr, neumaier)


@pytest.mark.parametrize("margin", [1e-120, 1e-105])
def test_paper_gives_pythons_error_back_to_the_pure_path(monkeypatch, margin):
    # a start on the box edge moved only `margin` inside: x ** 3 underflows to 0 (CPython
    # raises ZeroDivisionError) or to a subnormal (1 / x ** 3 = inf); the kernel hands the call
    # to the pure path, which raises or answers as it does alone (the controller's fallback
    # handles an error), and counts nothing more
    pure, comp = paper_pair(monkeypatch, margin=margin)
    nu = (V.mass_kg * 9.80665, 0.0, 0.0, 0.0)
    start = [0.0, 0.5, 0.5, 0.5, 0.5, 0.5]
    results = []
    for alloc in (pure, comp):
        try:
            results.append(alloc.allocate_fast(nu, [1.0] * 6, start))
        except ArithmeticError as e:
            results.append(type(e))
    if margin < 1e-108:  # margin ** 3 is 0
        assert results[0] is ZeroDivisionError
    if isinstance(results[0], list):
        assert same(*results)
    else:
        assert results[0] is results[1]
    assert pure.stats == comp.stats
    # and a NaN start (outside the contract): the kernel gives up, the outputs are the pure ones
    bad = [math.nan, 0.5, 0.5, 0.5, 0.5, 0.5]
    assert same(pure.allocate_fast(nu, [1.0] * 6, bad), comp.allocate_fast(nu, [1.0] * 6, bad))
    assert pure.stats == comp.stats


def test_paper_nonfinite_inputs_equal(monkeypatch):
    pure, comp = paper_pair(monkeypatch)
    start = [0.1, 0.9, 0.5, 1.5, -0.2, 0.3]
    for nu, lam in (
        ((math.nan, 0.0, 0.0, 0.0), [1.0] * 6),
        ((10.0, math.inf, -math.inf, 0.0), [1.0] * 6),
        ((10.0, 0.1, 0.0, 0.0), [1.0, math.nan, 1.0, 1.0, 1.0, 1.0]),
    ):
        a = pure.allocate_fast(nu, lam, start)
        b = comp.allocate_fast(nu, lam, start)
        assert same(a, b), (nu, lam, a, b)
        assert all(0.0 <= x <= 1.0 for x in b)
    assert pure.stats == comp.stats


def test_paper_allocate_and_warm_up(monkeypatch):
    pure, comp = paper_pair(monkeypatch)
    b0 = comp._b.copy()
    comp.warm_up()  # scratch buffer: no state change
    assert np.array_equal(b0, comp._b) and comp.stats["calls"] == 0
    u = comp.allocate((V.mass_kg * 9.80665, 0.1, 0.0, 0.0), np.ones(6))
    assert np.array_equal(u, pure.allocate((V.mass_kg * 9.80665, 0.1, 0.0, 0.0), np.ones(6)))
    v = comp.allocate_fast((V.mass_kg * 9.80665, 0.0, 0.0, 0.0), [1.0] * 6, None)
    assert type(v) is list and type(v[0]) is float and v is not comp._last


# -- the `newton` allocator: its kernel (newton._solve_kernel) against its pure path ---------------
NEWTON_VARIANTS = [
    {},
    {"row_scaling": False},
    {"max_iter": 100, "tol": 1e-22},
    {"max_iter": 1},
    {"tau": 0.5, "margin": 0.05, "mu": 1e-2},
]


@pytest.mark.parametrize("options", NEWTON_VARIANTS, ids=json.dumps)
def test_newton_random_calls_equal(monkeypatch, options):
    pure, comp = paper_pair(monkeypatch, name="newton", **options)
    rng = np.random.default_rng(31)
    mg = V.mass_kg * 9.80665
    for k in range(400):
        if k % 50 == 0:
            pure.reset()
            comp.reset()
        nu, lam, u_prev = _paper_inputs(rng, 6, mg)
        a = pure.allocate_fast(nu, lam, u_prev)
        b = comp.allocate_fast(nu, lam, u_prev)
        assert same(a, b), (nu, lam, u_prev, a, b)
    assert pure.stats == comp.stats
    assert comp.stats["iterations"] >= 50  # since the last reset
    if options.get("max_iter", 10) > 1:
        assert comp.stats["converged_calls"] > 0 and comp.stats["backtracks"] > 0


@pytest.mark.parametrize("margin", [1e-120, 1e-200])
def test_newton_gives_pythons_error_back_to_the_pure_path(monkeypatch, margin):
    # a start on the box edge moved only `margin` inside: (1 / margin) ** 3 overflows and
    # CPython raises OverflowError; the kernel hands the call to the pure path, which raises
    pure, comp = paper_pair(monkeypatch, name="newton", margin=margin)
    nu = (V.mass_kg * 9.80665, 0.0, 0.0, 0.0)
    start = [0.0, 0.5, 0.5, 0.5, 0.5, 0.5]
    for alloc in (pure, comp):
        with pytest.raises(OverflowError):
            alloc.allocate_fast(nu, [1.0] * 6, start)
    assert pure.stats == comp.stats
    bad = [math.nan, 0.5, 0.5, 0.5, 0.5, 0.5]  # outside the contract: the pure path's answer
    assert same(pure.allocate_fast(nu, [1.0] * 6, bad), comp.allocate_fast(nu, [1.0] * 6, bad))
    assert pure.stats == comp.stats


def test_newton_warm_up_keeps_the_state(monkeypatch):
    pure, comp = paper_pair(monkeypatch, name="newton")
    b0 = comp._b.copy()
    comp.warm_up()
    assert np.array_equal(b0, comp._b) and comp.stats["calls"] == 0
    nu = (V.mass_kg * 9.80665, 0.1, 0.0, 0.0)
    assert np.array_equal(comp.allocate(nu, np.ones(6)), pure.allocate(nu, np.ones(6)))
