"""Tests of control.navigation: exactness, averaging, latency compensation, bias, gating, input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.control.navigation import NavConfig, NavConfigError, NavFilter
from hexftc.model.rotation import euler_to_quat, quat_to_rot, rot_apply_T
from hexftc.model.sensing import GpsSample
from hexftc.model.vehicle import G_M_S2

DT_S = 0.003
DT_US = 3000


def _fly(
    nav,
    T_s,
    accel_fn,
    p0=(0.0, 0.0, -10.0),
    v0=(0.0, 0.0, 0.0),
    latency_us=100_000,
    gps_period_us=100_000,
    rng=None,
    pos_sigma=(0.0, 0.0, 0.0),
    vel_sigma=0.0,
    imu_sigma=0.0,
    bias_frd=(0.0, 0.0, 0.0),
    bias_ned=(0.0, 0.0, 0.0),
    att_fn=None,
    gps_offset_fn=None,
):
    """Fly a truth with acceleration accel_fn(t) (NED, m/s^2) and attitude att_fn(t) (euler).

    Truth is integrated exactly for piecewise-constant acceleration (sampled at the step midpoint).
    Returns arrays t (s), true p, v at each step and the estimates.
    """
    n = int(round(T_s / DT_S))
    p, v = np.array(p0, float), np.array(v0, float)
    hist = {}  # validity_us -> (p, v)
    pending = []  # (arrival_us, validity_us)
    out_t, out_p, out_v, est_p, est_v, est_b = [], [], [], [], [], []
    g = np.array([0.0, 0.0, G_M_S2])
    for k in range(1, n + 1):
        t_mid = (k - 0.5) * DT_S
        a = np.asarray(accel_fn(t_mid), float)
        p = p + v * DT_S + 0.5 * a * DT_S**2
        v = v + a * DT_S
        now_us = k * DT_US
        R = quat_to_rot(euler_to_quat(*(att_fn(t_mid) if att_fn else (0.0, 0.0, 0.0))))
        f_frd = np.array(rot_apply_T(R, tuple(a - g - np.asarray(bias_ned))))
        f_frd = f_frd + np.asarray(bias_frd)
        if imu_sigma:
            f_frd = f_frd + rng.normal(0.0, imu_sigma, 3)
        nav.predict(tuple(float(x) for x in f_frd), R, DT_S)
        if now_us // gps_period_us != (now_us - DT_US) // gps_period_us:  # 10 Hz, on a step
            hist[now_us] = (p.copy(), v.copy())
            pending.append((now_us + latency_us, now_us))
        while pending and pending[0][0] <= now_us:
            _, tv = pending.pop(0)
            pz, vz = hist.pop(tv)
            if rng is not None:
                pz = pz + rng.normal(0.0, 1.0, 3) * np.asarray(pos_sigma)
                vz = vz + rng.normal(0.0, vel_sigma, 3)
            if gps_offset_fn is not None:
                pz = pz + np.asarray(gps_offset_fn(tv * 1e-6))
            nav.update_gps_ned(tuple(pz), tuple(vz), tv, now_us)
        out_t.append(k * DT_S)
        out_p.append(p.copy())
        out_v.append(v.copy())
        est_p.append(nav.position_ned_m)
        est_v.append(nav.velocity_ned_m_s)
        est_b.append(nav.accel_bias_ned_m_s2)
    return (np.array(out_t), np.array(out_p), np.array(out_v), np.array(est_p), np.array(est_v),
            np.array(est_b))  # fmt: skip


def _const_accel(a):
    return lambda t: a


# -- exactness ----------------------------------------------------------------------------------
def test_noise_free_constant_acceleration_matches_truth():
    nav = NavFilter()
    assert not nav.initialized
    t, p, v, ep, ev, eb = _fly(nav, 8.0, _const_accel((1.0, -0.5, -0.3)), v0=(2.0, 0.0, 0.0))
    assert nav.initialized
    i0 = np.searchsorted(t, 0.21)  # after the first (delayed) fix
    assert np.max(np.abs(ep[i0:] - p[i0:])) < 1e-6
    assert np.max(np.abs(ev[i0:] - v[i0:])) < 1e-6
    assert np.max(np.abs(eb[-1])) < 1e-6
    assert nav.stats.fused > 70 and nav.stats.rejected == 0


def test_matches_numpy_reference_kalman_filter_at_delayed_horizon():
    """x_now and P_now equal a textbook matrix KF that fuses each fix at its validity step and
    then predicts to its arrival step (per-step Phi, Qd, same inputs)."""
    rng = np.random.default_rng(1)
    cfg = NavConfig(gate_sigma=50.0)
    nav = NavFilter(cfg)
    lag, period = 33, 33  # steps: 99 ms latency, GPS every 99 ms
    n = 40 * period
    acc = rng.normal(0.0, 1.0, (n + 1, 3))
    rots = [quat_to_rot(euler_to_quat(*rng.normal(0.0, 0.3, 3))) for _ in range(n + 1)]
    fixes = {k: (rng.normal(0, 1, 3), rng.normal(0, 0.3, 3)) for k in range(period, n, period)}

    def Phi(T):
        return np.array([[1.0, T, -0.5 * T * T], [0.0, 1.0, -T], [0.0, 0.0, 1.0]])

    def Qd(T, qa, qb):
        Qa = np.array([[T**3 / 3, T**2 / 2, 0], [T**2 / 2, T, 0], [0, 0, 0]])
        Qb = np.array([[T**5 / 20, T**4 / 8, -(T**3) / 6], [T**4 / 8, T**3 / 3, -(T**2) / 2],
                       [-(T**3) / 6, -(T**2) / 2, T]])  # fmt: skip
        return qa * Qa + qb * Qb

    qa = cfg.accel_noise_density_m_s2_rtHz**2
    qb = [cfg.accel_bias_rw_h_m_s3_rtHz**2] * 2 + [cfg.accel_bias_rw_v_m_s3_rtHz**2]
    Rm = [np.diag([cfg.gps_pos_white_sigma_h_m**2, cfg.gps_vel_sigma_h_m_s**2])] * 2
    Rm.append(np.diag([cfg.gps_pos_white_sigma_v_m**2, cfg.gps_vel_sigma_v_m_s**2]))
    H = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    B = np.array([0.5 * DT_S**2, DT_S, 0.0])
    a_ned = np.array([np.array(r).reshape(3, 3) @ a for r, a in zip(rots, acc, strict=True)]) + [
        0,
        0,
        G_M_S2,
    ]

    xr = Pr = None  # reference at its horizon step kh
    kh = None
    checked = 0
    for k in range(1, n + 1):
        nav.predict(tuple(acc[k]), rots[k], DT_S)
        kv = k - lag
        if kv in fixes:
            z = fixes[kv]
            nav.update_gps_ned(tuple(z[0]), tuple(z[1]), kv * DT_US, k * DT_US)
            if xr is None:  # initialisation at the validity step, bias 0
                xr = [np.array([z[0][ax], z[1][ax], 0.0]) for ax in range(3)]
                s2 = [cfg.init_accel_bias_sigma_h_m_s2**2] * 2 + [
                    cfg.init_accel_bias_sigma_v_m_s2**2
                ]
                Pr = [np.diag([Rm[ax][0, 0], Rm[ax][1, 1], s2[ax]]) for ax in range(3)]
            else:
                for j in range(kh + 1, kv + 1):  # reference predict kh -> kv, one step at a time
                    for ax in range(3):
                        xr[ax] = Phi(DT_S) @ xr[ax] + B * a_ned[j, ax]
                        Pr[ax] = Phi(DT_S) @ Pr[ax] @ Phi(DT_S).T + Qd(DT_S, qa, qb[ax])
                for ax in range(3):
                    S = H @ Pr[ax] @ H.T + Rm[ax]
                    K = Pr[ax] @ H.T @ np.linalg.inv(S)
                    xr[ax] = xr[ax] + K @ (np.array([z[0][ax], z[1][ax]]) - H @ xr[ax])
                    Pr[ax] = (np.eye(3) - K @ H) @ Pr[ax]
            kh = kv
            # reference prediction to now
            cov = nav.covariance_now()
            for ax in range(3):
                x, P = xr[ax].copy(), Pr[ax].copy()
                for j in range(kv + 1, k + 1):
                    x = Phi(DT_S) @ x + B * a_ned[j, ax]
                    P = Phi(DT_S) @ P @ Phi(DT_S).T + Qd(DT_S, qa, qb[ax])
                est = (nav.position_ned_m[ax], nav.velocity_ned_m_s[ax],
                       nav.accel_bias_ned_m_s2[ax])  # fmt: skip
                np.testing.assert_allclose(est, x, rtol=0, atol=1e-9)
                Pn = np.array(cov[ax])[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
                np.testing.assert_allclose(Pn, P, rtol=1e-7, atol=1e-14)
            checked += 1
    assert checked >= 38 and nav.stats.fused == checked - 1


def test_vertical_channel_with_barometer_matches_a_4_state_reference_filter():
    """The vertical channel with the barometer offset c (x = p, v, b, c; baro z = p + c) equals
    a textbook 4-state matrix KF that fuses every reading and fix at its own step in time order
    (reading before fix at one step), c initialised from the first reading after the first fix
    (c = z - p, cov(c, x) = -P[p, :]), and then predicts to now."""
    rng = np.random.default_rng(5)
    cfg = NavConfig(gate_sigma=50.0)
    nav = NavFilter(cfg)
    lag, period, bper = 33, 33, 7  # GPS every 99 ms, 99 ms late; a reading every 21 ms
    n = 30 * period
    acc = rng.normal(0.0, 1.0, (n + 1, 3))
    rots = [quat_to_rot(euler_to_quat(*rng.normal(0.0, 0.3, 3))) for _ in range(n + 1)]
    fixes = {k: (rng.normal(0, 1, 3), rng.normal(0, 0.3, 3)) for k in range(period, n, period)}
    baro = {k: float(rng.normal(-3.0, 1.0)) for k in range(0, n + 1, bper)}  # pressure alt (m)
    T = DT_S
    Phi = np.eye(4)
    Phi[:3, :3] = [[1.0, T, -0.5 * T * T], [0.0, 1.0, -T], [0.0, 0.0, 1.0]]
    qa, qb = cfg.accel_noise_density_m_s2_rtHz**2, cfg.accel_bias_rw_v_m_s3_rtHz**2
    Q = np.zeros((4, 4))
    Q[:3, :3] = qa * np.array([[T**3 / 3, T**2 / 2, 0], [T**2 / 2, T, 0], [0, 0, 0]]) + qb * (
        np.array(
            [
                [T**5 / 20, T**4 / 8, -(T**3) / 6],
                [T**4 / 8, T**3 / 3, -(T**2) / 2],
                [-(T**3) / 6, -(T**2) / 2, T],
            ]
        )  # fmt: skip
    )
    Q[3, 3] = cfg.baro_offset_rw_m_rtHz**2 * T
    B = np.array([0.5 * T * T, T, 0.0, 0.0])
    Rg = np.diag([cfg.gps_pos_white_sigma_v_m**2, cfg.gps_vel_sigma_v_m_s**2])
    Hg = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    Hb, Rb = np.array([[1.0, 0, 0, 1.0]]), cfg.baro_sigma_m**2
    a_d = np.array([(np.array(r).reshape(3, 3) @ a)[2] for r, a in zip(rots, acc, strict=True)])
    a_d += G_M_S2

    def update(x, P, H, R, z):
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        return x + K @ (z - H @ x), (np.eye(len(x)) - K @ H) @ P

    xr = Pr = None
    kh, c_known, checked = None, False, 0
    for k in range(1, n + 1):
        nav.predict(tuple(acc[k]), rots[k], DT_S)
        if k in baro:
            nav.update_baro(baro[k], k * DT_US, k * DT_US)
        kv = k - lag
        if kv not in fixes:
            continue
        z = fixes[kv]
        nav.update_gps_ned(tuple(z[0]), tuple(z[1]), kv * DT_US, k * DT_US)
        events = [(j, 0) for j in baro if (kh if kh is not None else kv) <= j <= kv]
        events += [(kv, 1)]
        for j, kind in sorted(events):
            if xr is None:  # initialisation from the first fix (the state is 4 long, c unused)
                xr = np.array([z[0][2], z[1][2], 0.0, 0.0])
                Pr = np.diag([Rg[0, 0], Rg[1, 1], cfg.init_accel_bias_sigma_v_m_s2**2, 0.0])
                kh = kv
                continue
            if kind == 0 and j == kh and c_known:
                continue  # a reading at the horizon step is already fused
            for m in range(kh + 1, j + 1):
                xr = Phi @ xr + B * a_d[m]
                Pr = Phi @ Pr @ Phi.T + Q  # c (unused before it is known) just gains variance
            kh = j
            zb = -baro[j] if kind == 0 else None  # home alt 0: z = -pressure_alt
            if kind == 0 and not c_known:
                xr[3] = zb - xr[0]
                Pr[3, :3] = Pr[:3, 3] = -Pr[0, :3]
                Pr[3, 3] = Pr[0, 0] + Rb
                c_known = True
            elif kind == 0:
                xr, Pr = update(xr, Pr, Hb, np.array([[Rb]]), np.array([zb]))
            else:
                xr, Pr = update(xr, Pr, Hg, Rg, np.array([z[0][2], z[1][2]]))
        x, P = xr.copy(), Pr.copy()
        for m in range(kv + 1, k + 1):
            x = Phi @ x + B * a_d[m]
            P = Phi @ P @ Phi.T + Q
        est = (nav.position_ned_m[2], nav.velocity_ned_m_s[2], nav.accel_bias_ned_m_s2[2])
        np.testing.assert_allclose(est, x[:3], rtol=0, atol=1e-9)
        if c_known:
            assert abs(nav.baro_offset_m - x[3]) < 1e-9
        Pn = np.array(nav.covariance_now()[2])[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
        np.testing.assert_allclose(Pn, P[:3, :3], rtol=1e-7, atol=1e-14)
        checked += 1
    s = nav.stats
    assert checked >= 28 and s.baro_fused > 100 and s.baro_rejected == 0 and s.baro_stale == 0


# -- noise ----------------------------------------------------------------------------------------
def test_noisy_gps_is_averaged_below_white_sigma():
    rng = np.random.default_rng(7)
    cfg = NavConfig()
    nav = NavFilter(cfg)
    acc = lambda t: (0.5 * math.sin(0.5 * t), 0.4 * math.cos(0.3 * t), 0.2 * math.sin(0.7 * t))  # noqa: E731
    t, p, v, ep, ev, _ = _fly(
        nav,
        60.0,
        acc,
        rng=rng,
        pos_sigma=(0.2, 0.2, 0.4),
        vel_sigma=0.05,
        imu_sigma=0.02 / math.sqrt(DT_S),
    )
    i0 = np.searchsorted(t, 10.0)
    err_p = ep[i0:] - p[i0:]
    err_v = ev[i0:] - v[i0:]
    std_p = err_p.std(axis=0)
    assert std_p[0] < 0.5 * 0.2 and std_p[1] < 0.5 * 0.2 and std_p[2] < 0.5 * 0.4, std_p
    assert np.all(np.abs(err_p.mean(axis=0)) < 0.05)
    assert np.all(np.sqrt((err_v**2).mean(axis=0)) < 0.04), err_v.std(axis=0)
    # the filter's own covariance is consistent with the error (no wander in this run)
    c = nav.covariance_now()
    sig = np.sqrt([c[ax][0] for ax in range(3)])
    assert np.all(std_p < 2.0 * sig) and np.all(std_p > 0.5 * sig), (std_p, sig)
    assert nav.stats.rejected == 0


# -- latency ------------------------------------------------------------------------------------
def test_latency_compensation_unbiased_where_uncompensated_lags():
    acc = _const_accel((1.0, 0.0, 0.0))
    res = {}
    for comp in (True, False):
        rng = np.random.default_rng(3)
        nav = NavFilter(NavConfig(latency_compensation=comp, gate_sigma=1e3))
        t, p, v, ep, ev, _ = _fly(
            nav, 12.0, acc, rng=rng, pos_sigma=(0.2, 0.2, 0.4), vel_sigma=0.05
        )
        w = (t > 6.0) & (t < 12.0)  # v from 6 to 12 m/s
        res[comp] = ((ep[w, 0] - p[w, 0]).mean(), (ev[w, 0] - v[w, 0]).mean())
    (pc, vc), (pu, vu) = res[True], res[False]
    assert abs(pc) < 0.03 and abs(vc) < 0.01, res
    # uncompensated: the delayed fixes pull the estimate back towards where the vehicle was
    assert pu < -0.3 and vu < -0.05, res


# -- bias ---------------------------------------------------------------------------------------
def test_constant_accel_bias_is_estimated():
    rng = np.random.default_rng(11)
    bias = (0.15, -0.1, 0.3)  # body FRD, level vehicle: equal to the NED bias
    nav = NavFilter()
    t, p, v, ep, ev, eb = _fly(nav, 30.0, _const_accel((0.0, 0.0, 0.0)), rng=rng,
                               pos_sigma=(0.2, 0.2, 0.4), vel_sigma=0.05,
                               imu_sigma=0.02 / math.sqrt(DT_S), bias_frd=bias)  # fmt: skip
    late = eb[t > 20.0].mean(axis=0)
    np.testing.assert_allclose(late, bias, atol=0.03)
    assert np.all(np.abs(ev[t > 20.0] - v[t > 20.0]).mean(axis=0) < 0.03)


def test_vertical_bias_estimated_while_spinning_with_body_frame_bias():
    """200 deg/s yaw spin, slight tilt: the body x/y bias rotates in NED (averages out), the
    body z bias stays vertical and is estimated; position stays within a few cm."""
    rng = np.random.default_rng(5)
    bias = (0.2, -0.2, 0.25)
    att = lambda t: (0.05, -0.03, math.radians(200.0) * t)  # noqa: E731
    nav = NavFilter()
    t, p, v, ep, ev, eb = _fly(
        nav,
        30.0,
        _const_accel((0.0, 0.0, 0.0)),
        rng=rng,
        pos_sigma=(0.2, 0.2, 0.4),
        vel_sigma=0.05,
        imu_sigma=0.02 / math.sqrt(DT_S),
        bias_frd=bias,
        att_fn=att,
    )
    w = t > 15.0
    assert abs(eb[w, 2].mean() - bias[2]) < 0.03
    err = ep[w] - p[w]
    assert np.all(np.sqrt((err**2).mean(axis=0)) < 0.15), np.sqrt((err**2).mean(axis=0))


# -- gating -------------------------------------------------------------------------------------
def test_single_50m_gps_jump_is_rejected():
    rng = np.random.default_rng(2)
    jump = lambda tv: (50.0, 0.0, 0.0) if abs(tv - 10.0) < 0.05 else (0.0, 0.0, 0.0)  # noqa: E731
    nav = NavFilter()
    t, p, v, ep, ev, _ = _fly(nav, 14.0, _const_accel((0.0, 0.0, 0.0)), rng=rng,
                              pos_sigma=(0.2, 0.2, 0.4), vel_sigma=0.05,
                              gps_offset_fn=jump)  # fmt: skip
    assert nav.stats.rejected == 1 and nav.stats.reinitialised == 0
    assert np.max(np.abs(ep[t > 5.0] - p[t > 5.0])) < 0.3


def test_persistent_jump_reinitialises_after_consecutive_rejections():
    rng = np.random.default_rng(4)
    jump = lambda tv: (50.0, 0.0, 0.0) if tv >= 10.0 else (0.0, 0.0, 0.0)  # noqa: E731
    # the count rule alone (reinit_after_s = 0); the default time rule is tested below
    nav = NavFilter(NavConfig(max_consecutive_rejections=5, reinit_after_s=0.0))
    t, p, v, ep, ev, _ = _fly(nav, 14.0, _const_accel((0.0, 0.0, 0.0)), rng=rng,
                              pos_sigma=(0.2, 0.2, 0.4), vel_sigma=0.05,
                              gps_offset_fn=jump)  # fmt: skip
    s = nav.stats
    assert s.rejected == 5 and s.reinitialised == 1 and s.consecutive_rejected == 0
    # before the reset (arrival of 5th fix at 10.5 s) the estimate ignored the jump ...
    i = np.searchsorted(t, 10.45)
    assert abs(ep[i, 0] - p[i, 0]) < 0.3
    # ... afterwards it follows the new GPS solution
    assert abs(ep[-1, 0] - p[-1, 0] - 50.0) < 0.5


# -- bad input ----------------------------------------------------------------------------------
def test_nan_input_raises_and_state_stays_finite():
    nav = NavFilter()
    R = quat_to_rot((1.0, 0.0, 0.0, 0.0))
    f = (0.0, 0.0, -G_M_S2)
    for _ in range(50):
        nav.predict(f, R, DT_S)
    nav.update_gps_ned((1.0, 2.0, -3.0), (0.0, 0.0, 0.0), 0, 50 * DT_US)
    before = nav.position_ned_m + nav.velocity_ned_m_s + nav.accel_bias_ned_m_s2
    with pytest.raises(ValueError, match="accel_frd_m_s2"):
        nav.predict((math.nan, 0.0, -9.8), R, DT_S)
    with pytest.raises(ValueError, match="R_IB"):
        nav.predict(f, (math.inf,) + R[1:], DT_S)
    with pytest.raises(ValueError, match="dt_s"):
        nav.predict(f, R, math.nan)
    with pytest.raises(ValueError, match="dt_s"):
        nav.predict(f, R, -0.003)
    with pytest.raises(ValueError, match="pos_ned_m"):
        nav.update_gps_ned((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 50 * DT_US)
    with pytest.raises(ValueError, match="vel_ned_m_s"):
        nav.update_gps_ned((0.0, 0.0, 0.0), (0.0, math.inf, 0.0), 0, 50 * DT_US)
    with pytest.raises(ValueError, match="validity_us"):
        nav.update_gps_ned((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 60 * DT_US, 50 * DT_US)
    after = nav.position_ned_m + nav.velocity_ned_m_s + nav.accel_bias_ned_m_s2
    assert after == before and all(math.isfinite(x) for x in after)


def test_config_overrides_and_validation():
    cfg = NavConfig.from_overrides({"gps_vel_sigma_h_m_s": 0.1, "gate_sigma": 4.0})
    assert cfg.gps_vel_sigma_h_m_s == 0.1
    # gate: chi-square 2 DOF survival exp(-x/2) equals the two-sided Gaussian 4-sigma tail
    assert math.isclose(math.exp(-cfg.gate_nis / 2), math.erfc(4.0 / math.sqrt(2)), rel_tol=1e-9)
    with pytest.raises(NavConfigError, match="gps_vel_sigma"):
        NavConfig.from_overrides({"gps_vel_sigma": 0.1})
    with pytest.raises(NavConfigError, match="gps_pos_white_sigma_h_m"):
        NavConfig(gps_pos_white_sigma_h_m=-1.0)
    with pytest.raises(NavConfigError, match="accel_noise_density"):
        NavConfig(accel_noise_density_m_s2_rtHz=math.nan)


def test_stale_and_out_of_order_fixes_are_skipped():
    nav = NavFilter(NavConfig(buffer_s=0.3))
    R = quat_to_rot((1.0, 0.0, 0.0, 0.0))
    for _ in range(200):
        nav.predict((0.0, 0.0, -G_M_S2), R, DT_S)
    now = 200 * DT_US
    assert nav.update_gps_ned((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), now - 100_000, now)
    assert not nav.update_gps_ned((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), now - 150_000, now)  # order
    assert nav.stats.stale == 1
    for _ in range(200):
        nav.predict((0.0, 0.0, -G_M_S2), R, DT_S)
    now = 400 * DT_US
    assert not nav.update_gps_ned((9.0, 0.0, 0.0), (0.0, 0.0, 0.0), now - 350_000, now)  # old
    assert nav.stats.stale == 2 and nav.stats.fused == 0 and nav.position_ned_m[0] == 0.0


def test_update_gps_wgs84_wrapper_uses_local_frame():
    geodesy = pytest.importorskip("hexftc.model.geodesy")
    home = (47.397742, 8.545594, 488.0)
    frame = geodesy.LocalFrame(*home)
    nav = NavFilter(home_lla=home)
    R = quat_to_rot((1.0, 0.0, 0.0, 0.0))
    for _ in range(40):
        nav.predict((0.0, 0.0, -G_M_S2), R, DT_S)
    lat, lon, alt = frame.to_lla(12.0, -7.0, -3.0)
    assert nav.update_gps(GpsSample(20 * DT_US, lat, lon, alt, (0.0, 0.0, 0.0)), 40 * DT_US)
    np.testing.assert_allclose(nav.position_ned_m, (12.0, -7.0, -3.0), atol=1e-6)
    with pytest.raises(ValueError, match="lat_deg"):
        nav.update_gps(GpsSample(30 * DT_US, math.nan, lon, alt, (0.0, 0.0, 0.0)), 40 * DT_US)
