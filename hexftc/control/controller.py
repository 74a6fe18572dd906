"""The 3 ms controller step: navigation -> position loop -> attitude loop -> allocation, with the
effectiveness estimator closing the adaptive loop (Fig. 2 of the paper).

I/O-free: fed with sensor samples (`hexftc.model.sensing`), returns normalised motor commands. The
same object runs in the in-process simulator, in the companion process and in the benchmarks.
It only ever sees measurements (IMU, AHRS attitude, GPS), never the plant's true state, and it
never learns of a fault except through its own estimator (but for the campaigns' baselines,
`ControllerConfig.estimator_mode`: "oracle" is told the truth, "nominal" holds lam_hat at 1).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from hexftc.control.allocation import make_allocator
from hexftc.control.attitude import AttitudeLoop
from hexftc.control.config import (  # noqa: F401 (re-exported)
    DEFAULT_ALLOCATOR,
    ESTIMATOR_MODES,
    ControllerConfig,
    ControllerConfigError,
    controller_config,
)
from hexftc.control.estimation import EffectivenessEstimator
from hexftc.control.navigation import NavFilter
from hexftc.control.position import PositionLoop
from hexftc.model.rotation import euler_to_rot
from hexftc.model.sensing import AttitudeSample, GpsSample, ImuSample
from hexftc.model.vehicle import Vehicle


class Controller:
    """Adaptive fault-tolerant position controller (the companion computer's job).

    `step(imu, att, gps)` once per control period returns u_bar (6,) in [0, 1], always finite.
    """

    def __init__(
        self,
        vehicle: Vehicle | None = None,
        config: ControllerConfig | dict | None = None,
        home_lla: tuple = (48.0, 11.0, 500.0),
    ) -> None:
        self.vehicle = v = vehicle or Vehicle()
        if config is None or isinstance(config, dict):
            config = ControllerConfig.from_overrides(config)
        self.cfg = cfg = config
        # Thrust limits from the vehicle: the loops never ask for more than ~90 % of full thrust.
        tau_max = 0.9 * float(v.B_nu_omega[0] @ v.u_max) / v.mass_kg
        self.position = PositionLoop(
            dataclasses.replace(cfg.position, max_specific_thrust_m_s2=tau_max)
        )
        self.attitude = AttitudeLoop(
            v.J, dataclasses.replace(cfg.attitude, tau_max_m_s2=tau_max), mass_kg=v.mass_kg
        )
        self.allocator = make_allocator(cfg.allocator, v, **cfg.allocator_options)
        self.estimator = EffectivenessEstimator(v, dt_s=cfg.dt_s, nss=cfg.nss, config=cfg.estimator)
        self.shadow = (
            EffectivenessEstimator(v, dt_s=cfg.dt_s, nss=not cfg.nss, config=cfg.estimator)
            if cfg.shadow_estimator
            else None
        )
        self.nav = NavFilter(cfg.navigation, home_lla=home_lla)
        self.home_lla = tuple(home_lla)
        self._mass = v.mass_kg
        self.reset()

    def reset(self) -> None:
        v = self.vehicle
        self._u = [float(v.u_bar_hover)] * 6  # last command (what the rotors now follow)
        self._lam = [1.0] * 6
        self.x_c = None  # commanded position, NED m (None: hold the first estimate)
        self.omega_z_c = 0.0
        self.nu_d = (v.hover_thrust_N, 0.0, 0.0, 0.0)
        self.a_c = (0.0, 0.0, -9.80665)
        self.R_IB = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self.gyro = (0.0, 0.0, 0.0)
        self._last_time_us = None
        self.steps = 0
        self.rejected_inputs = 0
        self.fallbacks = 0
        self.step_time_us = 0.0  # command + learn, us (shadow estimator excluded)
        self.command_time_us = 0.0  # sensors -> u_bar part, us
        self.learn_time_us = 0.0  # estimator update, us
        self._pending = None  # (gyro, accel, u_prev) of the sample `learn` has not seen yet
        self._pos_started = False

    # -- inputs ------------------------------------------------------------------------------
    def set_position_command(self, position_ned_m, yaw_rate_rad_s: float = 0.0) -> None:
        """Pilot command: position x_c (NED, m) and yaw rate (rad/s). Non-finite is refused."""
        x = tuple(float(c) for c in position_ned_m)
        if len(x) != 3 or not all(math.isfinite(c) for c in x) or not math.isfinite(yaw_rate_rad_s):
            raise ValueError(
                f"position command {position_ned_m!r}, {yaw_rate_rad_s!r} is not finite"
            )
        self.x_c = x
        self.omega_z_c = float(yaw_rate_rad_s)

    def set_effectiveness_oracle(self, lam) -> None:
        """Oracle mode only: the true effectiveness (6 numbers in [0, 1]) is lam_hat from the
        next `command` on (the in-process loop calls it at each fault, before the step)."""
        if self.cfg.estimator_mode != "oracle":
            raise ValueError(f"set_effectiveness_oracle in {self.cfg.estimator_mode!r} mode")
        lam = [float(x) for x in lam]
        if len(lam) != 6 or not all(0.0 <= x <= 1.0 for x in lam):
            raise ValueError(f"oracle effectiveness {lam!r} must be 6 numbers in [0, 1]")
        self._lam = lam

    # -- the 3 ms step -------------------------------------------------------------------------
    def step(self, imu: ImuSample, att: AttitudeSample, gps: GpsSample | None = None) -> np.ndarray:
        """One period: `command` then `learn`. Returns u_bar (6,) in [0, 1]."""
        u = self.command(imu, att, gps)
        self.learn()
        return np.array(u)

    def command(self, imu: ImuSample, att: AttitudeSample, gps: GpsSample | None = None) -> list:
        """The part of the period between the sensors and the motors: navigation, eqs. (6)-(12) and
        the allocation eqs. (15)-(18) with the lam_hat learnt so far. Returns u_bar as 6 floats.

        The estimator update, eqs. (19)-(23), on this sample is left to `learn` (called here first
        if the caller skipped it), so a MAVLink node can send the command before learning:
        lam_hat then reaches the allocation one period (3 ms) later, against lam_hat's ~1 s
        settling time.
        """
        if self._pending is not None:
            self.learn()
        t0 = time.perf_counter()
        cfg = self.cfg
        dt = cfg.dt_s
        if self._last_time_us is not None:
            measured = (imu.time_us - self._last_time_us) * 1e-6
            if 0.0 < measured < 10.0 * cfg.dt_s:
                dt = measured
        self._last_time_us = imu.time_us

        accel, gyro = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
        roll, pitch, yaw = att.roll_rad, att.pitch_rad, att.yaw_rad
        # Untrusted input: on a non-finite value keep the last command rather than feed NaN to
        # any filter (x - x is 0.0 for finite x, NaN for NaN and inf).
        if (sum(accel) + sum(gyro) + roll + pitch + yaw) * 0.0 != 0.0:
            self.rejected_inputs += 1
            return list(self._u)
        R_IB = euler_to_rot(roll, pitch, yaw)
        self.R_IB, self.gyro = R_IB, gyro

        # Navigation filter: predict with the IMU, correct with GPS when a fix arrives.
        self.nav.predict(accel, R_IB, dt)
        if gps is not None:
            self.nav.update_gps(gps, imu.time_us)

        # Position loop eqs. (6)-(7) -> specific thrust command.
        if self.nav.initialized:
            x, vel = self.nav.position_ned_m, self.nav.velocity_ned_m_s
            if not self._pos_started:
                self.position.reset(x)
                if self.x_c is None:
                    self.x_c = tuple(x)
                self._pos_started = True
            a_c = self.position.step(self.x_c, x, vel, dt)
        else:
            a_c = (0.0, 0.0, -9.80665)  # no position yet: level hover
        self.a_c = a_c

        # Attitude loop eqs. (9)-(12) -> nu_d.
        tau, M_d = self.attitude.step(a_c, R_IB, gyro, self.omega_z_c, dt)
        nu_d = (self._mass * tau, M_d[0], M_d[1], M_d[2])
        self.nu_d = nu_d

        # Allocation eqs. (15)-(18) with lam_hat (learnt up to the last sample), warm-started from
        # the last command. nu_d is finite here: every input was checked and every state is
        # bounded (a non-finite nu_d would still give an in-box command; the range check below
        # is the last guard).
        u_prev = self._u
        try:
            u = self.allocator.allocate_fast(nu_d, self._lam, u_prev)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            u = None
        # Never a NaN or out-of-range value on a motor: hold the last good command instead.
        if u is None or not all(0.0 <= x <= 1.0 for x in u):
            self.fallbacks += 1
            u = u_prev
        self._u = u
        self.steps += 1
        # eqs. (19)-(23) on this sample, with the command the rotors were following (u_prev).
        self._pending = (gyro, accel, u_prev)
        self.command_time_us = (time.perf_counter() - t0) * 1e6
        self.step_time_us = self.command_time_us
        return list(u)

    def learn(self) -> None:
        """Effectiveness estimation eqs. (19)-(23) on the last sample given to `command` (no-op if
        there is none); the new lam_hat drives the next allocation."""
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        t0 = time.perf_counter()
        if self.cfg.estimator_mode == "adaptive":  # oracle / nominal: lam_hat set from outside
            self._lam = self.estimator.update_fast(*pending)
        self.learn_time_us = (time.perf_counter() - t0) * 1e6
        self.step_time_us = self.command_time_us + self.learn_time_us  # the full period's work
        if self.shadow is not None:  # analysis only (Fig. 6 from one run): outside the timing
            self.shadow.update_fast(*pending)

    @property
    def u_bar(self) -> np.ndarray:
        """The last command u_bar (6,) in [0, 1] (what the rotors are following)."""
        return np.array(self._u)

    @property
    def lam_hat(self) -> np.ndarray:
        """The effectiveness (6,) driving the allocation: the estimate (adaptive mode), the true
        value (oracle) or ones (nominal)."""
        return np.array(self._lam)

    @property
    def nu_alloc(self) -> np.ndarray:
        """B Lambda_hat u(u_bar): the virtual control the last command achieves under lam_hat."""
        problem = getattr(self.allocator, "problem", None)
        if problem is not None:  # the internal lists are 6 trusted floats: skip the checks
            return problem.nu_achieved(self._u, self._lam)
        return self.allocator.nu_achieved(self._u, self._lam)

    # -- outputs for telemetry and traces --------------------------------------------------------
    @property
    def x_d(self) -> np.ndarray:
        return np.array(self.position.x_d)

    @property
    def v_d(self) -> np.ndarray:
        return np.array(self.position.v_d)

    @property
    def position_started(self) -> bool:
        """True once the navigation filter has a fix and the position loop runs."""
        return self._pos_started

    @property
    def detected(self) -> np.ndarray:
        return self.lam_hat < self.cfg.estimator.lambda_TH


def build_controller(scenario, overrides: dict | None = None) -> Controller:
    """The controller for a scenario (its vehicle, home and `[controller]` table; `overrides`
    on top). `hexftc sim` and the companion process both build theirs here."""
    return Controller(
        vehicle=scenario.vehicle,
        config=controller_config(scenario, overrides),
        home_lla=tuple(scenario.home_lla),
    )
