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
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from hexftc.control.config import NavConfig, NavConfigError
from hexftc.model.vehicle import G_M_S2

__all__ = ["NavConfig", "NavConfigError", "NavFilter", "NavStats"]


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

    __slots__ = (
        "config", "_pn", "_pe", "_pd", "_vn", "_ve", "_vd", "_bn", "_be", "_bd", "_t",
        "_buf", "_nbuf", "_head", "_count", "_max_dt", "_initialized", "_tf", "_P", "_qa",
        "_qb", "_R", "_gate", "_fused", "_rejected", "_consec", "_reinit", "_stale",
        "_last_nis", "_wander_var", "_frame", "_home_alt", "_tf_us", "_tfd", "_tfd_us",
        "_v_init", "_c", "_c_init", "_M", "_cc", "_qc", "_Rb", "_gate1", "_baro_q",
        "_baro_delay_us", "_first_baro_us", "_last_gps_us", "_rej_t0_us", "_gps_fused_now_us",
        "_timeout_us", "_b_fused", "_b_rejected", "_b_reinit", "_b_stale", "_b_rej_t0_us",
        "_reset_next",
    )  # fmt: skip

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
        self._max_dt = cfg.max_dt_s
        self._nbuf = int(math.ceil(cfg.buffer_s / cfg.nominal_dt_s)) + 2
        qa = cfg.accel_noise_density_m_s2_rtHz**2
        self._qa = (qa, qa, qa)
        qbh, qbv = cfg.accel_bias_rw_h_m_s3_rtHz**2, cfg.accel_bias_rw_v_m_s3_rtHz**2
        self._qb = (qbh, qbh, qbv)
        rph, rpv = cfg.gps_pos_white_sigma_h_m**2, cfg.gps_pos_white_sigma_v_m**2
        rvh, rvv = cfg.gps_vel_sigma_h_m_s**2, cfg.gps_vel_sigma_v_m_s**2
        self._R = ((rph, rvh), (rph, rvh), (rpv, rvv))  # per axis (position, velocity) variance
        wh, wv = cfg.gps_pos_wander_sigma_h_m**2, cfg.gps_pos_wander_sigma_v_m**2
        self._wander_var = (wh, wh, wv)
        self._gate = cfg.gate_nis
        self._gate1 = cfg.gate_nis_1dof
        self._qc = cfg.baro_offset_rw_m_rtHz**2
        self._Rb = cfg.baro_sigma_m**2
        self._timeout_us = round(cfg.gps_timeout_s * 1e6)
        self._fused = self._rejected = self._consec = self._reinit = self._stale = 0
        self._b_fused = self._b_rejected = self._b_reinit = self._b_stale = 0
        self._last_nis = 0.0
        self._t = 0.0
        self._last_gps_us = None  # validity time of the last fix examined (identity, order)
        self._gps_fused_now_us = None  # sample time at which the last fix was fused
        self._first_baro_us = None
        self._baro_delay_us = round(cfg.baro_delay_s * 1e6)
        self._reset_next = False
        self._clear()

    def _clear(self) -> None:
        self._pn = self._pe = self._pd = 0.0
        self._vn = self._ve = self._vd = 0.0
        self._bn = self._be = self._bd = 0.0
        self._initialized = False
        self._v_init = False
        self._tf = self._tfd = self._t  # fusion horizons, horizontal (N, E) and vertical (D)
        self._tf_us = self._tfd_us = -1
        self._P = [[0.0, 0.0, 0.0, 0.0, 0.0, s2] for s2 in self._init_bb()]
        # Barometer offset c (m, "down": a reading z = -(pressure_alt - home alt) = p_d + c),
        # its covariance with (p_d, v_d, b_d) and its variance, at the vertical horizon.
        self._c, self._c_init = 0.0, False
        self._M, self._cc = [0.0, 0.0, 0.0], 0.0
        self._baro_q = deque()  # (time_us, z) readings waiting for their fusion time
        self._rej_t0_us = self._b_rej_t0_us = None
        # Ring buffer: [t_s, pn, pe, pd, vn, ve, vd, bn, be, bd, an, ae, ad] with a_* the raw NED
        # acceleration input (R_IB f + g) applied over the step that ends at t_s (lists: the
        # corrections update them in place).
        self._buf = [None] * self._nbuf
        self._buf[0] = [self._t] + [0.0] * 12
        self._head = 0
        self._count = 1

    # -- hot path ----------------------------------------------------------------------------
    def predict(self, accel_frd_m_s2, R_IB, dt_s: float) -> None:
        """Advance by dt_s (s) with specific force f (m/s^2, body FRD) and R_IB (row-major 9-tuple,
        body -> NED, as `rotation.quat_to_rot`). Raises ValueError on non-finite input or
        dt_s outside (0, max_dt_s]; the state is then unchanged."""
        fx, fy, fz = accel_frd_m_s2
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = R_IB
        chk = fx + fy + fz + r0 + r1 + r2 + r3 + r4 + r5 + r6 + r7 + r8 + dt_s
        if chk - chk != 0.0 or not 0.0 < dt_s <= self._max_dt:
            self._bad_predict(accel_frd_m_s2, R_IB, dt_s)
        an = r0 * fx + r1 * fy + r2 * fz  # a_m = R_IB f + g (NED)
        ae = r3 * fx + r4 * fy + r5 * fz
        ad = r6 * fx + r7 * fy + r8 * fz + G_M_S2
        t = self._t + dt_s
        self._t = t
        if self._initialized:
            h = 0.5 * dt_s * dt_s
            un = an - self._bn  # v_dot = a_m - b
            ue = ae - self._be
            ud = ad - self._bd
            vn, ve, vd = self._vn, self._ve, self._vd
            pn = self._pn + vn * dt_s + un * h
            pe = self._pe + ve * dt_s + ue * h
            pd = self._pd + vd * dt_s + ud * h
            vn += un * dt_s
            ve += ue * dt_s
            vd += ud * dt_s
            self._pn, self._pe, self._pd = pn, pe, pd
            self._vn, self._ve, self._vd = vn, ve, vd
            entry = [t, pn, pe, pd, vn, ve, vd, self._bn, self._be, self._bd, an, ae, ad]
        elif self._v_init:  # barometer only: the vertical channel, no horizontal state
            ud = ad - self._bd
            vd = self._vd
            pd = self._pd + vd * dt_s + ud * (0.5 * dt_s * dt_s)
            vd += ud * dt_s
            self._pd, self._vd = pd, vd
            entry = [t, 0.0, 0.0, pd, 0.0, 0.0, vd, 0.0, 0.0, self._bd, an, ae, ad]
        else:
            entry = [t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, an, ae, ad]
        i = self._head + 1
        if i == self._nbuf:
            i = 0
        self._buf[i] = entry
        self._head = i
        if self._count < self._nbuf:
            self._count += 1

    def _bad_predict(self, accel, R, dt_s) -> None:
        for name, vals in (("accel_frd_m_s2", accel), ("R_IB", R), ("dt_s", (dt_s,))):
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"NavFilter.predict: {name} = {tuple(vals)!r} is not finite")
        raise ValueError(f"NavFilter.predict: dt_s = {dt_s!r} outside (0, {self._max_dt}] s")

    # -- GPS ---------------------------------------------------------------------------------
    def update_gps(self, gps, now_us: int) -> bool:
        """Fuse a `hexftc.model.sensing.GpsSample` (WGS-84, validity time gps.time_us) at now_us.
        Needs `home_lla`. Returns True when the fix was fused (or initialised the filter)."""
        if self._frame is None:
            raise ValueError("NavFilter.update_gps needs home_lla (or use update_gps_ned)")
        for name in ("lat_deg", "lon_deg", "alt_m"):
            v = getattr(gps, name)
            if not math.isfinite(v):
                raise ValueError(f"NavFilter.update_gps: gps.{name} = {v!r} is not finite")
        pos = self._frame.to_ned(gps.lat_deg, gps.lon_deg, gps.alt_m)
        return self.update_gps_ned(pos, gps.vel_ned_m_s, gps.time_us, now_us)

    def update_gps_ned(self, pos_ned_m, vel_ned_m_s, validity_us: int, now_us: int) -> bool:
        """Fuse a GPS fix already in local NED: position (m), velocity (m/s), valid at validity_us,
        handed over at now_us (the time of the current state; latency = now_us - validity_us).
        Returns True when fused or used to (re)initialise, False when rejected or stale.

        Identity is the integer validity time: a fix whose validity_us is not after the last
        one examined (a duplicated or reordered datagram) is skipped (`stats.stale`)."""
        z = self._check_fix(pos_ned_m, vel_ned_m_s, validity_us, now_us)
        if self._last_gps_us is not None and validity_us <= self._last_gps_us:
            self._stale += 1  # already fused / rejected, or older than one that was
            return False
        self._last_gps_us = validity_us
        lat_us = now_us - validity_us
        comp = self.config.latency_compensation
        v_us = validity_us if comp else now_us  # the time it is fused at
        self._baro_delay_us = max(self._baro_delay_us, lat_us + 10_000 if comp else 0)
        self._fuse_baro_until(v_us, now_us)  # readings up to the fix first: time order
        t_v = self._t - (lat_us * 1e-6 if comp else 0.0)
        if self._initialized and (v_us <= self._tf_us or v_us < self._tfd_us):
            self._stale += 1  # behind a fused measurement: its information is superseded
            return False
        k = self._find(t_v)
        if k is None:  # older than the buffer
            if self._initialized:
                self._stale += 1
                return False
            k, t_v = self._oldest(), self._buf[self._oldest()][0]  # best effort at start-up
        if not self._initialized or self._reset_next:  # the first fix, or a reset asked for
            if self._initialized:
                self._reinit += 1
            self._reset_next = False
            self._reset(k, t_v, v_us, z, keep_bias=False)
            self._gps_fused_now_us = now_us
            return True
        e = self._buf[k]
        s = e[0] - t_v  # back-propagate the buffered step to t_v (exact, same input)
        xs, Ps, nis_max = [], [], 0.0
        for ax in range(3):
            T = t_v - (self._tf if ax < 2 else self._tfd)
            p, v, b, a = e[1 + ax], e[4 + ax], e[7 + ax], e[10 + ax]
            u = a - b
            x_p = p - v * s + 0.5 * u * s * s
            x_v = v - u * s
            pp, pv, pb, vv, vb, bb = _phi_p_phi(T, *self._P[ax])
            q = _qd(T, self._qa[ax], self._qb[ax])
            pp, pv, pb, vv, vb, bb = (pp + q[0], pv + q[1], pb + q[2], vv + q[3], vb + q[4],
                                      bb + q[5])  # fmt: skip
            rp, rv = self._R[ax]
            s11, s12, s22 = pp + rp, pv, vv + rv  # S = H P H^T + R
            det = s11 * s22 - s12 * s12
            i11, i12, i22 = s22 / det, -s12 / det, s11 / det
            y1, y2 = z[ax] - x_p, z[3 + ax] - x_v  # innovation
            nis = y1 * (i11 * y1 + i12 * y2) + y2 * (i12 * y1 + i22 * y2)
            nis_max = max(nis_max, nis)
            xs.append((y1, y2, i11, i12, i22))
            Ps.append((pp, pv, pb, vv, vb, bb))
        self._last_nis = nis_max
        if not nis_max <= self._gate:  # chi-square gate (also catches a NaN)
            self._rejected += 1
            self._consec += 1
            if self._rej_t0_us is None:
                self._rej_t0_us = validity_us
            span_s = (validity_us - self._rej_t0_us) * 1e-6
            if (
                self._consec >= self.config.max_consecutive_rejections
                and span_s >= self.config.reinit_after_s
            ):
                self._reinit += 1
                self._reset(k, t_v, v_us, z, keep_bias=True)
                self._gps_fused_now_us = now_us
                return True
            return False
        self._consec = 0
        self._rej_t0_us = None
        self._fused += 1
        self._gps_fused_now_us = now_us
        Td = t_v - self._tfd
        if self._c_init:  # the barometer offset's cross-covariance, brought to t_v
            mp, mv, mb = self._M
            h = 0.5 * Td * Td
            mp, mv = mp + Td * mv - h * mb, mv - Td * mb
            cc = self._cc + (self._qc * Td if self._aided(v_us) else 0.0)
        dx = []
        for ax in range(3):
            y1, y2, i11, i12, i22 = xs[ax]
            pp, pv, pb, vv, vb, bb = Ps[ax]
            # K = P H^T S^-1, rows (p, v, b); U = P H^T rows (pp, pv), (pv, vv), (pb, vb)
            k_p1, k_p2 = pp * i11 + pv * i12, pp * i12 + pv * i22
            k_v1, k_v2 = pv * i11 + vv * i12, pv * i12 + vv * i22
            k_b1, k_b2 = pb * i11 + vb * i12, pb * i12 + vb * i22
            dx.append((k_p1 * y1 + k_p2 * y2, k_v1 * y1 + k_v2 * y2, k_b1 * y1 + k_b2 * y2))
            # P+ = P - K (H P)
            self._P[ax] = [
                pp - (k_p1 * pp + k_p2 * pv),
                pv - (k_p1 * pv + k_p2 * vv),
                pb - (k_p1 * pb + k_p2 * vb),
                vv - (k_v1 * pv + k_v2 * vv),
                vb - (k_v1 * pb + k_v2 * vb),
                bb - (k_b1 * pb + k_b2 * vb),
            ]
            if ax == 2 and self._c_init:  # the offset c: its gain and covariance (H P)_c
                k_c1, k_c2 = mp * i11 + mv * i12, mp * i12 + mv * i22
                self._c += k_c1 * y1 + k_c2 * y2
                self._M = [
                    mp - (k_p1 * mp + k_p2 * mv),
                    mv - (k_v1 * mp + k_v2 * mv),
                    mb - (k_b1 * mp + k_b2 * mv),
                ]
                self._cc = cc - (k_c1 * mp + k_c2 * mv)
        self._tf = self._tfd = t_v
        self._tf_us = self._tfd_us = v_us
        self._apply_correction(k, t_v, dx)
        return True

    def _check_fix(self, pos, vel, validity_us, now_us) -> tuple:
        try:
            z = tuple(float(v) for v in pos) + tuple(float(v) for v in vel)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"NavFilter: bad GPS fix pos={pos!r} vel={vel!r}") from exc
        if len(z) != 6:
            raise ValueError(f"NavFilter: GPS pos={pos!r} and vel={vel!r} must have 3 entries")
        for name, vals in (("pos_ned_m", z[:3]), ("vel_ned_m_s", z[3:])):
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"NavFilter.update_gps_ned: {name} = {vals!r} is not finite")
        _check_times("update_gps_ned", validity_us, now_us)
        return z

    def _aided(self, t_us: int) -> bool:
        """GPS fused within gps_timeout_s of t_us: the barometer offset may wander (it follows
        the GPS altitude); without GPS it is unobservable and frozen."""
        return self._initialized and t_us - self._tf_us <= self._timeout_us

    # -- barometer ---------------------------------------------------------------------------
    def update_baro(self, pressure_alt_m: float, time_us: int, now_us: int) -> None:
        """Take a barometer reading: ISA pressure altitude (m above mean sea level) at time_us,
        handed over at now_us. It is fused `baro_delay_s` later (or before a later GPS fix), in
        time order with the fixes; readings wait in a queue till then."""
        z = self._home_alt - float(pressure_alt_m)  # "down" about home, plus the offset c
        if not math.isfinite(z):
            raise ValueError(f"NavFilter.update_baro: pressure_alt_m = {pressure_alt_m!r}")
        _check_times("update_baro", time_us, now_us)
        q = self._baro_q
        if q and time_us <= q[-1][0]:
            self._b_stale += 1  # not after the previous reading: a duplicate or reordered
            return
        if not (self._initialized or self._v_init):
            if self._first_baro_us is None:
                self._first_baro_us = time_us
            if time_us - self._first_baro_us < self._timeout_us:
                q.append((time_us, z))  # kept for when the first fix comes
                while len(q) > self._nbuf:
                    q.popleft()
                return
            self._init_vertical(z, time_us, now_us)  # no fix in time: barometer only
            return
        q.append((time_us, z))
        self._fuse_baro_until(now_us - self._baro_delay_us, now_us)

    def _init_vertical(self, z: float, time_us: int, now_us: int) -> None:
        """Start the vertical channel on the barometer alone (no GPS yet): p_d = z, c = 0 (so
        the estimate is the pressure altitude below home), offset frozen until GPS."""
        self._baro_q.clear()
        t = self._t - (now_us - time_us) * 1e-6
        k = self._find(t)
        if k is None:
            k, t = self._oldest(), self._buf[self._oldest()][0]
        self._v_init = True
        self._c, self._c_init, self._M, self._cc = 0.0, True, [0.0, 0.0, 0.0], 0.0
        cfg = self.config
        self._P[2] = [self._Rb, 0.0, 0.0, cfg.gps_vel_sigma_v_m_s**2, 0.0, self._init_bb()[2]]
        self._tfd, self._tfd_us = t, time_us
        x = [z, 0.0, 0.0]
        t_prev, buf = t, self._buf
        for i in self._indices_from(k):
            e = buf[i]
            dt = e[0] - t_prev
            u = e[12] - x[2]
            x[0] += x[1] * dt + u * (0.5 * dt * dt)
            x[1] += u * dt
            buf[i] = [e[0], 0.0, 0.0, x[0], 0.0, 0.0, x[1], 0.0, 0.0, x[2], e[10], e[11], e[12]]
            t_prev = e[0]
        self._load_head()

    def _fuse_baro_until(self, until_us: int, now_us: int) -> None:
        """Fuse the queued readings with time <= until_us, oldest first."""
        q = self._baro_q
        while q and q[0][0] <= until_us:
            tb_us, z = q.popleft()
            if self._v_init:
                self._fuse_baro(tb_us, z, now_us)

    def _fuse_baro(self, tb_us: int, z: float, now_us: int) -> None:
        """Scalar update of the vertical channel with z = p_d + c (H = [1, 0, 0, 1])."""
        if tb_us < self._tfd_us:
            self._b_stale += 1
            return
        t_b = self._t - (now_us - tb_us) * 1e-6
        k = self._find(t_b)
        if k is None:
            self._b_stale += 1
            return
        e = self._buf[k]
        s = e[0] - t_b
        p, v, b, a = e[3], e[6], e[9], e[12]
        u = a - b
        x_p = p - v * s + 0.5 * u * s * s
        T = t_b - self._tfd
        pp, pv, pb, vv, vb, bb = _phi_p_phi(T, *self._P[2])
        q = _qd(T, self._qa[2], self._qb[2])
        pp, pv, pb, vv, vb, bb = (pp + q[0], pv + q[1], pb + q[2], vv + q[3], vb + q[4],
                                  bb + q[5])  # fmt: skip
        Rb = self._Rb
        if not self._c_init:  # first reading after a GPS (re)initialisation: c = z - p_d
            self._set_offset(z - x_p, pp, pv, pb, vv, vb, bb, t_b, tb_us)
            return
        mp, mv, mb = self._M
        h = 0.5 * T * T
        mp, mv = mp + T * mv - h * mb, mv - T * mb
        cc = self._cc + (self._qc * T if self._aided(tb_us) else 0.0)
        y = z - (x_p + self._c)
        Up, Uv, Ub, Uc = pp + mp, pv + mv, pb + mb, mp + cc  # U = P H^T (p, v, b, c)
        S = Up + Uc + Rb  # = pp + 2 mp + cc + R
        if not y * y <= self._gate1 * S:  # chi-square gate, 1 DOF (also catches a NaN)
            self._b_rejected += 1
            if self._b_rej_t0_us is None:
                self._b_rej_t0_us = tb_us
            elif (tb_us - self._b_rej_t0_us) * 1e-6 >= self.config.baro_reinit_after_s:
                self._b_reinit += 1  # a step of the barometer: re-estimate its offset
                self._set_offset(z - x_p, pp, pv, pb, vv, vb, bb, t_b, tb_us)
            return
        self._b_rej_t0_us = None
        self._b_fused += 1
        inv = 1.0 / S
        kp, kv, kb, kc = Up * inv, Uv * inv, Ub * inv, Uc * inv
        self._P[2] = [pp - kp * Up, pv - kp * Uv, pb - kp * Ub, vv - kv * Uv, vb - kv * Ub,
                      bb - kb * Ub]  # fmt: skip
        self._M = [mp - kp * Uc, mv - kv * Uc, mb - kb * Uc]
        self._cc = cc - kc * Uc
        self._c += kc * y
        self._tfd, self._tfd_us = t_b, tb_us
        dp, dv, db = kp * y, kv * y, kb * y
        buf = self._buf
        for i in self._indices_from(k):  # x(t) += Phi(t - t_b) dx, vertical only
            e = buf[i]
            T = e[0] - t_b
            e[3] = e[3] + dp + T * dv - 0.5 * T * T * db
            e[6] = e[6] + dv - T * db
            e[9] = e[9] + db
        self._load_head()

    def _set_offset(self, c, pp, pv, pb, vv, vb, bb, t_b, tb_us) -> None:
        """(Re)initialise the offset from a reading: c = z - p_d, cov(c, x) = -P[p, :],
        var c = pp + R_b; the vertical covariance at t_b becomes the horizon."""
        self._b_rej_t0_us = None
        self._P[2] = [pp, pv, pb, vv, vb, bb]
        self._c, self._c_init = c, True
        self._M, self._cc = [-pp, -pv, -pb], pp + self._Rb
        self._tfd, self._tfd_us = t_b, tb_us

    # -- ring buffer -------------------------------------------------------------------------
    def _oldest(self) -> int:
        return (self._head - self._count + 1) % self._nbuf

    def _find(self, t_v: float):
        """Index of the oldest buffered entry with time >= t_v (its step contains t_v)."""
        n, i, buf = self._nbuf, self._head, self._buf
        if t_v > buf[i][0]:
            return i  # tiny round-off beyond now: treat as now
        for _ in range(self._count - 1):
            j = i - 1 if i else n - 1
            if buf[j][0] < t_v:
                return i
            i = j
        return i if buf[i][0] - t_v < 1e-9 else None

    def _indices_from(self, k: int):
        n, i = self._nbuf, k
        while True:
            yield i
            if i == self._head:
                return
            i = i + 1 if i + 1 < n else 0

    def _apply_correction(self, k: int, t_v: float, dx) -> None:
        """x(t) += Phi(t - t_v) dx for every buffered t >= t_v and for now (in place; each sum
        left to right as `x + dp + T dv - h db`, the order the numbers were tested with)."""
        buf = self._buf
        (dpn, dvn, dbn), (dpe, dve, dbe), (dpd, dvd, dbd) = dx
        for i in self._indices_from(k):
            e = buf[i]
            T = e[0] - t_v
            h = 0.5 * T * T
            e[1] = e[1] + dpn + T * dvn - h * dbn
            e[2] = e[2] + dpe + T * dve - h * dbe
            e[3] = e[3] + dpd + T * dvd - h * dbd
            e[4] = e[4] + dvn - T * dbn
            e[5] = e[5] + dve - T * dbe
            e[6] = e[6] + dvd - T * dbd
            e[7] = e[7] + dbn
            e[8] = e[8] + dbe
            e[9] = e[9] + dbd
        self._load_head()

    def _reset(self, k: int, t_v: float, v_us: int, z, keep_bias: bool) -> None:
        """(Re)initialise at t_v from fix z and re-integrate the buffered inputs up to now. The
        barometer offset is re-estimated from the next reading."""
        if keep_bias:
            b = (self._bn, self._be, self._bd)
            bb = [self._P[ax][5] for ax in range(3)]
        else:
            b = (0.0, 0.0, 0.0)
            bb = self._init_bb()
        self._P = [[self._R[ax][0], 0.0, 0.0, self._R[ax][1], 0.0, bb[ax]] for ax in range(3)]
        self._tf = self._tfd = t_v
        self._tf_us = self._tfd_us = v_us
        self._consec = 0
        self._rej_t0_us = None
        self._initialized = self._v_init = True
        self._c_init = False
        q = self._baro_q
        while q and q[0][0] < v_us:  # readings before the fix: no use for the offset
            q.popleft()
        buf = self._buf
        t_prev, x = t_v, list(z) + list(b)
        for i in self._indices_from(k):
            e = buf[i]
            dt = e[0] - t_prev
            h = 0.5 * dt * dt
            for ax in range(3):
                u = e[10 + ax] - x[6 + ax]
                x[ax] += x[3 + ax] * dt + u * h
                x[3 + ax] += u * dt
            buf[i] = [e[0], *x, e[10], e[11], e[12]]
            t_prev = e[0]
        self._load_head()

    def _init_bb(self) -> list:
        h, v = self.config.init_accel_bias_sigma_h_m_s2, self.config.init_accel_bias_sigma_v_m_s2
        return [h * h, h * h, v * v]

    def _load_head(self) -> None:
        e = self._buf[self._head]
        self._pn, self._pe, self._pd, self._vn, self._ve, self._vd = e[1:7]
        self._bn, self._be, self._bd = e[7:10]

    def reset_at_next_fix(self) -> None:
        """Re-initialise from the next fix (position, velocity; the bias estimate back to its
        initial uncertainty), as the first fix does: the controller asks for it when it starts
        flying another IMU after an accelerometer fault (counted in `stats.reinitialised`)."""
        self._reset_next = True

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
        return self._gps_fused_now_us

    @property
    def gps_rejecting(self) -> bool:
        """The last fix examined was rejected by the gate."""
        return self._consec > 0

    @property
    def baro_offset_m(self) -> float | None:
        """Estimated barometer offset c (m, down): reading - true altitude = -c. None until
        estimated."""
        return self._c if self._c_init else None

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return (self._pn, self._pe, self._pd)

    @property
    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        return (self._vn, self._ve, self._vd)

    @property
    def accel_bias_ned_m_s2(self) -> tuple[float, float, float]:
        """Estimated bias b in NED: true acceleration = R_IB f + g - b."""
        return (self._bn, self._be, self._bd)

    @property
    def time_s(self) -> float:
        """Filter time: the sum of the predict steps, s."""
        return self._t

    @property
    def stats(self) -> NavStats:
        return NavStats(self._fused, self._rejected, self._consec, self._reinit, self._stale,
                        self._last_nis, self._b_fused, self._b_rejected, self._b_reinit,
                        self._b_stale)  # fmt: skip

    def covariance_now(self) -> tuple:
        """Per axis (N, E, D) the covariance (pp, pv, pb, vv, vb, bb) of the current state (SI)."""
        out = []
        for ax in range(3):
            T = self._t - (self._tf if ax < 2 else self._tfd)
            P = _phi_p_phi(T, *self._P[ax])
            q = _qd(T, self._qa[ax], self._qb[ax])
            out.append(tuple(P[i] + q[i] for i in range(6)))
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


def _check_times(where: str, validity_us, now_us) -> None:
    for name, v in (("validity_us", validity_us), ("now_us", now_us)):
        if not isinstance(v, int) or isinstance(v, bool):
            raise ValueError(f"NavFilter.{where}: {name} = {v!r} must be an int (us)")
    if validity_us > now_us:
        raise ValueError(
            f"NavFilter.{where}: validity_us = {validity_us} is after now_us = {now_us}"
        )
