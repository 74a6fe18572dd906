"""Two IMUs and a vote: which IMU the controller flies (docs/failsafes.md, "IMU voting").

PX4's scheme, for two IMUs, plus references to tell them apart:

- Per IMU (PX4 `DataValidator`): *stale* when its six values repeat bit for bit
  `stale_samples` times in a row while the other IMU's change (PX4 flags a stale sensor unless
  the simulation is noise-free; here the other IMU is the witness: two IMUs that stay constant
  together are a noise-free simulation, not two faults); *timed out* when IMU 1, once heard,
  is silent for `timeout_s`.
- The pair (PX4 `EKF2Selector`: accumulated inconsistency): m = sqrt(LP(|x0 - x1|^2)) (first
  order, `inconsistency_tau_s`), A += (m - rate threshold) dt, clipped to [0, 2 threshold];
  A beyond the angle (gyro) / velocity (accelerometer) threshold: a fault is present. With two
  IMUs PX4 cannot say which one; here each IMU's residual against a reference decides:
- References: gyro i against the body rate of the AHRS attitude (ATTITUDE: independent of the
  IMU faults in this SITL), e_gi = LP(g_i) - LP(omega_AHRS); accelerometer i against GPS
  velocity, e_ai = LP over fused fixes of (integral of R_IB a_i + g e_D between two fixes'
  validity times - their velocity change) / time. The disagreement D = e_0 - e_1 is put on IMU
  0 when s = (e_0 + e_1).D / |D|^2 > isolate_ratio, on IMU 1 when s < -isolate_ratio (s = +-1:
  one IMU carries all of D); noise (no bias) by the gyros' roughness (mean square first
  difference), four times the other's. A residual that accumulates past its threshold alone
  fails that IMU too (the last healthy one, or both at once).
- Selection (PX4's primary selection, not an average): IMU 0 while healthy; a failed IMU hands
  over to the other at once; a failed IMU that passes every check for `recover_s` is a healthy
  standby again but is flown again only if the one in use fails (PX4 lowers a failed sensor's
  priority to the minimum).
- Both failed: land (ArduPilot's EKF failsafe action, PX4's "land immediately") on the best
  guess: the live IMU with the smaller gyro residual, its gyro corrected by that residual (the
  AHRS rate below 1 / (2 pi gyro_reference_tau_s), the gyro above); no live IMU: the AHRS rate
  (low-passed, `AHRS_RATE_TAU_S`; the controller replaces the specific force by its thrust
  model). A disagreement not attributed within `isolate_timeout_s`: land on the IMU flown. The
  landing is latched.

`ImuVote.update` once per sample; `gps_fix` after a fix the navigation filter fused. A plain
deterministic object: the same samples give the same decisions in `hexftc sim` and the pair.
The per-sample arithmetic is one kernel (`_step`, compiled by numba like the loops).
"""

from __future__ import annotations

import math

from hexftc.control.config import ImuVoteConfig
from hexftc.model import jit
from hexftc.model.vehicle import G_M_S2

RING = 128  # samples of the accelerometer integrals kept for the GPS latency (0.38 s)
AHRS_RATE_TAU_S = 0.01  # no live IMU: the AHRS rate flown, low-passed (measured: 0.05 s flips)
_L = jit.layout(
    "ImuVoteBuffer",
    n_stale=1, tau_inc=1, tau_ref=1, g_rate=1, g_angle=1, a_rate=1, a_vel=1,  # settings
    started=1, prev=12, eq=3, att_p=3,  # last values, repeat counts (IMU 0, 1, AHRS), attitude
    q_g=1, q_a=1, A_g=1, A_a=1,  # pair: low-passed squared differences, accumulators
    lw=3, lg=6, A_r=2, rough=2, lgp=6, lwf=3,  # gyro references (AHRS rate), roughness
    S=6, k=1, ring=RING * 7,  # accelerometer integrals (NED) and their ring (t_us, S)
)  # fmt: skip
# flags of `_step`: IMU i (the AHRS attitude) repeated `stale_samples` times, the pair's and the
# references' accumulators past their thresholds
REP0, REP1, GYRO_PAIR, ACCEL_PAIR, GYRO_REF0, GYRO_REF1, REP_AHRS = 1, 2, 4, 8, 16, 32, 64


@jit.core
def _wrap(a):
    """a wrapped to (-pi, pi]."""
    if a > math.pi:
        return a - 2.0 * math.pi
    if a <= -math.pi:
        return a + 2.0 * math.pi
    return a


@jit.core
def _accumulate(A, excess_dt, limit):
    """PX4's accumulated error: A + excess * dt, clipped to [0, 2 limit]."""
    A += excess_dt
    if A < 0.0:
        return 0.0
    if A > 2.0 * limit:
        return 2.0 * limit
    return A


def _step(b, have1, t_us, dt, x, roll, pitch, yaw):
    """One sample on buffer b (layout _L): staleness, pair inconsistency, gyro references,
    accelerometer integrals. x = (a0, g0, a1, g1): the IMUs' specific forces and rates; have1:
    1.0 if IMU 1's sample (a1, g1) is new, else 0.0 (a1, g1 ignored). roll, pitch, yaw: the
    AHRS attitude (ZYX). Returns flags. (One nested tuple and no R_IB argument: numba's
    argument unboxing is most of the call.)"""
    L = _L
    a0, g0, a1, g1 = x[0], x[1], x[2], x[3]
    p = L.prev
    same0 = (
        a0[0] == b[p] and a0[1] == b[p + 1] and a0[2] == b[p + 2]
        and g0[0] == b[p + 3] and g0[1] == b[p + 4] and g0[2] == b[p + 5]
    )  # fmt: skip
    eq0 = b[L.eq] + 1.0 if same0 else 0.0
    eq1 = b[L.eq + 1]
    if have1 != 0.0:
        same1 = (
            a1[0] == b[p + 6] and a1[1] == b[p + 7] and a1[2] == b[p + 8]
            and g1[0] == b[p + 9] and g1[1] == b[p + 10] and g1[2] == b[p + 11]
        )  # fmt: skip
        eq1 = eq1 + 1.0 if same1 else 0.0
        b[p + 6], b[p + 7], b[p + 8] = a1[0], a1[1], a1[2]
        b[p + 9], b[p + 10], b[p + 11] = g1[0], g1[1], g1[2]
    b[p], b[p + 1], b[p + 2] = a0[0], a0[1], a0[2]
    b[p + 3], b[p + 4], b[p + 5] = g0[0], g0[1], g0[2]
    b[L.eq], b[L.eq + 1] = eq0, eq1
    q = L.att_p
    same = roll == b[q] and pitch == b[q + 1] and yaw == b[q + 2]
    eqa = b[L.eq + 2] + 1.0 if same else 0.0
    b[L.eq + 2] = eqa
    if b[L.started] == 0.0:  # first sample: the filters start at it
        b[L.started] = 1.0
        eqa = b[L.eq + 2] = 0.0
        for i in range(3):
            b[L.lw + i] = g0[i]
            b[L.lwf + i] = g0[i]
            b[L.lg + i] = g0[i]
            b[L.lg + 3 + i] = g1[i] if have1 != 0.0 else g0[i]
            b[L.lgp + i] = g0[i]
            b[L.lgp + 3 + i] = g1[i] if have1 != 0.0 else g0[i]
        b[L.att_p], b[L.att_p + 1], b[L.att_p + 2] = roll, pitch, yaw
    flags = 0
    n = b[L.n_stale]
    if eq0 >= n:
        flags |= REP0
    if have1 != 0.0 and eq1 >= n:
        flags |= REP1
    if eqa >= n:
        flags |= REP_AHRS

    # The pair: accumulated RMS inconsistency (PX4 EKF2Selector).
    if have1 != 0.0:
        a = dt / (b[L.tau_inc] + dt)
        dx, dy, dz = g0[0] - g1[0], g0[1] - g1[1], g0[2] - g1[2]
        b[L.q_g] += a * (dx * dx + dy * dy + dz * dz - b[L.q_g])
        m = math.sqrt(b[L.q_g])
        b[L.A_g] = _accumulate(b[L.A_g], (m - b[L.g_rate]) * dt, b[L.g_angle])
        dx, dy, dz = a0[0] - a1[0], a0[1] - a1[1], a0[2] - a1[2]
        b[L.q_a] += a * (dx * dx + dy * dy + dz * dz - b[L.q_a])
        m = math.sqrt(b[L.q_a])
        b[L.A_a] = _accumulate(b[L.A_a], (m - b[L.a_rate]) * dt, b[L.a_vel])
        if b[L.A_g] > b[L.g_angle]:
            flags |= GYRO_PAIR
        if b[L.A_a] > b[L.a_vel]:
            flags |= ACCEL_PAIR

    # Gyro references: the body rate of the AHRS attitude (ZYX kinematics, R row 3 =
    # (-sin pitch, cos pitch sin roll, cos pitch cos roll)), low-passed with each gyro.
    dr = _wrap(roll - b[L.att_p])
    dp = pitch - b[L.att_p + 1]
    dyaw = _wrap(yaw - b[L.att_p + 2])
    b[L.att_p], b[L.att_p + 1], b[L.att_p + 2] = roll, pitch, yaw
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R = (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )  # R_IB = Rz(yaw) Ry(pitch) Rx(roll), as rotation.euler_to_rot
    w0 = (dr + R[6] * dyaw) / dt
    w1 = (cr * dp + R[7] * dyaw) / dt
    w2 = (-sr * dp + R[8] * dyaw) / dt
    ar = dt / (b[L.tau_ref] + dt)
    lw = L.lw
    b[lw] += ar * (w0 - b[lw])
    b[lw + 1] += ar * (w1 - b[lw + 1])
    b[lw + 2] += ar * (w2 - b[lw + 2])
    af = dt / (AHRS_RATE_TAU_S + dt)
    b[L.lwf] += af * (w0 - b[L.lwf])
    b[L.lwf + 1] += af * (w1 - b[L.lwf + 1])
    b[L.lwf + 2] += af * (w2 - b[L.lwf + 2])
    lg = L.lg
    e = 0.0
    r = 0.0
    for i in range(3):
        b[lg + i] += ar * (g0[i] - b[lg + i])
        d = b[lg + i] - b[lw + i]
        e += d * d
        d = g0[i] - b[L.lgp + i]
        r += d * d
        b[L.lgp + i] = g0[i]
    b[L.rough] += ar * (r - b[L.rough])
    b[L.A_r] = _accumulate(b[L.A_r], (math.sqrt(e) - b[L.g_rate]) * dt, b[L.g_angle])
    if b[L.A_r] > b[L.g_angle]:
        flags |= GYRO_REF0
    if have1 != 0.0:
        e = 0.0
        r = 0.0
        for i in range(3):
            b[lg + 3 + i] += ar * (g1[i] - b[lg + 3 + i])
            d = b[lg + 3 + i] - b[lw + i]
            e += d * d
            d = g1[i] - b[L.lgp + 3 + i]
            r += d * d
            b[L.lgp + 3 + i] = g1[i]
        b[L.rough + 1] += ar * (r - b[L.rough + 1])
        b[L.A_r + 1] = _accumulate(b[L.A_r + 1], (math.sqrt(e) - b[L.g_rate]) * dt, b[L.g_angle])
        if b[L.A_r + 1] > b[L.g_angle]:
            flags |= GYRO_REF1

    # Accelerometer integrals in NED (R a + g e_D), kept per sample for the GPS latency.
    S = L.S
    for i in range(3):
        b[S + i] += (R[3 * i] * a0[0] + R[3 * i + 1] * a0[1] + R[3 * i + 2] * a0[2]) * dt
    b[S + 2] += G_M_S2 * dt
    if have1 != 0.0:
        for i in range(3):
            b[S + 3 + i] += (R[3 * i] * a1[0] + R[3 * i + 1] * a1[1] + R[3 * i + 2] * a1[2]) * dt
        b[S + 5] += G_M_S2 * dt
    k = int(b[L.k])
    o = L.ring + 7 * (k % RING)
    b[o] = float(t_us)
    for i in range(6):
        b[o + 1 + i] = b[S + i]
    b[L.k] = float(k + 1)
    return flags


_STEP_COMPILED, _STEP_PURE = jit.kernel(_step)


def _ring_slot(b, t_valid_us):
    """Offset in b of the newest ring sample at or before t_valid_us (its time, then S), or -1
    when there is none or it is 20 ms or more before t_valid_us (GPS fixes only)."""
    L = _L
    k = int(b[L.k])
    for j in range(1, min(k, RING) + 1):  # newest first: the last sample at or before it
        o = L.ring + 7 * ((k - j) % RING)
        if b[o] <= t_valid_us:
            return o if t_valid_us - b[o] < 20_000 else -1
    return -1


_SLOT_COMPILED, _SLOT_PURE = jit.kernel(_ring_slot)


class ImuVote:
    """The vote (module docstring). `update(imu0, imu1, R_IB, att, dt_s)` -> (accel, gyro) to fly;
    `events` (dicts as the controller's), `selected` (0, 1; -1: no live IMU), `failsafe` (None,
    "both_failed" or "disagree": land), `failed` (per IMU: None or the reason)."""

    def __init__(self, config: ImuVoteConfig | None = None) -> None:
        self.cfg = cfg = config or ImuVoteConfig()
        compiled = jit.use_jit()
        self._step = _STEP_COMPILED if compiled else _STEP_PURE
        self._slot = _SLOT_COMPILED if compiled else _SLOT_PURE
        self._b = b = jit.new_buffer(_L, compiled)
        jit.fill(
            b,
            _L,
            n_stale=cfg.stale_samples,
            tau_inc=cfg.inconsistency_tau_s,
            tau_ref=cfg.gyro_reference_tau_s,
            g_rate=cfg.gyro_rate_threshold_rad_s,
            g_angle=cfg.gyro_angle_threshold_rad,
            a_rate=cfg.accel_threshold_m_s2,
            a_vel=cfg.accel_velocity_threshold_m_s,
        )
        self._timeout_us = round(cfg.timeout_s * 1e6)
        self._isolate_us = round(cfg.isolate_timeout_s * 1e6)
        self._recover_us = round(cfg.recover_s * 1e6)
        self.events: list[dict] = []
        self.selected = 0
        self.failed: list[str | None] = [None, None]
        self.failsafe: str | None = None
        self.seen1 = False  # IMU 1 heard at least once: the vote has two IMUs
        self._last1_us = None
        self._flags = 0
        self._pair_since_us = None  # a pair inconsistency not yet attributed, since
        self._ok_since_us: list[int | None] = [None, None]
        self._rep = (False, False)  # repeating now (IMU 0, IMU 1)
        self._busy = False  # a failure, a recovery or a failsafe under way
        # accelerometer references (at fused GPS fixes): residual e_ai (NED), accumulators
        self._fix_prev = None  # (t_us, vel, S0, S1) of the last fix used
        self.e_accel = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        self._A_accel = [0.0, 0.0]
        self._accel_bad = [False, False]
        self.detections: list[dict] = []  # {t_s, imu, reason} of every failure (tests, docs)
        self.nav_reset = False  # the IMU flown changed after an accelerometer fault (the
        # controller re-initialises its navigation filter from the next fix and clears this)

    # -- read-outs ---------------------------------------------------------------------------
    @property
    def e_gyro(self) -> tuple[tuple, tuple]:
        """Each gyro's residual against the AHRS rate, LP(g_i) - LP(omega_AHRS), rad/s."""
        b, L = self._b, _L
        lw = jit.read(b, L.lw, 3)
        lg = jit.read(b, L.lg, 6)
        return (
            tuple(lg[i] - lw[i] for i in range(3)),
            tuple(lg[3 + i] - lw[i] for i in range(3)),
        )

    @property
    def inconsistency(self) -> tuple[float, float]:
        """RMS gyro (rad/s) and accelerometer (m/s^2) difference of the two IMUs (low-passed)."""
        b = self._b
        return math.sqrt(float(b[_L.q_g])), math.sqrt(float(b[_L.q_a]))

    @property
    def accumulated(self) -> dict:
        """The accumulators (rad, m/s): pair gyro / accel, gyro references, accel references."""
        b, L = self._b, _L
        return {
            "gyro_pair": float(b[L.A_g]),
            "accel_pair": float(b[L.A_a]),
            "gyro_ref": (float(b[L.A_r]), float(b[L.A_r + 1])),
            "accel_ref": tuple(self._A_accel),
        }

    # -- the sample --------------------------------------------------------------------------
    def update(self, imu0, imu1, R_IB, att, dt_s: float, flags: int | None = None):
        """One sample: imu0 (paces the loop), imu1 (None when none came with it), R_IB and
        `att` the AHRS attitude, dt_s the period. Returns (accel, gyro) to fly: IMU 0's or IMU
        1's own tuples, or the best guess after both failed. flags: the kernel's flags of this
        sample when it already ran on it (the controller's `fastpath`), else None."""
        now = imu0.time_us
        a0, g0 = imu0.accel_frd_m_s2, imu0.gyro_frd_rad_s
        if imu1 is not None and imu1.time_us == now:
            have1 = True
            self.seen1 = True
            self._last1_us = now
            x = (a0, g0, imu1.accel_frd_m_s2, imu1.gyro_frd_rad_s)
        else:
            have1 = False
            x = (a0, g0, a0, g0)  # IMU 1's part ignored by the kernel
        if flags is None:
            flags = self._step(self._b, 1.0 if have1 else 0.0, now, dt_s, x, att.roll_rad,
                               att.pitch_rad, att.yaw_rad)  # fmt: skip
        if (
            flags
            or self._flags
            or self._busy
            or (not have1 and self.seen1 and now - self._last1_us >= self._timeout_us)
        ):
            self._decide(flags, now, have1)
            self._busy = bool(
                self.failsafe is not None
                or self.failed[0]
                or self.failed[1]
                or self._accel_bad[0]
                or self._accel_bad[1]
            )  # a recovery under way, a failsafe: decide at every sample
        self._flags = flags
        if self.failsafe is not None:
            return self._fly_guess(imu0, imu1 if have1 else None, R_IB)
        if self.selected == 1 and have1:
            return imu1.accel_frd_m_s2, imu1.gyro_frd_rad_s
        return a0, g0

    def gps_fix(self, t_valid_us: int, vel_ned_m_s) -> None:
        """A GPS fix (validity time, NED velocity: the receiver's, whatever the navigation
        filter made of its position): updates each accelerometer's residual against the
        velocity change since the last fix used. Skipped: a fix not newer than that one, or
        with the very same velocity (a frozen receiver repeats its last fix)."""
        prev = self._fix_prev
        v = tuple(map(float, vel_ned_m_s))
        if prev is not None and (t_valid_us <= prev[0] or v == prev[1]):
            return
        b = self._b
        slot = self._slot(b, t_valid_us)
        if slot < 0:  # older than the ring (or no sample near it): start again
            self._fix_prev = None
            return
        S = jit.read(b, slot + 1, 6)
        self._fix_prev = (t_valid_us, v, S)
        if prev is None:
            return
        t0, v0, S0 = prev
        T = (t_valid_us - t0) * 1e-6
        cfg = self.cfg
        beta = T / (cfg.accel_reference_tau_s + T)
        dv = (v[0] - v0[0], v[1] - v0[1], v[2] - v0[2])
        th, lim = cfg.accel_threshold_m_s2, cfg.accel_velocity_threshold_m_s
        A, bad = self._A_accel, self._accel_bad
        for n in (0, 1) if self.seen1 else (0,):
            e, j = self.e_accel[n], 3 * n
            for i in range(3):
                r = (S[j + i] - S0[j + i] - dv[i]) / T
                e[i] += beta * (r - e[i])
            m = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            A[n] = a = _accumulate(A[n], (m - th) * T, lim)
            bad[n] = a > lim
            if a > lim:
                self._busy = True

    # -- decisions ---------------------------------------------------------------------------
    def _event(self, now: int, kind: str, detail: str, severity: str, **extra) -> None:
        self.events.append(
            {"t_s": now * 1e-6, "source": "companion", "kind": kind, "detail": detail,
             "severity": severity, **extra}
        )  # fmt: skip

    def _decide(self, flags: int, now: int, have1: bool) -> None:
        """Per-IMU failures, the pair's attribution, the selection, recoveries, the failsafe."""
        two = self.seen1
        bad: dict[int, str] = {}
        # stale: repeating while a witness changes (the other IMU, unless it has failed, or
        # the AHRS attitude): everything repeating together is a noise-free simulation at
        # rest (PX4 exempts a noise-free SIH the same way)
        rep0, rep1 = bool(flags & REP0), bool(flags & REP1) and have1
        still = bool(flags & REP_AHRS)
        self._rep = (rep0, rep1)
        if rep0 and (not still or (two and have1 and (not rep1 or self.failed[1] is not None))):
            bad[0] = "stale"
        if rep1 and (not still or not rep0 or self.failed[0] is not None):
            bad[1] = "stale"
        if two and not have1 and now - self._last1_us >= self._timeout_us:
            bad.setdefault(1, "timeout")
        if flags & GYRO_REF0:
            bad.setdefault(0, "gyro vs AHRS")
        if flags & GYRO_REF1:
            bad.setdefault(1, "gyro vs AHRS")
        for n in (0, 1):
            if self._accel_bad[n]:
                bad.setdefault(n, "accel vs GPS")
        pair = flags & (GYRO_PAIR | ACCEL_PAIR)
        if two and pair and self.failed[0] is None and self.failed[1] is None and not bad:
            n = self._attribute(flags)
            if n is not None:
                bad[n] = "gyro vote" if flags & GYRO_PAIR else "accel vote"
                self._pair_since_us = None
            elif self._pair_since_us is None:
                self._pair_since_us = now
            elif now - self._pair_since_us >= self._isolate_us and self.failsafe is None:
                self._land(now, "disagree", self.selected)
        elif not pair:
            self._pair_since_us = None
        for n, why in sorted(bad.items()):
            self._ok_since_us[n] = None
            if self.failed[n] is None:
                self._fail(n, why, now)
        # recoveries: every check passed for recover_s (the pair consistent too)
        for n in (0, 1) if two else (0,):
            if self.failed[n] is None or n in bad or self.failsafe is not None:
                continue
            if pair or (n == 1 and not have1):
                self._ok_since_us[n] = None
                continue
            if self._ok_since_us[n] is None:
                self._ok_since_us[n] = now
            elif now - self._ok_since_us[n] >= self._recover_us:
                self.failed[n] = None
                self._ok_since_us[n] = None
                self._event(now, "imu_recovered", f"IMU {n} healthy again (standby)", "notice",
                            imu=n)  # fmt: skip

    def _attribute(self, flags: int):
        """Which IMU the references put the pair's disagreement on (None: cannot tell yet)."""
        r = self.cfg.isolate_ratio
        cands = []  # a bias: (e0, e1, the |D| below which the references' noise decides)
        if flags & GYRO_PAIR:
            e0, e1 = self.e_gyro
            cands.append((e0, e1, 0.5 * self.cfg.gyro_rate_threshold_rad_s))
        if flags & ACCEL_PAIR:
            cands.append((self.e_accel[0], self.e_accel[1], 0.5 * self.cfg.accel_threshold_m_s2))
        for e0, e1, floor in cands:  # the projection of the references on D
            D = [e0[i] - e1[i] for i in range(3)]
            dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
            if dd < floor * floor:
                continue
            s = sum((e0[i] + e1[i]) * D[i] for i in range(3)) / dd
            if s > r:
                return 0
            if s < -r:
                return 1
        b = self._b  # noise: the rougher gyro
        r0, r1 = float(b[_L.rough]), float(b[_L.rough + 1])
        if r0 > 4.0 * r1:
            return 0
        if r1 > 4.0 * r0:
            return 1
        return None

    def _fail(self, n: int, why: str, now: int) -> None:
        self.failed[n] = why
        self.detections.append({"t_s": now * 1e-6, "imu": n, "reason": why})
        other = 1 - n
        live = self.seen1 and self.failed[other] is None
        if live:
            flown = self.selected == n
            if flown:
                self.selected = other
                self.nav_reset = why.startswith("accel")
            self._event(now, "imu_failed", f"IMU {n} {why}: flying IMU {other}",
                        "critical" if flown else "warning", imu=n, reason=why)  # fmt: skip
            return
        self._event(now, "imu_failed", f"IMU {n} {why}", "critical", imu=n, reason=why)
        if self.failsafe is None:
            self._land(now, "both_failed", None)

    def _land(self, now: int, why: str, flown) -> None:
        """The failsafe (latched): fly the best guess and land."""
        self.failsafe = why
        if flown is None:  # both failed: the live one with the smaller gyro residual
            live = [n for n in (0, 1) if n == 0 or self.seen1]
            live = [n for n in live if self.failed[n] not in ("stale", "timeout")]
            live = [n for n in live if not self._rep[n]]
            if live:
                e = self.e_gyro
                flown = min(live, key=lambda n: sum(x * x for x in e[n]))
            else:
                flown = -1
        if flown != self.selected and self.failed[self.selected or 0] is not None:
            self.nav_reset = self.failed[self.selected or 0].startswith("accel")
        self.selected = flown
        if why == "disagree":
            text = f"IMU 0/1 disagree: landing on IMU {flown}"
        elif not self.seen1:
            text = "IMU 0 failed, no backup: landing"
        elif flown >= 0:
            text = f"both IMUs failed: landing on IMU {flown}"
        else:
            text = "no live IMU: landing on AHRS rates"
        self._event(now, "imu_land", text, "critical", flown=flown, why=why)

    def _fly_guess(self, imu0, imu1, R_IB):
        """The failsafe's sample: the IMU flown when the disagreement could not be attributed;
        after both failed its gyro corrected by its AHRS residual; no live IMU: the AHRS rate
        and the specific force of a level hover (R_IB^T (0, 0, -g))."""
        n = self.selected
        if self.failsafe == "disagree":
            imu = imu1 if n == 1 and imu1 is not None else imu0
            return imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        b, L = self._b, _L
        if n < 0 or (n == 1 and imu1 is None):
            w = tuple(jit.read(b, L.lwf, 3))
            g = G_M_S2
            return (-g * R_IB[6], -g * R_IB[7], -g * R_IB[8]), w
        imu = imu1 if n == 1 else imu0
        e = self.e_gyro[n]
        g = imu.gyro_frd_rad_s
        return imu.accel_frd_m_s2, (g[0] - e[0], g[1] - e[1], g[2] - e[2])

    def warm_up(self) -> None:
        """Load (or compile) the kernel: one step on a scratch copy of the buffer."""
        z = (0.0, 0.0, 0.0)
        self._step(self._b.copy(), 1.0, 0, 0.003, (z, z, z, z), 0.0, 0.0, 0.0)
        self._slot(self._b, 0)
