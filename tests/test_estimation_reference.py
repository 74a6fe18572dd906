"""The estimator's kernel against the readable numpy references of eqs. (15), (19)-(23) and
errata 5 (tests/reference_estimation.py), step by step over a recorded flight (hover, rotor 1
fails at 5 s: sitl/scenarios/rotor_fail.toml, 9 s, 3001 steps), on the pure and the compiled
path.

The signal path (actuator model, output y, filters eq. (19)) is integrated by the reference on its
own from the same inputs; the update law eqs. (20)-(23) is evaluated by the reference from the
kernel's lam_hat before the step and its history stack after the recording rule (the recording
decisions are the numpy code's own, tested in tests/test_estimation.py).

Tolerances (the two differ only in operation order, matrix products instead of unrolled sums):
U, U_f, y_f to 1e-12 of each vector's size; H to 1e-12 of tr H; lam_hat to 1e-12 absolute
(measured: < 8e-16 for the signals and H, 1.1e-16 for lam_hat). A wrong sign, term, index or
half-step anywhere is orders of magnitude above these.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference_estimation as ref

from hexftc.control.estimation import EffectivenessEstimator, EstimatorConfig
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2, Vehicle

VEH = Vehicle()
TOL_SIGNAL = 1e-12  # relative to the vector's size
TOL_LAM = 1e-12  # absolute
MODES = [False, True] if jit.AVAILABLE else [False]


def _close(got, want, rel, what):
    scale = max(float(np.abs(want).max()), 1e-300)
    err = float(np.abs(got - want).max())
    assert err <= rel * scale, f"{what}: error {err:.3g} > {rel:g} x {scale:.3g}"
    return err / scale


_SIGNALS: dict = {}  # the references' signal path of a flight, by its inputs: computed once


def signal_path(rows, cfg, v, dt):
    """The references' signal path on `rows` (actuator model, output y, filters eq. (19)):
    (U, U_f, y_f) of each step, read-only. It depends on the rows and these settings only,
    not on the estimator under test: tests that share them (the pure and the compiled path,
    configurations that differ in the update law) share one computation."""
    a_act = 1.0 - math.exp(-dt / (cfg.T_act_s or v.T_act_s))
    a_f = 1.0 - math.exp(-dt / cfg.T_f_s)
    D = np.array(cfg.rot_damping_N_m_s)
    key = (id(rows), id(v), dt, a_act, a_f, cfg.filter_order, D.tobytes(),
           cfg.gyro_range_rad_s, cfg.accel_range_m_s2)  # fmt: skip
    if key in _SIGNALS:
        return _SIGNALS[key][1]
    U = gyro_prev = fz_prev = None
    U_f = [None] * cfg.filter_order
    y_f = [None] * cfg.filter_order
    out = []
    for k, (g, a, u) in enumerate(rows):
        gyro = np.clip(np.array(g), -cfg.gyro_range_rad_s, cfg.gyro_range_rad_s)
        f_z = float(np.clip(a[2], -cfg.accel_range_m_s2, cfg.accel_range_m_s2))
        first = k == 0
        if first:
            gyro_prev, fz_prev = gyro, f_z
        U, U_mid = ref.actuator_model(U, np.array(u), v.u_min, v.u_max, a_act, first)
        y = ref.output_y(gyro, gyro_prev, f_z, fz_prev, v.J, dt, D)
        gyro_prev, fz_prev = gyro, f_z
        x_u, x_y = U_mid, y
        for i in range(cfg.filter_order):  # eq. (19), cascaded identical sections
            U_f[i] = x_u = ref.lowpass_19(U_f[i], x_u, a_f, first)
            y_f[i] = x_y = ref.lowpass_19(y_f[i], x_y, a_f, first)
        for x in (U, x_u, x_y):
            x.flags.writeable = False
        out.append((U, x_u, x_y))
    _SIGNALS[key] = (rows, out)  # (the rows kept alive: their id stays theirs)
    return out


def run_side_by_side(est: EffectivenessEstimator, rows, nss: bool):
    """Run `est` and the references on `rows`; assert every step; return the largest relative
    errors seen and the number of steps where the law ran."""
    cfg, v, dt = est.config, est.vehicle, est.dt_s
    B_y, wts = est.B_y_omega, np.array(cfg.y_weights)
    warmup = int(math.ceil(cfg.warmup_s / dt))
    min_thrust = cfg.min_thrust_ratio * v.mass_kg * G_M_S2
    signals = signal_path(rows, cfg, v, dt)
    worst = {"U": 0.0, "U_f": 0.0, "y_f": 0.0, "H": 0.0, "lam": 0.0, "xi_Qw": 0.0}
    n_law = 0
    for k, (g, a, u) in enumerate(rows):
        lam_before = est.lam_hat
        est.update_fast(g, a, u)
        U, x_u, x_y = signals[k]
        worst["U"] = max(worst["U"], _close(est.U, U, TOL_SIGNAL, f"U, step {k}"))
        worst["U_f"] = max(worst["U_f"], _close(est.U_f, x_u, TOL_SIGNAL, f"U_f, step {k}"))
        worst["y_f"] = max(worst["y_f"], _close(est.y_f, x_y, TOL_SIGNAL, f"y_f, step {k}"))
        if k + 1 <= warmup or v.B_T_omega[0] @ x_u < min_thrust:  # warm-up, no excitation
            np.testing.assert_array_equal(est.lam_hat, lam_before, err_msg=f"frozen, step {k}")
            continue
        n_law += 1
        H, b = ref.history_stack_20(est.stack_U_f, est.stack_y_f, B_y, wts)
        if est.stack_size:
            worst["H"] = max(worst["H"], _close(est.H, H, TOL_SIGNAL, f"H, step {k}"))
        cur = cfg.include_current
        xi = ref.gradient_xi_20(lam_before, H, b, (x_u, x_y, B_y, wts) if cur else None)
        trH = ref.trace_H(H, (x_u, B_y, wts) if cur else None)
        if cfg.gain_mode == "normalised":
            gamma = ref.gain_errata_5(trH, cfg.gamma_0, dt, cfg.min_trace_H)
        else:
            gamma = cfg.gamma
        Qw = np.zeros(6)
        if nss and cfg.k_w > 0.0:
            Qw = ref.projection_21(xi) @ ref.shaping_w_23(lam_before, cfg.lambda_TH)
            if xi @ xi > 0.0:  # eq. (22): the shaping term is orthogonal to the gradient
                rel = abs(xi @ Qw) / (np.linalg.norm(xi) * max(np.linalg.norm(Qw), 1e-300))
                worst["xi_Qw"] = max(worst["xi_Qw"], rel)
                assert rel < 1e-8, (k, rel)  # measured < 2e-11
        lam = ref.update_20(lam_before, xi, gamma, Qw, cfg.k_w, dt, cfg.band)
        err = float(np.abs(est.lam_hat - lam).max())
        worst["lam"] = max(worst["lam"], err)
        assert err <= TOL_LAM, f"lam_hat, step {k}: error {err:.3g} > {TOL_LAM:g}"
    return worst, n_law


@pytest.fixture(scope="module")
def flight():
    return ref.record_flight("sitl/scenarios/rotor_fail.toml", 9.0)


CONFIGS = {
    "paper": (True, {}),
    "no_nss": (False, {}),
    "order2_no_current_literal": (
        True,
        {"filter_order": 2, "include_current": False, "gain_mode": "literal", "gamma": 1e-4},
    ),
    "damping_fifo": (True, {"rot_damping_N_m_s": (0.01, 0.01, 0.003), "record_rule": "fifo"}),
}


@pytest.mark.slow
@pytest.mark.parametrize("compiled", MODES, ids=lambda c: "compiled" if c else "pure")
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_kernel_follows_the_equations_step_by_step(monkeypatch, flight, compiled, name):
    """Every step of the kernel equals the references to the stated tolerances."""
    nss, overrides = CONFIGS[name]
    monkeypatch.setattr(jit, "ENABLED", compiled)
    est = EffectivenessEstimator(VEH, nss=nss, config=EstimatorConfig.from_overrides(overrides))
    assert est._compiled is compiled
    worst, n_law = run_side_by_side(est, flight, nss)
    assert n_law > 2500 and est.n_recorded > 50, (n_law, est.n_recorded)
    if nss:
        assert worst["xi_Qw"] > 0.0  # the orthogonality check ran
    assert est.lam_hat[0] < 0.3  # the flight exercised the law: rotor 1 failure estimated
