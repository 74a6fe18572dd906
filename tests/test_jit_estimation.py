"""The estimator's one kernel source, compiled (numba, model.jit) against itself in CPython.

Each test builds the same estimator twice, with `jit.ENABLED` False (`_step_kernel` and `_law`
run as plain Python on list buffers, the recording rule's numpy `_record` between them) and True
(the same functions compiled, on numpy buffers, with `_record_kernel` inside the step kernel:
tests/test_jit_recording.py compares that one with `_record` call by call),
feeds both identical inputs and requires identical outputs bit for bit: lam_hat at every step,
then both whole buffers (filter states, stack, H, b, counters). Inputs: the estimator inputs of
an in-process flight with a total rotor failure (`hexftc.sim.run`,
sitl/scenarios/rotor_fail.toml) and the synthetic model data of tests/test_estimation.py.
Skipped when numba is not installed or HEXFTC_JIT=0.
"""

from __future__ import annotations

import math
import operator
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

import reference_estimation  # noqa: E402
from test_estimation import VEH, _lam_step_at_2s, simulate  # noqa: E402

from hexftc.control import estimation  # noqa: E402
from hexftc.control.estimation import RECORD_RULES, EffectivenessEstimator, EstimatorConfig  # noqa: E402
from hexftc.model import jit  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")


def pair(monkeypatch, nss=True, **overrides):
    """(pure, compiled) estimators with the same config."""
    cfg = EstimatorConfig.from_overrides(overrides)
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = EffectivenessEstimator(VEH, nss=nss, config=cfg)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = EffectivenessEstimator(VEH, nss=nss, config=cfg)
    # really two different paths: the Python functions on lists, the compiled ones on arrays
    assert pure._step_k is estimation._step_kernel and type(pure._F) is list
    assert comp._step_k is estimation._STEP_KERNEL and isinstance(comp._F, np.ndarray)
    return pure, comp


def assert_same_state(pure, comp):
    for name in ("lam_hat", "detected", "H", "stack_U_f", "stack_y_f", "stack_time_s", "U", "U_f"):
        np.testing.assert_array_equal(getattr(pure, name), getattr(comp, name), err_msg=name)
    np.testing.assert_array_equal(pure.y_f, comp.y_f)
    assert (pure.stack_size, pure.n_recorded) == (comp.stack_size, comp.n_recorded)
    # the whole state, bit for bit (as float64 / int64 bits)
    np.testing.assert_array_equal(np.array(pure._F).view(np.int64), comp._F.view(np.int64))
    np.testing.assert_array_equal(np.array(pure._I, dtype=np.int64), comp._I)


def _assert_array_equal(got, want, err_msg: str) -> None:
    """np.testing.assert_array_equal(got, want, err_msg=err_msg), not called when both are
    numeric numpy arrays of one dtype and shape with the same bytes (it would pass: the same
    values, NaN where NaN)."""
    same = (
        type(got) is np.ndarray
        and type(want) is np.ndarray
        and got.dtype == want.dtype
        and got.dtype.kind in "biuf"
        and got.shape == want.shape
        and got.tobytes() == want.tobytes()
    )
    if not same:
        np.testing.assert_array_equal(got, want, err_msg=err_msg)


@pytest.fixture(scope="module")
def flight():
    """Estimator inputs (gyro, accel, u_prev) of 9 s in process: hover, rotor 1 off at 5 s."""
    rows = reference_estimation.record_flight("sitl/scenarios/rotor_fail.toml", 9.0)
    assert len(rows) == 3001
    return rows


class Counting:
    """Wraps the step kernel: keeps its last outcome (numpy work for `_record`, or _DONE)."""

    def __init__(self, kern):
        self.kern, self.last = kern, None

    def __call__(self, *args):
        self.last = self.kern(*args)
        return self.last


def _record_state(est):
    I, IL = est._I, est._IL
    return (est.n_recorded, I[IL.last_try], I[IL.score_ok], I[IL.v_version])


@pytest.mark.parametrize("rule", RECORD_RULES)
@pytest.mark.parametrize("nss", [True, False])
def test_compiled_equals_pure_on_a_rotor_failure_flight(monkeypatch, flight, nss, rule):
    pure, comp = pair(monkeypatch, nss=nss, record_rule=rule)
    pure._step_k = counting = Counting(pure._step_k)
    comp._step_k = counting_c = Counting(comp._step_k)
    lam, in_python = [], 0
    for k, (g, a, u) in enumerate(flight):
        before = _record_state(pure)
        want = pure.update_fast(g, a, u)
        got = comp.update_fast(g, a, u)
        assert type(got) is list and got == want, k
        lam.append(got)
        # The pure kernel hands over to numpy exactly on the steps where the recording rule has
        # work (a store, a candidate evaluation, housekeeping), never for nothing; the compiled
        # one does that work itself (`_record_kernel`) and never hands over.
        work = _record_state(pure) != before
        assert (counting.last != estimation._DONE) == work, k
        assert counting_c.last == estimation._DONE, k
        in_python += work
    assert_same_state(pure, comp)
    lam = np.array(lam)
    assert lam[-1, 0] < 0.1 and lam[1600, 0] > 0.9  # the fault at 5 s was estimated
    assert pure.n_recorded > 50 and 100 < in_python < 0.15 * len(flight), in_python


@pytest.mark.slow
@pytest.mark.parametrize(
    "nss, overrides",
    [
        (True, {}),
        (False, {"record_rule": "condition", "filter_order": 2}),
        (True, {"record_rule": "fifo", "filter_order": 3, "y_weights": (1.0, 1.0, 1.0, 1.0)}),
        (True, {"include_current": False, "p": 4, "max_age_s": None}),
        (True, {"gain_mode": "literal", "gamma": 1e-4, "rot_damping_N_m_s": (0.01, 0.01, 0.003)}),
        (True, {"k_w": 0.0, "record_min_interval_s": 0.0, "band": (0.1, 1.2), "warmup_s": 0.0}),
        (False, {"lam_hat_init": (0.9, 1.0, 0.8, 1.0, 0.95, 1.0), "T_act_s": 0.03}),
    ],
)
def test_compiled_equals_pure_on_model_data(monkeypatch, nss, overrides):
    """`update` (numpy inputs) on 5 s of the tests' synthetic data, rotor 3 at 0.3 from 2 s."""
    pure, comp = pair(monkeypatch, nss=nss, **overrides)

    class Twin:
        steps = 0

        def update(self, g, a, u):
            want = pure.update(g, a, u)
            got = comp.update(g, a, u)
            _assert_array_equal(got, want, str(self.steps))
            self.steps += 1
            return want

    twin = Twin()
    simulate(twin, _lam_step_at_2s, 5.0, seed=3)
    assert twin.steps == 1667
    assert_same_state(pure, comp)
    assert comp.n_recorded > 20


def test_compiled_equals_pure_on_absurd_inputs_and_after_reset(monkeypatch):
    """Clipped gyro / accel / u_bar, steps below the thrust threshold, then reset and again."""
    pure, comp = pair(monkeypatch, warmup_s=0.0, lam_hat_init=0.5)
    for rnd in range(2):
        rng = np.random.default_rng(rnd)
        for k in range(1500):
            scale = 10.0 ** rng.uniform(-3, 4)
            g = tuple((scale * rng.standard_normal(3)).tolist())
            a = tuple((scale * rng.standard_normal(3)).tolist())
            u = (rng.uniform(-2.0, 3.0, 6) if k % 3 else rng.uniform(0.0, 1.0, 6)).tolist()
            assert comp.update_fast(g, a, u) == pure.update_fast(g, a, u), (rnd, k)
        assert_same_state(pure, comp)
        pure.reset()
        comp.reset()
        assert_same_state(pure, comp)


def test_compiled_bad_input_leaves_state_unchanged(monkeypatch):
    _, comp = pair(monkeypatch)
    hover = [float(VEH.u_bar_hover)] * 6
    for _ in range(150):
        comp.update_fast((0.01, 0.0, 0.0), (0.0, 0.0, -9.8), hover)
    before = (comp.lam_hat, comp.U, comp.U_f, comp.y_f, comp.H, comp._F.copy(), comp._I.copy())
    for args in [
        ((0.0, math.nan, 0.0), (0.0, 0.0, -9.8), hover),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5] + [math.inf]),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5]),
    ]:
        with pytest.raises(estimation.EstimatorError):
            comp.update_fast(*args)
    after = (comp.lam_hat, comp.U, comp.U_f, comp.y_f, comp.H, comp._F, comp._I)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)


def _cpython_sum_312(values):
    """sum() of floats as CPython 3.12+ computes it (Neumaier), written out in Python."""
    it = iter(values)
    s = 0 + next(it)
    c = 0.0
    for x in it:
        t = s + x
        c += (s - t) + x if abs(s) >= abs(x) else (x - t) + s
        s = t
    return s + c if c and math.isfinite(c) else s


def test_kernel_sum_is_pythons_sum():
    """The estimator's `_sumprod` (`jit.sumprod_at`), as Python and compiled (`jit.sumprod` calls
    the same source), rounds like this interpreter's sum(map(mul, a, b)) (plain up to 3.11,
    Neumaier from 3.12) and like the other algorithm with the other flag, with offsets into a
    buffer as with tuples; ill-conditioned sums (cancellation) tell the two apart."""
    assert estimation._sumprod is jit.sumprod_at and jit.sumprod.py_func is jit.sumprod_py
    rng = np.random.default_rng(3)
    differ = 0
    for _ in range(2000):
        a = rng.standard_normal(6) * 10.0 ** rng.uniform(-8, 8, 6)
        b = rng.standard_normal(6)
        a[5] = -float(np.dot(a[:5], b[:5])) / b[5]  # near-cancelling
        terms = list(map(operator.mul, a.tolist(), b.tolist()))
        neu = _cpython_sum_312(terms)
        plain = 0.0
        for x in terms:
            plain += x
        ta, tb = tuple(a.tolist()), tuple(b.tolist())  # as the kernel passes them
        buf = [0.0, *ta, 0.0, *tb]  # or as offsets into a buffer
        for flag, want in ((False, plain), (True, neu), (jit.PY_SUM_NEUMAIER, sum(terms))):
            assert jit.sumprod(ta, tb, 6, flag) == want
            assert estimation._sumprod(ta, 0, tb, 0, 6, flag) == want
            assert estimation._sumprod(buf, 1, buf, 8, 6, flag) == want
        differ += plain != neu
    assert differ > 100  # the data separate the two algorithms
    assert jit.PY_SUM_NEUMAIER == (sys.version_info >= (3, 12))


def test_warm_up_compiles_the_signatures_real_calls_use(monkeypatch):
    """`warm_up` calls each kernel once with the argument types of real calls: afterwards a flight
    (through `update_fast` and `update`) adds no specialisation, and the state is unchanged."""
    pure, comp = pair(monkeypatch)
    for est in (pure, comp):
        before = (np.array(est._F).copy(), np.array(est._I).copy())
        assert est.warm_up() >= 0.0
        np.testing.assert_array_equal(np.array(est._F), before[0])
        np.testing.assert_array_equal(np.array(est._I), before[1])
    # (_RECORD_KERNEL: called inside the step kernel only, its code linked into it)
    kernels = (estimation._STEP_KERNEL, estimation._LAW_KERNEL, estimation._RECORD_KERNEL)
    signatures = [list(k.signatures) for k in kernels]
    assert all(len(s) >= 1 for s in signatures[:2])
    twin = _Twin(pure, comp)
    simulate(twin, _lam_step_at_2s, 3.0, seed=2)
    assert comp.n_recorded > 20
    assert [list(k.signatures) for k in kernels] == signatures


class _Twin:
    """Feeds `update` (numpy inputs) to one estimator and `update_fast` (lists) to the other."""

    def __init__(self, a, b):
        self.a, self.b = a, b

    def update(self, g, a, u):
        want = self.a.update(g, a, u)
        got = self.b.update_fast(tuple(g.tolist()), tuple(a.tolist()), u.tolist())
        assert got == want.tolist()
        return want
