"""Rotor-effectiveness estimator: concurrent learning with null-space shaping, section 4.2.

`EffectivenessEstimator.update` is called once per control step (dt_s, 3 ms) with the IMU sample
of this step and the normalised command u_bar sent at the previous step (the one the rotors are
following now). It returns lam_hat (N,), the estimated effectiveness lambda_i of each of the
vehicle's N rotors (1 = nominal, 0 = total failure), eq. (14); lambda, B_y, H and the
null-space shaping of eqs. (21)-(23) are sized by N.

Pipeline per step (see docs/estimation.md for the choices and the measurements):
  actuator model U (first-order lag, exact discretisation) -> output y = (omega_dot +
  J^-1 omega x J omega, f_z) -> identical low-pass filters on y and U, eq. (19) -> history stack
  of p points (recording rule + age limit, errata 6) -> update law eq. (20) with normalised gain
  (errata 5) and null-space shaping eqs. (21)-(23) -> clamp to the band.

The paper's model ignores aerodynamic damping: a body rate omega adds a moment -D omega that the
model attributes to the rotors (biasing lam_hat, mainly through the weak yaw row during the
spin after a failure). `EstimatorConfig.rot_damping_N_m_s` can compensate a known D; default 0
(the paper's model).

One source (hexftc.model.jit): the whole numeric state is one float buffer `_F` and one int
buffer `_I` (layouts at the end of this file); one kernel per step, `_step_kernel`, made of the
cores `_actuator`, `_output`, `_filters`, `_recording_rule`, `_law` (with `_xi_stack`,
`_current_point`, `_shaping`), runs compiled by numba or, unchanged, as plain Python
(HEXFTC_JIT=0). The parts of the recording rule that need eigenvalues or BLAS (`_store`,
`_evaluate_candidate`, `_housekeeping`) are numpy methods on the pure path (the reference: the
step kernel returns, numpy works on the buffers, then `_law` runs); the compiled step kernel
does the same work in `_record_kernel` (numba's np.linalg, the products written out as numpy
rounds them), to the bit, so a compiled step never leaves the kernel.
"""

from __future__ import annotations

import math
import time
import types

import numpy as np

from hexftc.control.config import RECORD_RULES, EstimatorConfig, EstimatorError  # noqa: F401
from hexftc.model import jit
from hexftc.model.airframe import MAX_ROTORS
from hexftc.model.vehicle import G_M_S2, Vehicle

try:  # the gufuncs behind np.linalg.eigvalsh / eigh (the same LAPACK calls, same bits)
    from numpy.linalg import _umath_linalg as _lapack
except ImportError:  # pragma: no cover - another numpy layout: the public functions
    _lapack = None

_isfinite = math.isfinite


class EffectivenessEstimator:
    """Concurrent-learning estimate of the rotor effectiveness lambda, eqs. (19)-(23).

    Args:
        vehicle: the vehicle model (Firefly default); B_y_omega is built from it.
        dt_s: update period, s.
        nss: null-space shaping eqs. (21)-(23) on/off.
        config: EstimatorConfig (defaults if None).

    Attributes (read-only copies, valid after each `update`; N the vehicle's rotors):
        lam_hat (N,): current estimate. detected (N,) bool: lam_hat < lambda_TH (sigma_i = 0).
        H (NxN): history stack matrix of eq. (20), sum over stored points of U_f,i B' B U_f,i,
            in (rad/s^2)^2 (weighted by y_weights). stack_size: number of stored points.
        stack_U_f (stack_size x N): stored diag(U_f,i), (rad/s)^2; stack_y_f (stack_size x 4);
        stack_time_s (stack_size,): recording times since reset. n_recorded: points recorded
        since reset (diagnostics).
        U (N,), U_f (N,), y_f (4,): actuator-model state and filtered signals.
        B_y_omega (4xN): [J^-1 B_M_omega; -(1/m) B_T_omega] (unweighted).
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
        self.vehicle = v = vehicle or Vehicle()
        self.config = cfg = config or EstimatorConfig()
        self.dt_s = dt = float(dt_s)
        self.nss = bool(nss)
        self.n_rotors = n = v.n_rotors
        self._pad = PAD[n:]  # u_bar to the kernel: n values, then zeros up to MAX_ROTORS
        self.B_y_omega = np.vstack([v.J_inv @ v.B_M_omega, -v.B_T_omega / v.mass_kg])  # eq. (19)
        self.B_y_omega.setflags(write=False)
        self._sqw = np.sqrt(np.array(cfg.y_weights))
        self._By = self.B_y_omega * self._sqw[:, None]  # weighted rows: J_CL = sum |W^.5 y~|^2
        self._p, self._rule = cfg.p, RECORD_RULES.index(cfg.record_rule)
        # The two buffers (layouts `_F`, `_I` below, plus the sections whose sizes depend on
        # filter_order and p) and the kernels that run on them: compiled or plain Python.
        self._compiled = jit.use_jit()
        if self._compiled:
            self._step_k, self._law_k = _STEP_KERNEL, _LAW_KERNEL
        else:
            self._step_k, self._law_k = _step_kernel, _law
        self._FL, self._IL = FL, IL = _buffer_layouts(cfg.filter_order, cfg.p, n)
        self._F = jit.new_buffer(FL, self._compiled)
        self._I = jit.new_buffer(IL, self._compiled, dtype=int)
        self._lam_view = self._F[FL.lam : FL.lam + n] if self._compiled else None
        T_act = cfg.T_act_s if cfg.T_act_s is not None else v.T_act_s
        consts = {
            "a_act": 1.0 - math.exp(-dt / T_act),  # exact discretisation of the U lag
            "a_f": 1.0 - math.exp(-dt / cfg.T_f_s),  # exact discretisation of the eq. (19) filters
            "idt": 1.0 / dt,
            "dt": dt,
            "min_thrust": cfg.min_thrust_ratio * v.mass_kg * G_M_S2,
            "gyro_range": cfg.gyro_range_rad_s,
            "accel_range": cfg.accel_range_m_s2,
            "gamma_0": cfg.gamma_0,
            "gamma": cfg.gamma,
            "lo": cfg.band[0],
            "hi": cfg.band[1],
            "lambda_TH": cfg.lambda_TH,
            "k_w": cfg.k_w,
            "min_trace_H": cfg.min_trace_H,
            "thr2": cfg.record_threshold**2,  # the novelty threshold, squared (`_store`)
            "u_min": v.u_min,
            "du": v.u_max - v.u_min,
            "B_T": v.B_T_omega[0],
            "sqw": self._sqw,
            "colnorm2": (self._By**2).sum(axis=0),  # tr(A'A) = sum_j colnorm2_j U_j^2
            "J": v.J,
            "J_inv": v.J_inv,
            "D": cfg.rot_damping_N_m_s,
            "B_y": self._By,
        }
        for name, value in consts.items():  # per-rotor fields: n values of their room
            vals = np.ravel(value).tolist()
            off = getattr(FL, name)
            self._F[off : off + len(vals)] = vals
        ints = {
            "warmup": int(math.ceil(cfg.warmup_s / dt)),
            "max_age": -1 if cfg.max_age_s is None else max(1, int(round(cfg.max_age_s / dt))),
            "min_interval": int(round(cfg.record_min_interval_s / dt)),
            "order": cfg.filter_order,
            "p": cfg.p,
            "rule": self._rule,
            "current": int(cfg.include_current),
            "normalised": int(cfg.gain_mode == "normalised"),
            "nss": int(self.nss and cfg.k_w > 0.0),
            "neumaier": int(jit.PY_SUM_NEUMAIER),
            "n": n,
        }
        for name, value in ints.items():
            self._I[getattr(IL, name)] = value
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: filters re-initialise on the next update, empty stack, lam_hat0."""
        F, I, FL, IL = self._F, self._I, self._FL, self._IL
        F[FL.U :] = [0.0] * (FL.size - FL.U)
        I[IL.step :] = [0] * (IL.size - IL.step)
        lam0 = np.asarray(self.config.lam_hat_init, dtype=float)
        if lam0.ndim and lam0.shape != (self.n_rotors,):
            raise EstimatorError(
                f"estimator lam_hat_init = {lam0.tolist()!r} must be a number or "
                f"{self.n_rotors} numbers (the vehicle's rotors)"
            )
        lam0 = np.broadcast_to(lam0, (self.n_rotors,))
        self._put(FL.lam, lam0)
        I[IL.score_ok] = 1  # the score of the empty stack: 0.0
        I[IL.v_version] = -1  # no eigenvector of H yet
        I[IL.last_try] = -(10**9)

    @property
    def lam_hat(self) -> np.ndarray:
        return self._get(self._FL.lam, self.n_rotors)

    def lam_hat_list(self) -> list:
        """`lam_hat` as a list of Python floats (the same values, no array: a trace row)."""
        return jit.read(self._F, self._FL.lam, self.n_rotors)

    @property
    def detected(self) -> np.ndarray:
        return self.lam_hat < self.config.lambda_TH  # sigma_i = 0 in eq. (23)

    @property
    def H(self) -> np.ndarray:
        n = self.n_rotors
        return self._get(self._FL.H, n * n, (n, n))

    @property
    def stack_size(self) -> int:
        return int(self._I[self._IL.n_stack])

    @property
    def n_recorded(self) -> int:
        return int(self._I[self._IL.n_recorded])

    @property
    def stack_U_f(self) -> np.ndarray:
        n = self.n_rotors
        return self._get(self._FL.stack_U, n * self._p, (self._p, n))[: self.stack_size]

    @property
    def stack_y_f(self) -> np.ndarray:
        yw = self._get(self._FL.stack_yw, 4 * self._p, (self._p, 4))
        return yw[: self.stack_size] / self._sqw

    @property
    def stack_time_s(self) -> np.ndarray:
        o = self._IL.stack_step
        return np.array(self._I[o : o + self.stack_size], dtype=np.int64) * self.dt_s

    @property
    def U(self) -> np.ndarray:
        return self._get(self._FL.U, self.n_rotors)

    @property
    def U_f(self) -> np.ndarray:
        return self._get(self._uf_off(), self.n_rotors)

    @property
    def y_f(self) -> np.ndarray:
        return self._get(self._FL.y_f + 4 * (self.config.filter_order - 1), 4)

    def _get(self, off: int, n: int, shape=None) -> np.ndarray:
        """A numpy copy of F[off : off + n] (reshaped)."""
        a = np.array(self._F[off : off + n], dtype=float)
        return a if shape is None else a.reshape(shape)

    def _arr(self, off: int, n: int, shape=None) -> np.ndarray:
        """F[off : off + n] (reshaped) for the numpy code: a view of the compiled path's buffer,
        a copy of the pure path's list. Read it; do not keep it across a `_put` of its range."""
        if not self._compiled:
            return self._get(off, n, shape)
        a = self._F[off : off + n]
        return a if shape is None else a.reshape(shape)

    def _put(self, off: int, values) -> None:
        """F[off : off + len] = values (Python floats on the pure path: the list stays floats)."""
        vals = np.ravel(values)
        self._F[off : off + vals.size] = vals if self._compiled else vals.tolist()

    # -- the step ---------------------------------------------------------------------------
    def update(self, gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd) -> np.ndarray:
        """One estimator step.

        Args:
            gyro_frd_rad_s: (3,) body rate measured at this step, rad/s.
            accel_frd_m_s2: (3,) specific force measured at this step, m/s^2 (z < 0 in hover).
            u_bar_cmd: (N,) normalised command of the previous step, [0, 1] (clipped).
        Returns:
            lam_hat (N,) (a new array).
        Raises:
            EstimatorError (a ValueError) naming the input if it is malformed or non-finite; the
            estimator state is then unchanged.
        """
        g = _vec(gyro_frd_rad_s, 3, "gyro_frd_rad_s")
        a = _vec(accel_frd_m_s2, 3, "accel_frd_m_s2")
        ub = _vec(u_bar_cmd, self.n_rotors, "u_bar_cmd")
        return np.array(self._run(g[0], g[1], g[2], a[2], ub))

    def update_fast(self, gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd) -> list:
        """`update` for a trusted caller (the controller): same state change, same numbers.

        Args: as `update`, but as tuples / lists of Python floats (3, 3, N); numpy arrays work
            but their scalars make the arithmetic slower (compiled path: other scalar types than
            float / numpy float64 compile a kernel specialisation, seconds, on first use).
        Returns:
            lam_hat as a new list of N floats.
        Raises:
            EstimatorError naming the input if it is non-finite or malformed (checked by one
            sum; the state is then unchanged).
        """
        try:
            g0, g1, g2 = gyro_frd_rad_s
            a0, a1, a2 = accel_frd_m_s2
            chk = g0 + g1 + g2 + a0 + a1 + a2 + sum(u_bar_cmd)
            ok = _isfinite(chk) and len(u_bar_cmd) == self.n_rotors
        except (TypeError, ValueError):
            ok = False
        if not ok:  # name the bad input
            return self.update(gyro_frd_rad_s, accel_frd_m_s2, u_bar_cmd).tolist()
        return self._run(g0, g1, g2, a2, u_bar_cmd)

    def _run(self, g0, g1, g2, a2, ub) -> list:
        """The step on finite inputs: gyro (3 components), accel z, u_bar (N). Returns lam_hat."""
        return self.finish(self._step_k(self._F, self._I, g0, g1, g2, a2, *ub, *self._pad))

    def finish(self, action: int) -> list:
        """After the step kernel (here, or in the controller's `fastpath`) returned `action`:
        the recording rule's numpy work and the update law when it asks for them (the pure
        path, ~7 % of the steps; compiled, only `_candidate_k`'s undecided case). lam_hat."""
        if action > _DONE:  # the recording rule has numpy work
            self._record(action)
            action = self._law_k(self._F, self._I)
        if action != _DONE:  # unreachable with finite inputs
            raise EstimatorError("estimator produced a non-finite lam_hat (internal error)")
        if self._compiled:
            return self._lam_view.tolist()
        return self._F[_F.lam : _F.lam + self.n_rotors]

    def warm_up(self) -> float:
        """Load (or compile) the kernels without flying: one call of each on scratch copies of
        the buffers, with the argument types of real calls (so no second specialisation), and
        one call of the eigenvalue routines of the recording rule (numpy's, and on the compiled
        path `_record_kernel`'s: numba looks LAPACK up on the first call). The state is unchanged.
        Returns the time it took, s."""
        t0 = time.perf_counter()
        F, I = self._F.copy(), self._I.copy()
        self._step_k(F, I, 0.0, 0.0, 0.0, 0.0, *PAD)
        self._law_k(F, I)
        _eigvalsh(np.eye(self.n_rotors))
        _eigh(np.eye(self.n_rotors))
        if self._compiled:  # the compiled recording rule's LAPACK calls (looked up on first use)
            I[_I.score_ok], I[_I.rule], I[_I.n_stack], I[_I.v_version] = 0, _MIN_EIG, self._p, -1
            _RECORD_KERNEL(F, I, _HOUSEKEEPING)  # eigvalsh: the score of H (0 here)
            _RECORD_KERNEL(F, I, _HOUSEKEEPING)  # eigh: its eigenvector
        return time.perf_counter() - t0

    # -- history stack: the numpy part of the recording rule ----------------------------------
    def _record(self, action: int) -> None:
        """What `_recording_rule` (in the kernel) asked for: a store, a candidate evaluation
        (Chowdhary's replacement rule) or housekeeping (docs/estimation.md)."""
        if action == _STORE:
            self._store(int(self._I[_I.slot]))
        elif action == _CANDIDATE:
            self._evaluate_candidate()
        else:
            self._housekeeping()

    def _evaluate_candidate(self) -> None:
        """Stack full, current point novel: replace the stored point whose replacement maximises
        the score of H (smallest eigenvalue, or 1 / condition number), if that beats H's."""
        FL, p, n = self._FL, self._p, self.n_rotors
        if not self._I[_I.score_ok]:  # the score of the current H (if housekeeping has not yet)
            self._set_score()
        A = self._By * self._arr(self._uf_off(), n)
        AtA = A.T @ A
        H = self._arr(FL.H, n * n, (n, n))
        cand = H + AtA - self._arr(FL.stack_AtA, n * n * p, (p, n, n))  # H with point j replaced
        score, trH = self._F[FL.score], self._F[FL.trH]
        if self._rule == _MIN_EIG:
            j, score = _best_min_eig(cand, score, trH, self._bound_vectors(H))
        else:
            j, score = _reference_best_candidate(cand, score, RECORD_RULES[self._rule])
        if j is not None:
            self._store(j, A, AtA, score=score)

    def _housekeeping(self) -> None:
        """On a step that records nothing, prepare what the next candidate evaluation needs (the
        score of H, then its smallest eigenvector), one per step: the same numbers as computing
        them there, the cost spread over the otherwise cheap steps."""
        I = self._I
        if not I[_I.score_ok]:
            self._set_score()
        elif (
            I[_I.v_version] != I[_I.n_recorded]
            and I[_I.n_stack] == self._p
            and self._rule == _MIN_EIG
        ):
            self._set_eigenvector(self._H_view())

    def _set_score(self) -> None:
        """The recording score of the current H: its smallest eigenvalue (or 1 / cond)."""
        e = _eigvalsh(self._H_view())
        self._F[_F.score] = float(e[0] if self._rule == _MIN_EIG else e[0] / max(e[-1], 1e-300))
        self._I[_I.score_ok] = 1

    def _set_eigenvector(self, H: np.ndarray) -> np.ndarray:
        """v: the eigenvector of H's smallest eigenvalue, cached in F (version n_recorded)."""
        v = _eigh(H)[1][:, 0]
        self._put(_F.v, v)
        self._I[_I.v_version] = self._I[_I.n_recorded]
        return v

    def _bound_vectors(self, H: np.ndarray):
        """Unit vectors for the candidate bound: the cached eigenvector of the smallest eigenvalue
        of H (of an older H if H changed since: still a valid bound, often a good one), then,
        only if slots survive it, the eigenvector of the current H."""
        I = self._I
        if I[_I.v_version] >= 0:
            yield self._get(_F.v, self.n_rotors)  # a copy: the next vector overwrites F.v
        if I[_I.v_version] != I[_I.n_recorded]:
            yield self._set_eigenvector(H)

    def _store(self, j: int, A=None, AtA=None, score=None) -> None:
        """Put the current point (U_f, W^.5 y_f) into slot j; recompute H and b of eq. (20)."""
        F, I, FL, IL, p, nr = self._F, self._I, self._FL, self._IL, self._p, self.n_rotors
        Uf = self._arr(self._uf_off(), nr)
        if A is None:
            A = self._By * Uf
            AtA = A.T @ A
        self._put(FL.stack_U + nr * j, Uf)
        self._put(FL.stack_yw + 4 * j, self._arr(FL.yw, 4))
        self._put(FL.stack_AtA + nr * nr * j, AtA)
        I[IL.stack_step + j] = I[IL.step]
        n = int(I[IL.n_stack])
        n += j == n
        I[IL.n_stack] = n
        I[IL.oldest] = int(np.argmin(I[IL.stack_step : IL.stack_step + n]))  # first oldest slot
        H = self._arr(FL.stack_AtA, nr * nr * p, (p, nr, nr))[:n].sum(axis=0)  # H of eq. (20)
        A_all = self._By * self._arr(FL.stack_U, nr * p, (p, 1, nr))[:n]  # W^.5 B_y diag(U_f,i)
        b = np.einsum("kij,ki->j", A_all, self._arr(FL.stack_yw, 4 * p, (p, 4))[:n])
        self._put(FL.H, H)
        self._put(FL.b, b)
        h = H.tolist()
        trH = h[0][0]
        for i in range(1, nr):  # = H.trace(), summed left to right
            trH += h[i][i]
        F[FL.trH] = trH
        u = Uf.tolist()
        self._put(FL.U_last, u)
        F[FL.novelty_d2] = F[FL.thr2] * sum(x * x for x in u)
        I[IL.n_recorded] += 1
        if score is not None:
            F[FL.score], I[IL.score_ok] = score, 1
        elif self._rule != _FIFO and n == p:
            I[IL.score_ok] = 0  # the score of this H, computed when a candidate needs it

    def _uf_off(self) -> int:
        """Offset of U_f (the last filter section) in F."""
        return self._FL.U_f + self.n_rotors * (self.config.filter_order - 1)

    def _H_view(self) -> np.ndarray:
        """H (n x n) for the numpy code (`_arr`)."""
        n = self.n_rotors
        return self._arr(self._FL.H, n * n, (n, n))


def _best_min_eig(cand: np.ndarray, score: float, trH: float, vectors):
    """The "min_eig" replacement: (slot, its smallest eigenvalue) or (None, None).

    Same decision and numbers as `_reference_best_candidate(cand, score, "min_eig")`, cheaper:
    for any unit vector v, the Rayleigh quotient v' H_j v bounds lambda_min(H_j) from above, so
    slots whose bound is below `score` (minus a margin of 1e-12 tr H, far above the rounding of
    both computations) cannot win and are not decomposed. `vectors`: an iterable of unit
    vectors (N,) tried in turn while slots survive. eigvalsh of a subset gives, per matrix, the
    same bits as of the whole stack.
    """
    thr = score - 1e-12 * trH
    keep = np.arange(len(cand))
    for v in vectors:
        keep = keep[(cand[keep] @ v) @ v > thr]  # v' H_j v >= lambda_min(H_j)
        if keep.size == 0:
            return None, None
    scores = _eigvalsh(cand[keep])[:, 0]
    k = int(np.argmax(scores))
    if scores[k] > score:
        return int(keep[k]), float(scores[k])
    return None, None


def _eigvalsh(a: np.ndarray) -> np.ndarray:
    """np.linalg.eigvalsh(a) (ascending) of finite float64 symmetric (..., n, n) arrays: its
    LAPACK gufunc called directly, without the wrapper's checks and error-state switch (~3 us
    of a 6 x 6 call's ~8 us; the recording rule's steps set the step's p99). NaN
    eigenvalues (LAPACK's non-convergence, where np.linalg raises too, or a non-finite matrix,
    which the recording rule never builds) raise LinAlgError."""
    if _lapack is None:  # pragma: no cover
        return np.linalg.eigvalsh(a)
    w = _lapack.eigvalsh_lo(a, signature="d->d")  # a failure: NaN (and numpy's warning)
    _converged(w)
    return w


def _eigh(a: np.ndarray):
    """np.linalg.eigh(a) as (eigenvalues ascending, eigenvectors in columns): as `_eigvalsh`."""
    if _lapack is None:  # pragma: no cover
        return np.linalg.eigh(a)
    w, v = _lapack.eigh_lo(a, signature="d->dd")
    _converged(w)
    return w, v


def _converged(w: np.ndarray) -> None:
    """LinAlgError when a matrix's eigenvalues are NaN (LAPACK did not converge); plain Python
    on the smallest ones (numpy's isnan / any on a few numbers cost more than the check)."""
    t = w[..., 0].tolist()
    if t != t if type(t) is float else any(x != x for x in t):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")


def _reference_best_candidate(cand: np.ndarray, score: float, rule: str):
    """Chowdhary's replacement on the full stack: (slot, score) or (None, None)."""
    eig = _eigvalsh(cand)  # ascending
    if rule == "min_eig":
        scores = eig[:, 0]
    else:  # "condition": maximise 1 / cond
        scores = eig[:, 0] / np.maximum(eig[:, -1], 1e-300)
    j = int(np.argmax(scores))
    if scores[j] > score:
        return j, float(scores[j])
    return None, None


def _vec(value, n: int, name: str) -> list:
    """n finite floats; EstimatorError naming `name` otherwise."""
    try:
        vals = list(map(float, value))
    except (TypeError, ValueError):
        raise EstimatorError(f"{name} = {value!r} must be {n} numbers") from None
    if len(vals) != n or not all(map(math.isfinite, vals)):
        raise EstimatorError(f"{name} = {value!r} must be {n} finite numbers")
    return vals


# -- the kernel (hexftc.model.jit): buffers --------------------------------------------------------
# Float buffer F: the kernel's constants (set once by __init__), then the state. Per-rotor
# fields have room for MAX_ROTORS (the vehicle's n = I.n are used; matrices are stored compact,
# row stride n), so one compiled kernel serves every airframe. After `_F.size` come the sections
# whose sizes depend on the config and n (`_buffer_layouts`): the filter states U_f
# (filter_order x n) and y_f (filter_order x 4), read by the kernel, then the history stack
# (numpy side only): U_f,i (p x n), W^.5 y_f,i (p x 4), A_i' A_i (p x n x n).
_NR = MAX_ROTORS
_F_FIELDS = dict(
    a_act=1, a_f=1, idt=1, dt=1, min_thrust=1, gyro_range=1, accel_range=1, gamma_0=1, gamma=1,
    lo=1, hi=1, lambda_TH=1, k_w=1, min_trace_H=1, thr2=1,
    u_min=_NR, du=_NR, B_T=_NR, sqw=4, colnorm2=_NR, J=9, J_inv=9, D=3,
    B_y=4 * _NR,  # 4 x n, row stride n
    # state: actuator model, previous sample, filter inputs, current point, estimate, stack sums
    U=_NR, gyro_prev=3, fz_prev=1, U_mid=_NR, y=4, yw=4, lam=_NR,
    H=_NR * _NR,  # n x n, row stride n
    b=_NR, trH=1,
    U_last=_NR, novelty_d2=1, score=1, v=_NR,  # recording rule: last recorded U_f, score of H, v
    xi=_NR, ul=_NR, w=_NR, new=_NR, d=_NR,  # the law's work vectors
)  # fmt: skip
# Int buffer I: config (set once), then counters and flags, then the p slots' recording steps.
_I_FIELDS = dict(
    warmup=1, max_age=1, min_interval=1, order=1, p=1, rule=1, current=1, normalised=1, nss=1,
    neumaier=1, n=1,
    step=1, started=1, n_stack=1, oldest=1, last_try=1, score_ok=1, v_version=1, n_recorded=1,
    slot=1,
)  # fmt: skip
_F = jit.layout("EstimatorF", **_F_FIELDS)
_I = jit.layout("EstimatorI", **_I_FIELDS)
_MIN_EIG, _FIFO = RECORD_RULES.index("min_eig"), RECORD_RULES.index("fifo")
# Kernel outcomes: lam_hat updated (or frozen); the recording rule's numpy work to do (then
# `_law`); a non-finite lam_hat (unreachable with finite inputs).
_DONE, _STORE, _CANDIDATE, _HOUSEKEEPING, _NON_FINITE = 0, 1, 2, 3, -1
PAD = (0.0,) * _NR  # u_bar is passed as _NR scalars (the vehicle's n, then zeros)


def _buffer_layouts(order: int, p: int, n: int):
    """(float, int) layouts of one estimator's buffers: `_F` / `_I` and the sized sections."""
    FL = jit.layout(
        "EstimatorBuffer",
        **_F_FIELDS,
        U_f=n * order,
        y_f=4 * order,
        stack_U=n * p,
        stack_yw=4 * p,
        stack_AtA=n * n * p,
    )
    IL = jit.layout("EstimatorIntBuffer", **_I_FIELDS, stack_step=p)
    assert FL.U_f == _F.size and IL.stack_step == _I.size  # where the kernel expects them
    return FL, IL


_sumprod = jit.sumprod_at  # sum(a[ia + i] * b[ib + i]) rounded as this CPython's sum()
_clip01 = jit.clip01_py


@jit.core
def _clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


# -- the kernel: the maths of one step --------------------------------------------------------
@jit.core
def _actuator(F, ub, n, start):
    """Actuator model (section 4.2): U_cmd = u_min + (u_max - u_min) clip(u_bar, 0, 1), eq. (15)
    (ub: u_bar already clipped), and dU/dt = (U_cmd - U) / T_act discretised exactly; writes U
    and its mid-step value U_mid (omega_dot by backward difference is the mean over the step,
    see `_output`). `start`: the first step after reset, U starts at U_cmd (steady state)."""
    a = F[_F.a_act]
    for i in range(n):
        uc = F[_F.u_min + i] + F[_F.du + i] * ub[i]
        uo = uc if start else F[_F.U + i]
        un = uo + a * (uc - uo)
        F[_F.U_mid + i] = 0.5 * (un + uo)
        F[_F.U + i] = un


@jit.core
def _output(F, g0, g1, g2, a2):
    """Output y (section 4.2) into F.y: (omega_dot + J^-1 (omega x J omega + D omega), f_z).

    omega_dot is the gyro's backward difference, the mean over the last step, so omega (in the
    gyroscopic and damping terms) and f_z are the means of this and the previous sample. D is
    the known aerodynamic damping (0 in the paper's model). Keeps this sample for the next step.
    """
    og, oJ, oK, oD = _F.gyro_prev, _F.J, _F.J_inv, _F.D
    p0, p1, p2 = F[og], F[og + 1], F[og + 2]
    wx, wy, wz = 0.5 * (g0 + p0), 0.5 * (g1 + p1), 0.5 * (g2 + p2)
    hx = F[oJ] * wx + F[oJ + 1] * wy + F[oJ + 2] * wz  # J omega
    hy = F[oJ + 3] * wx + F[oJ + 4] * wy + F[oJ + 5] * wz
    hz = F[oJ + 6] * wx + F[oJ + 7] * wy + F[oJ + 8] * wz
    cx = wy * hz - wz * hy + F[oD] * wx  # omega x J omega + D omega
    cy = wz * hx - wx * hz + F[oD + 1] * wy
    cz = wx * hy - wy * hx + F[oD + 2] * wz
    idt, oy = F[_F.idt], _F.y
    F[oy] = (g0 - p0) * idt + F[oK] * cx + F[oK + 1] * cy + F[oK + 2] * cz
    F[oy + 1] = (g1 - p1) * idt + F[oK + 3] * cx + F[oK + 4] * cy + F[oK + 5] * cz
    F[oy + 2] = (g2 - p2) * idt + F[oK + 6] * cx + F[oK + 7] * cy + F[oK + 8] * cz
    F[oy + 3] = 0.5 * (a2 + F[_F.fz_prev])
    F[og] = g0
    F[og + 1] = g1
    F[og + 2] = g2
    F[_F.fz_prev] = a2


@jit.core
def _lowpass(F, o_in, o_f, n, a, first):
    """One first-order section of eq. (19), exact discretisation: f += a (x - f) on n values
    (f = x on the first step)."""
    for i in range(n):
        f = F[o_f + i]
        F[o_f + i] = F[o_in + i] if first else f + a * (F[o_in + i] - f)


@jit.core
def _filters(F, I, first, n):
    """The low-pass filters of eq. (19): `filter_order` identical cascaded sections on U_mid and
    on y (the same filter on both, so that y_f = B_y U_f lambda still holds)."""
    a, order = F[_F.a_f], I[_I.order]
    o_u, o_y = _F.size, _F.size + n * order  # U_f and y_f sections
    _lowpass(F, _F.U_mid, o_u, n, a, first)
    _lowpass(F, _F.y, o_y, 4, a, first)
    for k in range(1, order):
        _lowpass(F, o_u + n * (k - 1), o_u + n * k, n, a, first)
        _lowpass(F, o_y + 4 * (k - 1), o_y + 4 * k, 4, a, first)


@jit.core
def _housekeeping_due(I):
    """Whether `_housekeeping` has work: the score of H, then (min_eig, stack full) its
    smallest eigenvector, when not yet computed for the current H."""
    if I[_I.score_ok] == 0:
        return True
    return (
        I[_I.rule] == _MIN_EIG and I[_I.n_stack] == I[_I.p] and I[_I.v_version] != I[_I.n_recorded]
    )


@jit.core
def _recording_rule(F, I, step, o_uf, neu, n):
    """The recording rule's decision for the current point U_f = F[o_uf:] (docs/estimation.md):
    _DONE (nothing to record, nothing to prepare), _STORE into slot I.slot, _CANDIDATE (numpy
    evaluates the replacement) or _HOUSEKEEPING."""
    ns = I[_I.n_stack]
    if ns > 0:
        max_age = I[_I.max_age]
        oldest = I[_I.oldest]
        if max_age >= 0 and step - I[_I.size + oldest] > max_age:  # errata 6: age limit
            I[_I.slot] = oldest
            return _STORE
        novel = False
        if step - I[_I.last_try] >= I[_I.min_interval]:
            od, ol = _F.d, _F.U_last
            for i in range(n):
                F[od + i] = F[o_uf + i] - F[ol + i]
            novel = not _sumprod(F, od, F, od, n, neu) < F[_F.novelty_d2]  # |dU_f| >= thr |U_f|
        if not novel:
            return _HOUSEKEEPING if _housekeeping_due(I) else _DONE
    I[_I.last_try] = step
    if ns < I[_I.p]:
        I[_I.slot] = ns
        return _STORE
    if I[_I.rule] == _FIFO:
        I[_I.slot] = I[_I.oldest]
        return _STORE
    return _CANDIDATE


@jit.core
def _xi_stack(F, neu, n):
    """F.xi = H lam - b: the history stack's part of xi in eq. (20) (H, b kept by `_store`)."""
    oH, ob, ox, ol = _F.H, _F.b, _F.xi, _F.lam
    for r in range(n):
        F[ox + r] = _sumprod(F, oH + n * r, F, ol, n, neu) - F[ob + r]


@jit.core
def _current_point(F, trH, o_uf, neu, n):
    """(F.xi, tr H) with the current point c added, as usual in CL: xi += A_c' (A_c lam - W^.5
    y_f), tr H += tr(A_c' A_c), A_c = W^.5 B_y diag(U_f); returns tr H."""
    ob, oy, ox, ou, ol = _F.B_y, _F.yw, _F.xi, _F.ul, _F.lam
    for i in range(n):
        F[ou + i] = F[o_uf + i] * F[ol + i]
    r0 = _sumprod(F, ob, F, ou, n, neu) - F[oy]  # residual W^.5 (B_y U_f lam - y_f)
    r1 = _sumprod(F, ob + n, F, ou, n, neu) - F[oy + 1]
    r2 = _sumprod(F, ob + 2 * n, F, ou, n, neu) - F[oy + 2]
    r3 = _sumprod(F, ob + 3 * n, F, ou, n, neu) - F[oy + 3]
    for i in range(n):
        B0, B1, B2, B3 = F[ob + i], F[ob + n + i], F[ob + 2 * n + i], F[ob + 3 * n + i]
        F[ox + i] = F[ox + i] + F[o_uf + i] * (B0 * r0 + B1 * r1 + B2 * r2 + B3 * r3)
    for i in range(n):
        uf = F[o_uf + i]
        trH += F[_F.colnorm2 + i] * uf * uf
    return trH


@jit.core
def _sigma_w(lam_i, lambda_TH):
    """w_i = sigma_i (1 - lam_i) of eq. (23): sigma_i = 0 once lam_i < lambda_TH (detected)."""
    return 0.0 if lam_i < lambda_TH else 1.0 - lam_i


@jit.core
def _shaping(F, lambda_TH, neu, n):
    """Null-space shaping into F.w: Q_xi w of eq. (21), w_i = sigma_i (1 - lam_i) with
    sigma_i = 0 when lam_i < lambda_TH (eq. (23)); Q_xi w = w - xi (xi'w) / (xi'xi) (Q_xi = I if
    xi = 0), for any number of rotors n. It is orthogonal to xi, so it leaves the Lyapunov rate
    of eq. (22) unchanged."""
    ow, ox, ol = _F.w, _F.xi, _F.lam
    for i in range(n):
        F[ow + i] = _sigma_w(F[ol + i], lambda_TH)
    xx = _sumprod(F, ox, F, ox, n, neu)
    if xx > 1e-300:
        c = _sumprod(F, ox, F, ow, n, neu) / xx
        for i in range(n):
            F[ow + i] = F[ow + i] - c * F[ox + i]


@jit.core
def _law(F, I):
    """Update law of eq. (20) on lam_hat: xi from the stack (and the current point), gain
    gamma = gamma_0 / (dt tr H) (errata 5; off below min_trace_H) or the literal gamma,
    null-space shaping eqs. (21)-(23); one Euler step, clamped to the band.

    Returns _DONE, or _NON_FINITE (lam_hat then unchanged)."""
    neu, n = I[_I.neumaier] != 0, I[_I.n]
    _xi_stack(F, neu, n)
    trH = F[_F.trH]
    if I[_I.current] != 0:
        trH = _current_point(F, trH, _F.size + n * (I[_I.order] - 1), neu, n)
    if I[_I.normalised] != 0:  # errata 5
        gamma = F[_F.gamma_0] / (F[_F.dt] * trH) if trH > F[_F.min_trace_H] else 0.0
    else:
        gamma = F[_F.gamma]
    nss = I[_I.nss] != 0
    if nss:
        _shaping(F, F[_F.lambda_TH], neu, n)
    kw, dt, lo, hi = F[_F.k_w], F[_F.dt], F[_F.lo], F[_F.hi]
    ox, ow, ol, on = _F.xi, _F.w, _F.lam, _F.new
    chk = 0.0
    for i in range(n):
        s = -gamma * F[ox + i] + kw * F[ow + i] if nss else -gamma * F[ox + i]
        x = _clip(F[ol + i] + dt * s, lo, hi)
        F[on + i] = x
        chk = x if i == 0 else chk + x
    if chk - chk != 0.0:  # unreachable with finite inputs
        return _NON_FINITE
    for i in range(n):
        F[ol + i] = F[on + i]
    return _DONE


# -- the recording rule's linear algebra, compiled ---------------------------------------------
# The compiled twin of `_step_kernel` does here what the numpy methods `_store`,
# `_evaluate_candidate` and `_housekeeping` do on the pure path (the reference), to the bit:
# every product is written out in the order and rounding numpy's code gives it (`A.T @ A`:
# OpenBLAS's dsyrk, fused multiply-adds; `einsum` and `sum(axis=0)`: plain sums in index
# order), the eigenvalues and eigenvectors come from numba's np.linalg (LAPACK's dsyevd, 'L',
# as numpy's). tests/test_jit_recording.py compares both on recorded and random inputs.
_fma = jit.fma
# The candidate bound v' H_j v: numpy's BLAS rounds it in an order not reproduced here. Two
# roundings of it (any order, fused or not) differ by at most 4 gamma_n S, S = sum |H_j,rc v_r
# v_c|, gamma_n ~ n 2^-53: a slot whose bound is within twice that of the threshold is
# undecided (`_prune`).
_BOUND_TOL = 8.0 * 2.0**-53


@jit.core
def _rec_offsets(I):
    """Offsets in F of U_f (the last filter section), stack_U, stack_yw, stack_AtA."""
    n, order, p = I[_I.n], I[_I.order], I[_I.p]
    o_su = _F.size + n * order + 4 * order
    return _F.size + n * (order - 1), o_su, o_su + n * p, o_su + n * p + 4 * p


@jit.core
def _point_AtA(F, o_uf, n):
    """A'A (n x n) of the current point, A = W^.5 B_y diag(U_f) (4 x n), rounded as numpy's
    `A.T @ A` (OpenBLAS's dsyrk: fused multiply-adds over the rows k = 0..3 from +0.0)."""
    A = np.empty((4, n))
    for k in range(4):
        for i in range(n):
            A[k, i] = F[_F.B_y + n * k + i] * F[o_uf + i]
    AtA = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(4):
                s = _fma(A[k, i], A[k, j], s)
            AtA[i, j] = s
    return AtA


@jit.core
def _H_matrix(F, n):
    """H (n x n) as a new array."""
    H = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            H[i, j] = F[_F.H + n * i + j]
    return H


@jit.core
def _score_of(e, n, min_eig):
    """The recording score of ascending eigenvalues e: e[0], or e[0] / max(e[-1], 1e-300)."""
    if min_eig:
        return e[0]
    hi = e[n - 1]
    return e[0] / (1e-300 if 1e-300 > hi else hi)


@jit.core
def _set_score_k(F, I, n):
    """`_set_score`: the recording score of the current H."""
    F[_F.score] = _score_of(np.linalg.eigvalsh(_H_matrix(F, n)), n, I[_I.rule] == _MIN_EIG)
    I[_I.score_ok] = 1


@jit.core
def _set_eigenvector_k(F, I, n):
    """`_set_eigenvector`: F.v, the eigenvector of H's smallest eigenvalue (version
    n_recorded)."""
    V = np.linalg.eigh(_H_matrix(F, n))[1]
    for i in range(n):
        F[_F.v + i] = V[i, 0]
    I[_I.v_version] = I[_I.n_recorded]


@jit.core
def _store_k(F, I, j, AtA, score, has_score):
    """`_store`: the current point (U_f, W^.5 y_f, A'A) into slot j; H, b, tr H of eq. (20)
    recomputed from the stack, the novelty reference updated."""
    n, p = I[_I.n], I[_I.p]
    o_uf, o_su, o_sy, o_sa = _rec_offsets(I)
    nn, o_st = n * n, _I.size  # stack_step: the slots' recording steps
    for i in range(n):
        F[o_su + n * j + i] = F[o_uf + i]
    for r in range(4):
        F[o_sy + 4 * j + r] = F[_F.yw + r]
    for i in range(n):
        for c in range(n):
            F[o_sa + nn * j + n * i + c] = AtA[i, c]
    I[o_st + j] = I[_I.step]
    ns = I[_I.n_stack]
    if j == ns:
        ns += 1
    I[_I.n_stack] = ns
    oldest = 0
    for k in range(1, ns):  # the first oldest slot (np.argmin)
        if I[o_st + k] < I[o_st + oldest]:
            oldest = k
    I[_I.oldest] = oldest
    for e in range(nn):  # H of eq. (20): the slots' A'A summed from slot 0 (sum(axis=0))
        h = F[o_sa + e]
        for k in range(1, ns):
            h = h + F[o_sa + nn * k + e]
        F[_F.H + e] = h
    for c in range(n):  # b = sum_k A_k' W^.5 y_k, slots then rows (einsum "kij,ki->j")
        s = 0.0
        for k in range(ns):
            u = F[o_su + n * k + c]
            for r in range(4):
                s += (F[_F.B_y + n * r + c] * u) * F[o_sy + 4 * k + r]
        F[_F.b + c] = s
    trH = F[_F.H]
    for i in range(1, n):  # = H.trace(), left to right
        trH += F[_F.H + n * i + i]
    F[_F.trH] = trH
    for i in range(n):
        F[_F.U_last + i] = F[o_uf + i]
    F[_F.novelty_d2] = F[_F.thr2] * _sumprod(F, o_uf, F, o_uf, n, I[_I.neumaier] != 0)
    I[_I.n_recorded] += 1
    if has_score:
        F[_F.score] = score
        I[_I.score_ok] = 1
    elif I[_I.rule] != _FIFO and ns == p:
        I[_I.score_ok] = 0  # the score of this H, computed when a candidate needs it


@jit.core
def _prune(cand, keep, v, thr, p, n):
    """numpy's `keep[(cand[keep] @ v) @ v > thr]` of `_best_min_eig` where the rounding of the
    bound cannot change it: drops the kept slots whose bound is surely <= thr (whatever the
    order numpy's BLAS sums in), keeps the others. Returns (surely kept, undecided) counts."""
    sure, undecided = 0, 0
    for j in range(p):
        if not keep[j]:
            continue
        b, S = 0.0, 0.0
        for r in range(n):
            y, ya = 0.0, 0.0
            for c in range(n):
                t = cand[j, r, c] * v[c]
                y += t
                ya += abs(t)
            b += y * v[r]
            S += ya * abs(v[r])
        tol = _BOUND_TOL * n * S
        if b - tol > thr:
            sure += 1
        elif b + tol <= thr:
            keep[j] = False
        else:
            undecided += 1
    return sure, undecided


@jit.core
def _candidate_k(F, I, n):
    """`_evaluate_candidate` (with `_best_min_eig` or `_reference_best_candidate`): replace the
    stored point whose replacement maximises the score of H, if that beats H's. Returns _DONE,
    or _CANDIDATE when the first bound leaves numpy's choice to compute the current H's
    eigenvector undecided (never seen; only the score of H is then set, numpy goes on)."""
    p, min_eig = I[_I.p], I[_I.rule] == _MIN_EIG
    if I[_I.score_ok] == 0:
        _set_score_k(F, I, n)
    o_uf, o_su, o_sy, o_sa = _rec_offsets(I)
    AtA = _point_AtA(F, o_uf, n)
    nn = n * n
    cand = np.empty((p, n, n))  # H with point j replaced
    for j in range(p):
        for r in range(n):
            for c in range(n):
                e = n * r + c
                cand[j, r, c] = (F[_F.H + e] + AtA[r, c]) - F[o_sa + nn * j + e]
    score, trH = F[_F.score], F[_F.trH]
    keep = np.ones(p, dtype=np.bool_)
    if min_eig:  # the bounds of `_best_min_eig`: the cached eigenvector, then the current one
        thr = score - 1e-12 * trH
        v = np.empty(n)
        if I[_I.v_version] >= 0:
            for i in range(n):
                v[i] = F[_F.v + i]
            sure, undecided = _prune(cand, keep, v, thr, p, n)
            if sure == 0:
                return _CANDIDATE if undecided > 0 else _DONE
        if I[_I.v_version] != I[_I.n_recorded]:
            _set_eigenvector_k(F, I, n)
            for i in range(n):
                v[i] = F[_F.v + i]
            _prune(cand, keep, v, thr, p, n)  # undecided slots kept: they cannot win
    best, best_j = 0.0, -1
    for j in range(p):
        if keep[j]:
            sc = _score_of(np.linalg.eigvalsh(cand[j]), n, min_eig)
            if best_j < 0 or sc > best:  # the first maximum (np.argmax)
                best, best_j = sc, j
    if best_j >= 0 and best > score:
        _store_k(F, I, best_j, AtA, best, True)
    return _DONE


@jit.core
def _housekeeping_k(F, I, n):
    """`_housekeeping`: the score of H, then (min_eig, stack full) its smallest eigenvector."""
    if I[_I.score_ok] == 0:
        _set_score_k(F, I, n)
    elif _housekeeping_due(I):
        _set_eigenvector_k(F, I, n)


def _record_kernel(F, I, action):
    """The recording rule's `action` (`_STORE`, `_CANDIDATE`, `_HOUSEKEEPING`) as `_record`
    does it in numpy, compiled (the step kernel's compiled twin calls it). Returns _DONE, or
    _CANDIDATE for numpy to decide (`_candidate_k`)."""
    n = I[_I.n]
    if action == _STORE:
        _store_k(F, I, I[_I.slot], _point_AtA(F, _rec_offsets(I)[0], n), 0.0, False)
        return _DONE
    if action == _CANDIDATE:
        return _candidate_k(F, I, n)
    _housekeeping_k(F, I, n)
    return _DONE


def _step_kernel(F, I, g0, g1, g2, a2, u0, u1, u2, u3, u4, u5, u6, u7, u8, u9, u10, u11):
    """One estimator step on the buffers: gyro (3 components, rad/s), accel z (m/s^2), u_bar
    (u0.., MAX_ROTORS scalars, the first I.n used, zeros after) of the previous step, all
    finite.

    Returns _DONE (lam_hat updated, or frozen during warm-up and without excitation), or the
    recording rule's numpy work (_STORE, _CANDIDATE, _HOUSEKEEPING: the caller does it, then
    runs `_law`), or _NON_FINITE.
    """
    n = I[_I.n]
    lg, la = F[_F.gyro_range], F[_F.accel_range]  # finite values beyond the IMU range: clipped
    g0, g1, g2, a2 = _clip(g0, -lg, lg), _clip(g1, -lg, lg), _clip(g2, -lg, lg), _clip(a2, -la, la)
    start = I[_I.started] == 0
    if start:  # steady-state initialisation of the actuator model and the previous sample
        I[_I.started] = 1
        F[_F.gyro_prev] = g0
        F[_F.gyro_prev + 1] = g1
        F[_F.gyro_prev + 2] = g2
        F[_F.fz_prev] = a2
    ub = (
        _clip01(u0),
        _clip01(u1),
        _clip01(u2),
        _clip01(u3),
        _clip01(u4),
        _clip01(u5),
        _clip01(u6),
        _clip01(u7),
        _clip01(u8),
        _clip01(u9),
        _clip01(u10),
        _clip01(u11),
    )
    _actuator(F, ub, n, start)
    _output(F, g0, g1, g2, a2)
    _filters(F, I, I[_I.step] == 0, n)
    step = I[_I.step] + 1
    I[_I.step] = step
    if step <= I[_I.warmup]:
        return _DONE  # the filters settle
    neu, order = I[_I.neumaier] != 0, I[_I.order]
    o_uf, o_yf = _F.size + n * (order - 1), _F.size + n * order + 4 * (order - 1)  # last sections
    if _sumprod(F, _F.B_T, F, o_uf, n, neu) < F[_F.min_thrust]:
        return _DONE  # no excitation: on the ground / idle
    for i in range(4):
        F[_F.yw + i] = F[o_yf + i] * F[_F.sqw + i]  # the current point's weighted output
    action = _recording_rule(F, I, step, o_uf, neu, n)
    if action != _DONE:
        action = _RECORD(F, I, action)  # compiled: `_record_kernel`; pure: numpy in `finish`
        if action != _DONE:
            return action
    return _law(F, I)


def _defer_record(F, I, action):
    """The pure path's `_RECORD`: the recording rule's work is left to numpy (`finish`)."""
    return action


_RECORD = _defer_record  # in the pure `_step_kernel`; its compiled twin calls `_record_kernel`


def _compiled_step_kernel():
    """`_step_kernel` with `_RECORD` naming the compiled `_record_kernel`, compiled (None
    without numba): a step never leaves the kernel for numpy (but for `_record_kernel`'s
    rare hand-back of a candidate evaluation)."""
    rec = jit.njit(_record_kernel)
    if rec is None:
        return None, None
    g = dict(globals())
    g["_RECORD"] = rec
    fn = _step_kernel
    twin = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    twin.__qualname__, twin.__doc__ = fn.__qualname__, fn.__doc__
    return jit.njit(twin), rec


# Compiled on first use (loaded from numba's cache), None without numba; `warm_up` loads them.
_STEP_KERNEL, _RECORD_KERNEL = _compiled_step_kernel()
_LAW_KERNEL = jit.njit(_law)
