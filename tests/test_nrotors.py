"""The controller for N rotors (issue 16 item 2): allocators, estimator and the controller on
airframes of 4 to 12 rotors, against independent computations (scipy's box-constrained least
squares, numpy's pseudo-inverse, the estimator's model), compiled against pure bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from hexftc.control.allocation import make_allocator
from hexftc.control.allocation.common import Problem
from hexftc.control.config import ControllerConfigError, controller_config
from hexftc.control.controller import Controller
from hexftc.control.estimation import EffectivenessEstimator
from hexftc.model import jit
from hexftc.model.airframe import Rotor
from hexftc.model.vehicle import Vehicle

DT = 0.003


def dodeca() -> Vehicle:
    """A 12-rotor X (not shipped): rotors at 15 + 30 k deg on 0.4 m arms, alternating spin."""
    rotors = [
        Rotor(azimuth_deg=15.0 + 30.0 * k, direction="cw" if k % 2 == 0 else "ccw")
        for k in range(12)
    ]
    return Vehicle.from_overrides(
        {"rotors": rotors, "arm_length_m": 0.4, "mass_kg": 3.0,
         "inertia_kg_m2": [0.2, 0.25, 0.45], "description": "dodecarotor X (test)"}
    )  # fmt: skip


VEHICLES = {name: Vehicle(airframe=name) for name in ("quad_x", "octo_x", "hexa_tilted")}
VEHICLES["octo_coax_x8"] = Vehicle(airframe="octo_coax_x8")
VEHICLES["dodeca"] = dodeca()


def _vehicle(name: str) -> Vehicle:
    return VEHICLES[name]


def _cases(veh: Vehicle, seed: int = 3):
    """(lam, nu_d): nominal and every single total failure, random demands about hover."""
    rng = np.random.default_rng(seed)
    n, mg = veh.n_rotors, veh.hover_thrust_N
    out = []
    for dead in (None, *range(n)):
        lam = np.ones(n)
        if dead is not None:
            lam[dead] = 0.0
        for _ in range(3):
            nu = np.array([rng.uniform(0.7, 1.3) * mg, *rng.uniform(-1.0, 1.0, 2),
                           rng.uniform(-0.2, 0.2)])  # fmt: skip
            out.append((lam, nu))
    return out


def _lsq_opt(problem: Problem, nu_d, lam):
    sw = np.sqrt(problem.W)
    res = lsq_linear(sw[:, None] * problem.A * lam, sw * problem.nu_s(nu_d, lam),
                     bounds=(0.0, 1.0), method="bvls", tol=1e-14)  # fmt: skip
    return problem.weighted_residual(np.clip(res.x, 0.0, 1.0), nu_d, lam)


@pytest.mark.parametrize("name", list(VEHICLES))
def test_wls_reaches_the_box_constrained_optimum_for_any_rotor_count(name):
    veh = _vehicle(name)
    alloc = make_allocator("wls", veh)
    assert alloc.n_rotors == veh.n_rotors
    for lam, nu in _cases(veh):
        u = alloc.allocate(nu, lam)
        assert u.shape == (veh.n_rotors,) and np.all((u >= 0.0) & (u <= 1.0))
        assert alloc.problem.weighted_residual(u, nu, lam) <= (
            1.01 * _lsq_opt(alloc.problem, nu, lam) + 1e-9
        )
    assert alloc.stats["max_iter_hits"] == 0


@pytest.mark.parametrize("name", ["quad_x", "octo_x", "dodeca"])
def test_barrier_allocators_and_pinv_for_any_rotor_count(name):
    veh = _vehicle(name)
    P = Problem(veh)
    for lam, nu in _cases(veh)[:: max(1, veh.n_rotors // 3)]:
        r_opt = _lsq_opt(P, nu, lam)
        for alg in ("newton", "paper"):
            alloc = make_allocator(alg, veh, **({"i_max": 30} if alg == "paper" else {}))
            for _ in range(40):  # warm-started, as in flight
                u = alloc.allocate(nu, lam)
            assert u.shape == (veh.n_rotors,) and np.all((u > 0.0) & (u < 1.0))
            assert P.weighted_residual(u, nu, lam) <= 5.0 * r_opt + 0.01, alg
        # pinv: numpy's pseudo-inverse of B Lambda, saturated (the closed form's oracle)
        pinv = make_allocator("pinv", veh)
        u = pinv.allocate(nu, lam)
        raw = np.linalg.pinv(veh.B_nu_omega * lam) @ nu
        want = np.clip((np.clip(raw, veh.u_min, veh.u_max) - veh.u_min) / (veh.u_max - veh.u_min),
                       0.0, 1.0)  # fmt: skip
        np.testing.assert_allclose(u, want, atol=1e-9)


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba off")
@pytest.mark.parametrize("name", ["quad_x", "octo_x", "dodeca"])
def test_compiled_wls_equals_pure_for_any_rotor_count(monkeypatch, name):
    veh = _vehicle(name)
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = make_allocator("wls", veh)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = make_allocator("wls", veh)
    assert pure._kernel is None and comp._kernel is not None
    rng = np.random.default_rng(2)
    n = veh.n_rotors
    for lam, nu in _cases(veh) * 3:
        lam = (lam * rng.uniform(0.5, 1.2, n)).tolist()
        u_prev = None if rng.random() < 0.5 else rng.uniform(-0.2, 1.2, n).tolist()
        a = pure.allocate_fast(tuple(nu.tolist()), lam, u_prev)
        b = comp.allocate_fast(tuple(nu.tolist()), lam, u_prev)
        assert a == b and len(a) == n
    assert pure.stats == comp.stats


def test_allocators_refuse_a_wrong_rotor_count():
    veh = _vehicle("octo_x")
    for alg in ("wls", "paper", "newton", "pinv"):
        alloc = make_allocator(alg, veh)
        with pytest.raises(ValueError, match="8 numbers"):
            alloc.allocate((veh.hover_thrust_N, 0, 0, 0), np.ones(6))
    with pytest.raises(ValueError, match="8 numbers"):
        make_allocator("wls", veh, u_pref=[0.5] * 6)


# -- estimator -----------------------------------------------------------------------------------
def _cross(a, b):
    """np.cross of two 3-vectors, the same products and differences in the same order (so the
    same bits), without np.cross's generic axis handling."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def simulate(est, veh: Vehicle, lam_fn, T_s, seed=0, excite=0.1):
    """The estimator's own model as the plant (as tests/test_estimation.py, any rotor count):
    rotors follow the command with the first-order lag; body rates from B_y U lambda; f_z;
    hover allocation by pseudo-inverse with a rate P loop, per-rotor sinusoids.
    Returns (t, lam_hat (n, N), lam_true (n, N))."""
    rng = np.random.default_rng(seed)
    N = veh.n_rotors
    B_y = np.vstack([veh.J_inv @ veh.B_M_omega, -veh.B_T_omega / veh.mass_kg])
    freqs = 0.7 + 0.45 * np.arange(N)
    phases = rng.uniform(0.0, 2.0 * np.pi, N)
    a_act = 1.0 - math.exp(-DT / veh.T_act_s)

    P, offset = np.linalg.pinv(veh.B_bar), veh.nu_offset(np.ones(N))  # constant: once

    def alloc(moment):
        nu = np.array([veh.hover_thrust_N, *moment])
        return P @ (nu - offset)

    n = int(round(T_s / DT))
    lam_hat, lam_tr = np.zeros((n, N)), np.zeros((n, N))
    ub = alloc(np.zeros(3))
    U = veh.u_bar_to_u(ub)
    w = np.zeros(3)
    for k in range(n):
        t = k * DT
        lam = np.asarray(lam_fn(t), float)
        U_prev = U
        U = U + a_act * (veh.u_bar_to_u(ub) - U)
        U_mid = 0.5 * (U + U_prev)
        w_mid = w
        for _ in range(2):
            alpha = B_y[:3] @ (U_mid * lam) - veh.J_inv @ _cross(w_mid, veh.J @ w_mid)
            w_mid = w + 0.5 * DT * alpha
        w = w + DT * alpha
        gyro = w + 0.002 * rng.standard_normal(3)
        acc = np.array([0.0, 0.0, B_y[3] @ (U * lam)]) + 0.05 * rng.standard_normal(3)
        lam_hat[k] = est.update(gyro, acc, ub)
        lam_tr[k] = lam
        wave = excite * np.sin(2 * np.pi * freqs * t + phases)
        ub = np.clip(alloc(-20.0 * (veh.J @ gyro)) + wave, 0.0, 1.0)
    return np.arange(n) * DT, lam_hat, lam_tr


@pytest.mark.slow
@pytest.mark.parametrize("name,rotor", [("octo_x", 7), ("quad_x", 2), ("dodeca", 11)])
def test_the_estimator_finds_a_failed_rotor_for_any_rotor_count(name, rotor):
    veh = _vehicle(name)
    est = EffectivenessEstimator(veh)
    N = veh.n_rotors

    def lam_fn(t):
        lam = np.ones(N)
        if t >= 4.0:
            lam[rotor - 1] = 0.0
        return lam

    t, lam_hat, lam_tr = simulate(est, veh, lam_fn, 12.0)
    assert lam_hat.shape == (len(t), N) and est.H.shape == (N, N)
    np.testing.assert_allclose(lam_hat[-1], lam_tr[-1], atol=0.05)
    assert est.detected.tolist() == [i == rotor - 1 for i in range(N)]
    assert np.linalg.eigvalsh(est.H)[0] > 0  # exciting data: every direction of lambda seen


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba off")
@pytest.mark.parametrize("name", ["quad_x", "octo_x", "dodeca"])
def test_compiled_estimator_equals_pure_for_any_rotor_count(monkeypatch, name):
    veh = _vehicle(name)
    N = veh.n_rotors
    monkeypatch.setattr(jit, "ENABLED", False)
    pure = EffectivenessEstimator(veh)
    monkeypatch.setattr(jit, "ENABLED", True)
    comp = EffectivenessEstimator(veh)

    def lam_fn(t):
        lam = np.ones(N)
        lam[1] = 1.0 if t < 2.0 else 0.3
        return lam

    class Both:  # feeds the same samples to both, checks each step
        def update(self, g, a, u):
            x = pure.update_fast(g.tolist(), a.tolist(), u.tolist())
            y = comp.update_fast(g.tolist(), a.tolist(), u.tolist())
            assert x == y
            return np.array(y)

    simulate(Both(), veh, lam_fn, 5.0)
    assert pure.stack_size == comp.stack_size > 0
    assert np.array_equal(pure.H, comp.H)


def test_null_space_shaping_for_n_rotors_is_orthogonal_to_xi():
    """eq. (21): the shaping term Q_xi w is orthogonal to xi (so the Lyapunov rate of (22) is
    unchanged) and equals w - xi (xi'w)/(xi'xi), for N = 8 (the kernel's work vectors)."""
    from hexftc.control import estimation as E

    veh = _vehicle("octo_x")
    est = EffectivenessEstimator(veh)
    F, n = list(est._F), veh.n_rotors
    rng = np.random.default_rng(4)
    xi, lam = rng.standard_normal(n), rng.uniform(0.0, 1.0, n)
    F[E._F.xi : E._F.xi + n], F[E._F.lam : E._F.lam + n] = xi.tolist(), lam.tolist()
    E._shaping(F, 0.6, False, n)
    q = np.array(F[E._F.w : E._F.w + n])
    w = np.where(lam < 0.6, 0.0, 1.0 - lam)
    np.testing.assert_allclose(q, w - xi * (xi @ w) / (xi @ xi), rtol=1e-12)
    assert abs(q @ xi) < 1e-12 * np.linalg.norm(xi) * np.linalg.norm(w)


def test_estimator_and_controller_refuse_wrong_rotor_counts():
    veh = _vehicle("octo_x")
    with pytest.raises(ValueError, match="must be 8"):
        EffectivenessEstimator(veh).update((0, 0, 0), (0, 0, -9.8), [0.5] * 6)
    scen = type("S", (), {"controller": {"estimator": {"lam_hat_init": [1.0] * 6}},
                          "vehicle": veh})()  # fmt: skip
    with pytest.raises(ControllerConfigError, match="lam_hat_init.*8 numbers"):
        controller_config(scen)
    with pytest.raises(ControllerConfigError, match="u_pref.*8 numbers"):
        Controller(veh, {"allocator_options": {"u_pref": [0.5] * 6}})
    c = Controller(veh, {"estimator_mode": "oracle"})
    with pytest.raises(ValueError, match="8 numbers"):
        c.set_effectiveness_oracle([1.0] * 6)
    assert len(c.u_bar) == 8 and len(c.lam_hat) == 8
