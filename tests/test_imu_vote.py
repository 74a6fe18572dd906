"""The IMU vote (`hexftc.control.imu_vote`) on synthetic samples, no plant: a vehicle on a
known trajectory (attitude, body rates from the ZYX kinematics, velocity, specific force from
its derivative) seen by two IMUs with datasheet noise, an AHRS and a delayed GPS; faults put on
one IMU or both. Closed-loop flights: tests/test_imu_vote_flight.py; the pair:
tests/test_imu_vote_mavlink.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hexftc.control.config import ImuVoteConfig
from hexftc.control.imu_vote import ImuVote
from hexftc.model import jit
from hexftc.model.rotation import euler_to_rot
from hexftc.model.sensing import AttitudeSample, ImuSample
from hexftc.model.vehicle import G_M_S2

DT_US = 3000
DT = DT_US * 1e-6
CFG = ImuVoteConfig()
GYRO_SIGMA = 9.0e-4  # rad/s per sample (ICM-20602 at 166.7 Hz), as sitl.sensors
ACCEL_SIGMA = 0.0127  # m/s^2
GPS_LATENCY_US = 99_000  # a multiple of the period, as the plant's fixes


def truth(t: float, spin: float = 0.0):
    """(roll, pitch, yaw), body rate, NED velocity, NED acceleration at t; `spin` (rad/s) a
    yaw rate added from t = 20 s on (the paper's spin after a total rotor failure)."""
    r = 0.08 * math.sin(0.7 * t)
    p = 0.06 * math.sin(0.5 * t + 1.0)
    y = 0.3 * math.sin(0.2 * t) + (spin * (t - 20.0) if t > 20.0 else 0.0)
    rd = 0.056 * math.cos(0.7 * t)
    pd = 0.03 * math.cos(0.5 * t + 1.0)
    yd = 0.06 * math.cos(0.2 * t) + (spin if t > 20.0 else 0.0)
    w = (rd - math.sin(p) * yd,  # ZYX kinematics
         math.cos(r) * pd + math.sin(r) * math.cos(p) * yd,
         -math.sin(r) * pd + math.cos(r) * math.cos(p) * yd)  # fmt: skip
    v = (0.5 * math.sin(0.3 * t), 0.3 * math.cos(0.2 * t), 0.1 * math.sin(0.5 * t))
    a = (0.15 * math.cos(0.3 * t), -0.06 * math.sin(0.2 * t), 0.05 * math.cos(0.5 * t))
    return (r, p, y), w, v, a


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Flight:
    """Samples of the trajectory: (imu0, imu1, R_IB, att, gps or None) per period. `fault(i, t)`
    returns the (accel offset, gyro offset, noise factor, frozen) of IMU i at time t."""

    def __init__(self, seed=0, spin=0.0, fault=None, gps=True, ahrs_noise=True):
        self.rng = np.random.default_rng(seed)
        self.spin, self.fault, self.gps = spin, fault, gps
        self.ahrs_noise = ahrs_noise
        self.bias = [tuple(self.rng.normal(0, 0.0017, 3)) + tuple(self.rng.normal(0, 0.03, 3))
                     for _ in range(2)]  # fmt: skip
        self.last = [None, None]
        self.fixes = []  # (deliver_us, validity_us, vel)

    def sample(self, k: int):
        t_us = k * DT_US
        t = t_us * 1e-6
        e, w, v, a = truth(t, self.spin)
        R = euler_to_rot(*e)
        # specific force f = R^T (a - g e_D)
        an = (a[0], a[1], a[2] - G_M_S2)
        f = tuple(R[i] * an[0] + R[3 + i] * an[1] + R[6 + i] * an[2] for i in range(3))
        imus = []
        for i in (0, 1):
            acc_off, gyr_off, k_noise, frozen = (
                self.fault(i, t) if self.fault else ((0, 0, 0), (0, 0, 0), 1.0, False)
            )
            if frozen and self.last[i] is not None:
                imus.append(ImuSample(t_us, *self.last[i]))
                continue
            n = self.rng.normal(0.0, 1.0, 6) * k_noise
            b = self.bias[i]
            acc = tuple(f[j] + b[3 + j] + ACCEL_SIGMA * n[j] + acc_off[j] for j in range(3))
            gyr = tuple(w[j] + b[j] + GYRO_SIGMA * n[3 + j] + gyr_off[j] for j in range(3))
            self.last[i] = (acc, gyr)
            imus.append(ImuSample(t_us, acc, gyr))
        na = self.rng.normal(0.0, 1.0, 3) if self.ahrs_noise else np.zeros(3)
        att = AttitudeSample(t_us, _wrap(e[0] + 0.0035 * na[0]), e[1] + 0.0035 * na[1],
                             _wrap(e[2] + 0.0087 * na[2]))  # fmt: skip
        R_ahrs = euler_to_rot(att.roll_rad, att.pitch_rad, att.yaw_rad)
        gps = None
        if self.gps:
            if k % 33 == 0:  # a fix taken now, delivered 99 ms later
                vel = tuple(v[j] + self.rng.normal(0.0, 0.05 if j < 2 else 0.1) for j in range(3))
                self.fixes.append((t_us + GPS_LATENCY_US, t_us, vel))
            if self.fixes and self.fixes[0][0] <= t_us:
                _, tv, vel = self.fixes.pop(0)
                gps = (tv, vel)
        return imus[0], imus[1], R_ahrs, att, gps


def fly(flight, seconds, vote=None, drop1=None, samples=None):
    """Run `vote` (a new ImuVote) over `seconds` of `flight`; returns (vote, flown) with flown
    the (accel, gyro) returned per period (the IMU samples appended to `samples` if given).
    `drop1(t)`: IMU 1's sample does not come."""
    vote = vote or ImuVote(CFG)
    flown = []
    for k in range(int(round(seconds / DT))):
        imu0, imu1, R, att, gps = flight.sample(k)
        if samples is not None:
            samples.append((imu0, imu1))
        if drop1 is not None and drop1(k * DT):
            imu1 = None
        flown.append(vote.update(imu0, imu1, R, att, DT))
        if gps is not None:
            vote.gps_fix(*gps)
    return vote, flown


def _first(vote, kind):
    return next((e for e in vote.events if e["kind"] == kind), None)


# -- healthy ------------------------------------------------------------------------------------
@pytest.mark.parametrize("spin", [0.0, 3.5], ids=["manoeuvre", "yaw_spin_200deg_s"])
def test_a_healthy_pair_flies_imu_0_as_it_is_and_never_alarms(spin):
    f = Flight(seed=1, spin=spin)
    vote = ImuVote(CFG)
    for k in range(int(40.0 / DT)):
        imu0, imu1, R, att, gps = f.sample(k)
        a, g = vote.update(imu0, imu1, R, att, DT)
        assert a is imu0.accel_frd_m_s2 and g is imu0.gyro_frd_rad_s  # the very tuples
        if gps is not None:
            vote.gps_fix(*gps)
    assert vote.events == [] and vote.selected == 0 and vote.failsafe is None
    acc = vote.accumulated
    assert acc["gyro_pair"] == acc["accel_pair"] == 0.0
    assert acc["gyro_ref"] == (0.0, 0.0) and acc["accel_ref"] == (0.0, 0.0)


def test_a_noise_free_pair_at_rest_is_not_stale():
    """Everything constant together (noise-free simulation on the ground): no fault; PX4
    exempts a noise-free SIH the same way."""
    vote = ImuVote(CFG)
    R = euler_to_rot(0.0, 0.0, 0.3)
    for k in range(2000):
        t = k * DT_US
        s = ImuSample(t, (0.0, 0.0, -G_M_S2), (0.0, 0.0, 0.0))
        s1 = ImuSample(t, (0.0, 0.0, -G_M_S2), (0.0, 0.0, 0.0))
        vote.update(s, s1, R, AttitudeSample(t, 0.0, 0.0, 0.3), DT)
    assert vote.events == [] and vote.selected == 0


# -- one IMU faulty ----------------------------------------------------------------------------
@pytest.mark.parametrize("n", [0, 1])
def test_a_frozen_imu_is_stale_after_stale_samples_and_the_other_is_flown(n):
    t0 = 5.0
    f = Flight(fault=lambda i, t: ((0, 0, 0), (0, 0, 0), 1.0, i == n and t >= t0))
    seen = []
    vote, flown = fly(f, 8.0, samples=seen)
    (e,) = [e for e in vote.events if e["kind"] == "imu_failed"]
    assert e["imu"] == n and e["reason"] == "stale"
    # the first frozen sample (the first at or after t0) repeats the one before it
    first = math.ceil(t0 / DT - 1e-9) * DT
    assert e["t_s"] == pytest.approx(first + (CFG.stale_samples - 1) * DT, abs=1e-9)
    assert e["detail"] == f"IMU {n} stale: flying IMU {1 - n}"
    assert e["severity"] == ("critical" if n == 0 else "warning")
    assert vote.selected == 1 - n and vote.failsafe is None
    k_fail = round(e["t_s"] / DT)
    for k in range(len(flown)):  # IMU 0 up to the failure, then IMU 1 (n = 0); else IMU 0
        use = 1 - n if (k >= k_fail and n == 0) else 0
        assert flown[k][1] is seen[k][use].gyro_frd_rad_s, k


@pytest.mark.parametrize("n", [0, 1])
@pytest.mark.parametrize(
    "offset", [(0.5, 0.0, 0.5), (0.0, 0.0, 0.2), (-0.3, 0.0, 0.0)], ids=["xz0.5", "z0.2", "x-0.3"]
)
def test_a_gyro_bias_step_is_put_on_the_right_imu(n, offset):
    t0 = 5.0
    f = Flight(seed=2, fault=lambda i, t: ((0, 0, 0), offset if i == n and t >= t0 else
                                           (0, 0, 0), 1.0, False))  # fmt: skip
    vote, _ = fly(f, 7.0)
    e = _first(vote, "imu_failed")
    assert e is not None and e["imu"] == n and e["reason"] == "gyro vote", vote.events
    d = e["t_s"] - t0
    mag = math.hypot(*offset)
    assert d < (0.15 if mag > 0.5 else 0.6), d  # measured 0.10 s (0.71 rad/s), 0.28 s (0.2)
    assert vote.selected == 1 - n and vote.failsafe is None
    assert len([e for e in vote.events if e["kind"] == "imu_failed"]) == 1


@pytest.mark.parametrize("n", [0, 1])
def test_an_accelerometer_offset_is_put_on_the_right_imu_by_gps_velocity(n):
    t0 = 5.0
    off = (0.0, 2.0, 0.0)
    f = Flight(seed=3, fault=lambda i, t: (off if i == n and t >= t0 else (0, 0, 0),
                                           (0, 0, 0), 1.0, False))  # fmt: skip
    vote, _ = fly(f, 8.0)
    e = _first(vote, "imu_failed")
    assert e is not None and e["imu"] == n and e["reason"] == "accel vote", vote.events
    assert e["t_s"] - t0 < 0.8  # measured 0.5 s: the GPS velocity arrives 0.1 s late
    assert vote.nav_reset == (n == 0)  # the estimate integrated a bad accelerometer


def test_white_noise_is_put_on_the_rougher_imu():
    t0 = 5.0
    f = Flight(seed=4, fault=lambda i, t: ((0, 0, 0), (0, 0, 0), 200.0 if i == 0 and t >= t0
                                           else 1.0, False))  # fmt: skip
    vote, _ = fly(f, 7.0)
    e = _first(vote, "imu_failed")
    assert e is not None and e["imu"] == 0 and e["reason"].endswith("vote"), vote.events
    assert e["t_s"] - t0 < 0.3


def test_imu_1_silent_times_out_and_imu_0_stays_flown():
    vote, _ = fly(Flight(seed=5), 6.0, drop1=lambda t: t >= 4.0)
    (e,) = vote.events
    assert (e["imu"], e["reason"], e["severity"]) == (1, "timeout", "warning")
    assert e["t_s"] == pytest.approx(4.0 + CFG.timeout_s - DT, abs=DT + 1e-9)
    assert vote.selected == 0 and vote.failsafe is None


def test_a_recovered_imu_is_a_standby_and_is_flown_again_only_when_the_other_fails():
    """PX4: a failed sensor's priority drops to the minimum; it is chosen again only if the
    one in use fails."""

    def fault(i, t):
        if i == 0 and 5.0 <= t < 7.0:
            return (0, 0, 0), (0.5, 0.0, 0.0), 1.0, False
        return (0, 0, 0), (0, 0, 0), 1.0, i == 1 and t >= 20.0

    vote, _ = fly(Flight(seed=6, fault=fault), 21.0)
    kinds = [(e["kind"], e.get("imu")) for e in vote.events]
    assert kinds == [("imu_failed", 0), ("imu_recovered", 0), ("imu_failed", 1)], vote.events
    back = vote.events[1]["t_s"]
    assert 7.0 + CFG.recover_s <= back < 7.0 + CFG.recover_s + 4.0  # measured 13.9 s
    assert vote.events[2]["detail"] == "IMU 1 stale: flying IMU 0" and vote.selected == 0


# -- both faulty ---------------------------------------------------------------------------------
def test_both_failed_lands_on_the_live_one_with_its_gyro_corrected_by_the_ahrs():
    b1 = (0.5, 0.0, 0.5)

    def fault(i, t):
        if i == 0:
            return (0, 0, 0), (0, 0, 0), 1.0, t >= 5.0
        return (0, 0, 0), b1 if t >= 8.0 else (0, 0, 0), 1.0, False

    f = Flight(seed=7, fault=fault)
    seen = []
    vote, flown = fly(f, 14.0, samples=seen)
    kinds = [(e["kind"], e.get("imu"), e.get("reason")) for e in vote.events]
    assert kinds[:3] == [("imu_failed", 0, "stale"), ("imu_failed", 1, "gyro vs AHRS"),
                         ("imu_land", None, None)], vote.events  # fmt: skip
    land = vote.events[2]
    assert land["detail"] == "both IMUs failed: landing on IMU 1" and land["severity"] == "critical"
    assert vote.failsafe == "both_failed" and vote.selected == 1
    assert land["t_s"] - 8.0 < 1.0  # measured 0.55 s: the residual against the AHRS
    # the gyro flown: IMU 1's less its residual, within 0.05 rad/s of the truth 4 s later
    errs = []
    for k in range(int(12.0 / DT), int(14.0 / DT)):
        w = truth(k * DT)[1]
        errs.append(max(abs(flown[k][1][j] - w[j]) for j in range(3)))
    assert max(errs) < 0.05, max(errs)
    raw = seen[int(13.0 / DT)][1].gyro_frd_rad_s
    assert abs(raw[0] - truth(13.0)[1][0]) > 0.4  # what IMU 1 itself says


def test_both_frozen_lands_on_the_ahrs_rate():
    f = Flight(seed=8, fault=lambda i, t: ((0, 0, 0), (0, 0, 0), 1.0, t >= 5.0))
    vote, flown = fly(f, 6.0)
    land = _first(vote, "imu_land")
    assert land is not None and land["detail"] == "no live IMU: landing on AHRS rates"
    assert vote.selected == -1 and vote.failsafe == "both_failed"
    first = math.ceil(5.0 / DT - 1e-9) * DT
    assert land["t_s"] == pytest.approx(first + (CFG.stale_samples - 1) * DT, abs=1e-9)
    ks = range(int(5.2 / DT), int(6.0 / DT))
    err = np.array([np.subtract(flown[k][1], truth(k * DT)[1]) for k in ks])
    assert np.all(np.abs(err.mean(axis=0)) < 0.1)  # unbiased, and noisy (a derivative):
    assert np.all(np.sqrt((err**2).mean(axis=0)) < 1.0)  # RMS 0.3 roll / pitch, 0.7 yaw


def test_a_disagreement_no_reference_can_attribute_lands_on_the_imu_flown():
    """An accelerometer offset without GPS: no reference for it; after isolate_timeout_s the
    vote says so and lands on IMU 0 (PX4 with two IMUs: "a fault is present, but the faulty
    sensor cannot be determined"; ArduPilot's EKF failsafe lands)."""

    def fault(i, t):
        return (0.0, 0.0, 1.5) if i == 1 and t >= 5.0 else (0, 0, 0), (0, 0, 0), 1.0, False

    vote, _ = fly(Flight(seed=9, gps=False, fault=fault), 8.0)
    (land,) = vote.events
    assert land["kind"] == "imu_land" and land["detail"] == "IMU 0/1 disagree: landing on IMU 0"
    assert vote.failsafe == "disagree" and vote.selected == 0
    trip = land["t_s"] - 5.0 - CFG.isolate_timeout_s
    assert 0.0 < trip < 1.0  # the accumulated inconsistency (0.6 s) first, then the timeout


def test_one_imu_only_checks_it_against_the_references():
    """imu_count = 1: no pair, the AHRS is the stale witness and the gyro's reference; a
    fault lands (no backup)."""
    f = Flight(seed=10, fault=lambda i, t: ((0, 0, 0), (0.5, 0, 0) if t >= 5.0 else (0, 0, 0),
                                            1.0, False))  # fmt: skip
    vote, _ = fly(f, 7.0, drop1=lambda t: True)
    kinds = [e["kind"] for e in vote.events]
    assert kinds == ["imu_failed", "imu_land"], vote.events
    assert vote.events[1]["detail"] == "IMU 0 failed, no backup: landing"
    vote, _ = fly(Flight(seed=10), 20.0, drop1=lambda t: True)
    assert vote.events == []


def test_compiled_and_pure_votes_decide_the_same_bit_for_bit(monkeypatch):
    if not jit.AVAILABLE:
        pytest.skip("numba not installed")

    def fault(i, t):
        return (0.0, 1.5, 0.0) if i == 1 and t >= 3 else (0, 0, 0), (0, 0, 0.3) if i == 0 and \
            t >= 6 else (0, 0, 0), 1.0, False  # fmt: skip

    runs = []
    for on in (True, False):
        monkeypatch.setattr(jit, "ENABLED", on)
        vote, flown = fly(Flight(seed=11, fault=fault), 9.0)
        runs.append((vote.events, flown, vote.accumulated, vote.e_gyro))
    assert runs[0] == runs[1]
    assert [e["imu"] for e in runs[0][0] if e["kind"] == "imu_failed"] == [1, 0]
