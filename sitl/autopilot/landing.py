"""The vehicle's land detector: one for every landing (LAND command and mode, a mission's LAND
item, RTL, the link-loss fallback, the companion's GPS-loss landing). Functional core: plain
deterministic objects fed with numbers, no clocks, no I/O (docs/failsafes.md, "Landing").

What it uses is what an autopilot has on board, never the simulator's truth:
- `VerticalEstimator`: vertical position and speed from the IMU (specific force rotated by the
  AHRS attitude, plus gravity), the barometer (a third-order complementary filter, as
  ArduCopter's inertial navigation) and the GPS vertical velocity when there is a fix (latency
  compensated against the estimate at the fix's time of validity). It keeps working with the
  GPS lost (baro + IMU).
- the thrust: the motor commands the plant applies (u_bar, eq. (15)) through eq. (5) with the
  rotor effectiveness the controller flies with (the companion's reported lam_hat, or the
  fallback's), i.e. the thrust the controller believes it makes (PX4: the thrust setpoint).
- `LandDetector` (PX4's MulticopterLandDetector and ArduCopter's land_detector.cpp): three
  stages, each held for a third of `trigger_s` (PX4 LNDMC_TRIG_TIME, 1 s), any failing
  criterion resetting it at once:
  1. ground contact: no vertical movement (|v_d| < `vz_max_m_s`, PX4 LNDMC_Z_VEL_MAX; x 2.5 once
     maybe landed), no horizontal movement (GPS fix: < `xy_max_m_s`, LNDMC_XY_VEL_MAX), no
     acceleration (earth frame, 1 Hz low-pass, < `accel_max_m_s2`, ArduCopter
     LAND_DETECTOR_ACCEL_MAX), and the ground carrying part of the weight: either a descent is
     commanded and the thrust is below what the accelerometer reads by `support_min` (the
     thrust is below hover, the ground holds the rest; in the air both are equal), or the
     motors are near idle (thrust under `idle_thrust_ratio` of the weight: a controller that
     cut its motors, e.g. the companion's GPS-loss landing);
  2. maybe landed: ground contact held, the same load criterion;
  3. landed: maybe landed held.
  Body rates are not used (ArduCopter's reason: the airframe rocks on uneven ground; and after a
  total rotor failure the yaw is given up, the vehicle spins in the air and on the ground).
  Landed, it stays landed until the vehicle has risen `liftoff_m` above where it landed (a
  takeoff); whether that may happen at all is the navigator's business (only on a command).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from hexftc.model.rotation import euler_to_rot
from hexftc.model.vehicle import G_M_S2

# Vertical estimator: complementary-filter time constant and GPS gain.
TAU_S = 0.8  # baro / IMU crossover, s (third-order filter: k1 = 3/tau, k2 = 3/tau^2, k3 = 1/tau^3)
GPS_VZ_GAIN = 0.3  # fraction of a fix's vertical-velocity innovation taken per fix (10 Hz)
HISTORY = 128  # estimates kept for the GPS latency (~0.38 s at 333 Hz)
MAX_DT_S = 0.05  # a gap between samples longer than this integrates as this
ACCEL_LP_S = 1.0  # the acceleration low-pass (ArduCopter: 1 Hz)
LOAD_LP_S = 0.1  # thrust and specific-force low-pass (the rotors' lag, noise)
GPS_FRESH_US = 1_000_000  # a fix this recent gives the horizontal speed


@dataclass
class LandDetectorSettings:
    """Thresholds (PX4 / ArduCopter names of the nearest parameters)."""

    trigger_s: float = 1.0  # LNDMC_TRIG_TIME: ground contact -> maybe landed -> landed
    vz_max_m_s: float = 0.25  # LNDMC_Z_VEL_MAX
    xy_max_m_s: float = 1.5  # LNDMC_XY_VEL_MAX
    accel_max_m_s2: float = 1.0  # ArduCopter LAND_DETECTOR_ACCEL_MAX (1 Hz filtered)
    support_min: float = 0.1  # descending: thrust below the accelerometer's reading by this
    idle_thrust_ratio: float = 0.3  # motors near idle: thrust under this fraction of m g
    liftoff_m: float = 0.3  # landed -> in the air: risen this far above where it landed


class VerticalEstimator:
    """Down position d_m (m, relative to the first barometer reading) and speed vd_m_s (m/s,
    down positive) from IMU + AHRS, barometer and GPS vertical velocity."""

    def __init__(self, tau_s: float = TAU_S) -> None:
        self.k1, self.k2, self.k3 = 3.0 / tau_s, 3.0 / tau_s**2, 1.0 / tau_s**3
        self.d_m = 0.0
        self.vd_m_s = 0.0
        self.bias_m_s2 = 0.0  # accelerometer bias along the vertical (down)
        self.a_ned_m_s2 = (0.0, 0.0, 0.0)  # earth-frame acceleration of the last sample
        self.f_z_m_s2 = -G_M_S2  # specific force along body z (FRD) of the last sample
        self._alt0: float | None = None
        self._t_us: int | None = None
        self._baro_us: int | None = None
        # (t_us, vd - the GPS corrections so far): the estimate at a fix's time of validity
        # with every later correction in it
        self._hist: collections.deque = collections.deque(maxlen=HISTORY)
        self._gps_corr = 0.0
        self.vn_m_s = self.ve_m_s = None  # horizontal speed of the last fresh fix
        self._fix_us: int | None = None

    def observe(self, imu, att, gps=None) -> None:
        t = int(imu.time_us)
        f = imu.accel_frd_m_s2
        r, p, y = att.roll_rad, att.pitch_rad, att.yaw_rad
        if (f[0] + f[1] + f[2] + r + p + y) * 0.0 != 0.0:
            return  # non-finite sample: keep the estimate
        dt = 0.0 if self._t_us is None else min(max((t - self._t_us) * 1e-6, 0.0), MAX_DT_S)
        self._t_us = t
        R = euler_to_rot(r, p, y)
        an = R[0] * f[0] + R[1] * f[1] + R[2] * f[2]
        ae = R[3] * f[0] + R[4] * f[1] + R[5] * f[2]
        ad = R[6] * f[0] + R[7] * f[1] + R[8] * f[2] + G_M_S2
        self.a_ned_m_s2 = (an, ae, ad)
        self.f_z_m_s2 = f[2]
        self.vd_m_s += (ad - self.bias_m_s2) * dt
        self.d_m += self.vd_m_s * dt
        b = imu.baro
        if b is not None and math.isfinite(b.pressure_alt_m):
            if self._alt0 is None:
                self._alt0 = b.pressure_alt_m
                self.d_m = 0.0
            dtb = 0.02 if self._baro_us is None else min(max((t - self._baro_us) * 1e-6, 0.0), 0.2)
            self._baro_us = t
            e = (self._alt0 - b.pressure_alt_m) - self.d_m  # baro down minus estimate
            self.d_m += self.k1 * e * dtb
            self.vd_m_s += self.k2 * e * dtb
            self.bias_m_s2 -= self.k3 * e * dtb
        self._hist.append((t, self.vd_m_s - self._gps_corr))
        if gps is not None and all(math.isfinite(x) for x in gps.vel_ned_m_s):
            k = GPS_VZ_GAIN * (gps.vel_ned_m_s[2] - self._at(int(gps.time_us)))
            self.vd_m_s += k
            self._gps_corr += k
            self.vn_m_s, self.ve_m_s = gps.vel_ned_m_s[0], gps.vel_ned_m_s[1]
            self._fix_us = t

    def _at(self, t_us: int) -> float:
        """vd at t_us (the newest kept not after it; the oldest if none), later GPS
        corrections included."""
        best = self.vd_m_s - self._gps_corr
        for h in reversed(self._hist):
            best = h[1]
            if h[0] <= t_us:
                break
        return best + self._gps_corr

    def horizontal_speed_m_s(self) -> float | None:
        """|v_NE| of the last fix if it is under 1 s old, else None (not known)."""
        if self._fix_us is None or self._t_us - self._fix_us > GPS_FRESH_US:
            return None
        return math.hypot(self.vn_m_s, self.ve_m_s)


class LandDetector:
    """The three-stage detector of the module docstring. `update(...)` each sample -> landed."""

    def __init__(self, settings: LandDetectorSettings | None = None, landed: bool = False) -> None:
        self.s = settings or LandDetectorSettings()
        self.landed = bool(landed)
        self.ground_contact = self.maybe_landed = False
        self._contact_s = self._maybe_s = self._landed_s = 0.0
        self.landed_d_m: float | None = None  # vertical estimate where it landed
        self.why = ""  # the first criterion that failed (diagnostics)

    def reset(self, landed: bool, d_m: float | None = None) -> None:
        self.landed = bool(landed)
        self.ground_contact = self.maybe_landed = False
        self._contact_s = self._maybe_s = self._landed_s = 0.0
        self.landed_d_m = d_m if landed else None

    def update(
        self,
        dt_s: float,
        *,
        vd_m_s: float,
        d_m: float,
        accel_m_s2: float,
        thrust_ratio: float,
        support: float,
        descending: bool,
        vxy_m_s: float | None = None,
    ) -> bool:
        """One sample. vd_m_s, d_m: vertical estimate (down); accel_m_s2: |earth-frame
        acceleration| low-passed; thrust_ratio: thrust / (m g); support: 1 - thrust / (m |f_z|);
        descending: a descent is commanded; vxy_m_s: horizontal speed (None: not known)."""
        s = self.s
        if self.landed:
            if self.landed_d_m is None:
                self.landed_d_m = d_m
            self.landed_d_m = max(self.landed_d_m, d_m)  # settles: the lowest point
            if self.landed_d_m - d_m > s.liftoff_m:
                self.reset(False)
            return self.landed
        widen = 2.5 if self.maybe_landed else 1.0  # PX4: harder to leave maybe landed
        idle = thrust_ratio <= s.idle_thrust_ratio
        loaded = idle or (descending and support >= s.support_min)
        if abs(vd_m_s) >= s.vz_max_m_s * widen:
            self.why = "vertical speed"
        elif vxy_m_s is not None and vxy_m_s >= s.xy_max_m_s:
            self.why = "horizontal speed"
        elif accel_m_s2 >= s.accel_max_m_s2:
            self.why = "acceleration"
        elif not loaded:
            self.why = "thrust"  # not idle, and not below the accelerometer's while descending
        else:
            self.why = ""
        third = s.trigger_s / 3.0
        if self.why:
            self.ground_contact = self.maybe_landed = False
            self._contact_s = self._maybe_s = self._landed_s = 0.0
            return False
        self._contact_s += dt_s
        self.ground_contact = self._contact_s >= third - 1e-9
        if self.ground_contact:
            self._maybe_s += dt_s
        self.maybe_landed = self._maybe_s >= third - 1e-9
        if self.maybe_landed:
            self._landed_s += dt_s
        if self._landed_s >= third - 1e-9:
            self.landed = True
            self.landed_d_m = d_m
            self.ground_contact = self.maybe_landed = False
            self._contact_s = self._maybe_s = self._landed_s = 0.0
        return self.landed


class LandingMonitor:
    """The estimator, the thrust model and the detector together, fed with the samples the
    plant sends the companion and the command it applies. `vehicle`: the `Vehicle` (B_nu_omega,
    u_min / u_max, mass); None (a stand-in plant): no thrust known, only the idle criterion
    never holds and nothing is detected."""

    def __init__(self, vehicle, settings: LandDetectorSettings | None = None, landed=False):
        self.estimator = VerticalEstimator()
        self.detector = LandDetector(settings, landed)
        self.vehicle = vehicle
        if vehicle is not None:
            self._k = tuple(float(x) for x in vehicle.B_nu_omega[0])  # thrust per u_i, eq. (5)
            self._u_min = tuple(float(x) for x in vehicle.u_min)
            self._u_span = tuple(
                float(a - b) for a, b in zip(vehicle.u_max, vehicle.u_min, strict=True)
            )
            self._mg = float(vehicle.mass_kg) * G_M_S2
            self._m = float(vehicle.mass_kg)
        self.thrust_N = 0.0  # low-passed
        self.f_z_m_s2 = -G_M_S2  # low-passed
        self.accel_m_s2 = 0.0  # |a_ned| low-passed (1 Hz)
        self._a = [0.0, 0.0, 0.0]
        self._t_us: int | None = None
        self._first = True

    @property
    def landed(self) -> bool:
        return self.detector.landed

    def thrust_of(self, u_bar, lam) -> float:
        """Thrust (N) of the command u_bar (in [0, 1], as the plant applies it) with
        effectiveness lam: eqs. (15), (5), (14)."""
        k, u0, du = self._k, self._u_min, self._u_span
        T = 0.0
        for i in range(len(k)):  # the vehicle's N rotors
            T += k[i] * lam[i] * (u0[i] + du[i] * u_bar[i])
        return T

    def observe(self, imu, att, gps, u_bar, lam) -> None:
        """One sample and the command in force over it (with the effectiveness it assumes)."""
        est = self.estimator
        est.observe(imu, att, gps)
        t = int(imu.time_us)
        dt = 0.0 if self._t_us is None else min(max((t - self._t_us) * 1e-6, 0.0), MAX_DT_S)
        self._t_us = t
        a_acc = dt / (ACCEL_LP_S + dt) if dt > 0 else 0.0
        a, an = self._a, est.a_ned_m_s2
        a[0] += a_acc * (an[0] - a[0])
        a[1] += a_acc * (an[1] - a[1])
        a[2] += a_acc * (an[2] - a[2])
        self.accel_m_s2 = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        if self.vehicle is None:
            return
        thrust = self.thrust_of(u_bar, lam)  # lam: checked finite in [0, 1] by its sources
        a_load = dt / (LOAD_LP_S + dt)
        if self._first:  # the filters start at the first sample
            self._first, a_load = False, 1.0
        self.thrust_N += a_load * (thrust - self.thrust_N)
        if math.isfinite(est.f_z_m_s2):
            self.f_z_m_s2 += a_load * (est.f_z_m_s2 - self.f_z_m_s2)

    def update(self, dt_s: float, descending: bool) -> bool:
        """Run the detector on the last sample; True once landed."""
        if self.vehicle is None:
            return self.detector.landed
        est = self.estimator
        f_up = max(-self.f_z_m_s2, 0.1 * G_M_S2)
        return self.detector.update(
            dt_s,
            vd_m_s=est.vd_m_s,
            d_m=est.d_m,
            accel_m_s2=self.accel_m_s2,
            thrust_ratio=self.thrust_N / self._mg,
            support=1.0 - self.thrust_N / (self._m * f_up),
            descending=descending,
            vxy_m_s=est.horizontal_speed_m_s(),
        )

    def reset(self, landed: bool) -> None:
        self.detector.reset(landed, self.estimator.d_m)

    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        """The estimate: horizontal from the last fresh fix (0 if none), vertical filtered."""
        est = self.estimator
        if est.horizontal_speed_m_s() is None:
            return (0.0, 0.0, est.vd_m_s)
        return (est.vn_m_s, est.ve_m_s, est.vd_m_s)

    def snapshot(self) -> dict:
        """The detector's inputs now (diagnostics, traces)."""
        est, d = self.estimator, self.detector
        return {
            "vd_m_s": est.vd_m_s,
            "d_m": est.d_m,
            "accel_m_s2": self.accel_m_s2,
            "thrust_ratio": self.thrust_N / self._mg if self.vehicle is not None else None,
            "support": (
                1.0 - self.thrust_N / (self._m * max(-self.f_z_m_s2, 0.1 * G_M_S2))
                if self.vehicle is not None
                else None
            ),
            "ground_contact": d.ground_contact,
            "maybe_landed": d.maybe_landed,
            "landed": d.landed,
        }
