"""Tests of the rotor-effectiveness estimator (section 4.2, errata 5-7).

Synthetic data come straight from the estimator's model: rotor state U follows the command with
the same first-order lag, body rates are integrated from B_y_omega U lambda (so the gyro
derivative path is exercised), f_z = -(1/m) B_T U lambda. Commands: hover allocation plus a rate
P feedback (keeps the open-loop vehicle from spinning up) plus per-rotor sinusoids ("exciting").
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from hexftc.control.estimation import EffectivenessEstimator, EstimatorConfig, EstimatorError
from hexftc.model.vehicle import Vehicle

DT = 0.003
VEH = Vehicle()
B_Y = np.vstack([VEH.J_inv @ VEH.B_M_omega, -VEH.B_T_omega / VEH.mass_kg])
FREQS_HZ = np.array([0.7, 1.1, 1.7, 2.3, 2.9, 3.7])


def simulate(
    est,
    lam_fn,
    T_s,
    excite=0.1,
    gyro_std=0.002,
    accel_std=0.05,
    seed=0,
    K_rate=20.0,
    alloc_true_lam=False,
):
    """Run `est` on synthetic data; returns (t_s (n,), lam_hat (n, 6), lam_true (n, 6)).

    lam_fn(t_s) -> true lambda (6,); excite: amplitude of the per-rotor sinusoids in u_bar (a
    number or a function of t_s); alloc_true_lam: the generator's allocator uses the true lambda
    (a perfectly adapted controller: no transient at a fault, hover stays steady).
    """
    v = VEH
    rng = np.random.default_rng(seed)
    a_act = 1.0 - math.exp(-DT / v.T_act_s)
    phases = rng.uniform(0.0, 2.0 * np.pi, 6)
    n = int(round(T_s / DT))
    lam_hat = np.zeros((n, 6))
    lam_tr = np.zeros((n, 6))
    lam0 = np.asarray(lam_fn(0.0), float)
    ub = _allocate(np.zeros(3), lam0 if alloc_true_lam else np.ones(6))
    U = v.u_bar_to_u(ub)
    w = np.zeros(3)
    for k in range(n):
        t = k * DT
        lam = np.asarray(lam_fn(t), float)
        U_prev = U
        U = U + a_act * (v.u_bar_to_u(ub) - U)  # rotors follow the previous command
        U_mid = 0.5 * (U + U_prev)
        w_mid = w
        for _ in range(2):  # implicit mid-point Euler step of J w_dot = M - w x J w
            alpha = B_Y[:3] @ (U_mid * lam) - v.J_inv @ _cross(
                w_mid.tolist(), (v.J @ w_mid).tolist()
            )
            w_mid = w + 0.5 * DT * alpha
        w = w + DT * alpha
        f_z = B_Y[3] @ (U * lam)
        gyro = w + gyro_std * rng.standard_normal(3)
        acc = np.array([0.0, 0.0, f_z]) + accel_std * rng.standard_normal(3)
        lam_hat[k] = est.update(gyro, acc, ub)
        lam_tr[k] = lam
        ex = excite(t) if callable(excite) else excite
        ub = _allocate(-K_rate * (v.J @ gyro), lam if alloc_true_lam else np.ones(6))
        ub = np.clip(ub + ex * np.sin(2.0 * np.pi * FREQS_HZ * t + phases), 0.0, 1.0)
    return np.arange(n) * DT, lam_hat, lam_tr


def _cross(a, b) -> np.ndarray:
    """np.cross of two 3-vectors (lists of floats) with the same operations (a1 b2 - a2 b1, ...,
    each product rounded, then the difference), without its general-axis machinery."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _allocate(moment_N_m, lam):
    """u_bar for hover thrust and the given moment (pseudo-inverse of B_bar Lambda, no yaw care)."""
    nu = np.array([VEH.hover_thrust_N, *moment_N_m, 0.0])[:4]
    nu[3] = moment_N_m[2]
    pinv, offset = _alloc_factors(np.asarray(lam, dtype=float).tobytes())
    return pinv @ (nu - offset)


@functools.lru_cache(maxsize=64)
def _alloc_factors(lam_bytes: bytes) -> tuple:
    """pinv(B_bar Lambda) and nu_offset(lam) of one lambda (its float64 bytes): the same
    operations on the same numbers as per call, made once (lambda is piecewise constant)."""
    lam = np.frombuffer(lam_bytes)
    return np.linalg.pinv(VEH.B_bar * lam), VEH.nu_offset(lam)


def settle_time(t, lam_hat, lam_tr, tol=0.05, after_s=0.0):
    """Last time the max abs error exceeds tol (after `after_s`), s; 0 if never."""
    err = np.abs(lam_hat - lam_tr).max(axis=1)
    bad = np.where((err > tol) & (t >= after_s))[0]
    return float(t[bad[-1]] + DT) if len(bad) else 0.0


def cfg(**kw):
    return EstimatorConfig.from_overrides(kw)


LAM_3_AT_03 = np.array([1.0, 1.0, 0.3, 1.0, 1.0, 1.0])
WEIGHTS = np.array(EstimatorConfig().y_weights)


# -- config and inputs ---------------------------------------------------------------------------
def test_config_refuses_unknown_and_bad_values():
    with pytest.raises(EstimatorError, match="gama_0"):
        EstimatorConfig.from_overrides({"gama_0": 0.1})
    for key, value in [
        ("T_f_s", 0.0),
        ("p", 0),
        ("gain_mode", "fast"),
        ("record_rule", "random"),
        ("band", (1.0, 0.0)),
        ("gamma_0", float("nan")),
        ("lam_hat_init", 2.0),
    ]:
        with pytest.raises(EstimatorError, match=key):
            EstimatorConfig.from_overrides({key: value})
    assert EstimatorConfig.from_overrides({"max_age_s": None}).max_age_s is None


def test_non_finite_input_raises_and_leaves_state_unchanged():
    est = EffectivenessEstimator()
    hover = np.full(6, VEH.u_bar_hover)
    for _ in range(200):
        est.update((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover)
    before = (est.lam_hat, est.U_f, est.y_f, est.H)
    for args, name in [
        (((0.0, float("nan"), 0.0), (0, 0, -9.8), hover), "gyro_frd_rad_s"),
        (((0.0, 0.0, 0.0), (0, 0, float("inf")), hover), "accel_frd_m_s2"),
        (((0.0, 0.0, 0.0), (0, 0, -9.8), np.r_[hover[:5], np.nan]), "u_bar_cmd"),
        (((0.0, 0.0), (0, 0, -9.8), hover), "gyro_frd_rad_s"),
        (((0.0, 0.0, 0.0), (0, 0, -9.8), hover[:5]), "u_bar_cmd"),
    ]:
        with pytest.raises(ValueError, match=name):
            est.update(*args)
    after = (est.lam_hat, est.U_f, est.y_f, est.H)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


def test_random_and_absurd_inputs_stay_in_band_and_finite():
    rng = np.random.default_rng(7)
    for band in [(0.0, 1.0), (0.1, 1.2)]:
        est = EffectivenessEstimator(config=cfg(band=band, warmup_s=0.0, lam_hat_init=0.5))
        for k in range(3000):
            scale = 10.0 ** rng.uniform(-3, 6)
            gyro = scale * rng.standard_normal(3)
            acc = scale * rng.standard_normal(3)
            ub = rng.uniform(-2.0, 3.0, 6) if k % 3 else rng.uniform(0.0, 1.0, 6)
            lam = est.update(gyro, acc, ub)
            assert np.all(np.isfinite(lam)) and np.all(np.isfinite(est.H))
            assert np.all(lam >= band[0]) and np.all(lam <= band[1])
        assert est.stack_size <= est.config.p


# -- the model path --------------------------------------------------------------------------------
def test_filtered_signals_satisfy_eq_19():
    """y_f = B_y U_f lambda eq. (19) on noise-free model data: the derivative, the gyroscopic term,
    the actuator model and the two filters are mutually consistent."""
    est = EffectivenessEstimator(config=cfg(y_weights=(1.0, 1.0, 1.0, 1.0)))
    lam = LAM_3_AT_03
    rel = []

    class Probe:
        def update(self, g, a, u):
            out = est.update(g, a, u)
            if est._I[est._IL.step] > 200:  # steps since reset
                pred = B_Y @ (est.U_f * lam)
                rel.append(np.abs(est.y_f - pred) / np.array([15.0, 10.0, 0.4, 1.6]))
            return out

    simulate(Probe(), lambda t: lam, 3.0, excite=0.15, gyro_std=0.0, accel_std=0.0)
    rel = np.array(rel)
    # A misaligned derivative (half a step) or a missing gyroscopic term gives > 1e-2.
    assert rel.max() < 2e-3, rel.max(axis=0)


def test_H_is_the_sum_over_the_stored_points():
    est = EffectivenessEstimator()
    simulate(est, lambda t: LAM_3_AT_03, 3.0)
    assert est.stack_size == est.config.p
    H_ref = np.zeros((6, 6))
    b_ref = np.zeros(6)
    for U_f, y_f in zip(est.stack_U_f, est.stack_y_f, strict=True):
        A = (B_Y * WEIGHTS[:, None] ** 0.5) * U_f
        H_ref += A.T @ A  # U_f,i^T B^T W B U_f,i, eq. (20)
        b_ref += A.T @ (WEIGHTS**0.5 * y_f)
    np.testing.assert_allclose(est.H, H_ref, rtol=1e-12)
    b = np.array(est._F[est._FL.b : est._FL.b + 6])
    np.testing.assert_allclose(b, b_ref, rtol=1e-12)
    assert np.linalg.eigvalsh(est.H)[0] > 0  # exciting data: H positive definite
    assert np.all(est.stack_time_s >= 3.0 - est.config.max_age_s - 0.01)


# -- convergence -------------------------------------------------------------------------------
@pytest.mark.parametrize("nss", [True, False])
@pytest.mark.slow
def test_converges_on_exciting_data_and_tracks_changes(nss):
    est = EffectivenessEstimator(nss=nss)

    def lam_fn(t):
        lam3 = 0.3 if t < 8.0 else (0.0 if t < 16.0 else 1.0)
        return np.array([1.0, 1.0, lam3, 1.0, 1.0, 1.0])

    t, lam_hat, lam_tr = simulate(est, lam_fn, 24.0)
    for t0, t1 in [(0.0, 8.0), (8.0, 16.0), (16.0, 24.0)]:
        m = (t >= t0) & (t < t1)
        # During the total failure the opposite rotor 6 runs near idle: its column of H is tiny
        # and, without NSS, lam_hat_6 creeps back slowly (0.89-0.91 here). Check all rotors
        # with NSS, rotor 3 alone without.
        cols = slice(None) if (nss or t0 != 8.0) else slice(2, 3)
        ts = settle_time(t[m], lam_hat[m][:, cols], lam_tr[m][:, cols], tol=0.05)
        assert ts - t0 < 4.0, (t0, ts)
    np.testing.assert_allclose(lam_hat[-1], lam_tr[-1], atol=0.02)
    m = (t > 12.0) & (t < 16.0)
    assert np.all(est.detected == (lam_tr[-1] < 0.6))
    assert np.abs(lam_hat[m, 2]).max() < 0.05


@pytest.mark.slow
def test_poor_excitation_nss_keeps_healthy_rotors_nearer_one():
    """Hover, constant rotor speeds (2 of 6 directions of lambda unobservable), rotor 3 at 0.3,
    estimate starting at 0.9 everywhere: the unobservable part of the error does not return
    without NSS (band widened so that the clamp at 1 gives no information); with NSS it does."""
    dev = {}
    for nss in (True, False):
        errs = []
        for seed in range(2):
            est = EffectivenessEstimator(nss=nss, config=cfg(lam_hat_init=0.9, band=(0.0, 1.5)))
            _, lam_hat, _ = simulate(
                est,
                lambda t: LAM_3_AT_03,
                8.0,
                excite=0.0,
                K_rate=0.0,
                alloc_true_lam=True,
                gyro_std=0.005,
                accel_std=0.1,
                seed=seed,
            )
            healthy = np.delete(lam_hat[-600:], 2, axis=1)
            errs.append(np.abs(healthy - 1.0).mean())
        dev[nss] = float(np.mean(errs))
    assert dev[True] < 0.5 * dev[False], dev
    assert dev[True] < 0.02, dev


def test_no_excitation_leaves_the_unobservable_part_unchanged():
    """Without NSS and with H singular, only directions with information move (no drift)."""
    est = EffectivenessEstimator(nss=False, config=cfg(lam_hat_init=0.9, band=(0.0, 1.5)))
    lam = LAM_3_AT_03
    _, lam_hat, _ = simulate(
        est,
        lambda t: lam,
        6.0,
        excite=0.0,
        K_rate=0.0,
        alloc_true_lam=True,
        gyro_std=0.0,
        accel_std=0.0,
    )
    e, V = np.linalg.eigh(est.H)
    assert e[1] < 1e-9 * e[-1] and e[2] > 1e-4 * e[-1]  # exactly rank 4
    N, R = V[:, :2], V[:, 2:]
    err0 = np.full(6, 0.9) - lam
    np.testing.assert_allclose(N.T @ (lam_hat[-1] - lam), N.T @ err0, atol=1e-6)
    assert np.abs(R.T @ (lam_hat[-1] - lam)).max() < 0.25 * np.abs(R.T @ err0).max()


# -- errata ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_errata_5_literal_gain_diverges_where_normalised_converges():
    res = {}
    for mode in ("literal", "normalised"):
        est = EffectivenessEstimator(config=cfg(gain_mode=mode, gamma=0.1))
        t, lam_hat, lam_tr = simulate(est, lambda t: LAM_3_AT_03, 8.0)
        res[mode] = np.abs(lam_hat - lam_tr)[t > 5.0].max()
    assert res["normalised"] < 0.05, res
    assert res["literal"] > 0.5, res  # bangs between the band limits


@pytest.mark.slow
def test_errata_6_age_limit_lets_the_estimate_follow_a_late_fault():
    """Stack filled with healthy, strongly exciting data; then a fault with milder excitation
    (the new points do not raise the smallest eigenvalue, so min-eig recording keeps the old)."""

    def lam_fn(t):
        return np.array([1.0, 1.0, 0.3 if t >= 10.0 else 1.0, 1.0, 1.0, 1.0])

    def excite(t):
        return 0.15 if t < 10.0 else 0.05

    res = {}
    for max_age in (None, 1.5):
        est = EffectivenessEstimator(config=cfg(max_age_s=max_age))
        t, lam_hat, lam_tr = simulate(est, lam_fn, 22.0, excite=excite)
        res[max_age] = (settle_time(t, lam_hat, lam_tr, after_s=10.0), lam_hat[-1, 2], est)
    ts, lam3, est = res[1.5]
    assert ts - 10.0 < 10.0 and abs(lam3 - 0.3) < 0.02
    ts, lam3, est = res[None]
    assert ts > 21.9 and lam3 > 0.45  # never settles
    assert est.stack_time_s.min() < 10.0  # pre-fault points still there


@pytest.mark.slow
def test_errata_7_nss_biases_a_partial_fault_above_threshold_towards_one():
    lam = np.array([1.0, 1.0, 0.75, 1.0, 1.0, 1.0])
    mean3 = {}
    for nss in (True, False):
        est = EffectivenessEstimator(nss=nss)
        t, lam_hat, _ = simulate(est, lambda t: lam, 10.0)
        mean3[nss] = lam_hat[t > 6.0, 2].mean()
    assert abs(mean3[False] - 0.75) < 0.01, mean3
    assert mean3[True] > 0.75 + 0.02, mean3  # pulled towards 1 (docs/estimation.md)
    assert mean3[True] < 1.0


# -- fast path and performance rewrite: same numbers ---------------------------------------------
# Computed with the estimator before the performance rewrite (commit d15c4ec) on `simulate(est,
# _lam_step_at_2s, 5.0, seed=3)`: n_recorded, sum of lam_hat, sum of (k + 1) lam_hat[k], final
# lam_hat. The rewrite reproduces them bit for bit (the recording decisions and every rounding).
REFERENCE_BEFORE_REWRITE = {
    "default": (
        True,
        {},
        91,
        9364.793607903714,
        7561155.426783941,
        [1.0, 1.0, 0.2982780459523667, 1.0, 1.0, 0.9921300367659494],
    ),
    "no_nss": (
        False,
        {},
        91,
        9327.478657345773,
        7513798.621767616,
        [1.0, 1.0, 0.29041132142511794, 1.0, 1.0, 0.9585682280616845],
    ),
    "condition": (
        True,
        {"record_rule": "condition"},
        96,
        9356.137365927563,
        7552593.377818279,
        [0.9998359710873322, 1.0, 0.2979438194208853, 1.0, 0.9996897065285302, 0.9924769867718853],
    ),
    "fifo_order2": (
        True,
        {"record_rule": "fifo", "filter_order": 2},
        157,
        9316.215326675363,
        7519657.357160332,
        [1.0, 0.9934535972897266, 0.3053782574165189, 0.9940855179480252, 1.0, 1.0],
    ),
    "no_current_p4": (
        True,
        {"include_current": False, "p": 4, "max_age_s": None},
        34,
        9321.483413815466,
        7491421.875430995,
        [1.0, 1.0, 0.3482826156170705, 1.0, 1.0, 0.7944239535830843],
    ),
}


def _lam_step_at_2s(t):
    return np.array([1.0, 1.0, 0.3 if t >= 2.0 else 1.0, 1.0, 1.0, 1.0])


@pytest.mark.parametrize("name", sorted(REFERENCE_BEFORE_REWRITE))
def test_estimates_equal_those_before_the_performance_rewrite(name):
    nss, overrides, n_rec, s1, s2, lam_end = REFERENCE_BEFORE_REWRITE[name]
    est = EffectivenessEstimator(nss=nss, config=cfg(**overrides))
    _, lam_hat, _ = simulate(est, _lam_step_at_2s, 5.0, seed=3)
    w = np.arange(1, len(lam_hat) + 1)[:, None]
    assert est.n_recorded == n_rec
    np.testing.assert_allclose(lam_hat[-1], lam_end, rtol=1e-12, atol=0.0)
    assert lam_hat.sum() == pytest.approx(s1, rel=1e-12)
    assert (w * lam_hat).sum() == pytest.approx(s2, rel=1e-12)


class _Twin:
    """Feeds every sample to `est.update` and, as lists, to `twin.update_fast`; checks equality."""

    def __init__(self, est, twin):
        self.est, self.twin, self.steps = est, twin, 0

    def update(self, g, a, u):
        out = self.est.update(g, a, u)
        fast = self.twin.update_fast(tuple(g.tolist()), tuple(a.tolist()), u.tolist())
        assert type(fast) is list and fast == out.tolist(), self.steps
        self.steps += 1
        return out


@pytest.mark.parametrize("overrides", [{}, {"record_rule": "condition", "filter_order": 2}])
def test_update_fast_equals_update(overrides):
    est = EffectivenessEstimator(config=cfg(**overrides))
    twin = EffectivenessEstimator(config=cfg(**overrides))
    probe = _Twin(est, twin)
    simulate(probe, _lam_step_at_2s, 4.0, seed=5)
    assert probe.steps > 1000 and est.n_recorded == twin.n_recorded > 20
    np.testing.assert_array_equal(est.H, twin.H)
    np.testing.assert_array_equal(est.stack_time_s, twin.stack_time_s)


def test_update_fast_refuses_bad_input_naming_it():
    est = EffectivenessEstimator()
    hover = [float(VEH.u_bar_hover)] * 6
    for _ in range(150):
        est.update_fast((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover)
    before = (est.lam_hat, est.U_f, est.y_f, est.H)
    for args, name in [
        (((0.0, float("nan"), 0.0), (0.0, 0.0, -9.8), hover), "gyro_frd_rad_s"),
        (((0.0, 0.0, 0.0), (0.0, 0.0, float("-inf")), hover), "accel_frd_m_s2"),
        (((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5] + [float("nan")]), "u_bar_cmd"),
        (((0.0, 0.0), (0.0, 0.0, -9.8), hover), "gyro_frd_rad_s"),
        (((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), hover[:5]), "u_bar_cmd"),
        (((0.0, 0.0, 0.0), None, hover), "accel_frd_m_s2"),
    ]:
        with pytest.raises(EstimatorError, match=name):
            est.update_fast(*args)
    for a, b in zip(before, (est.lam_hat, est.U_f, est.y_f, est.H), strict=True):
        np.testing.assert_array_equal(a, b)


def test_pruned_candidate_evaluation_equals_the_full_one():
    """`_best_min_eig` (Rayleigh-bound pruning) makes the decision of the full eigvalsh over the
    candidate stack, with the same score bits, for any unit vectors, including ill-conditioned
    stacks and current scores placed just below / at / above the best candidate."""
    from hexftc.control.estimation import _best_min_eig, _reference_best_candidate

    rng = np.random.default_rng(11)
    decided = {"store": 0, "keep": 0}
    for trial in range(400):
        X = rng.standard_normal((10, 6, 6)) * 10.0 ** rng.uniform(-4, 2, (10, 1, 6))
        cand = X @ X.transpose(0, 2, 1)
        if trial % 4 == 0:  # nearly singular along a common direction (hover-like)
            d = rng.standard_normal(6)
            P = np.eye(6) - np.outer(d, d) / (d @ d) * (1.0 - 1e-7)
            cand = P @ cand @ P
        trH = float(np.trace(cand.mean(axis=0)))
        eig_min = np.linalg.eigvalsh(cand)[:, 0]
        best = float(eig_min.max())
        for score in (0.0, best * (1 - 1e-15), best, float(np.sort(eig_min)[-2]), 2 * best):
            vecs = [np.linalg.eigh(cand[rng.integers(10)])[1][:, 0]]
            if trial % 2:
                u = rng.standard_normal(6)
                vecs.insert(0, u / np.linalg.norm(u))
            got = _best_min_eig(cand, score, trH, vecs)
            ref = _reference_best_candidate(cand, score, "min_eig")
            assert got == ref, (trial, score, got, ref)
            decided["store" if ref[0] is not None else "keep"] += 1
    assert min(decided.values()) > 300, decided
