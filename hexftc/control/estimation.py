"""Rotor-effectiveness estimator: concurrent learning with null-space shaping, section 4.2.

`EffectivenessEstimator.update` is called once per control step (dt_s, 3 ms) with the IMU sample
of this step and the normalised command u_bar sent at the previous step (the one the rotors are
following now). It returns lam_hat (6,), the estimated effectiveness lambda_i of each rotor
(1 = nominal, 0 = total failure), eq. (14).

Pipeline per step (see docs/estimation.md for the choices and the measurements):
  actuator model U (first-order lag, exact discretisation) -> output y = (omega_dot +
  J^-1 omega x J omega, f_z) -> identical low-pass filters on y and U (19) -> history stack of p
  points (recording rule + age limit, ERRATA 6) -> gradient law (20) with normalised gain
  (ERRATA 5) and null-space shaping (21)-(23) -> clamp to the band.

The paper's model ignores aerodynamic damping: a body rate omega adds a moment -D omega that the
model attributes to the rotors (biasing lam_hat, mainly through the weak yaw row during the
spin after a failure). `EstimatorConfig.rot_damping_N_m_s` can compensate a known D; default 0
(the paper's model).

With numba (`model.jit`), the step runs as a compiled kernel with the same numbers bit for bit
(`_step_py` / `_law_py`, docs/estimation.md); `_update` is the pure reference (HEXFTC_JIT=0).
"""

from __future__ import annotations

import math
from operator import mul as _mul

import numpy as np

from hexftc.control.config import RECORD_RULES, EstimatorConfig, EstimatorError  # noqa: F401
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2, N_ROTORS, Vehicle

_isfinite = math.isfinite


class EffectivenessEstimator:
    """Concurrent-learning estimate of the rotor effectiveness lambda, eqs. (19)-(23).

    Args:
        vehicle: the vehicle model (Firefly default); B_y_omega is built from it.
        dt_s: update period, s.
        nss: null-space shaping (21)-(23) on/off.
        config: EstimatorConfig (defaults if None).

    Attributes (read-only views, valid after each `update`):
        lam_hat (6,): current estimate. detected (6,) bool: lam_hat < lambda_TH (sigma_i = 0).
        H (6x6): history stack matrix of (20), sum over stored points of U_f,i B' B U_f,i,
            in (rad/s^2)^2 (weighted by y_weights). stack_size: number of stored points.
        stack_U_f (stack_size x 6): stored diag(U_f,i), (rad/s)^2; stack_y_f (stack_size x 4);
        stack_time_s (stack_size,): recording times since reset.
        U (6,), U_f (6,), y_f (4,): actuator-model state and filtered signals.
        B_y_omega (4x6): [J^-1 B_M_omega; -(1/m) B_T_omega] (unweighted).
    """

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        dt_s: float = 0.003,
        nss: bool = True,
        config: EstimatorConfig | None = None,
    ) -> None:
        if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not dt_s > 0:
            raise EstimatorError(f"estimator dt_s = {dt_s!r} must be a number > 0")
        if not math.isfinite(dt_s):
            raise EstimatorError(f"estimator dt_s = {dt_s!r} must be finite")
        self.vehicle = vehicle or Vehicle()
        self.config = cfg = config or EstimatorConfig()
        self.dt_s = float(dt_s)
        self.nss = bool(nss)
        v = self.vehicle
        T_act = cfg.T_act_s if cfg.T_act_s is not None else v.T_act_s
        self._a_act = 1.0 - math.exp(-self.dt_s / T_act)  # exact discretisation of U lag
        self._a_f = 1.0 - math.exp(-self.dt_s / cfg.T_f_s)  # exact discretisation of (19) filters
        self.B_y_omega = np.vstack([v.J_inv @ v.B_M_omega, -v.B_T_omega / v.mass_kg])  # (19)
        self.B_y_omega.setflags(write=False)
        self._sqw = np.sqrt(np.array(cfg.y_weights))
        self._By = self.B_y_omega * self._sqw[:, None]  # weighted rows: J_CL = sum |W^.5 y~|^2
        self._J = [list(map(float, r)) for r in v.J]
        self._Ji = [list(map(float, r)) for r in v.J_inv]
        self._D = tuple(cfg.rot_damping_N_m_s)
        self._u_min_l = [float(x) for x in v.u_min]
        self._du_l = [float(x) for x in v.u_max - v.u_min]
        self._BT_l = [float(x) for x in v.B_T_omega[0]]
        self._By_l = self._By.tolist()
        self._sqw_l = self._sqw.tolist()
        self._colnorm2 = (self._By**2).sum(axis=0).tolist()  # tr(A'A) = sum_j colnorm2_j U_j^2
        self._oldest = 0
        self._min_thrust_N = cfg.min_thrust_ratio * v.mass_kg * G_M_S2
        self._warmup_steps = int(math.ceil(cfg.warmup_s / self.dt_s))
        self._max_age_steps = (
            None if cfg.max_age_s is None else max(1, int(round(cfg.max_age_s / self.dt_s)))
        )
        self._min_interval_steps = int(round(cfg.record_min_interval_s / self.dt_s))
        self._lo, self._hi = cfg.band
        self._order = cfg.filter_order
        self._idt = 1.0 / self.dt_s
        self._normalised = cfg.gain_mode == "normalised"
        self._use_nss = self.nss and cfg.k_w > 0.0
        p = cfg.p
        self._stack_U = np.zeros((p, N_ROTORS))
        self._stack_y = np.zeros((p, 4))  # weighted
        self._stack_step = np.zeros(p, dtype=np.int64)
        self._stack_A = np.zeros((p, 4, N_ROTORS))  # W^.5 B_y diag(U_f,i)
        self._stack_AtA = np.zeros((p, N_ROTORS, N_ROTORS))
        self._H = np.zeros((N_ROTORS, N_ROTORS))
        self._b = np.zeros(N_ROTORS)
        self._eye = np.eye(N_ROTORS)
        # Compiled path (model.jit): the per-step work in one kernel call on the buffers below.
        self._kern = _STEP_KERNEL if jit.use_jit() else None
        if self._kern is not None:
            self._jit_init()
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: filters re-initialise on the next update, empty stack, lam_hat0."""
        lam0 = np.broadcast_to(np.asarray(self.config.lam_hat_init, dtype=float), (N_ROTORS,))
        self._lam = [float(x) for x in lam0]
        self._n = 0
        self._H[:] = 0.0
        self._b[:] = 0.0
        self._stack_step[:] = 0
        self._steps_l = [0] * self.config.p  # recording steps (scalar copy of _stack_step)
        self._v, self._v_version = None, -1  # H's smallest eigenvector, at n_recorded
        self._H_l = [[0.0] * N_ROTORS for _ in range(N_ROTORS)]  # scalar copies for the hot path
        self._b_l = [0.0] * N_ROTORS
        self._trH = 0.0
        self._step = 0
        self._started = False
        self._U = [0.0] * N_ROTORS
        self._U_f = [[0.0] * N_ROTORS for _ in range(self._order)]
        self._y_f = [[0.0] * 4 for _ in range(self._order)]
        self._gyro_prev = (0.0, 0.0, 0.0)
        self._fz_prev = 0.0
        self._U_last_rec = None
        self._novelty_d2 = 0.0  # record_threshold^2 |U_f,last|^2
        self._last_try_step = -(10**9)
        self._score = 0.0
        self.n_recorded = 0  # points recorded since reset (diagnostics)
        if self._kern is not None:
            self._jit_reset()

    @property
    def lam_hat(self) -> np.ndarray:
        return np.array(self._lam)

    @property
    def detected(self) -> np.ndarray:
        return np.array(self._lam) < self.config.lambda_TH  # sigma_i = 0 in (23)

    @property
    def H(self) -> np.ndarray:
        return self._H.copy()

    @property
    def stack_size(self) -> int:
        return self._n

    @property
    def stack_U_f(self) -> np.ndarray:
        return self._stack_U[: self._n].copy()

    @property
    def stack_y_f(self) -> np.ndarray:
        return self._stack_y[: self._n] / self._sqw

    @property
    def stack_time_s(self) -> np.ndarray:
        return self._stack_step[: self._n] * self.dt_s

    @property
    def U(self) -> np.ndarray:
        if self._kern is not None:
            return self._U_a.copy()
        return np.array(self._U)

    @property
    def U_f(self) -> np.ndarray:
        if self._kern is not None:
            return self._Uf_last.copy()
        return np.array(self._U_f[-1])

    @property
    def y_f(self) -> np.ndarray:
        if self._kern is not None:
            return self._yf_last.copy()
        return np.array(self._y_f[-1])

    # -- the step ---------------------------------------------------------------------------
    def update(self, gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd) -> np.ndarray:
        """One estimator step.

        Args:
            gyro_frd_rad_s: (3,) body rate measured at this step, rad/s.
            accel_frd_m_s2: (3,) specific force measured at this step, m/s^2 (z < 0 in hover).
            u_bar_cmd: (6,) normalised command of the previous step, [0, 1] (clipped).
        Returns:
            lam_hat (6,) (a new array).
        Raises:
            EstimatorError (a ValueError) naming the input if it is malformed or non-finite; the
            estimator state is then unchanged.
        """
        g = _vec(gyro_frd_rad_s, 3, "gyro_frd_rad_s", None)
        a = _vec(accel_frd_m_s2, 3, "accel_frd_m_s2", None)
        ub = _vec(u_bar_cmd, N_ROTORS, "u_bar_cmd", None)
        if self._kern is not None:
            self._update_jit(g[0], g[1], g[2], a[2], ub)
            return self._lam_a.copy()
        return np.array(self._update(g[0], g[1], g[2], a[2], ub))

    def update_fast(self, gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd) -> list:
        """`update` for a trusted caller (the controller): same state change, same numbers.

        Args: as `update`, but as tuples / lists of Python floats (3, 3, 6); numpy arrays work
            but their scalars make the arithmetic slower (compiled path: other scalar types than
            float / numpy float64 compile a kernel specialisation, seconds, on first use).
        Returns:
            lam_hat as a new list of 6 floats.
        Raises:
            EstimatorError naming the input if it is non-finite or malformed (checked by one
            sum; the state is then unchanged).
        """
        try:
            g0, g1, g2 = gyro_frd_rad_s
            a0, a1, a2 = accel_frd_m_s2
            chk = g0 + g1 + g2 + a0 + a1 + a2 + sum(u_bar_cmd)
            ok = _isfinite(chk) and len(u_bar_cmd) == N_ROTORS
        except (TypeError, ValueError):
            ok = False
        if not ok:  # name the bad input
            return self.update(gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd).tolist()
        if self._kern is not None:
            return self._update_jit(g0, g1, g2, a2, u_bar_cmd)[:]
        return self._update(g0, g1, g2, a2, u_bar_cmd)[:]

    def _update(self, g0: float, g1: float, g2: float, a2: float, ub) -> list:
        """The step on finite floats: gyro (3 components), accel z, u_bar (6). Returns _lam."""
        cfg = self.config
        lg = cfg.gyro_range_rad_s  # clip to the IMU range
        g0 = -lg if g0 < -lg else (lg if g0 > lg else g0)
        g1 = -lg if g1 < -lg else (lg if g1 > lg else g1)
        g2 = -lg if g2 < -lg else (lg if g2 > lg else g2)
        la = cfg.accel_range_m_s2
        a2 = -la if a2 < -la else (la if a2 > la else a2)
        U_cmd = [  # (15), u_bar clipped to [0, 1]
            m + d * (0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x))
            for m, d, x in zip(self._u_min_l, self._du_l, ub, strict=True)
        ]
        if not self._started:  # steady-state initialisation of the filters
            self._started = True
            self._U = U_cmd[:]
            self._gyro_prev = (g0, g1, g2)
            self._fz_prev = a2
        # Actuator model dU/dt = (U_cmd - U) / T_act, exact discretisation (section 4.2).
        # omega_dot by backward difference is the mean over the last step; U, omega and f_z are
        # aligned with it by taking their mid-step values.
        aa = self._a_act
        U_old = self._U
        U = [uo + aa * (uc - uo) for uo, uc in zip(U_old, U_cmd, strict=True)]
        U_mid = [0.5 * (un + uo) for un, uo in zip(U, U_old, strict=True)]
        self._U = U
        p0, p1, p2 = self._gyro_prev
        idt = self._idt
        wx, wy, wz = 0.5 * (g0 + p0), 0.5 * (g1 + p1), 0.5 * (g2 + p2)
        (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = self._J
        D0, D1, D2 = self._D
        hx = J00 * wx + J01 * wy + J02 * wz
        hy = J10 * wx + J11 * wy + J12 * wz
        hz = J20 * wx + J21 * wy + J22 * wz
        cx = wy * hz - wz * hy + D0 * wx  # omega x J omega (+ known damping D omega)
        cy = wz * hx - wx * hz + D1 * wy
        cz = wx * hy - wy * hx + D2 * wz
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Ji
        # y of section 4.2: (omega_dot + J^-1 (omega x J omega), f_z)
        y = [
            (g0 - p0) * idt + K00 * cx + K01 * cy + K02 * cz,
            (g1 - p1) * idt + K10 * cx + K11 * cy + K12 * cz,
            (g2 - p2) * idt + K20 * cx + K21 * cy + K22 * cz,
            0.5 * (a2 + self._fz_prev),
        ]
        self._gyro_prev = (g0, g1, g2)
        self._fz_prev = a2
        # Low-pass filters (19), identical on y and U so that y_f = B_y U_f lambda holds.
        af = self._a_f
        u_in = U_mid
        first = self._step == 0
        for k in range(self._order):
            if first:
                Uf, yf = u_in[:], y[:]
            else:
                Uf = [f + af * (x - f) for f, x in zip(self._U_f[k], u_in, strict=True)]
                yf = [f + af * (x - f) for f, x in zip(self._y_f[k], y, strict=True)]
            self._U_f[k], self._y_f[k] = Uf, yf
            u_in, y = Uf, yf
        self._step += 1
        lam = self._lam
        if self._step <= self._warmup_steps:
            return lam
        if sum(map(_mul, self._BT_l, Uf)) < self._min_thrust_N:
            return lam  # no excitation: on the ground / idle
        yw = list(map(_mul, yf, self._sqw_l))
        self._record(Uf, yw)

        # Update law (20)-(23): xi = H lam - b (+ current point U_f' B' (B U_f lam - y_f)).
        xi = [sum(map(_mul, Hi, lam)) - bi for Hi, bi in zip(self._H_l, self._b_l, strict=True)]
        trH = self._trH
        if cfg.include_current:
            By0, By1, By2, By3 = self._By_l
            ul = list(map(_mul, Uf, lam))
            r0 = sum(map(_mul, By0, ul)) - yw[0]
            r1 = sum(map(_mul, By1, ul)) - yw[1]
            r2 = sum(map(_mul, By2, ul)) - yw[2]
            r3 = sum(map(_mul, By3, ul)) - yw[3]
            xi = [
                x + u * (b0 * r0 + b1 * r1 + b2 * r2 + b3 * r3)
                for x, u, b0, b1, b2, b3 in zip(xi, Uf, By0, By1, By2, By3, strict=True)
            ]
            for c, u in zip(self._colnorm2, Uf, strict=True):
                trH += c * u * u
        if self._normalised:
            gamma = cfg.gamma_0 / (self.dt_s * trH) if trH > cfg.min_trace_H else 0.0  # ERRATA 5
        else:
            gamma = cfg.gamma
        dt, lo, hi = self.dt_s, self._lo, self._hi
        if self._use_nss:
            th = cfg.lambda_TH
            w = [0.0 if x < th else 1.0 - x for x in lam]  # (23)
            xx = sum(map(_mul, xi, xi))
            if xx > 1e-300:
                c = sum(map(_mul, xi, w)) / xx
                w = [wi - c * x for wi, x in zip(w, xi, strict=True)]  # Q_xi w, (21)
            kw = cfg.k_w
            step = [-gamma * x + kw * wi for x, wi in zip(xi, w, strict=True)]
        else:
            step = [-gamma * x for x in xi]
        # Euler integration of (20), clamp to the band.
        new = []
        for x, s in zip(lam, step, strict=True):
            x = x + dt * s
            new.append(lo if x < lo else (hi if x > hi else x))
        chk = sum(new)
        if chk - chk != 0.0:  # unreachable with finite inputs
            raise EstimatorError("estimator produced a non-finite lam_hat (internal error)")
        self._lam = new
        return new

    # -- compiled path (hexftc.model.jit) ----------------------------------------------------------
    def _jit_init(self) -> None:
        """Buffers of the compiled step: constants and filter state in one float64 array, the
        counters, flags and stack recording steps in one int64 array (layout: _F_* / _I_* below).
        H, b and the stack steps become views into them, so the Python recording code (`_record`,
        `_store`, `_housekeeping`, unchanged) writes where the kernel reads."""
        cfg, p = self.config, self.config.p
        fb = np.zeros(_F_UF + 10 * self._order)
        ib = np.zeros(_I_STACK_STEP + p, dtype=np.int64)
        fb[_F_A_ACT], fb[_F_A_F], fb[_F_IDT] = self._a_act, self._a_f, self._idt
        fb[_F_MIN_THRUST] = self._min_thrust_N
        fb[_F_GYRO_RANGE], fb[_F_ACCEL_RANGE] = cfg.gyro_range_rad_s, cfg.accel_range_m_s2
        fb[_F_GAMMA_0], fb[_F_GAMMA], fb[_F_DT] = cfg.gamma_0, cfg.gamma, self.dt_s
        fb[_F_LO], fb[_F_HI], fb[_F_TH] = self._lo, self._hi, cfg.lambda_TH
        fb[_F_KW], fb[_F_MIN_TRH] = cfg.k_w, cfg.min_trace_H
        fb[_F_U_MIN : _F_U_MIN + 6] = self._u_min_l
        fb[_F_DU : _F_DU + 6] = self._du_l
        fb[_F_BT : _F_BT + 6] = self._BT_l
        fb[_F_SQW : _F_SQW + 4] = self._sqw_l
        fb[_F_COLN2 : _F_COLN2 + 6] = self._colnorm2
        fb[_F_J : _F_J + 9] = np.ravel(self._J)
        fb[_F_JI : _F_JI + 9] = np.ravel(self._Ji)
        fb[_F_D : _F_D + 3] = self._D
        fb[_F_BY : _F_BY + 24] = self._By.ravel()
        ib[_I_MAX_AGE] = -1 if self._max_age_steps is None else self._max_age_steps
        ib[_I_MIN_INT], ib[_I_WARMUP], ib[_I_ORDER] = (
            self._min_interval_steps,
            self._warmup_steps,
            self._order,
        )
        ib[_I_CURRENT], ib[_I_NORMALISED] = cfg.include_current, self._normalised
        ib[_I_NSS], ib[_I_NEUMAIER] = self._use_nss, _PY_SUM_NEUMAIER
        self._fb, self._ib = fb, ib
        self._H = fb[_F_H : _F_H + 36].reshape(N_ROTORS, N_ROTORS)
        self._b = fb[_F_B : _F_B + 6]
        self._stack_step = ib[_I_STACK_STEP:]
        self._lam_a = fb[_F_LAM : _F_LAM + 6]
        self._U_a = fb[_F_U : _F_U + 6]
        o = self._order
        self._Uf_last = fb[_F_UF + 6 * (o - 1) : _F_UF + 6 * o]
        self._yf_last = fb[_F_UF + 6 * o + 4 * (o - 1) : _F_UF + 10 * o]
        self._yw_a = fb[_F_YW : _F_YW + 4]

    def _jit_reset(self) -> None:
        """`reset` of the kernel state (the recording state is reset by `reset` itself)."""
        fb, ib = self._fb, self._ib
        fb[_F_U : _F_U + 6] = 0.0
        fb[_F_UF:] = 0.0
        fb[_F_GYRO_PREV : _F_GYRO_PREV + 3] = 0.0
        fb[_F_FZ_PREV] = 0.0
        self._lam_a[:] = self._lam
        ib[_I_STEP] = ib[_I_STARTED] = 0
        self._jit_sync_record()

    def _jit_sync_record(self) -> None:
        """Copy the recording state the kernel reads (after `_record` ran in Python)."""
        fb, ib = self._fb, self._ib
        ib[_I_N], ib[_I_OLDEST], ib[_I_LAST_TRY] = self._n, self._oldest, self._last_try_step
        # Whether `_housekeeping` has work (then the step goes through `_record` in Python).
        ib[_I_HOUSEKEEPING] = self._score is None or (
            self._v_version != self.n_recorded
            and self._n == self.config.p
            and self.config.record_rule == "min_eig"
        )
        fb[_F_TRH], fb[_F_NOVELTY_D2] = self._trH, self._novelty_d2
        if self._U_last_rec is not None:
            fb[_F_U_LAST : _F_U_LAST + 6] = self._U_last_rec

    def _update_jit(self, g0: float, g1: float, g2: float, a2: float, ub) -> list:
        """`_update` by the compiled kernel: same numbers. Steps that store a point, evaluate a
        candidate or have housekeeping to do run `_record` (numpy) between the kernel's two
        halves; the others (~93 % on the paper scenario) are one kernel call."""
        u0, u1, u2, u3, u4, u5 = ub
        code = self._kern(self._fb, self._ib, g0, g1, g2, a2, u0, u1, u2, u3, u4, u5)
        self._step += 1  # the kernel's ib[_I_STEP], kept for `_record` / `_store`
        if code == _NEEDS_RECORD:
            self._record(self._Uf_last.tolist(), self._yw_a.tolist())
            self._jit_sync_record()
            code = _LAW_KERNEL(self._fb, self._ib)
        if code:  # unreachable with finite inputs
            raise EstimatorError("estimator produced a non-finite lam_hat (internal error)")
        self._lam = lam = self._lam_a.tolist()
        return lam

    # -- history stack --------------------------------------------------------------------------
    def _record(self, Uf: list, yw: list) -> None:
        """Recording rule of the history stack (see docs/estimation.md)."""
        cfg = self.config
        n, p, step = self._n, cfg.p, self._step
        if n > 0 and self._max_age_steps is not None:
            old = self._oldest
            if step - self._steps_l[old] > self._max_age_steps:  # ERRATA 6: age limit
                self._store(old, Uf, yw)
                return
        if n > 0:
            if step - self._last_try_step < self._min_interval_steps:
                self._housekeeping()
                return
            d2 = sum([(a - b) ** 2 for a, b in zip(Uf, self._U_last_rec, strict=True)])
            if d2 < self._novelty_d2:  # novelty test
                self._housekeeping()
                return
        self._last_try_step = step
        if n < p:
            self._store(n, Uf, yw)
            return
        if cfg.record_rule == "fifo":
            self._store(self._oldest, Uf, yw)
            return
        if self._score is None:  # the score of the current H (if housekeeping has not yet)
            self._set_score()
        A = self._By * np.array(Uf)
        AtA = A.T @ A
        cand = self._H + AtA - self._stack_AtA  # (p, 6, 6): H with point j replaced
        if cfg.record_rule == "min_eig":
            j, score = _best_min_eig(cand, self._score, self._trH, self._bound_vectors())
            if j is not None:
                self._store(j, Uf, yw, A, AtA, score=score)
            return
        j, score = _reference_best_candidate(cand, self._score, cfg.record_rule)
        if j is not None:
            self._store(j, Uf, yw, A, AtA, score=score)

    def _housekeeping(self) -> None:
        """On a step that records nothing, prepare what the next candidate evaluation needs (the
        score of H, then its smallest eigenvector), one per step: the same numbers as computing
        them there, the cost spread over the otherwise cheap steps."""
        if self._score is None:
            self._set_score()
        elif self._v_version != self.n_recorded and self._n == self.config.p:
            if self.config.record_rule == "min_eig":
                self._v = np.linalg.eigh(self._H)[1][:, 0]
                self._v_version = self.n_recorded

    def _set_score(self) -> None:
        """The recording score of the current H: its smallest eigenvalue (or 1 / cond)."""
        e = np.linalg.eigvalsh(self._H)
        self._score = float(
            e[0] if self.config.record_rule == "min_eig" else e[0] / max(e[-1], 1e-300)
        )

    def _bound_vectors(self):
        """Unit vectors for the candidate bound: the cached eigenvector of the smallest eigenvalue
        of H (of an older H if H changed since: still a valid bound, often a good one), then,
        only if slots survive it, the eigenvector of the current H."""
        if self._v is not None:
            yield self._v
        if self._v_version != self.n_recorded:
            self._v = np.linalg.eigh(self._H)[1][:, 0]
            self._v_version = self.n_recorded
            yield self._v

    def _store(self, j, Uf, yw, A=None, AtA=None, score=None) -> None:
        """Put the point (U_f, W^.5 y_f) into slot j; recompute H and b of (20)."""
        if A is None:
            A = self._By * np.array(Uf)
            AtA = A.T @ A
        self._stack_U[j] = Uf
        self._stack_y[j] = yw
        self._stack_A[j] = A
        self._stack_AtA[j] = AtA
        self._stack_step[j] = self._step
        steps = self._steps_l
        steps[j] = self._step
        if j == self._n:
            self._n += 1
        n = self._n
        self._oldest = min(range(n), key=steps.__getitem__)  # first index of the oldest
        self._H[:] = self._stack_AtA[:n].sum(axis=0)  # H of (20)
        self._b[:] = np.einsum("kij,ki->j", self._stack_A[:n], self._stack_y[:n])
        self._H_l = self._H.tolist()
        self._b_l = self._b.tolist()
        H = self._H_l
        self._trH = H[0][0] + H[1][1] + H[2][2] + H[3][3] + H[4][4] + H[5][5]  # = H.trace()
        self._U_last_rec = Uf
        self._novelty_d2 = self.config.record_threshold**2 * sum(x * x for x in Uf)
        self.n_recorded += 1
        if score is not None:
            self._score = score
        elif self.config.record_rule != "fifo" and n == self.config.p:
            self._score = None  # the score of this H, computed when a candidate needs it


def _best_min_eig(cand: np.ndarray, score: float, trH: float, vectors):
    """The "min_eig" replacement: (slot, its smallest eigenvalue) or (None, None).

    Same decision and numbers as `_reference_best_candidate(cand, score, "min_eig")`, cheaper:
    for any unit vector v, the Rayleigh quotient v' H_j v bounds lambda_min(H_j) from above, so
    slots whose bound is below `score` (minus a margin of 1e-12 tr H, far above the rounding of
    both computations) cannot win and are not decomposed. `vectors`: an iterable of unit
    vectors (6,) tried in turn while slots survive. eigvalsh of a subset gives, per matrix, the
    same bits as of the whole stack.
    """
    thr = score - 1e-12 * trH
    keep = np.arange(len(cand))
    for v in vectors:
        keep = keep[(cand[keep] @ v) @ v > thr]  # v' H_j v >= lambda_min(H_j)
        if keep.size == 0:
            return None, None
    scores = np.linalg.eigvalsh(cand[keep])[:, 0]
    k = int(np.argmax(scores))
    if scores[k] > score:
        return int(keep[k]), float(scores[k])
    return None, None


def _reference_best_candidate(cand: np.ndarray, score: float, rule: str):
    """Chowdhary's replacement on the full stack: (slot, score) or (None, None)."""
    eig = np.linalg.eigvalsh(cand)  # ascending
    if rule == "min_eig":
        scores = eig[:, 0]
    else:  # "condition": maximise 1 / cond
        scores = eig[:, 0] / np.maximum(eig[:, -1], 1e-300)
    j = int(np.argmax(scores))
    if scores[j] > score:
        return j, float(scores[j])
    return None, None


def _vec(value, n: int, name: str, limit: float | None) -> list:
    """n finite floats, clipped to +-limit (if given); EstimatorError naming `name` otherwise."""
    try:
        vals = list(map(float, value))
    except (TypeError, ValueError):
        raise EstimatorError(f"{name} = {value!r} must be {n} numbers") from None
    if len(vals) != n or not all(map(math.isfinite, vals)):
        raise EstimatorError(f"{name} = {value!r} must be {n} finite numbers")
    if limit is not None:
        vals = [min(max(x, -limit), limit) for x in vals]
    return vals


# -- compiled kernels (hexftc.model.jit) -----------------------------------------------------------
# The step of `EffectivenessEstimator._update` on flat buffers, operation for operation (same order
# of every + and *: bit-identical results without fastmath); sums as CPython's sum() does them
# (`jit.sumprod`, plain up to 3.11, Neumaier-compensated from 3.12).
_PY_SUM_NEUMAIER = jit.PY_SUM_NEUMAIER
_sumprod, _clip01 = jit.sumprod, jit.clip01
_DONE, _NEEDS_RECORD, _NON_FINITE = 0, 1, 2


def _offsets(fields):
    out, off = [], 0
    for n in fields:
        out.append(off)
        off += n
    return out


# float64 buffer: constants, state, scratch; then U_f (order x 6) and y_f (order x 4) sections.
(
    _F_A_ACT, _F_A_F, _F_IDT, _F_MIN_THRUST, _F_GYRO_RANGE, _F_ACCEL_RANGE, _F_GAMMA_0, _F_GAMMA,
    _F_DT, _F_LO, _F_HI, _F_TH, _F_KW, _F_MIN_TRH, _F_FZ_PREV, _F_TRH, _F_NOVELTY_D2,
    _F_U_MIN, _F_DU, _F_BT, _F_SQW, _F_COLN2, _F_J, _F_JI, _F_D, _F_BY,
    _F_U, _F_GYRO_PREV, _F_LAM, _F_YW, _F_U_LAST, _F_H, _F_B,
    _F_UCMD, _F_UMID, _F_Y, _F_XI, _F_W, _F_UL, _F_NEW, _F_UF,
) = _offsets(
    [1] * 17  # scalars
    + [6, 6, 6, 4, 6, 9, 9, 3, 24]  # vectors / matrices of constants
    + [6, 3, 6, 4, 6, 36, 6]  # state (U .. b)
    + [6, 6, 4, 6, 6, 6, 6, 0]  # scratch; U_f at the end
)  # fmt: skip
# int64 buffer: counters and flags, then the recording steps of the p stack slots.
(
    _I_STEP, _I_STARTED, _I_N, _I_OLDEST, _I_LAST_TRY, _I_HOUSEKEEPING, _I_MAX_AGE, _I_MIN_INT,
    _I_WARMUP, _I_ORDER, _I_CURRENT, _I_NORMALISED, _I_NSS, _I_NEUMAIER, _I_STACK_STEP,
) = range(15)  # fmt: skip


def _step_py(fb, ib, g0, g1, g2, a2, u0, u1, u2, u3, u4, u5):
    """One step up to the recording rule, then the update law unless `_record` has work:
    returns _DONE (lam_hat in fb updated or frozen), _NEEDS_RECORD (U_f and W^.5 y_f in fb;
    the caller runs `_record`, then `_law`) or _NON_FINITE."""
    neu = ib[_I_NEUMAIER] != 0
    lg = fb[_F_GYRO_RANGE]  # clip to the IMU range
    g0 = -lg if g0 < -lg else (lg if g0 > lg else g0)
    g1 = -lg if g1 < -lg else (lg if g1 > lg else g1)
    g2 = -lg if g2 < -lg else (lg if g2 > lg else g2)
    la = fb[_F_ACCEL_RANGE]
    a2 = -la if a2 < -la else (la if a2 > la else a2)
    ucmd = fb[_F_UCMD : _F_UCMD + 6]  # (15), u_bar clipped to [0, 1]
    m, d = fb[_F_U_MIN : _F_U_MIN + 6], fb[_F_DU : _F_DU + 6]
    ucmd[0] = m[0] + d[0] * _clip01(u0)
    ucmd[1] = m[1] + d[1] * _clip01(u1)
    ucmd[2] = m[2] + d[2] * _clip01(u2)
    ucmd[3] = m[3] + d[3] * _clip01(u3)
    ucmd[4] = m[4] + d[4] * _clip01(u4)
    ucmd[5] = m[5] + d[5] * _clip01(u5)
    U = fb[_F_U : _F_U + 6]
    gp = fb[_F_GYRO_PREV : _F_GYRO_PREV + 3]
    if ib[_I_STARTED] == 0:  # steady-state initialisation of the filters
        ib[_I_STARTED] = 1
        U[:] = ucmd
        gp[0], gp[1], gp[2] = g0, g1, g2
        fb[_F_FZ_PREV] = a2
    # Actuator model, exact discretisation; mid-step values (see `_update`).
    aa = fb[_F_A_ACT]
    umid = fb[_F_UMID : _F_UMID + 6]
    for i in range(6):
        uo = U[i]
        un = uo + aa * (ucmd[i] - uo)
        umid[i] = 0.5 * (un + uo)
        U[i] = un
    p0, p1, p2 = gp[0], gp[1], gp[2]
    idt = fb[_F_IDT]
    wx, wy, wz = 0.5 * (g0 + p0), 0.5 * (g1 + p1), 0.5 * (g2 + p2)
    J, K, D = fb[_F_J : _F_J + 9], fb[_F_JI : _F_JI + 9], fb[_F_D : _F_D + 3]
    hx = J[0] * wx + J[1] * wy + J[2] * wz
    hy = J[3] * wx + J[4] * wy + J[5] * wz
    hz = J[6] * wx + J[7] * wy + J[8] * wz
    cx = wy * hz - wz * hy + D[0] * wx  # omega x J omega (+ known damping D omega)
    cy = wz * hx - wx * hz + D[1] * wy
    cz = wx * hy - wy * hx + D[2] * wz
    y = fb[_F_Y : _F_Y + 4]  # y of section 4.2: (omega_dot + J^-1 (omega x J omega), f_z)
    y[0] = (g0 - p0) * idt + K[0] * cx + K[1] * cy + K[2] * cz
    y[1] = (g1 - p1) * idt + K[3] * cx + K[4] * cy + K[5] * cz
    y[2] = (g2 - p2) * idt + K[6] * cx + K[7] * cy + K[8] * cz
    y[3] = 0.5 * (a2 + fb[_F_FZ_PREV])
    gp[0], gp[1], gp[2] = g0, g1, g2
    fb[_F_FZ_PREV] = a2
    # Low-pass filters (19), `order` cascaded sections, identical on y and U.
    af = fb[_F_A_F]
    order = ib[_I_ORDER]
    first = ib[_I_STEP] == 0
    u_in, y_in = umid, y
    for k in range(order):
        uf = fb[_F_UF + 6 * k : _F_UF + 6 * k + 6]
        yf = fb[_F_UF + 6 * order + 4 * k : _F_UF + 6 * order + 4 * k + 4]
        if first:
            uf[:] = u_in
            yf[:] = y_in
        else:
            for i in range(6):
                f = uf[i]
                uf[i] = f + af * (u_in[i] - f)
            for i in range(4):
                f = yf[i]
                yf[i] = f + af * (y_in[i] - f)
        u_in, y_in = uf, yf
    ib[_I_STEP] += 1
    step = ib[_I_STEP]
    if step <= ib[_I_WARMUP]:
        return _DONE
    if _sumprod(fb[_F_BT : _F_BT + 6], u_in, 6, neu) < fb[_F_MIN_THRUST]:
        return _DONE  # no excitation: on the ground / idle
    yw, sqw = fb[_F_YW : _F_YW + 4], fb[_F_SQW : _F_SQW + 4]
    for i in range(4):
        yw[i] = y_in[i] * sqw[i]
    # Recording rule (`_record`): only its cheap outcome (no attempt, nothing to prepare) here.
    n = ib[_I_N]
    if n == 0:
        return _NEEDS_RECORD
    max_age = ib[_I_MAX_AGE]
    if max_age >= 0 and step - ib[_I_STACK_STEP + ib[_I_OLDEST]] > max_age:
        return _NEEDS_RECORD  # ERRATA 6: age limit
    if step - ib[_I_LAST_TRY] >= ib[_I_MIN_INT]:
        diff = fb[_F_NEW : _F_NEW + 6]  # scratch
        last = fb[_F_U_LAST : _F_U_LAST + 6]
        for i in range(6):
            diff[i] = u_in[i] - last[i]
        if not _sumprod(diff, diff, 6, neu) < fb[_F_NOVELTY_D2]:  # novelty test
            return _NEEDS_RECORD
    if ib[_I_HOUSEKEEPING] != 0:
        return _NEEDS_RECORD
    return _law(fb, ib)


def _law_py(fb, ib):
    """Update law (20)-(23) with lam_hat, H, b, tr H, U_f and W^.5 y_f from the buffers."""
    neu = ib[_I_NEUMAIER] != 0
    o = ib[_I_ORDER]
    uf = fb[_F_UF + 6 * (o - 1) : _F_UF + 6 * o]
    lam, yw = fb[_F_LAM : _F_LAM + 6], fb[_F_YW : _F_YW + 4]
    H, b = fb[_F_H : _F_H + 36], fb[_F_B : _F_B + 6]
    xi = fb[_F_XI : _F_XI + 6]  # xi = H lam - b (+ current point U_f' B' (B U_f lam - y_f))
    for i in range(6):
        xi[i] = _sumprod(H[6 * i : 6 * i + 6], lam, 6, neu) - b[i]
    trH = fb[_F_TRH]
    if ib[_I_CURRENT] != 0:
        By = fb[_F_BY : _F_BY + 24]
        ul = fb[_F_UL : _F_UL + 6]
        for i in range(6):
            ul[i] = uf[i] * lam[i]
        r0 = _sumprod(By[0:6], ul, 6, neu) - yw[0]
        r1 = _sumprod(By[6:12], ul, 6, neu) - yw[1]
        r2 = _sumprod(By[12:18], ul, 6, neu) - yw[2]
        r3 = _sumprod(By[18:24], ul, 6, neu) - yw[3]
        for i in range(6):
            xi[i] = xi[i] + uf[i] * (
                By[i] * r0 + By[6 + i] * r1 + By[12 + i] * r2 + By[18 + i] * r3
            )
        cn = fb[_F_COLN2 : _F_COLN2 + 6]
        for i in range(6):
            trH += cn[i] * uf[i] * uf[i]
    if ib[_I_NORMALISED] != 0:  # ERRATA 5
        gamma = fb[_F_GAMMA_0] / (fb[_F_DT] * trH) if trH > fb[_F_MIN_TRH] else 0.0
    else:
        gamma = fb[_F_GAMMA]
    dt, lo, hi = fb[_F_DT], fb[_F_LO], fb[_F_HI]
    new = fb[_F_NEW : _F_NEW + 6]  # Euler step of (20), clamped to the band
    if ib[_I_NSS] != 0:
        th = fb[_F_TH]
        w = fb[_F_W : _F_W + 6]
        for i in range(6):
            w[i] = 0.0 if lam[i] < th else 1.0 - lam[i]  # (23)
        xx = _sumprod(xi, xi, 6, neu)
        if xx > 1e-300:
            c = _sumprod(xi, w, 6, neu) / xx
            for i in range(6):
                w[i] = w[i] - c * xi[i]  # Q_xi w, (21)
        kw = fb[_F_KW]
        for i in range(6):
            x = lam[i] + dt * (-gamma * xi[i] + kw * w[i])
            new[i] = lo if x < lo else (hi if x > hi else x)
    else:
        for i in range(6):
            x = lam[i] + dt * (-gamma * xi[i])
            new[i] = lo if x < lo else (hi if x > hi else x)
    chk = 0.0
    for i in range(6):
        chk += new[i]
    if chk - chk != 0.0:  # unreachable with finite inputs
        return _NON_FINITE
    lam[:] = new
    return _DONE


# Compiled lazily on the first call (None without numba); the kernels call each other by name.
_law = jit.njit(_law_py)
_STEP_KERNEL = jit.njit(_step_py)
_LAW_KERNEL = _law
