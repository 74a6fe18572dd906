"""Compiled effectiveness-estimator step (numba, model.jit) against the pure-Python reference.

Each test builds the same estimator twice, with `jit.ENABLED` False (pure `_update`) and True
(the `_step_py` kernel, `_record` in Python when it has work), feeds both identical inputs and
requires identical outputs bit for bit: lam_hat at every step, then H, b, the stack, the filter
states and the counters. Inputs: the estimator inputs of an in-process flight with a total rotor
failure (`hexftc.sim.run`, sitl/scenarios/rotor_fail.toml) and the synthetic model data of
tests/test_estimation.py. Skipped when numba is not installed or HEXFTC_JIT=0.
"""

from __future__ import annotations

import math
import operator
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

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
    assert pure._kern is None and comp._kern is not None
    return pure, comp


def assert_same_state(pure, comp):
    for name in ("lam_hat", "detected", "H", "stack_U_f", "stack_y_f", "stack_time_s", "U", "U_f"):
        np.testing.assert_array_equal(getattr(pure, name), getattr(comp, name), err_msg=name)
    np.testing.assert_array_equal(pure.y_f, comp.y_f)
    np.testing.assert_array_equal(pure._b, comp._b)
    assert (pure.stack_size, pure.n_recorded, pure._step) == (
        comp.stack_size,
        comp.n_recorded,
        comp._step,
    )


@pytest.fixture(scope="module")
def flight():
    """Estimator inputs (gyro, accel, u_prev) of 9 s in process: hover, rotor 1 off at 5 s."""
    from hexftc import sim
    from sitl.scenario import load_scenario

    rows = []
    orig = EffectivenessEstimator.update_fast

    def recording(self, g, a, u):
        rows.append((tuple(g), tuple(a), list(u)))
        return orig(self, g, a, u)

    sc = load_scenario("sitl/scenarios/rotor_fail.toml")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(EffectivenessEstimator, "update_fast", recording)
        mp.setattr(sim, "warm_up", lambda *a, **k: 0.0)  # record the flight's steps only
        sim.run(sc, progress=False, shadow_estimator=False, duration_s=9.0)
    assert len(rows) == 3001
    return rows


class Counting:
    """Wraps the kernel: keeps its last outcome (whether `_record` then ran in Python)."""

    def __init__(self, kern):
        self.kern, self.last = kern, None

    def __call__(self, *args):
        self.last = self.kern(*args)
        return self.last


def _record_state(est):
    return (est.n_recorded, est._last_try_step, est._score is None, est._v_version)


@pytest.mark.parametrize("rule", RECORD_RULES)
@pytest.mark.parametrize("nss", [True, False])
def test_compiled_equals_pure_on_a_rotor_failure_flight(monkeypatch, flight, nss, rule):
    pure, comp = pair(monkeypatch, nss=nss, record_rule=rule)
    comp._kern = counting = Counting(comp._kern)
    lam, in_python = [], 0
    for k, (g, a, u) in enumerate(flight):
        before = _record_state(pure)
        want = pure.update_fast(g, a, u)
        got = comp.update_fast(g, a, u)
        assert type(got) is list and got == want, k
        lam.append(got)
        # The kernel hands over to `_record` exactly on the steps where it has work (a store, a
        # candidate evaluation, housekeeping): a wrong cheap branch would give the same numbers
        # (`_record` decides again) but cost time, or defer housekeeping.
        work = _record_state(pure) != before
        assert (counting.last == estimation._NEEDS_RECORD) == work, k
        in_python += work
    assert_same_state(pure, comp)
    lam = np.array(lam)
    assert lam[-1, 0] < 0.1 and lam[1600, 0] > 0.9  # the fault at 5 s was estimated
    assert pure.n_recorded > 50 and 100 < in_python < 0.15 * len(flight), in_python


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
            np.testing.assert_array_equal(got, want, err_msg=str(self.steps))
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
    before = (comp.lam_hat, comp.U, comp.U_f, comp.y_f, comp.H, comp._fb.copy(), comp._ib.copy())
    for args in [
        ((0.0, math.nan, 0.0), (0.0, 0.0, -9.8), hover),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5] + [math.inf]),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5]),
    ]:
        with pytest.raises(estimation.EstimatorError):
            comp.update_fast(*args)
    after = (comp.lam_hat, comp.U, comp.U_f, comp.y_f, comp.H, comp._fb, comp._ib)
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
    """`_sumprod` rounds like this interpreter's sum(map(mul, a, b)) (plain up to 3.11,
    Neumaier from 3.12) and like the other algorithm with the other flag; ill-conditioned sums
    (cancellation) tell the two apart."""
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
        assert estimation._sumprod(a, b, 6, False) == plain
        assert estimation._sumprod(a, b, 6, True) == neu
        assert estimation._sumprod(a, b, 6, estimation._PY_SUM_NEUMAIER) == sum(terms)
        differ += plain != neu
    assert differ > 100  # the data separate the two algorithms
    assert estimation._PY_SUM_NEUMAIER == (sys.version_info >= (3, 12))
