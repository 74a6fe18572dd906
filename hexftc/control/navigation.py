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
from dataclasses import dataclass

from hexftc.control.config import NavConfig, NavConfigError
from hexftc.model.vehicle import G_M_S2

__all__ = ["NavConfig", "NavConfigError", "NavFilter", "NavStats"]


@dataclass(frozen=True)
class NavStats:
    """Counters of GPS handling. `last_nis`: largest per-axis NIS of the last fix examined."""

    fused: int
    rejected: int
    consecutive_rejected: int
    reinitialised: int
    stale: int  # out of order, or older than the history buffer
    last_nis: float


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
    """Kalman filter for local-NED position and velocity with GPS latency compensation.

    Call order per control step: `predict(...)`, then, when a fix has arrived,
    `update_gps(...)` / `update_gps_ned(...)` with `now_us` the time the state now refers to (the
    sample time of the IMU just used). Before the first fix, `initialized` is False and the
    state reads zero.
    """

    __slots__ = (
        "config", "_pn", "_pe", "_pd", "_vn", "_ve", "_vd", "_bn", "_be", "_bd", "_t",
        "_buf", "_nbuf", "_head", "_count", "_max_dt", "_initialized", "_tf", "_P", "_qa",
        "_qb", "_R", "_gate", "_fused", "_rejected", "_consec", "_reinit", "_stale",
        "_last_nis", "_wander_var", "_frame",
    )  # fmt: skip

    def __init__(self, config: NavConfig | None = None, home_lla=None) -> None:
        """`home_lla`: (lat_deg, lon_deg, alt_m) of the local NED origin, needed by `update_gps`."""
        cfg = config or NavConfig()
        if not isinstance(cfg, NavConfig):
            raise NavConfigError(f"config must be a NavConfig, got {type(cfg).__name__}")
        self.config = cfg
        self._frame = None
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
        self._fused = self._rejected = self._consec = self._reinit = self._stale = 0
        self._last_nis = 0.0
        self._t = 0.0
        self._clear()

    def _clear(self) -> None:
        self._pn = self._pe = self._pd = 0.0
        self._vn = self._ve = self._vd = 0.0
        self._bn = self._be = self._bd = 0.0
        self._initialized = False
        self._tf = self._t
        self._P = [[0.0, 0.0, 0.0, 0.0, 0.0, s2] for s2 in self._init_bb()]
        # Ring buffer: (t_s, pn, pe, pd, vn, ve, vd, bn, be, bd, an, ae, ad) with a_* the raw NED
        # acceleration input (R_IB f + g) applied over the step that ends at t_s.
        self._buf = [None] * self._nbuf
        self._buf[0] = (self._t,) + (0.0,) * 12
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
            entry = (t, pn, pe, pd, vn, ve, vd, self._bn, self._be, self._bd, an, ae, ad)
        else:
            entry = (t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, an, ae, ad)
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
        Returns True when fused or used to (re)initialise, False when rejected or stale."""
        z = self._check_fix(pos_ned_m, vel_ned_m_s, validity_us, now_us)
        delay_s = (now_us - validity_us) * 1e-6 if self.config.latency_compensation else 0.0
        t_v = self._t - delay_s
        if self._initialized and t_v <= self._tf:
            self._stale += 1  # out of order: its information is already superseded
            return False
        k = self._find(t_v)
        if k is None:  # older than the buffer
            if self._initialized:
                self._stale += 1
                return False
            k, t_v = self._oldest(), self._buf[self._oldest()][0]  # best effort at start-up
        if not self._initialized:
            self._reset(k, t_v, z, keep_bias=False)
            return True
        e = self._buf[k]
        s = e[0] - t_v  # back-propagate the buffered step to t_v (exact, same input)
        T = t_v - self._tf
        xs, Ps, nis_max = [], [], 0.0
        for ax in range(3):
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
            if self._consec >= self.config.max_consecutive_rejections:
                self._reinit += 1
                self._reset(k, t_v, z, keep_bias=True)
                return True
            return False
        self._consec = 0
        self._fused += 1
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
        self._tf = t_v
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
        for name, v in (("validity_us", validity_us), ("now_us", now_us)):
            if not isinstance(v, int) or isinstance(v, bool):
                raise ValueError(f"NavFilter.update_gps_ned: {name} = {v!r} must be an int (us)")
        if validity_us > now_us:
            raise ValueError(
                f"NavFilter.update_gps_ned: validity_us = {validity_us} is after now_us = {now_us}"
            )
        return z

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
        """x(t) += Phi(t - t_v) dx for every buffered t >= t_v and for now."""
        buf = self._buf
        (dpn, dvn, dbn), (dpe, dve, dbe), (dpd, dvd, dbd) = dx
        for i in self._indices_from(k):
            e = buf[i]
            T = e[0] - t_v
            h = 0.5 * T * T
            buf[i] = (
                e[0],
                e[1] + dpn + T * dvn - h * dbn,
                e[2] + dpe + T * dve - h * dbe,
                e[3] + dpd + T * dvd - h * dbd,
                e[4] + dvn - T * dbn,
                e[5] + dve - T * dbe,
                e[6] + dvd - T * dbd,
                e[7] + dbn,
                e[8] + dbe,
                e[9] + dbd,
                e[10], e[11], e[12],
            )  # fmt: skip
        self._load_head()

    def _reset(self, k: int, t_v: float, z, keep_bias: bool) -> None:
        """(Re)initialise at t_v from fix z and re-integrate the buffered inputs up to now."""
        if keep_bias:
            b = (self._bn, self._be, self._bd)
            bb = [self._P[ax][5] for ax in range(3)]
        else:
            b = (0.0, 0.0, 0.0)
            bb = self._init_bb()
        self._P = [[self._R[ax][0], 0.0, 0.0, self._R[ax][1], 0.0, bb[ax]] for ax in range(3)]
        self._tf = t_v
        self._consec = 0
        self._initialized = True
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
            buf[i] = (e[0], *x, e[10], e[11], e[12])
            t_prev = e[0]
        self._load_head()

    def _init_bb(self) -> list:
        h, v = self.config.init_accel_bias_sigma_h_m_s2, self.config.init_accel_bias_sigma_v_m_s2
        return [h * h, h * h, v * v]

    def _load_head(self) -> None:
        e = self._buf[self._head]
        self._pn, self._pe, self._pd, self._vn, self._ve, self._vd = e[1:7]
        self._bn, self._be, self._bd = e[7:10]

    # -- outputs -----------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._initialized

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
                        self._last_nis)  # fmt: skip

    def covariance_now(self) -> tuple:
        """Per axis (N, E, D) the covariance (pp, pv, pb, vv, vb, bb) of the current state (SI)."""
        T = self._t - self._tf
        out = []
        for ax in range(3):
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
