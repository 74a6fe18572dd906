"""The plant's own fallback controller: it lands the vehicle when the companion's command stream
is lost (the autopilot side owns the failsafe, as PX4 does for offboard loss; docs/failsafes.md).

Deliberately small and independent of the companion's controller (it never imports
`hexftc.control`): it flies on the same sensor samples the plant sends the companion (HIGHRES_IMU,
ATTITUDE, GLOBAL_POSITION_INT contents).

- velocity estimate: the IMU specific force rotated by the AHRS attitude, plus gravity, integrated;
  each GPS fix corrects it against the estimate at the fix's time of validity (latency
  compensated, gain `GPS_GAIN` per fix);
- vertical: a PI loop on the vertical speed to descend at `land_speed_m_s` (the integral only
  near the setpoint); thrust T = m (g - a_down) / cos(tilt);
- horizontal: velocity damping (tilt against the horizontal velocity, at most `MAX_TILT_RAD`)
  while a fix is recent, else level;
- attitude: cascaded P on the Euler angles -> body-rate setpoint, PI on the rate -> moments
  J alpha (the companion's default gains K_t = 4 1/s, K_omega = (20, 20, 5) 1/s; the integral
  cancels a constant moment such as a weak rotor's);
- mixer: the pseudo-inverse of B_nu_omega diag(lam) (eqs. (5), (14)) for the rotor
  effectiveness it is given at take-over (the plant passes the companion's last reported
  lam_hat; nominal if none), for the vehicle's N rotors, yaw given up when a rotor is under
  `YAW_GIVE_UP_LAM`; u_bar by eq. (15) with each rotor's own speed limits, clipped;
- no land detector of its own: the vehicle's one (`sitl.autopilot.landing`, every landing's)
  tells the link supervisor (`sitl.autopilot.failsafe`) when it has landed, which then cuts the
  motors (u_bar = 0).

`FailsafeConfig` is the scenario's `[failsafe]` table (docs/failsafes.md): the plant's link
supervision thresholds (`sitl.autopilot.failsafe`) and the land detector's trigger time and
vertical-speed bound. Its descent rate `land_speed_m_s` is the vehicle's one land speed,
`[navigator] land_speed_m_s` (PX4 MPC_LAND_SPEED): the supervisor sets the value in force
when it takes over.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from hexftc.model.rotation import euler_to_rot
from hexftc.model.vehicle import G_M_S2, Vehicle
from hexftc.scenario.config import FailsafeConfig, NavSettings

# Gains, s^-1 (the companion's defaults where it has one) and limits.
K_ANGLE = 4.0  # attitude angle -> body-rate setpoint (companion K_t)
K_RATE = (20.0, 20.0, 5.0)  # body-rate error -> angular acceleration (companion K_omega)
K_VZ = 2.0  # vertical speed error -> vertical acceleration, 1/s
K_VZ_I = 1.0  # its integral, 1/s^2
I_MAX_M_S2 = 4.0  # integrator bound, m/s^2
I_WINDOW_M_S = 0.3  # the integrator takes the error clipped to +-this (no windup on transients)
K_RATE_I = (10.0, 10.0, 2.5)  # body-rate error integral -> angular acceleration, 1/s^2
RATE_I_MAX = 4.0  # its bound, rad/s^2 (a constant moment, e.g. a weak rotor, is cancelled)
K_VH = 1.0  # horizontal velocity damping, 1/s
MAX_TILT_RAD = math.radians(12.0)
MAX_RATE_RAD_S = 2.0  # body-rate setpoint bound
GPS_GAIN = 0.4  # fraction of a fix's velocity innovation taken per fix
GPS_FRESH_US = 1_000_000  # horizontal damping only with a fix this recent
HISTORY = 128  # velocity estimates kept for latency compensation (~0.4 s at 333 Hz)
MAX_DT_S = 0.05  # a gap between samples longer than this integrates as this
MIN_COS_TILT = 0.5
YAW_GIVE_UP_LAM = 0.5  # a rotor under this effectiveness: no yaw control (level first)


class FallbackController:
    """Level and descend; the vehicle's land detector decides when it has landed.
    `observe(imu, att, gps)` every sample (also while the companion flies, so the estimate is
    warm); `engage()` when taking over; `command(imu, att)` -> u_bar (N floats in [0, 1],
    N = vehicle.n_rotors).
    Deterministic, no I/O, plain floats."""

    def __init__(
        self,
        vehicle: Vehicle,
        config: FailsafeConfig | None = None,
        land_speed_m_s: float | None = None,
    ) -> None:
        self.cfg = config or FailsafeConfig()
        # descent rate, m/s: the navigator's land speed (default: NavSettings')
        self.land_speed_m_s = (
            NavSettings().land_speed_m_s if land_speed_m_s is None else float(land_speed_m_s)
        )
        v = vehicle
        self._B = np.asarray(v.B_nu_omega, dtype=float)
        self.n_rotors = v.n_rotors
        self.lam = (1.0,) * self.n_rotors
        self.set_effectiveness(self.lam)
        self._u_min = tuple(float(x) for x in v.u_min)
        self._inv_span = tuple(float(1.0 / x) for x in v.u_max - v.u_min)
        J = np.asarray(v.J, dtype=float)
        self._J = (float(J[0, 0]), float(J[1, 1]), float(J[2, 2]))
        self._mass = float(v.mass_kg)
        self.v_ned = [0.0, 0.0, 0.0]  # velocity estimate, m/s
        self._hist: collections.deque = collections.deque(maxlen=HISTORY)  # (t_us, vn, ve, vd)
        self._t_us: int | None = None
        self._fix_us: int | None = None
        self.engaged = False
        self.engaged_s = 0.0  # time since engage, s (sample time)
        self._i = 0.0
        self._rate_i = [0.0, 0.0, 0.0]
        self.thrust_N = 0.0

    def set_effectiveness(self, lam) -> None:
        """The rotor effectiveness the mixer assumes (default: nominal, 1.0 each): the mixer is
        the pseudo-inverse of B_nu_omega diag(lam), eq. (14); with a rotor under
        `YAW_GIVE_UP_LAM` the yaw moment is given up (the vehicle may spin, it stays level), as
        the paper's controller does after a total failure. Non-finite or out-of-range values
        count as 1 (nominal)."""
        lam = tuple(min(1.0, max(0.0, float(x))) if math.isfinite(float(x)) else 1.0 for x in lam)
        n = self.n_rotors
        if len(lam) != n:
            raise ValueError(f"lam = {lam!r}: need {n} values")
        BL = self._B * np.asarray(lam)  # eq. (14): nu = B Lambda u
        if min(lam) < YAW_GIVE_UP_LAM:
            P = np.zeros((n, 4))
            P[:, :3] = np.linalg.pinv(BL[:3])  # thrust, roll, pitch only
        else:
            P = np.linalg.pinv(BL)  # (N, 4): nu -> u
        self.lam = lam
        self._mix = tuple(tuple(float(x) for x in row) for row in P)

    # -- estimation ------------------------------------------------------------------------
    def observe(self, imu, att, gps=None) -> None:
        """One sample: integrate the velocity estimate; correct it with a GPS fix."""
        t = int(imu.time_us)
        f = imu.accel_frd_m_s2
        r, p, y = att.roll_rad, att.pitch_rad, att.yaw_rad
        if (sum(f) + r + p + y) * 0.0 != 0.0:
            return  # non-finite sample: keep the estimate
        dt = 0.0 if self._t_us is None else min(max((t - self._t_us) * 1e-6, 0.0), MAX_DT_S)
        self._t_us = t
        R = euler_to_rot(r, p, y)
        vel = self.v_ned
        vel[0] += (R[0] * f[0] + R[1] * f[1] + R[2] * f[2]) * dt
        vel[1] += (R[3] * f[0] + R[4] * f[1] + R[5] * f[2]) * dt
        vel[2] += (R[6] * f[0] + R[7] * f[1] + R[8] * f[2] + G_M_S2) * dt
        self._hist.append((t, vel[0], vel[1], vel[2]))
        if gps is not None and all(math.isfinite(x) for x in gps.vel_ned_m_s):
            past = self._at(int(gps.time_us))
            k = GPS_GAIN if self._fix_us is not None else 1.0  # first fix: take it
            for i in range(3):
                vel[i] += k * (gps.vel_ned_m_s[i] - past[i])
            self._fix_us = t

    def _at(self, t_us: int) -> tuple[float, float, float]:
        """The estimate at t_us (the newest one not after it; the oldest kept if none)."""
        best = None
        for h in reversed(self._hist):
            best = h
            if h[0] <= t_us:
                break
        if best is None:
            return tuple(self.v_ned)
        return best[1], best[2], best[3]

    # -- control ---------------------------------------------------------------------------
    def engage(self) -> None:
        """Take over: fresh integrators (the estimate is kept)."""
        self.engaged = True
        self.engaged_s = 0.0
        self._i = 0.0
        self._rate_i = [0.0, 0.0, 0.0]

    def release(self) -> None:
        self.engaged = False

    def command(self, imu, att, dt_s: float) -> tuple[float, ...]:
        """u_bar for the next dt_s (the sample period) while engaged."""
        self.engaged_s += dt_s
        w = imu.gyro_frd_rad_s
        r, p, y = att.roll_rad, att.pitch_rad, att.yaw_rad
        if (sum(w) + r + p + y) * 0.0 != 0.0:
            r = p = y = 0.0
            w = (0.0, 0.0, 0.0)
        vn, ve, vd = self.v_ned
        # vertical speed loop (NED: down positive)
        err = self.land_speed_m_s - vd
        e_i = min(I_WINDOW_M_S, max(-I_WINDOW_M_S, err))  # clipped: slow on transients
        self._i = min(I_MAX_M_S2, max(-I_MAX_M_S2, self._i + K_VZ_I * e_i * dt_s))
        a_down = K_VZ * err + self._i
        cos_tilt = max(MIN_COS_TILT, math.cos(r) * math.cos(p))
        thrust = self._mass * (G_M_S2 - a_down) / cos_tilt
        self.thrust_N = thrust = max(0.0, thrust)
        # horizontal velocity damping -> roll / pitch setpoints (level without a recent fix)
        roll_d = pitch_d = 0.0
        if self._fix_us is not None and self._t_us - self._fix_us <= GPS_FRESH_US:
            an, ae = -K_VH * vn, -K_VH * ve
            cy, sy = math.cos(y), math.sin(y)
            a_fwd = cy * an + sy * ae
            a_right = -sy * an + cy * ae
            lim = MAX_TILT_RAD
            pitch_d = min(lim, max(-lim, -math.atan2(a_fwd, G_M_S2)))
            roll_d = min(lim, max(-lim, math.atan2(a_right, G_M_S2)))
        # attitude: angle -> rate -> moment (yaw: rate damping only)
        rate_d = (
            min(MAX_RATE_RAD_S, max(-MAX_RATE_RAD_S, K_ANGLE * (roll_d - r))),
            min(MAX_RATE_RAD_S, max(-MAX_RATE_RAD_S, K_ANGLE * (pitch_d - p))),
            0.0,
        )
        J, ri = self._J, self._rate_i
        alpha = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rate_d[i] - w[i]
            ri[i] = min(RATE_I_MAX, max(-RATE_I_MAX, ri[i] + K_RATE_I[i] * e * dt_s))
            alpha[i] = K_RATE[i] * e + ri[i]
        nu = (thrust, J[0] * alpha[0], J[1] * alpha[1], J[2] * alpha[2])
        # mixer: u = pinv(B) nu (squared speeds), then eq. (15) inverted and clipped
        out = []
        for row, lo, inv_span in zip(self._mix, self._u_min, self._inv_span, strict=True):
            u = row[0] * nu[0] + row[1] * nu[1] + row[2] * nu[2] + row[3] * nu[3]
            out.append(min(1.0, max(0.0, (u - lo) * inv_span)))
        return tuple(out)
