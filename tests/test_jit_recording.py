"""The recording rule compiled (`estimation._record_kernel`) against its numpy reference.

The pure path runs the recording rule's store, candidate evaluation and housekeeping as numpy
methods (`EffectivenessEstimator._record`); the compiled step kernel runs `_record_kernel`
instead. Here a pure estimator flies model data with a rotor failure (N = 4, 6, 8); at every
`_record` call the compiled kernel works on a copy of the buffers before it, and both buffers
after must be equal bit for bit. Each branch (store, age-limit store, candidate with and
without a replacement, the eigenvector bound taken or skipped, housekeeping of the score and
of the eigenvector) must have run, so a wrong branch cannot go unseen. Skipped without numba.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("numba")

from hexftc.control import estimation  # noqa: E402
from hexftc.control.estimation import EffectivenessEstimator, EstimatorConfig  # noqa: E402
from hexftc.model import jit  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")

_E, _IE = estimation._F, estimation._I
STORE, CANDIDATE, HOUSEKEEPING = estimation._STORE, estimation._CANDIDATE, estimation._HOUSEKEEPING


def _bits(F, I):
    return np.array(F, dtype=float).view(np.int64), np.array(I, dtype=np.int64)


class Checked:
    """Replaces a pure estimator's `_record`: runs numpy's, and the compiled kernel on a copy
    of the buffers before it; asserts both results equal bit for bit; counts the branches."""

    def __init__(self, est):
        self.est, self.numpy_record = est, est._record
        self.seen = Counter()
        est._record = self

    def __call__(self, action):
        est = self.est
        F0, I0 = np.array(est._F, dtype=float), np.array(est._I, dtype=np.int64)
        fields = ("n_recorded", "score_ok", "v_version", "n_stack")
        before = {f: int(I0[getattr(_IE, f)]) for f in fields}
        self.numpy_record(action)
        ret = estimation._RECORD_KERNEL(F0, I0, action)
        assert ret == estimation._DONE  # never undecided on these data
        want_F, want_I = _bits(est._F, est._I)
        got_F, got_I = F0.view(np.int64), I0  # (already float64 / int64: _bits without a copy)
        bad = np.flatnonzero(got_F != want_F)
        assert bad.size == 0, (action, bad[:8], F0[bad[:4]], np.array(est._F)[bad[:4]])
        np.testing.assert_array_equal(got_I, want_I, err_msg=str(action))
        after = {f: int(I0[getattr(_IE, f)]) for f in before}
        stored = after["n_recorded"] != before["n_recorded"]
        new_v = after["v_version"] != before["v_version"]
        if action == STORE:
            grew = int(I0[_IE.slot]) == before["n_stack"]
            self.seen["store", "append" if grew else "replace"] += 1
        elif action == CANDIDATE:
            self.seen["candidate", "replaced" if stored else "kept"] += 1
            self.seen["candidate bound", "new eigenvector" if new_v else "cached only"] += 1
        else:
            what = "score" if before["score_ok"] == 0 else ("eigenvector" if new_v else "none")
            self.seen["housekeeping", what] += 1


def drive(est, veh, T_s, seed, fail_rotor=1):
    """Model data for `est` (dt 3 ms): u_bar about hover with per-rotor sinusoids and noise, the
    rotors' first-order lag, omega_dot = J^-1 B_M (lambda U) (a little damping), f_z = -B_T
    (lambda U) / m, IMU noise; rotor `fail_rotor` at 0.3 from 2 s, off from 4 s."""
    rng = np.random.default_rng(seed)
    n, dt = veh.n_rotors, est.dt_s
    B_M, B_T = veh.J_inv @ veh.B_M_omega, veh.B_T_omega[0]
    a_act = 1.0 - math.exp(-dt / veh.T_act_s)
    f_hz, ph = rng.uniform(0.5, 4.0, n), rng.uniform(0.0, 2.0 * math.pi, n)
    u_prev = np.full(n, float(veh.u_bar_hover))
    U = veh.u_min + (veh.u_max - veh.u_min) * u_prev
    omega = np.zeros(3)
    for k in range(int(round(T_s / dt))):
        t = k * dt
        lam = np.ones(n)
        lam[fail_rotor] = 0.0 if t >= 4.0 else (0.3 if t >= 2.0 else 1.0)
        U += a_act * (veh.u_min + (veh.u_max - veh.u_min) * u_prev - U)
        omega = 0.99 * omega + dt * (B_M @ (lam * U))
        g = omega + 0.002 * rng.standard_normal(3)
        fz = -(B_T @ (lam * U)) / veh.mass_kg + 0.05 * rng.standard_normal()
        est.update_fast(tuple(g.tolist()), (0.0, 0.0, fz), u_prev.tolist())
        u = veh.u_bar_hover + 0.1 * np.sin(2.0 * math.pi * f_hz * t + ph)
        u_prev = np.clip(u + 0.01 * rng.standard_normal(n), 0.0, 1.0)


def pure_estimator(monkeypatch, veh, **overrides):
    monkeypatch.setattr(jit, "ENABLED", False)
    est = EffectivenessEstimator(veh, config=EstimatorConfig.from_overrides(overrides))
    assert type(est._F) is list
    return est


VEHICLES = {6: Vehicle(), 8: Vehicle(airframe="octo_x"), 4: Vehicle(airframe="quad_x")}


@pytest.mark.parametrize("n", [6, 8, 4])
def test_compiled_recording_rule_equals_numpy_min_eig(monkeypatch, n):
    veh = VEHICLES[n]
    assert veh.n_rotors == n
    seen = Counter()
    for overrides in (
        {"max_age_s": 1.5},  # the age limit's stores too
        {"record_threshold": 0.0, "record_min_interval_s": 0.0},  # a candidate every step
    ):
        est = pure_estimator(monkeypatch, veh, **overrides)
        checked = Checked(est)
        drive(est, veh, 8.0, seed=n)
        assert est.n_recorded > 20
        seen += checked.seen
    for branch in [
        ("store", "append"),
        ("store", "replace"),  # the age limit's
        ("candidate", "replaced"),
        ("candidate", "kept"),
        ("candidate bound", "new eigenvector"),  # right after a replacement
        ("candidate bound", "cached only"),
        ("housekeeping", "score"),
        ("housekeeping", "eigenvector"),
    ]:
        assert seen[branch] > 0, (branch, dict(seen))


@pytest.mark.parametrize("n", [6, 8])
def test_compiled_recording_rule_equals_numpy_condition_rule(monkeypatch, n):
    veh = VEHICLES[n]
    est = pure_estimator(monkeypatch, veh, record_rule="condition", p=6, filter_order=2)
    checked = Checked(est)
    drive(est, veh, 6.0, seed=10 + n)
    seen = checked.seen
    for branch in [("store", "append"), ("candidate", "replaced"), ("candidate", "kept"),
                   ("housekeeping", "score")]:  # fmt: skip
        assert seen[branch] > 0, (branch, dict(seen))
    print(dict(seen))


def test_compiled_recording_rule_equals_numpy_fifo(monkeypatch):
    veh = VEHICLES[8]
    est = pure_estimator(monkeypatch, veh, record_rule="fifo", p=5, record_min_interval_s=0.0)
    checked = Checked(est)
    drive(est, veh, 4.0, seed=3)
    assert checked.seen["store", "replace"] > 20 and checked.seen["candidate", "kept"] == 0


def test_undecided_bound_leaves_the_candidate_to_numpy(monkeypatch):
    """A current score placed so that the best slot's bound v' H_j v sits on the threshold: the
    compiled kernel cannot know which side numpy's BLAS rounds it to, so it hands the candidate
    evaluation back (_CANDIDATE, the buffers unchanged) and numpy's `_record` decides."""
    veh = VEHICLES[6]
    est = pure_estimator(monkeypatch, veh)
    state = {}

    def grab(action, numpy_record=est._record):
        I = est._I
        if action == CANDIDATE and I[_IE.v_version] >= 0 and "F" not in state:
            state["F"], state["I"] = np.array(est._F, dtype=float), np.array(I, dtype=np.int64)
        numpy_record(action)

    est._record = grab
    drive(est, veh, 4.0, seed=1)
    F, I = state["F"], state["I"]
    n, p, FL = veh.n_rotors, int(I[_IE.p]), est._FL
    if not I[_IE.score_ok]:  # as `_evaluate_candidate` would first: the score of H
        estimation._RECORD_KERNEL(F, I, HOUSEKEEPING)
    H = F[FL.H : FL.H + n * n].reshape(n, n)
    A = est._By * F[est._uf_off() : est._uf_off() + n]
    cand = H + A.T @ A - F[FL.stack_AtA : FL.stack_AtA + n * n * p].reshape(p, n, n)
    v = F[FL.v : FL.v + n]
    bound = float(((cand @ v) @ v).max())
    F[FL.score] = bound + 1e-12 * F[FL.trH]  # thr = score - 1e-12 tr H: the bound, give or take
    F0, I0 = F.copy(), I.copy()
    assert estimation._RECORD_KERNEL(F, I, CANDIDATE) == CANDIDATE
    np.testing.assert_array_equal(F.view(np.int64), F0.view(np.int64))
    np.testing.assert_array_equal(I, I0)
    # and the compiled estimator's `finish` then runs numpy's evaluation, as the pure one does
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = EffectivenessEstimator(veh)
    comp._F[:], comp._I[:] = F, I
    del est._record  # numpy's own again
    est._F, est._I = F.tolist(), I.tolist()
    assert comp.finish(CANDIDATE) == est.finish(CANDIDATE)
    np.testing.assert_array_equal(comp._F.view(np.int64), np.array(est._F).view(np.int64))
    np.testing.assert_array_equal(comp._I, np.array(est._I, dtype=np.int64))
