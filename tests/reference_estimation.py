"""Readable numpy references of the estimator's equations (paper section 4.2, errata 5 and 6).

One function per equation, in the matrix form the paper writes it; not the implementation (the
scalar kernel of hexftc/control/estimation.py, with its own operation order). The tests in
tests/test_estimation_reference.py run the kernel and these side by side, step by step, over a
recorded flight and compare them with stated tolerances. `record_flight` records such a flight.
"""

from __future__ import annotations

import functools

import numpy as np


def actuator_model(U, u_bar, u_min, u_max, a_act, first):
    """U_cmd = u_min + (u_max - u_min) clip(u_bar, 0, 1), eq. (15), and one exact step of the
    actuator model dU/dt = (U_cmd - U) / T_act (a_act = 1 - exp(-dt / T_act)).

    first: the first step after reset (U starts at U_cmd). Returns (U at the end of the step,
    U at mid-step: the mean of its start and end values).
    """
    U_cmd = u_min + (u_max - u_min) * np.clip(u_bar, 0.0, 1.0)
    U0 = U_cmd if first else U
    U1 = U_cmd + (1.0 - a_act) * (U0 - U_cmd)
    return U1, 0.5 * (U0 + U1)


def output_y(gyro, gyro_prev, f_z, f_z_prev, J, dt, D=(0.0, 0.0, 0.0)):
    """y = (omega_dot + J^-1 (omega x J omega), f_z) of section 4.2, at mid-step.

    omega_dot is the backward difference of the gyro (the mean over the step), so omega and f_z
    are the means of this and the previous sample. D: known rotational damping (the estimator's
    option; 0 in the paper's model), added to the moment as D omega.
    """
    omega = 0.5 * (gyro + gyro_prev)
    omega_dot = (gyro - gyro_prev) / dt
    rot = omega_dot + np.linalg.solve(J, np.cross(omega, J @ omega) + np.asarray(D) * omega)
    return np.concatenate([rot, [0.5 * (f_z + f_z_prev)]])


def lowpass_19(x_f, x, a_f, first):
    """The filters of eq. (19), x_f' = (x - x_f) / T_f, exactly discretised (a_f = 1 -
    exp(-dt / T_f)); the same on y and U, started at the first sample."""
    return x.copy() if first else x + (1.0 - a_f) * (x_f - x)


def history_stack_20(stack_U_f, stack_y_f, B_y, weights):
    """H and b of eq. (20) over the stored points: H = sum_i U_f,i' B' W B U_f,i,
    b = sum_i U_f,i' B' W y_f,i (W = diag(weights): the output weights of J_CL)."""
    H = np.zeros((6, 6))
    b = np.zeros(6)
    for U_f, y_f in zip(stack_U_f, stack_y_f, strict=True):
        H_i, b_i = _point_20(U_f, y_f, B_y, weights)
        H += H_i
        b += b_i
    return H, b


_POINTS: dict = {}  # a stored point's terms, by the bytes of its inputs (read-only arrays)


def _point_20(U_f, y_f, B_y, weights):
    """One stored point's terms of eq. (20): U_f' B' W B U_f and U_f' B' W y_f. A point stays
    in the stack for many steps: its terms are computed once (the same numbers every time)."""
    key = (U_f.tobytes(), y_f.tobytes(), B_y.tobytes(), np.asarray(weights).tobytes())
    terms = _POINTS.get(key)
    if terms is None:
        W = np.diag(weights)
        BU = B_y @ np.diag(U_f)
        terms = BU.T @ W @ BU, BU.T @ W @ y_f
        for t in terms:
            t.flags.writeable = False
        _POINTS[key] = terms
    return terms


def gradient_xi_20(lam_hat, H, b, current=None):
    """xi = dJ_CL / dlam_hat of eq. (20): sum_i U_f,i' B' W (B U_f,i lam_hat - y_f,i) = H lam_hat
    - b, plus the current point's term when current = (U_f, y_f, B_y, weights)."""
    xi = H @ lam_hat - b
    if current is not None:
        U_f, y_f, B_y, weights = current
        BU = B_y @ np.diag(U_f)
        xi = xi + BU.T @ np.diag(weights) @ (BU @ lam_hat - y_f)
    return xi


def trace_H(H, current=None):
    """tr H, with the current point's U_f' B' W B U_f when current = (U_f, B_y, weights)."""
    t = np.trace(H)
    if current is not None:
        U_f, B_y, weights = current
        BU = B_y @ np.diag(U_f)
        t += np.trace(BU.T @ np.diag(weights) @ BU)
    return t


def gain_errata_5(trH, gamma_0, dt, min_trace_H):
    """Errata 5: gamma = gamma_0 / (dt tr H), so one Euler step moves lam_hat by gamma_0 H / tr H
    of the error (stable for gamma_0 < 2); 0 below min_trace_H (no information)."""
    return gamma_0 / (dt * trH) if trH > min_trace_H else 0.0


def projection_21(xi):
    """Q_xi = I - xi xi' / (xi' xi) of eq. (21) (I when xi = 0)."""
    xx = xi @ xi
    return np.eye(6) if xx <= 1e-300 else np.eye(6) - np.outer(xi, xi) / xx


def shaping_w_23(lam_hat, lambda_TH):
    """w = diag(sigma) (1 - lam_hat) of eq. (23), sigma_i = 0 if lam_hat_i < lambda_TH else 1."""
    sigma = (lam_hat >= lambda_TH).astype(float)
    return sigma * (1.0 - lam_hat)


def update_20(lam_hat, xi, gamma, Qw, k_w, dt, band):
    """One Euler step of eq. (20), lam_hat' = -gamma xi + k_w Q_xi w, clamped to the band.

    By eq. (22) the shaping term does not change the cost's rate: xi' Q_xi w = 0.
    """
    return np.clip(lam_hat + dt * (-gamma * xi + k_w * Qw), band[0], band[1])


@functools.cache
def record_flight(scenario: str = "sitl/scenarios/rotor_fail.toml", duration_s: float = 9.0):
    """The estimator inputs (gyro, accel, u_prev) of each step of an in-process flight (cached
    per test process): a tuple of (tuple, tuple, list) of floats."""
    import pytest

    from hexftc import sim
    from hexftc.control.estimation import EffectivenessEstimator
    from hexftc.scenario import load_scenario

    rows = []
    orig = EffectivenessEstimator.update_fast

    def recording(self, g, a, u):
        rows.append((tuple(g), tuple(a), list(u)))
        return orig(self, g, a, u)

    from hexftc.control.controller import Controller

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(EffectivenessEstimator, "update_fast", recording)
        # every period component by component (the fast path calls the kernels directly; the
        # same flight, tests/test_fastpath.py)
        mp.setattr(Controller, "_fast_ok", lambda self, imu: False)
        mp.setattr(sim, "warm_up", lambda *a, **k: 0.0)  # record the flight's steps only
        sim.run(
            load_scenario(scenario), progress=False, shadow_estimator=False, duration_s=duration_s
        )
    return tuple(rows)
