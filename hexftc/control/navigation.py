"""Navigation filter: position and velocity in local NED from IMU + AHRS + delayed GPS.

The paper treats the navigation filter as given (Sec. 5, "out of focus"); this is ours. A linear
Kalman filter, three decoupled axes of three states each (NED):

    x = (p, v, b):  p_dot = v,  v_dot = a_m - b - n_a,  b_dot = n_b

with a_m = R_IB f_frd + g e_D the measured specific force rotated to NED plus gravity (the
prediction input, every control step), b an accelerometer bias *in NED*, n_a the accelerometer
white noise (PSD q_a) and n_b the bias random walk (PSD q_b). GPS position and velocity
(H = [[1, 0, 0], [0, 1, 0]]) correct it at the GPS rate, delayed by the receiver latency.

Why the closed forms below are exact: the transition of this model over any interval T is

    Phi(T) = [[1, T, -T^2/2], [0, 1, -T], [0, 0, 1]],   Phi(T1) Phi(T2) = Phi(T1 + T2),

whatever the step sizes, and the discrete process noise Qd(T) of the continuous noise is a
polynomial in T. So the covariance need not be propagated every step: it is kept at the
*fusion horizon* t_f (the validity time of the last fused fix) and brought to any later time t by
P(t) = Phi P_f Phi^T + Qd(t - t_f). `predict` only integrates the state (piecewise-constant
input, exact for this model) and records it in a ring buffer.

Latency: a fix valid at t_v (arriving at t_now) is compared with the buffered estimate x(t_v);
the gain K is computed from P(t_v); the correction K (z - H x(t_v)) is propagated to every
buffered step after t_v and to now by Phi (the inputs cancel in the difference). For fixes that
arrive in validity order this is exactly the Kalman filter run at the delayed horizon and then
predicted to now, so x_now and P_now are the optimal estimate and its covariance (tested against
a numpy reference filter). The GPS position wander (Gauss-Markov, tau ~ 100-300 s) cannot be
separated from truth without another position sensor; the filter follows it (it is not in the
gain) and only adds its variance to the reported `position_std_ned_m`.

Functional core: no clocks, no I/O. `predict` runs every control step (3 ms); `update_gps*` at the
GPS rate (10 Hz). See docs/navigation.md for the choices and the measured numbers.

One source (hexftc.model.jit): the filter is three kernels, `_predict`, `_update_baro` and
`_update_gps`, and the cores they call, on two flat buffers: floats `F` (layout `_F`: settings,
state, covariances at the horizons; then the ring buffer and the barometer queue's readings) and
integers `I` (layout `_I`: microsecond times, flags, counters, ring and queue indices; then the
queue's times). Compiled by numba, or run as they are by CPython (HEXFTC_JIT=0): the same
numbers bit for bit (tests/test_jit_navigation.py). `NavFilter` is the shell: it checks the
inputs, calls one kernel per call and reads the outputs by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hexftc.control.config import NavConfig, NavConfigError
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2

__all__ = ["NavConfig", "NavConfigError", "NavFilter", "NavStats"]  # and the GPS_*, BARO_* codes


@dataclass(frozen=True)
class NavStats:
    """Counters of GPS and barometer handling. `last_nis`: largest per-axis NIS of the last
    fix examined."""

    fused: int
    rejected: int
    consecutive_rejected: int
    reinitialised: int
    stale: int  # a fix already handled (same time_us), older than one, or older than the buffer
    last_nis: float
    baro_fused: int = 0
    baro_rejected: int = 0
    baro_reinitialised: int = 0  # offset re-estimated after baro_reinit_after_s of rejections
    baro_stale: int = 0


# -- the kernel's buffers --------------------------------------------------------------------------
# Floats: settings (set once), then the state. Per axis (N, E, D) the covariance (pp, pv, pb, vv,
# vb, bb) is kept at its fusion horizon: tf (N, E) and tfd (D). After `_F.size` come the ring
# buffer (`nbuf` entries of `_E` floats: t_s, p (3), v (3), b (3), a (3), with a the raw NED
# input R_IB f + g applied over the step that ends at t_s) and the barometer queue's readings
# (`nq` floats from I[qz]).
_F = jit.layout(
    "NavF",
    max_dt=1, qa=3, qb=3, R=6, gate=1, gate1=1, qc=1, Rb=1, bb0=3, vv0=1, baro_reinit_s=1,
    reinit_s=1,  # settings: R per axis (position, velocity) variance; bb0 the prior bias var
    x=9, t=1, tf=1, tfd=1, P=18,  # state (p, v, b) now, filter time, horizons, covariances
    c=1, M=3, cc=1,  # barometer offset c (m, down), cov((p_d, v_d, b_d), c), var c
    last_nis=1,
    scratch=33,  # per axis (y1, y2, i11, i12, i22, pp, pv, pb, vv, vb, bb) of the fix examined
    dx=9,  # its correction K y per axis (dp, dv, db)
)  # fmt: skip
# Integers: settings, then times (us), flags (0 / 1: a `has_*` flag says a time is set) and
# counters. After `_I.size`: the barometer queue's times (`nq` ints, a ring from q_head).
_I = jit.layout(
    "NavI",
    nbuf=1, nq=1, qz=1, timeout_us=1, max_consec=1, comp=1,  # settings (qz: F offset)
    head=1, count=1, q_head=1, q_len=1,  # ring buffer and barometer queue
    initialized=1, v_init=1, c_init=1, reset_next=1,
    tf_us=1, tfd_us=1, baro_delay_us=1,
    has_first_baro=1, first_baro_us=1, has_last_gps=1, last_gps_us=1, has_rej_t0=1,
    rej_t0_us=1, has_b_rej_t0=1, b_rej_t0_us=1, has_gps_fused=1, gps_fused_now_us=1,
    fused=1, rejected=1, consec=1, reinit=1, stale=1,  # GPS counters (NavStats)
    b_fused=1, b_rejected=1, b_reinit=1, b_stale=1,  # barometer counters
)  # fmt: skip
_RING = _F.size  # F offset of the ring buffer
_E = 13  # floats per ring entry
# What a fix did (`NavFilter.gps_outcome`): skipped as stale, fused, rejected by the gate, the
# first fix (initialised), re-initialised on request (`reset_at_next_fix`) or after rejections
GPS_STALE, GPS_FUSED, GPS_REJECTED, GPS_INITIALISED, GPS_RESET, GPS_REINITIALISED = range(6)
_STALE, _FUSED, _REJECTED = GPS_STALE, GPS_FUSED, GPS_REJECTED
_INITIALISED, _RESET, _REINITIALISED = GPS_INITIALISED, GPS_RESET, GPS_REINITIALISED
# What `update_baro` did, bits (to the readings it fused, counted in NavStats): one fused,
# one rejected, the offset re-estimated
BARO_FUSED, BARO_REJECTED, BARO_REINITIALISED = 1, 2, 4


# -- the kernel: closed forms ----------------------------------------------------------------------
@jit.core
def _phi_p_phi(T: float, a, b, c, d, e, f) -> tuple:
    """Phi(T) P Phi(T)^T for P = [[a, b, c], [b, d, e], [c, e, f]].

    Returns (pp, pv, pb, vv, vb, bb).
    """
    h = 0.5 * T * T
    m10 = a + T * b - h * c  # row 1 of Phi P
    m11 = b + T * d - h * e
    m12 = c + T * e - h * f
    m21 = d - T * e  # row 2 of Phi P (column 1 is b - T c, not needed)
    m22 = e - T * f
    return (m10 + T * m11 - h * m12, m11 - T * m12, m12, m21 - T * m22, m22, f)


@jit.core
def _qd(T: float, qa: float, qb: float) -> tuple:
    """Exact discrete process noise over T of white accel noise (qa) and bias random walk (qb)."""
    T2 = T * T
    T3 = T2 * T
    return (
        qa * T3 / 3.0 + qb * T3 * T2 / 20.0,  # pp
        qa * T2 / 2.0 + qb * T2 * T2 / 8.0,  # pv
        -qb * T3 / 6.0,  # pb
        qa * T + qb * T3 / 3.0,  # vv
        -qb * T2 / 2.0,  # vb
        qb * T,  # bb
    )


@jit.core
def _prior(F, ax, T):
    """Axis ax's covariance brought from its horizon by T: Phi P Phi^T + Qd(T)."""
    o = _F.P + 6 * ax
    pp, pv, pb, vv, vb, bb = _phi_p_phi(T, F[o], F[o + 1], F[o + 2], F[o + 3], F[o + 4], F[o + 5])
    q = _qd(T, F[_F.qa + ax], F[_F.qb + ax])
    return (pp + q[0], pv + q[1], pb + q[2], vv + q[3], vb + q[4], bb + q[5])


@jit.core
def _set_P(F, ax, pp, pv, pb, vv, vb, bb):
    o = _F.P + 6 * ax
    F[o], F[o + 1], F[o + 2], F[o + 3], F[o + 4], F[o + 5] = pp, pv, pb, vv, vb, bb


# -- the kernel: ring buffer -----------------------------------------------------------------------
@jit.core
def _entry(i):
    """F offset of ring entry i."""
    return _RING + _E * i


@jit.core
def _oldest(I):
    o = I[_I.head] - I[_I.count] + 1
    return o + I[_I.nbuf] if o < 0 else o


@jit.core
def _next(I, i):
    """The entry after i (the caller stops at the head)."""
    return i + 1 if i + 1 < I[_I.nbuf] else 0


@jit.core
def _find(F, I, t_v):
    """Index of the oldest buffered entry with time >= t_v (its step contains t_v); -1 when
    t_v is older than the buffer."""
    n, i = I[_I.nbuf], I[_I.head]  # (t_v after now, by round-off: the newest, as now)
    for _ in range(I[_I.count] - 1):
        j = i - 1 if i else n - 1
        if F[_entry(j)] < t_v:
            return i
        i = j
    return i if F[_entry(i)] - t_v < 1e-9 else -1


@jit.core
def _load_head(F, I):
    """The current state x = the newest entry's (p, v, b)."""
    e = _entry(I[_I.head])
    for j in range(9):
        F[_F.x + j] = F[e + 1 + j]


@jit.core
def _apply_correction(F, I, k, t_v):
    """x(t) += Phi(t - t_v) dx (F[dx]) for every buffered t >= t_v and for now (in place; each
    sum left to right as `x + dp + T dv - h db`, the order the numbers were tested with)."""
    s = _F.dx
    dpn, dvn, dbn = F[s], F[s + 1], F[s + 2]
    dpe, dve, dbe = F[s + 3], F[s + 4], F[s + 5]
    dpd, dvd, dbd = F[s + 6], F[s + 7], F[s + 8]
    head, i = I[_I.head], k
    while True:
        e = _entry(i)
        T = F[e] - t_v
        h = 0.5 * T * T
        F[e + 1] = F[e + 1] + dpn + T * dvn - h * dbn
        F[e + 2] = F[e + 2] + dpe + T * dve - h * dbe
        F[e + 3] = F[e + 3] + dpd + T * dvd - h * dbd
        F[e + 4] = F[e + 4] + dvn - T * dbn
        F[e + 5] = F[e + 5] + dve - T * dbe
        F[e + 6] = F[e + 6] + dvd - T * dbd
        F[e + 7] = F[e + 7] + dbn
        F[e + 8] = F[e + 8] + dbe
        F[e + 9] = F[e + 9] + dbd
        if i == head:
            break
        i = _next(I, i)
    _load_head(F, I)


# -- the kernel: prediction ------------------------------------------------------------------------
def _predict(F, I, fx, fy, fz, R, dt_s):
    """Advance by dt_s with specific force f (body FRD) and R_IB (row-major 9-tuple): integrate
    the state (exact for a constant input) and record one ring entry. Returns 1 (state
    unchanged) on a non-finite input or dt_s outside (0, max_dt], else 0."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    chk = fx + fy + fz + r0 + r1 + r2 + r3 + r4 + r5 + r6 + r7 + r8 + dt_s
    if chk - chk != 0.0 or not 0.0 < dt_s <= F[_F.max_dt]:
        return 1
    an = r0 * fx + r1 * fy + r2 * fz  # a_m = R_IB f + g (NED)
    ae = r3 * fx + r4 * fy + r5 * fz
    ad = r6 * fx + r7 * fy + r8 * fz + G_M_S2
    t = F[_F.t] + dt_s
    F[_F.t] = t
    x = _F.x
    i = _next(I, I[_I.head])
    e = _entry(i)
    F[e] = t
    if I[_I.initialized]:
        h = 0.5 * dt_s * dt_s
        un = an - F[x + 6]  # v_dot = a_m - b
        ue = ae - F[x + 7]
        ud = ad - F[x + 8]
        vn, ve, vd = F[x + 3], F[x + 4], F[x + 5]
        pn = F[x] + vn * dt_s + un * h
        pe = F[x + 1] + ve * dt_s + ue * h
        pd = F[x + 2] + vd * dt_s + ud * h
        vn += un * dt_s
        ve += ue * dt_s
        vd += ud * dt_s
        F[x], F[x + 1], F[x + 2], F[x + 3], F[x + 4], F[x + 5] = pn, pe, pd, vn, ve, vd
        for j in range(9):
            F[e + 1 + j] = F[x + j]
    elif I[_I.v_init]:  # barometer only: the vertical channel, no horizontal state
        ud = ad - F[x + 8]
        vd = F[x + 5]
        pd = F[x + 2] + vd * dt_s + ud * (0.5 * dt_s * dt_s)
        vd += ud * dt_s
        F[x + 2], F[x + 5] = pd, vd
        for j in range(9):
            F[e + 1 + j] = 0.0
        F[e + 3], F[e + 6], F[e + 9] = pd, vd, F[x + 8]
    else:
        for j in range(9):
            F[e + 1 + j] = 0.0
    F[e + 10], F[e + 11], F[e + 12] = an, ae, ad
    I[_I.head] = i
    if I[_I.count] < I[_I.nbuf]:
        I[_I.count] += 1
    return 0


# -- the kernel: GPS -------------------------------------------------------------------------------
@jit.core
def _aided(I, t_us):
    """GPS fused within gps_timeout_s of t_us: the barometer offset may wander (it follows the
    GPS altitude); without GPS it is unobservable and frozen."""
    return I[_I.initialized] != 0 and t_us - I[_I.tf_us] <= I[_I.timeout_us]


@jit.core
def _reset(F, I, k, t_v, v_us, z, keep_bias):
    """(Re)initialise at t_v from fix z and re-integrate the buffered inputs from entry k up to
    now. The barometer offset is re-estimated from the next reading."""
    x = _F.x
    for ax in range(3):
        bb = F[_F.P + 6 * ax + 5] if keep_bias else F[_F.bb0 + ax]
        _set_P(F, ax, F[_F.R + 2 * ax], 0.0, 0.0, F[_F.R + 2 * ax + 1], 0.0, bb)
    if keep_bias:
        b0, b1, b2 = F[x + 6], F[x + 7], F[x + 8]
    else:
        b0, b1, b2 = 0.0, 0.0, 0.0
    F[_F.tf] = F[_F.tfd] = t_v
    I[_I.tf_us] = I[_I.tfd_us] = v_us
    I[_I.consec] = 0
    I[_I.has_rej_t0] = 0
    I[_I.initialized] = I[_I.v_init] = 1
    I[_I.c_init] = 0  # (the queue holds no reading before the fix: those were taken first)
    p0, p1, p2, v0, v1, v2 = z[0], z[1], z[2], z[3], z[4], z[5]
    t_prev, head, i = t_v, I[_I.head], k
    while True:
        e = _entry(i)
        dt = F[e] - t_prev
        h = 0.5 * dt * dt
        u = F[e + 10] - b0
        p0 += v0 * dt + u * h
        v0 += u * dt
        u = F[e + 11] - b1
        p1 += v1 * dt + u * h
        v1 += u * dt
        u = F[e + 12] - b2
        p2 += v2 * dt + u * h
        v2 += u * dt
        F[e + 1], F[e + 2], F[e + 3], F[e + 4], F[e + 5], F[e + 6] = p0, p1, p2, v0, v1, v2
        F[e + 7], F[e + 8], F[e + 9] = b0, b1, b2
        t_prev = F[e]
        if i == head:
            break
        i = _next(I, i)
    _load_head(F, I)


@jit.core
def _innovations(F, I, k, t_v, z):
    """Per axis the prior covariance at t_v, the innovation of fix z against the buffered
    state back-propagated to t_v, and S^-1 (into scratch). Returns the largest per-axis NIS."""
    e = _entry(k)
    s = F[e] - t_v  # back-propagate the buffered step to t_v (exact, same input)
    nis_max = 0.0
    for ax in range(3):
        T = t_v - (F[_F.tf] if ax < 2 else F[_F.tfd])
        p, v, b, a = F[e + 1 + ax], F[e + 4 + ax], F[e + 7 + ax], F[e + 10 + ax]
        u = a - b
        x_p = p - v * s + 0.5 * u * s * s
        x_v = v - u * s
        pp, pv, pb, vv, vb, bb = _prior(F, ax, T)
        s11, s12, s22 = pp + F[_F.R + 2 * ax], pv, vv + F[_F.R + 2 * ax + 1]  # S = H P H^T + R
        det = s11 * s22 - s12 * s12
        i11, i12, i22 = s22 / det, -s12 / det, s11 / det
        y1, y2 = z[ax] - x_p, z[3 + ax] - x_v  # innovation
        nis = y1 * (i11 * y1 + i12 * y2) + y2 * (i12 * y1 + i22 * y2)
        if nis > nis_max:  # max(nis_max, nis) as CPython's max: a NaN nis leaves it
            nis_max = nis
        o = _F.scratch + 11 * ax
        F[o], F[o + 1], F[o + 2], F[o + 3], F[o + 4] = y1, y2, i11, i12, i22
        F[o + 5], F[o + 6], F[o + 7], F[o + 8], F[o + 9], F[o + 10] = pp, pv, pb, vv, vb, bb
    return nis_max


@jit.core
def _gain_update(F, I, t_v, v_us):
    """The Kalman update of the fix examined (scratch): P+ = P - K H P per axis, the barometer
    offset through its cross-covariance M, the horizons to t_v; dx = K y into F[dx]."""
    Td = t_v - F[_F.tfd]
    c_init = I[_I.c_init] != 0
    mp = mv = mb = cc = 0.0
    if c_init:  # the barometer offset's cross-covariance, brought to t_v
        mp, mv, mb = F[_F.M], F[_F.M + 1], F[_F.M + 2]
        h = 0.5 * Td * Td
        mp, mv = mp + Td * mv - h * mb, mv - Td * mb
        cc = F[_F.cc] + (F[_F.qc] * Td if _aided(I, v_us) else 0.0)
    for ax in range(3):
        o = _F.scratch + 11 * ax
        y1, y2, i11, i12, i22 = F[o], F[o + 1], F[o + 2], F[o + 3], F[o + 4]
        pp, pv, pb, vv, vb, bb = F[o + 5], F[o + 6], F[o + 7], F[o + 8], F[o + 9], F[o + 10]
        # K = P H^T S^-1, rows (p, v, b); U = P H^T rows (pp, pv), (pv, vv), (pb, vb)
        k_p1, k_p2 = pp * i11 + pv * i12, pp * i12 + pv * i22
        k_v1, k_v2 = pv * i11 + vv * i12, pv * i12 + vv * i22
        k_b1, k_b2 = pb * i11 + vb * i12, pb * i12 + vb * i22
        # P+ = P - K (H P)
        _set_P(F, ax, pp - (k_p1 * pp + k_p2 * pv), pv - (k_p1 * pv + k_p2 * vv),
               pb - (k_p1 * pb + k_p2 * vb), vv - (k_v1 * pv + k_v2 * vv),
               vb - (k_v1 * pb + k_v2 * vb), bb - (k_b1 * pb + k_b2 * vb))  # fmt: skip
        if ax == 2 and c_init:  # the offset c: its gain and covariance (H P)_c
            k_c1, k_c2 = mp * i11 + mv * i12, mp * i12 + mv * i22
            F[_F.c] += k_c1 * y1 + k_c2 * y2
            F[_F.M] = mp - (k_p1 * mp + k_p2 * mv)
            F[_F.M + 1] = mv - (k_v1 * mp + k_v2 * mv)
            F[_F.M + 2] = mb - (k_b1 * mp + k_b2 * mv)
            F[_F.cc] = cc - (k_c1 * mp + k_c2 * mv)
        s = _F.dx + 3 * ax
        F[s], F[s + 1] = k_p1 * y1 + k_p2 * y2, k_v1 * y1 + k_v2 * y2
        F[s + 2] = k_b1 * y1 + k_b2 * y2
    F[_F.tf] = F[_F.tfd] = t_v
    I[_I.tf_us] = I[_I.tfd_us] = v_us


def _update_gps(F, I, z, validity_us, now_us):
    """Fuse fix z = (p, v) NED valid at validity_us, handed over at now_us: identity and time
    order, the barometer readings due first, then (re)initialisation, gate or Kalman update.
    Returns one of the GPS_* outcomes."""
    if I[_I.has_last_gps] != 0 and validity_us <= I[_I.last_gps_us]:
        I[_I.stale] += 1  # already fused / rejected, or older than one that was
        return _STALE
    I[_I.has_last_gps], I[_I.last_gps_us] = 1, validity_us
    lat_us = now_us - validity_us
    comp = I[_I.comp] != 0
    v_us = validity_us if comp else now_us  # the time it is fused at
    I[_I.baro_delay_us] = max(I[_I.baro_delay_us], lat_us + 10_000 if comp else 0)
    _fuse_baro_until(F, I, v_us, now_us)  # readings up to the fix first: time order
    t_v = F[_F.t] - (lat_us * 1e-6 if comp else 0.0)
    initialized = I[_I.initialized] != 0
    if initialized and (v_us <= I[_I.tf_us] or v_us < I[_I.tfd_us]):
        I[_I.stale] += 1  # behind a fused measurement: its information is superseded
        return _STALE
    k = _find(F, I, t_v)
    if k < 0:  # older than the buffer
        if initialized:
            I[_I.stale] += 1
            return _STALE
        k = _oldest(I)
        t_v = F[_entry(k)]  # best effort at start-up
    if not initialized or I[_I.reset_next] != 0:  # the first fix, or a reset asked for
        if initialized:
            I[_I.reinit] += 1
        I[_I.reset_next] = 0
        _reset(F, I, k, t_v, v_us, z, False)
        I[_I.has_gps_fused], I[_I.gps_fused_now_us] = 1, now_us
        return _RESET if initialized else _INITIALISED
    nis_max = _innovations(F, I, k, t_v, z)
    F[_F.last_nis] = nis_max
    if not nis_max <= F[_F.gate]:  # chi-square gate (also catches a NaN)
        return _gps_rejected(F, I, k, t_v, v_us, z, validity_us, now_us)
    I[_I.consec] = 0
    I[_I.has_rej_t0] = 0
    I[_I.fused] += 1
    I[_I.has_gps_fused], I[_I.gps_fused_now_us] = 1, now_us
    _gain_update(F, I, t_v, v_us)
    _apply_correction(F, I, k, t_v)
    return _FUSED


@jit.core
def _gps_rejected(F, I, k, t_v, v_us, z, validity_us, now_us):
    """A fix outside the gate: counted; once the rejections are max_consecutive_rejections in
    a row spanning reinit_after_s, the filter re-initialises from it (the bias kept)."""
    I[_I.rejected] += 1
    I[_I.consec] += 1
    if not I[_I.has_rej_t0]:
        I[_I.has_rej_t0], I[_I.rej_t0_us] = 1, validity_us
    span_s = (validity_us - I[_I.rej_t0_us]) * 1e-6
    if I[_I.consec] >= I[_I.max_consec] and span_s >= F[_F.reinit_s]:
        I[_I.reinit] += 1
        _reset(F, I, k, t_v, v_us, z, True)
        I[_I.has_gps_fused], I[_I.gps_fused_now_us] = 1, now_us
        return _REINITIALISED
    return _REJECTED


# -- the kernel: barometer -------------------------------------------------------------------------
@jit.core
def _q_pop(I):
    """Drop the oldest queued reading."""
    h = I[_I.q_head] + 1
    I[_I.q_head] = h if h < I[_I.nq] else 0
    I[_I.q_len] -= 1


@jit.core
def _q_push(F, I, t_us, z):
    """Queue a reading; when the queue is full (nq readings: far older than the buffer by the
    time they would be fused) the oldest is dropped and counted stale."""
    nq = I[_I.nq]
    if I[_I.q_len] == nq:
        _q_pop(I)
        I[_I.b_stale] += 1
    j = I[_I.q_head] + I[_I.q_len]
    if j >= nq:
        j -= nq
    I[_I.size + j] = t_us
    F[I[_I.qz] + j] = z
    I[_I.q_len] += 1


@jit.core
def _set_offset(F, I, c, pp, pv, pb, vv, vb, bb, t_b, tb_us):
    """(Re)initialise the offset from a reading: c = z - p_d, cov(c, x) = -P[p, :],
    var c = pp + R_b; the vertical covariance at t_b becomes the horizon."""
    I[_I.has_b_rej_t0] = 0
    _set_P(F, 2, pp, pv, pb, vv, vb, bb)
    F[_F.c] = c
    I[_I.c_init] = 1
    F[_F.M], F[_F.M + 1], F[_F.M + 2], F[_F.cc] = -pp, -pv, -pb, pp + F[_F.Rb]
    F[_F.tfd] = t_b
    I[_I.tfd_us] = tb_us


@jit.core
def _fuse_baro(F, I, tb_us, z, now_us):
    """Scalar update of the vertical channel with z = p_d + c (H = [1, 0, 0, 1])."""
    if tb_us < I[_I.tfd_us]:
        I[_I.b_stale] += 1
        return
    t_b = F[_F.t] - (now_us - tb_us) * 1e-6
    k = _find(F, I, t_b)
    if k < 0:
        I[_I.b_stale] += 1
        return
    e = _entry(k)
    s = F[e] - t_b
    p, v, b, a = F[e + 3], F[e + 6], F[e + 9], F[e + 12]
    u = a - b
    x_p = p - v * s + 0.5 * u * s * s
    T = t_b - F[_F.tfd]
    pp, pv, pb, vv, vb, bb = _prior(F, 2, T)
    Rb = F[_F.Rb]
    if not I[_I.c_init]:  # first reading after a GPS (re)initialisation: c = z - p_d
        _set_offset(F, I, z - x_p, pp, pv, pb, vv, vb, bb, t_b, tb_us)
        return
    mp, mv, mb = F[_F.M], F[_F.M + 1], F[_F.M + 2]
    h = 0.5 * T * T
    mp, mv = mp + T * mv - h * mb, mv - T * mb
    cc = F[_F.cc] + (F[_F.qc] * T if _aided(I, tb_us) else 0.0)
    y = z - (x_p + F[_F.c])
    Up, Uv, Ub, Uc = pp + mp, pv + mv, pb + mb, mp + cc  # U = P H^T (p, v, b, c)
    S = Up + Uc + Rb  # = pp + 2 mp + cc + R
    if not y * y <= F[_F.gate1] * S:  # chi-square gate, 1 DOF (also catches a NaN)
        I[_I.b_rejected] += 1
        if not I[_I.has_b_rej_t0]:
            I[_I.has_b_rej_t0], I[_I.b_rej_t0_us] = 1, tb_us
        elif (tb_us - I[_I.b_rej_t0_us]) * 1e-6 >= F[_F.baro_reinit_s]:
            I[_I.b_reinit] += 1  # a step of the barometer: re-estimate its offset
            _set_offset(F, I, z - x_p, pp, pv, pb, vv, vb, bb, t_b, tb_us)
        return
    I[_I.has_b_rej_t0] = 0
    I[_I.b_fused] += 1
    inv = 1.0 / S
    kp, kv, kb, kc = Up * inv, Uv * inv, Ub * inv, Uc * inv
    _set_P(F, 2, pp - kp * Up, pv - kp * Uv, pb - kp * Ub, vv - kv * Uv, vb - kv * Ub,
           bb - kb * Ub)  # fmt: skip
    F[_F.M], F[_F.M + 1], F[_F.M + 2] = mp - kp * Uc, mv - kv * Uc, mb - kb * Uc
    F[_F.cc] = cc - kc * Uc
    F[_F.c] += kc * y
    F[_F.tfd] = t_b
    I[_I.tfd_us] = tb_us
    dp, dv, db = kp * y, kv * y, kb * y
    head, i = I[_I.head], k
    while True:  # x(t) += Phi(t - t_b) dx, vertical only
        e = _entry(i)
        T = F[e] - t_b
        F[e + 3] = F[e + 3] + dp + T * dv - 0.5 * T * T * db
        F[e + 6] = F[e + 6] + dv - T * db
        F[e + 9] = F[e + 9] + db
        if i == head:
            break
        i = _next(I, i)
    _load_head(F, I)


@jit.core
def _fuse_baro_until(F, I, until_us, now_us):
    """Fuse the queued readings with time <= until_us, oldest first."""
    while I[_I.q_len] > 0 and I[_I.size + I[_I.q_head]] <= until_us:
        j = I[_I.q_head]
        tb_us, z = I[_I.size + j], F[I[_I.qz] + j]
        _q_pop(I)
        if I[_I.v_init]:
            _fuse_baro(F, I, tb_us, z, now_us)


@jit.core
def _init_vertical(F, I, z, time_us, now_us):
    """Start the vertical channel on the barometer alone (no GPS yet): p_d = z, c = 0 (so the
    estimate is the pressure altitude below home), offset frozen until GPS."""
    I[_I.q_len] = 0
    t = F[_F.t] - (now_us - time_us) * 1e-6
    k = _find(F, I, t)
    if k < 0:
        k = _oldest(I)
        t = F[_entry(k)]
    I[_I.v_init] = 1
    F[_F.c], F[_F.M], F[_F.M + 1], F[_F.M + 2], F[_F.cc] = 0.0, 0.0, 0.0, 0.0, 0.0
    I[_I.c_init] = 1
    _set_P(F, 2, F[_F.Rb], 0.0, 0.0, F[_F.vv0], 0.0, F[_F.bb0 + 2])
    F[_F.tfd] = t
    I[_I.tfd_us] = time_us
    x0, x1, x2 = z, 0.0, 0.0
    t_prev, head, i = t, I[_I.head], k
    while True:
        e = _entry(i)
        dt = F[e] - t_prev
        u = F[e + 12] - x2
        x0 += x1 * dt + u * (0.5 * dt * dt)
        x1 += u * dt
        for j in range(9):
            F[e + 1 + j] = 0.0
        F[e + 3], F[e + 6], F[e + 9] = x0, x1, x2
        t_prev = F[e]
        if i == head:
            break
        i = _next(I, i)
    _load_head(F, I)


def _update_baro(F, I, z, time_us, now_us):
    """Take reading z (m, down about home, plus the offset c) of time_us at now_us: queued and
    fused baro_delay_us later (or before a later fix); before any fix, kept for the first fix
    or, gps_timeout_s after the first reading, the vertical channel started on it alone.
    Returns the BARO_* bits of what the readings fused now did."""
    n0, n1, n2 = I[_I.b_fused], I[_I.b_rejected], I[_I.b_reinit]
    _take_baro(F, I, z, time_us, now_us)
    return (
        (BARO_FUSED if I[_I.b_fused] > n0 else 0)
        | (BARO_REJECTED if I[_I.b_rejected] > n1 else 0)
        | (BARO_REINITIALISED if I[_I.b_reinit] > n2 else 0)
    )


@jit.core
def _take_baro(F, I, z, time_us, now_us):
    """`_update_baro` without its outcome."""
    q_len = I[_I.q_len]
    if q_len:
        j = I[_I.q_head] + q_len - 1
        if j >= I[_I.nq]:
            j -= I[_I.nq]
        if time_us <= I[_I.size + j]:
            I[_I.b_stale] += 1  # not after the previous reading: a duplicate or reordered
            return
    if I[_I.initialized] == 0 and I[_I.v_init] == 0:
        if not I[_I.has_first_baro]:
            I[_I.has_first_baro], I[_I.first_baro_us] = 1, time_us
        if time_us - I[_I.first_baro_us] < I[_I.timeout_us]:
            _q_push(F, I, time_us, z)  # kept for when the first fix comes
            while I[_I.q_len] > I[_I.nbuf]:
                _q_pop(I)
            return
        _init_vertical(F, I, z, time_us, now_us)  # no fix in time: barometer only
        return
    _q_push(F, I, time_us, z)
    _fuse_baro_until(F, I, now_us - I[_I.baro_delay_us], now_us)


_PREDICT_COMPILED, _PREDICT_PURE = jit.kernel(_predict)
_UPDATE_GPS_COMPILED, _UPDATE_GPS_PURE = jit.kernel(_update_gps)
_UPDATE_BARO_COMPILED, _UPDATE_BARO_PURE = jit.kernel(_update_baro)
_STATS_FIELDS = ("fused", "rejected", "consec", "reinit", "stale", "b_fused", "b_rejected",
                 "b_reinit", "b_stale")  # fmt: skip
_INT64_US = 2**62  # times beyond +-this (146,000 years) are refused: they must fit the int buffer


class NavFilter:
    """Kalman filter for local-NED position and velocity with GPS latency compensation and a
    barometer in the vertical channel.

    Call order per control step: `predict(...)`, then `update_baro(...)` when a barometer
    reading came with the IMU sample, then `update_gps(...)` / `update_gps_ned(...)` when a fix
    has arrived, with `now_us` the time the state now refers to (the sample time of the IMU just
    used). Before the first fix, `initialized` is False and the horizontal state reads zero; the
    vertical channel starts with the first fix, or on the barometer alone when no fix has come
    `gps_timeout_s` after the first reading (`vertical_initialized`).
    """

    __slots__ = ("config", "_F", "_I", "_frame", "_home_alt", "_wander_var", "_predict_k",
                 "_update_gps_k", "_update_baro_k", "_x", "_initialized", "_v_init", "_fused_us",
                 "gps_outcome")  # fmt: skip

    def __init__(self, config: NavConfig | None = None, home_lla=None) -> None:
        """`home_lla`: (lat_deg, lon_deg, alt_m) of the local NED origin, needed by `update_gps`;
        its altitude is the barometer's reference (0 without home_lla)."""
        cfg = config or NavConfig()
        if not isinstance(cfg, NavConfig):
            raise NavConfigError(f"config must be a NavConfig, got {type(cfg).__name__}")
        self.config = cfg
        self._frame = None
        self._home_alt = 0.0
        if home_lla is not None:
            try:
                lat, lon, alt = (float(v) for v in home_lla)
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"home_lla = {home_lla!r} must be (lat_deg, lon_deg, alt_m)"
                ) from exc
            if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90.0:
                raise ValueError(f"home_lla = {home_lla!r} is not a valid WGS-84 position")
            from hexftc.model.geodesy import LocalFrame  # noqa: PLC0415 (another engineer's module)

            self._frame = LocalFrame(lat, lon, alt)
            self._home_alt = alt
        compiled = jit.use_jit()
        if compiled:
            self._predict_k, self._update_gps_k = _PREDICT_COMPILED, _UPDATE_GPS_COMPILED
            self._update_baro_k = _UPDATE_BARO_COMPILED
        else:
            self._predict_k, self._update_gps_k = _PREDICT_PURE, _UPDATE_GPS_PURE
            self._update_baro_k = _UPDATE_BARO_PURE
        wh, wv = cfg.gps_pos_wander_sigma_h_m**2, cfg.gps_pos_wander_sigma_v_m**2
        self._wander_var = (wh, wh, wv)
        self._F, self._I = _new_buffers(cfg, compiled)
        # Read-outs kept in Python between kernel calls: the state (p, v, b) as read after the
        # last call (None: read it again), the flags only the updates change.
        self._x = None
        self._initialized = self._v_init = False
        self._fused_us = None
        self.gps_outcome = None  # GPS_* outcome of the last update_gps* call (None before one)

    # -- hot path ----------------------------------------------------------------------------
    def predict(self, accel_frd_m_s2, R_IB, dt_s: float) -> None:
        """Advance by dt_s (s) with specific force f (m/s^2, body FRD) and R_IB (row-major 9-tuple,
        body -> NED, as `rotation.quat_to_rot`). Raises ValueError on non-finite input or
        dt_s outside (0, max_dt_s]; the state is then unchanged."""
        fx, fy, fz = accel_frd_m_s2
        if self._predict_k(self._F, self._I, fx, fy, fz, R_IB, dt_s):
            self._bad_predict(accel_frd_m_s2, R_IB, dt_s)
        self._x = None

    def _bad_predict(self, accel, R, dt_s) -> None:
        for name, vals in (("accel_frd_m_s2", accel), ("R_IB", R), ("dt_s", (dt_s,))):
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"NavFilter.predict: {name} = {tuple(vals)!r} is not finite")
        max_dt = self.config.max_dt_s
        raise ValueError(f"NavFilter.predict: dt_s = {dt_s!r} outside (0, {max_dt}] s")

    # -- GPS ---------------------------------------------------------------------------------
    def update_gps(self, gps, now_us: int) -> bool:
        """Fuse a `hexftc.model.sensing.GpsSample` (WGS-84, validity time gps.time_us) at now_us.
        Needs `home_lla`. Returns True when the fix was fused (or initialised the filter)."""
        z = self.gps_z(gps, now_us)
        return self.update_gps_ned(z[:3], z[3:], gps.time_us, now_us)

    def gps_z(self, gps, now_us: int) -> tuple:
        """The fix as `update_gps` fuses it: z = (p, v), NED about home (m, m/s), checked.
        Raises ValueError where `update_gps` would (then nothing was fused)."""
        if self._frame is None:
            raise ValueError("NavFilter.update_gps needs home_lla (or use update_gps_ned)")
        lat, lon, alt = gps.lat_deg, gps.lon_deg, gps.alt_m
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
            for name, v in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt)):
                if not math.isfinite(v):
                    raise ValueError(f"NavFilter.update_gps: gps.{name} = {v!r} is not finite")
        pos = self._frame.to_ned(lat, lon, alt)
        return _check_fix(pos, gps.vel_ned_m_s, gps.time_us, now_us)

    def update_gps_ned(self, pos_ned_m, vel_ned_m_s, validity_us: int, now_us: int) -> bool:
        """Fuse a GPS fix already in local NED: position (m), velocity (m/s), valid at validity_us,
        handed over at now_us (the time of the current state; latency = now_us - validity_us).
        Returns True when fused or used to (re)initialise, False when rejected or stale.

        Identity is the integer validity time: a fix whose validity_us is not after the last
        one examined (a duplicated or reordered datagram) is skipped (`stats.stale`)."""
        z = _check_fix(pos_ned_m, vel_ned_m_s, validity_us, now_us)
        self.gps_outcome = r = self._update_gps_k(self._F, self._I, z, validity_us, now_us)
        self._updated()
        return r == _FUSED or r >= _INITIALISED

    def _updated(self) -> None:
        """After an update: the state and flags read again."""
        I = self._I
        self._x = None
        self._initialized, self._v_init = bool(I[_I.initialized]), bool(I[_I.v_init])
        self._fused_us = int(I[_I.gps_fused_now_us]) if I[_I.has_gps_fused] else None

    # -- barometer ---------------------------------------------------------------------------
    def update_baro(self, pressure_alt_m: float, time_us: int, now_us: int) -> int:
        """Take a barometer reading: ISA pressure altitude (m above mean sea level) at time_us,
        handed over at now_us. It is fused `baro_delay_s` later (or before a later GPS fix), in
        time order with the fixes; readings wait in a queue till then. Returns the BARO_* bits
        of what the readings fused in this call did (0: none fused, rejected or re-estimated)."""
        z = self._home_alt - float(pressure_alt_m)  # "down" about home, plus the offset c
        if not math.isfinite(z):
            raise ValueError(f"NavFilter.update_baro: pressure_alt_m = {pressure_alt_m!r}")
        _check_times("update_baro", time_us, now_us)
        r = self._update_baro_k(self._F, self._I, z, time_us, now_us)
        self._updated()
        return r

    def reset_at_next_fix(self) -> None:
        """Re-initialise from the next fix (position, velocity; the bias estimate back to its
        initial uncertainty), as the first fix does: the controller asks for it when it starts
        flying another IMU after an accelerometer fault (counted in `stats.reinitialised`)."""
        self._I[_I.reset_next] = 1

    def warm_up(self) -> None:
        """Load (or compile) the kernels with the argument types of the real calls, on scratch
        copies of the buffers (the state is unchanged)."""
        F, I = self._F.copy(), self._I.copy()
        self._predict_k(F, I, 0.0, 0.0, -G_M_S2, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                        0.003)  # fmt: skip
        self._update_baro_k(F, I, 0.0, 0, 0)
        self._update_gps_k(F, I, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0, 0)

    # -- outputs -----------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """A GPS fix has initialised the filter (horizontal and vertical)."""
        return self._initialized

    @property
    def vertical_initialized(self) -> bool:
        """The vertical channel runs: from a fix, or from the barometer alone."""
        return self._v_init

    @property
    def gps_fused_us(self) -> int | None:
        """The `now_us` at which the last fix was fused (or (re)initialised the filter)."""
        return self._fused_us

    @property
    def gps_rejecting(self) -> bool:
        """The last fix examined was rejected by the gate."""
        return bool(self._I[_I.consec] > 0)

    @property
    def baro_offset_m(self) -> float | None:
        """Estimated barometer offset c (m, down): reading - true altitude = -c. None until
        estimated."""
        return float(self._F[_F.c]) if self._I[_I.c_init] else None

    def _state(self) -> tuple:
        x = self._x
        if x is None:
            x = self._x = tuple(jit.read(self._F, _F.x, 9))
        return x

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return self._state()[0:3]

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        return self._state()[3:6]

    @property
    def accel_bias_ned_m_s2(self) -> tuple[float, float, float]:
        """Estimated bias b in NED: true acceleration = R_IB f + g - b."""
        return self._state()[6:9]

    @property
    def last_nis(self) -> float:
        """Largest per-axis NIS of the last fix examined (as `stats.last_nis`)."""
        return float(self._F[_F.last_nis])

    @property
    def time_s(self) -> float:
        """Filter time: the sum of the predict steps, s."""
        return float(self._F[_F.t])

    @property
    def stats(self) -> NavStats:
        I = self._I
        n = [int(I[getattr(_I, f)]) for f in _STATS_FIELDS]
        return NavStats(*n[:5], float(self._F[_F.last_nis]), *n[5:])

    def covariance_now(self) -> tuple:
        """Per axis (N, E, D) the covariance (pp, pv, pb, vv, vb, bb) of the current state (SI)."""
        F = jit.read(self._F, 0, _F.size)
        out = []
        for ax in range(3):
            T = F[_F.t] - (F[_F.tf] if ax < 2 else F[_F.tfd])
            out.append(_prior(F, ax, T))
        return tuple(out)

    @property
    def position_std_ned_m(self) -> tuple[float, float, float]:
        """1-sigma position error vs truth, m: filter covariance plus the GPS wander variance."""
        c = self.covariance_now()
        return tuple(math.sqrt(c[ax][0] + self._wander_var[ax]) for ax in range(3))

    @property
    def velocity_std_ned_m_s(self) -> tuple[float, float, float]:
        c = self.covariance_now()
        return tuple(math.sqrt(c[ax][3]) for ax in range(3))


def _new_buffers(cfg: NavConfig, compiled: bool):
    """The filter's (F, I) buffers for cfg: settings filled in, the state of no measurement yet
    (time 0, one ring entry, the bias variances at their priors)."""
    nbuf = int(math.ceil(cfg.buffer_s / cfg.nominal_dt_s)) + 2
    nq = 2 * nbuf  # readings queued: before the first fix at most nbuf are kept
    F = jit.new_buffer(jit.layout("NavFBuffer", fixed=_F.size, ring=_E * nbuf, q=nq), compiled)
    I = jit.new_buffer(jit.layout("NavIBuffer", fixed=_I.size, q=nq), compiled, dtype=int)
    qa = cfg.accel_noise_density_m_s2_rtHz**2
    qbh, qbv = cfg.accel_bias_rw_h_m_s3_rtHz**2, cfg.accel_bias_rw_v_m_s3_rtHz**2
    rph, rpv = cfg.gps_pos_white_sigma_h_m**2, cfg.gps_pos_white_sigma_v_m**2
    rvh, rvv = cfg.gps_vel_sigma_h_m_s**2, cfg.gps_vel_sigma_v_m_s**2
    h, v = cfg.init_accel_bias_sigma_h_m_s2, cfg.init_accel_bias_sigma_v_m_s2
    bb0 = (h * h, h * h, v * v)
    jit.fill(
        F,
        _F,
        max_dt=cfg.max_dt_s,
        qa=(qa, qa, qa),
        qb=(qbh, qbh, qbv),
        R=(rph, rvh, rph, rvh, rpv, rvv),  # per axis (position, velocity) variance
        gate=cfg.gate_nis,
        gate1=cfg.gate_nis_1dof,
        qc=cfg.baro_offset_rw_m_rtHz**2,
        Rb=cfg.baro_sigma_m**2,
        bb0=bb0,
        vv0=cfg.gps_vel_sigma_v_m_s**2,
        baro_reinit_s=cfg.baro_reinit_after_s,
        reinit_s=cfg.reinit_after_s,
        P=[bb0[ax] if j == 5 else 0.0 for ax in range(3) for j in range(6)],
    )
    settings = {
        "nbuf": nbuf,
        "nq": nq,
        "qz": _RING + _E * nbuf,
        "timeout_us": round(cfg.gps_timeout_s * 1e6),
        "max_consec": cfg.max_consecutive_rejections,
        "comp": int(cfg.latency_compensation),
        "count": 1,  # entry 0: time 0, zero state and input
        "tf_us": -1,
        "tfd_us": -1,
        "baro_delay_us": round(cfg.baro_delay_s * 1e6),
    }
    for name, value in settings.items():
        I[getattr(_I, name)] = value
    return F, I


def _check_fix(pos, vel, validity_us, now_us) -> tuple:
    try:
        z = (*map(float, pos), *map(float, vel))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"NavFilter: bad GPS fix pos={pos!r} vel={vel!r}") from exc
    if len(z) != 6:
        raise ValueError(f"NavFilter: GPS pos={pos!r} and vel={vel!r} must have 3 entries")
    if not all(map(math.isfinite, z)):
        for name, vals in (("pos_ned_m", z[:3]), ("vel_ned_m_s", z[3:])):
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"NavFilter.update_gps_ned: {name} = {vals!r} is not finite")
    if not (type(validity_us) is int and type(now_us) is int  # (the usual case, quickly)
            and -_INT64_US < validity_us <= now_us < _INT64_US):  # fmt: skip
        _check_times("update_gps_ned", validity_us, now_us)
    return z


def _check_times(where: str, validity_us, now_us) -> None:
    for name, v in (("validity_us", validity_us), ("now_us", now_us)):
        if not isinstance(v, int) or isinstance(v, bool):
            raise ValueError(f"NavFilter.{where}: {name} = {v!r} must be an int (us)")
        if not -_INT64_US < v < _INT64_US:
            raise ValueError(f"NavFilter.{where}: {name} = {v!r} is out of range (|t| < 2^62 us)")
    if validity_us > now_us:
        raise ValueError(
            f"NavFilter.{where}: validity_us = {validity_us} is after now_us = {now_us}"
        )
