"""The controller's configuration schemas: navigation, position loop, attitude loop, estimator,
allocator options, and the `ControllerConfig` that holds them (a scenario's `[controller]`).

Frozen pydantic dataclasses (`hexftc.model.config.schema`): type, unit, range, default and
description of each setting in one place; validation, one-line errors
(`controller.position.K_x = [1, 2]: must be a list of 3 numbers`) and the tables of
docs/configuration.md (`tools/config_docs.py`) are generated from them. The kernel modules
(navigation, position, attitude, estimation, allocation) read these objects; the names stay
importable from there.

`controller_config(scenario, overrides)` validates a scenario's `[controller]` table: `hexftc
sim`, `hexftc launch` (before any process starts) and the companion all go through it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any, Literal, get_args

from pydantic import BeforeValidator, Field, Strict, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from hexftc.model.airframe import MAX_ROTORS, MIN_ROTORS
from hexftc.model.config import (
    LAND_SPEED_M_S,
    ConfigError,
    Flag,
    Integer,
    NonNegative,
    Number,
    Positive,
    adapter,
    fail,
    nest,
    param,
    schema,
    validate,
)

# Each set of names is one Literal (the schema field's type); the tuple is derived from it.
RecordRule = Literal["min_eig", "condition", "fifo"]
GainMode = Literal["normalised", "literal"]
AllocatorName = Literal["paper", "newton", "wls", "pinv"]  # docs/allocation.md
# What drives the allocation: the estimate of eqs. (19)-(23), the true effectiveness given by the
# caller (`Controller.set_effectiveness_oracle`: perfect fault detection, in-process baselines
# only), or lam_hat held at 1 (no fault tolerance).
EstimatorMode = Literal["adaptive", "oracle", "nominal"]
RECORD_RULES: tuple[str, ...] = get_args(RecordRule)
GAIN_MODES: tuple[str, ...] = get_args(GainMode)
ALLOCATOR_NAMES: tuple[str, ...] = get_args(AllocatorName)  # FTC_ALLOC numbers them in this order
ESTIMATOR_MODES: tuple[str, ...] = get_args(EstimatorMode)
DEFAULT_ALLOCATOR: AllocatorName = "wls"
# Defaults of the allocation problem eqs. (16)-(17), Table 1: row weights (T, L, M, N) and the
# barrier weight; the options schemas below and hexftc.control.allocation.common use these.
DEFAULT_W = (100.0, 100.0, 20.0, 1.0)
DEFAULT_MU = 1e-4


class NavConfigError(ConfigError):
    """A navigation-filter setting is unknown or out of its valid range."""


class EstimatorError(ConfigError):
    """An estimator config value or an input to `update` is invalid."""


class ControllerConfigError(ConfigError):
    """An unknown or invalid controller setting."""


PositiveVec3 = tuple[Positive, Positive, Positive]
NonNegativeVec3 = tuple[NonNegative, NonNegative, NonNegative]


# -- navigation filter --------------------------------------------------------------------------
@schema(NavConfigError, "nav")
class NavConfig:
    """Tuning of `NavFilter`. Horizontal (h) settings apply to N and E, vertical (v) to D.

    Defaults: a MEMS IMU on a multirotor (density inflated for vibration and AHRS attitude noise)
    and a u-blox M8-class GPS receiver.
    """

    # IMU (prediction): raw chips are ~0.002-0.004; vibration and AHRS attitude noise
    # (g * sigma_att) add to it.
    accel_noise_density_m_s2_rtHz: Positive = param(
        0.02, "effective white noise of the NED acceleration input", unit="m/s^2/sqrt(Hz)"
    )
    # Horizontal is larger: it also absorbs AHRS tilt errors and a body-frame bias that rotates
    # in NED when the vehicle yaws. Both horizontal values 0 give a vertical-only bias.
    accel_bias_rw_h_m_s3_rtHz: NonNegative = param(
        0.01, "random walk of the NED accelerometer bias, N and E", unit="m/s^3/sqrt(Hz)"
    )
    accel_bias_rw_v_m_s3_rtHz: NonNegative = param(
        0.006,
        "random walk of the accelerometer bias, D (sitl.sensors' value)",
        unit="m/s^3/sqrt(Hz)",
    )
    init_accel_bias_sigma_h_m_s2: NonNegative = param(
        0.2, "prior 1-sigma of the bias at initialisation, N and E", unit="m/s^2"
    )
    init_accel_bias_sigma_v_m_s2: NonNegative = param(
        0.2, "prior 1-sigma of the bias at initialisation, D", unit="m/s^2"
    )
    gps_pos_white_sigma_h_m: Positive = param(
        0.2, "GPS position white noise (enters the gain), N and E", unit="m"
    )
    gps_pos_white_sigma_v_m: Positive = param(0.4, "GPS position white noise, D", unit="m")
    gps_vel_sigma_h_m_s: Positive = param(0.05, "GPS velocity noise, N and E", unit="m/s")
    gps_vel_sigma_v_m_s: Positive = param(0.1, "GPS velocity noise, D", unit="m/s")
    gps_pos_wander_sigma_h_m: NonNegative = param(
        0.5,
        "GPS Gauss-Markov wander: not in the gain, only added to position_std_ned_m",
        unit="m",
    )
    gps_pos_wander_sigma_v_m: NonNegative = param(1.0, "GPS wander, D", unit="m")
    gate_sigma: Positive = param(
        5.0,
        "outlier gate: a fix is rejected when an axis' 2-DOF NIS exceeds the chi-square "
        "quantile with the tail probability of a gate_sigma Gaussian event",
    )
    max_consecutive_rejections: Integer = param(
        10,
        "re-initialise from GPS after this many consecutive rejected fixes spanning at least "
        "reinit_after_s",
        ge=1,
    )
    reinit_after_s: NonNegative = param(
        7.0,
        "... and only once the rejected fixes span this long (PX4 EKF2's reset_timeout_max): "
        "a shorter glitch is never followed",
        unit="s",
    )
    gps_timeout_s: Positive = param(
        0.6,
        "no fused fix for this long: GPS lost (the 10 Hz period + 0.5 s); also how long the "
        "filter waits for a first fix before it starts the vertical channel on the barometer",
        unit="s",
    )
    baro_sigma_m: Positive = param(
        0.15,
        "barometer altitude white noise (enters the gain): MS5611 0.10 m + its 1 Pa step",
        unit="m",
    )
    baro_offset_rw_m_rtHz: NonNegative = param(
        0.1,
        "random walk of the barometer offset against the GPS altitude while GPS is fused "
        "(GPS vertical wander ~sqrt(2/200) m/sqrt(s) + baro drift); frozen without GPS",
        unit="m/sqrt(Hz)",
    )
    baro_delay_s: Positive = param(
        0.12,
        "barometer readings are fused this long after their time (at least the last GPS "
        "latency + 10 ms), so every measurement is fused in time order",
        unit="s",
    )
    baro_reinit_after_s: Positive = param(
        1.0,
        "barometer readings rejected for this long: re-estimate its offset from the current "
        "altitude estimate (a baro step is absorbed, not followed)",
        unit="s",
    )
    latency_compensation: Flag = param(
        True, "false: treat each fix as valid now (for comparison only)"
    )
    buffer_s: Positive = param(
        0.5, "history kept for latency compensation (> the GPS latency)", unit="s"
    )
    nominal_dt_s: Positive = param(0.003, "control step; sizes the ring buffer", unit="s")
    max_dt_s: Positive = param(0.05, "predict refuses a larger step", unit="s")

    @model_validator(mode="after")
    def _buffer_size(self):
        n = self.buffer_s / self.nominal_dt_s
        if n > 100_000:
            fail(
                ("buffer_s",),
                self.buffer_s,
                f"buffer_s / nominal_dt_s = {n:.0f} buffer entries is unreasonable (> 100000)",
            )
        if self.baro_delay_s >= self.buffer_s:
            fail(("baro_delay_s",), self.baro_delay_s, f"must be < buffer_s = {self.buffer_s!r}")
        return self

    @property
    def gate_nis(self) -> float:
        """Chi-square (2 DOF) threshold on the per-axis NIS: P(chi2_2 > x) = erfc(N / sqrt 2)."""
        p = math.erfc(self.gate_sigma / math.sqrt(2.0))
        return -2.0 * math.log(max(p, 1e-300))  # chi2_2 survival function is exp(-x / 2)

    @property
    def gate_nis_1dof(self) -> float:
        """Threshold on a scalar (barometer) NIS y^2 / S: gate_sigma^2 (same tail probability)."""
        return self.gate_sigma * self.gate_sigma


# -- position loop ------------------------------------------------------------------------------
@schema(ControllerConfigError, "controller.position")
class PositionConfig:
    """Gains per axis (N, E, D) of eqs. (6)-(7). Defaults: Table 1 for K_x, K_v, K_i; reference
    model ours."""

    K_x: PositiveVec3 = param((0.5, 0.5, 0.5), "position gain of eq. (7) (Table 1)", unit="1/s^2")
    K_v: PositiveVec3 = param((1.5, 1.5, 1.5), "velocity gain of eq. (7) (Table 1)", unit="1/s")
    K_i: NonNegativeVec3 = param(
        (0.05, 0.05, 0.1), "integral gain of eq. (7) (Table 1)", unit="1/s^3"
    )
    # Reference model eq. (6): K_p = w_n^2, K_d = 2 zeta w_n. Critically damped at 0.8 rad/s
    # (horizontal) and 1.0 rad/s (vertical): a 3 m step peaks near 0.9 m/s and needs < 0.6 m/s^2,
    # well inside what the vehicle has left after a rotor failure.
    ref_omega_n_rad_s: PositiveVec3 = param(
        (0.8, 0.8, 1.0), "natural frequency of the reference model eq. (6)", unit="rad/s"
    )
    ref_zeta: PositiveVec3 = param((1.0, 1.0, 1.0), "damping ratio of the reference model eq. (6)")
    # Anti-windup: integration stops on an axis while the command is being limited.
    integral_limit_m_s2: NonNegativeVec3 = param(
        (1.5, 1.5, 2.5), "authority of the integral term, specific force per axis", unit="m/s^2"
    )
    max_tilt_deg: Number = param(
        35.0, "limit on the angle of a_c from the vertical", unit="deg", gt=0, lt=90
    )
    max_specific_thrust_m_s2: Positive = param(
        20.0,
        "|a_c| limit; set from the vehicle by the controller (90 % of full thrust), so not "
        "a key of [controller.position]",
        unit="m/s^2",
        internal=True,
    )
    min_specific_thrust_m_s2: Positive = param(
        2.0, "lower |a_c| limit: keeps away from the T = 0 singularity", unit="m/s^2"
    )


# -- attitude loop ------------------------------------------------------------------------------
@schema(ControllerConfigError, "controller.attitude")
class AttitudeConfig:
    """Thrust filter eq. (9), reduced-attitude reference model eqs. (10)-(11), backstepping
    eq. (12)."""

    K_t: PositiveVec3 = param(
        (4.0, 4.0, 4.0), "thrust-vector gain of eq. (12) (Table 1)", unit="1/s"
    )
    K_omega: PositiveVec3 = param((20.0, 20.0, 5.0), "rate gain of eq. (12) (Table 1)", unit="1/s")
    K_thrust_rad_s: Positive = param(15.0, "K of the thrust filter eq. (9)", unit="rad/s")
    ref_omega_n_rad_s: Positive = param(
        8.0,
        "natural frequency of the reference model eq. (10) (slower than tracking)",
        unit="rad/s",
    )
    ref_zeta: Positive = param(0.9, "damping ratio of the reference model eq. (10)")
    tau_min_m_s2: Positive = param(
        2.0, "T = 0 guard: the inverse of T_u uses max(tau, tau_min)", unit="m/s^2"
    )
    tau_max_m_s2: Positive = param(
        22.0,
        "upper bound of the allocated specific thrust; set from the vehicle by the "
        "controller, so not a key of [controller.attitude]",
        unit="m/s^2",
        internal=True,
    )
    max_rate_cmd_rad_s: Positive = param(
        6.0, "bound on omega_d x/y (keeps a bad estimate from flipping)", unit="rad/s"
    )
    # Motor lag in a spinning body: a moment commanded now is produced T_act later, when the
    # body has turned by r T_act about z; the produced (L, M) lag the demand by atan(r T_act).
    # Rotating the demand ahead by that angle removes the roll/pitch cross-coupling that
    # otherwise destabilises the loop in the fast spin after a rotor failure.
    spin_lag_T_s: NonNegative = param(
        0.08, "motor-lag compensation of the moment in a spin (0 disables)", unit="s"
    )
    literal_ref_sign: Flag = param(False, "literal paper: the sign of eq. (10) (errata tests only)")
    literal_td_in_u2: Flag = param(
        False, "literal paper: t_d instead of its derivative in u_2 of eq. (12) (errata tests only)"
    )
    literal_newton_units: Flag = param(
        False, "literal paper: thrust in newtons, not specific thrust (errata tests only)"
    )


# -- estimator ----------------------------------------------------------------------------------
def _number_or_vector(lo: int, hi: int):
    def check(value):
        if isinstance(value, list | tuple):
            if not lo <= len(value) <= hi:
                raise PydanticCustomError(
                    "config", f"must be a number or one per rotor ({lo} to {hi} numbers)"
                )
            return tuple(value)
        return value

    return BeforeValidator(check)


def _rotor_vector(value):
    """One number per rotor (MIN_ROTORS to MAX_ROTORS of them); the count is checked against
    the vehicle by `controller_config`."""
    if isinstance(value, list | tuple) and not MIN_ROTORS <= len(value) <= MAX_ROTORS:
        raise PydanticCustomError(
            "config", f"must be one number per rotor ({MIN_ROTORS} to {MAX_ROTORS} numbers)"
        )
    return value


LamInit = Annotated[Number | tuple[Number, ...], _number_or_vector(MIN_ROTORS, MAX_ROTORS)]
RotorVector = Annotated[tuple[Number, ...], BeforeValidator(_rotor_vector)]


@schema(EstimatorError, "estimator")
class EstimatorConfig:
    """Estimator parameters of eqs. (19)-(23) (SI units). Table 1 values where the paper gives
    them; docs/estimation.md explains each choice."""

    T_act_s: Positive | None = param(
        None,
        "actuator model time constant of the squared rotor speeds (absent: the vehicle's T_act_s)",
        unit="s",
    )
    T_f_s: Positive = param(
        0.05, "time constant of the low-pass filters on y and U, eq. (19)", unit="s"
    )
    filter_order: Integer = param(
        1, "identical first-order sections in the y and U filters (1: the paper's)", ge=1
    )
    p: Integer = param(10, "history stack size (recorded points)", ge=1)
    gain_mode: GainMode = param(
        "normalised",
        "normalised: gamma = gamma_0 / (dt_s tr H) in eq. (20) (errata 5); literal: "
        "gamma used directly (diverges with 0.1; errata test)",
    )
    gamma_0: Positive = param(
        0.1,
        "normalised gain: fraction of the gradient step along H / tr H per update (stable "
        "for < 2; 0.1 = Table 1)",
    )
    gamma: Positive = param(
        0.1, "literal gain of eq. (20) (gain_mode = literal only)", unit="1/(s (rad/s^2)^2)"
    )
    k_w: NonNegative = param(
        1.0, "gain on the null-space shaping term Q_xi w of eq. (20) (1: the paper's)", unit="1/s"
    )
    lambda_TH: NonNegative = param(0.6, "fault-detection threshold of sigma_i eq. (23)")
    max_age_s: Positive | None = param(
        1.5,
        "stored points older than this are replaced by the current point (errata 6); "
        "absent: no age limit",
        unit="s",
    )
    record_rule: RecordRule = param(
        "min_eig",
        "stack full: replace the point whose replacement maximises the smallest "
        "eigenvalue of H (min_eig, Chowdhary), minimises its condition number (condition), or "
        "the oldest (fifo)",
    )
    record_threshold: NonNegative = param(
        0.01,
        "novelty test: relative change of the filtered rotor speeds since the last recorded point",
    )
    record_min_interval_s: NonNegative = param(
        0.03, "minimum time between two recording attempts", unit="s"
    )
    band: tuple[Number, Number] = param((0.0, 1.0), "(low, high) clamp of lam_hat, low < high")
    min_thrust_ratio: NonNegative = param(
        0.3,
        "no recording and lam_hat frozen while the nominal thrust of U_f is below this "
        "fraction of m g",
    )
    min_trace_H: Positive = param(
        1e-6, "below this tr H the CL term is off (no information)", unit="(rad/s^2)^2"
    )
    y_weights: tuple[Positive, Positive, Positive, Positive] = param(
        (1.0, 1.0, 30.0, 10.0),
        "weights of the output rows (roll acc., pitch acc., yaw acc., "
        "f_z) in J_CL; (1, 1, 1, 1) = the paper",
    )
    include_current: Flag = param(True, "include the current point (y_f, U_f) in xi and H")
    rot_damping_N_m_s: NonNegativeVec3 = param(
        (0.0, 0.0, 0.0),
        "known linear rotational damping per body axis added back to y (the paper's model: 0)",
        unit="N m s/rad",
    )
    warmup_s: NonNegative = param(
        0.3, "after reset, the filters settle this long before anything is recorded", unit="s"
    )
    lam_hat_init: LamInit = param(1.0, "initial estimate: a number or 6 numbers, in band")
    gyro_range_rad_s: Positive = param(
        35.0, "IMU range: larger finite gyro inputs are clipped", unit="rad/s"
    )
    accel_range_m_s2: Positive = param(
        160.0, "IMU range: larger finite accelerometer inputs are clipped", unit="m/s^2"
    )

    @model_validator(mode="after")
    def _cross_checks(self):
        if self.gain_mode == "normalised" and self.gamma_0 >= 2.0:
            fail(
                ("gamma_0",),
                self.gamma_0,
                "must be < 2 (the normalised Euler step diverges beyond)",
            )
        lo, hi = self.band
        if not lo < hi:
            fail(("band",), self.band, "needs low < high")
        lam0 = self.lam_hat_init
        if any(not lo <= x <= hi for x in (lam0 if isinstance(lam0, tuple) else (lam0,))):
            fail(("lam_hat_init",), lam0, f"must lie in the band {self.band}")
        return self


# -- allocator options: each allocator is built from its schema object (its `Options`) ------------
Weights = tuple[Positive, Positive, Positive, Positive]
Fraction = Annotated[float, Strict(), Field(gt=0, lt=1)]


@schema(ControllerConfigError, "controller.allocator_options")
class WlsOptions:
    """Options of the `wls` allocator (active-set weighted least squares)."""

    gamma: Positive = param(1e6, "weight of the primary (virtual control) term")
    u_pref: RotorVector | None = param(
        None, "preferred command of the secondary term, one per rotor in [0, 1] (absent: hover)"
    )
    max_iter: Integer = param(20, "active-set iterations per call", ge=1)
    W: Weights = param(DEFAULT_W, "weights of the rows (T, L, M, N), Table 1")
    row_scaling: Flag = param(True, "scale the rows by the attainable range")

    @model_validator(mode="after")
    def _u_pref_in_box(self):
        if self.u_pref is not None and not all(0.0 <= x <= 1.0 for x in self.u_pref):
            fail(("u_pref",), self.u_pref, "must lie in [0, 1]")
        return self


@schema(ControllerConfigError, "controller.allocator_options")
class PaperOptions:
    """Options of the `paper` allocator (Fig. 5: gradient steps with line search on eq. (17))."""

    k_max: Integer = param(5, "outer iterations (0: the warm start as is)", ge=0)
    i_max: Integer = param(30, "line-search trials per iteration", ge=1)
    eps: Positive = param(10.0, "initial step length")
    alpha: Fraction = param(0.5, "step reduction factor of the line search")
    c: Fraction = param(0.3, "Armijo constant")
    mu: Positive = param(DEFAULT_MU, "barrier weight of eq. (17) (Table 1)")
    W: Weights = param(DEFAULT_W, "weights of the rows (T, L, M, N), Table 1")
    row_scaling: Flag = param(True, "scale the rows by the attainable range")
    margin: Number = param(1e-3, "warm starts are moved this far inside the box", gt=0, lt=0.5)
    g_tol: NonNegative = param(0.0, "stop when ||grad J|| <= g_tol (0: Fig. 5, no stop)")


@schema(ControllerConfigError, "controller.allocator_options")
class NewtonOptions:
    """Options of the `newton` allocator (damped Newton on eq. (17))."""

    max_iter: Integer = param(10, "Newton iterations per call", ge=1)
    tol: Positive = param(1e-14, "stop on the Newton decrement of J")
    mu: Positive = param(DEFAULT_MU, "barrier weight of eq. (17) (Table 1)")
    W: Weights = param(DEFAULT_W, "weights of the rows (T, L, M, N), Table 1")
    row_scaling: Flag = param(True, "scale the rows by the attainable range")
    margin: Number = param(1e-3, "warm starts are moved this far inside the box", gt=0, lt=0.5)
    tau: Fraction = param(0.9, "fraction to the boundary of each step")


@schema(ControllerConfigError, "controller.allocator_options")
class PinvOptions:
    """Options of the `pinv` allocator (pseudo-inverse, then clipping)."""

    rcond: Fraction = param(1e-10, "relative cut-off of numpy.linalg.pinv (rank-deficient path)")
    W: Weights = param(DEFAULT_W, "weights used by the shared helpers (the pinv is unweighted)")
    row_scaling: Flag = param(True, "scale the rows by the attainable range")


ALLOCATOR_OPTIONS = {
    "paper": PaperOptions,
    "newton": NewtonOptions,
    "wls": WlsOptions,
    "pinv": PinvOptions,
}  # in ALLOCATOR_NAMES' order (a test checks it)


# Set by the controller from the vehicle (Controller.__init__), refused in a [controller] table.
COMPUTED = (("position", "max_specific_thrust_m_s2"), ("attitude", "tau_max_m_s2"))


# -- the answer to lost sensors ---------------------------------------------------------------
@schema(ControllerConfigError, "controller.sensor_loss")
class SensorLossConfig:
    """What the controller does without a GPS fix (docs/navigation.md, "Sensor faults"): it holds
    altitude on the barometer and attitude on the IMU, dead-reckons horizontally (or holds level
    without any fix yet), and after `land_after_s` descends and lands. Position resets (a
    returning fix that disagrees, a re-initialisation) are slewed, not jumped."""

    land_after_s: Positive = param(
        15.0,
        "no fused fix for this long (lost, rejected or never there): descend and land",
        unit="s",
    )
    land_speed_m_s: Positive = param(
        LAND_SPEED_M_S, "descent rate (PX4 MPC_LAND_SPEED)", unit="m/s", le=3
    )
    landed_after_s: Positive = param(
        1.0,
        "land detector: reference >= 1 m below the estimate and |v_d| < 0.2 m/s for this long "
        "-> motors off",
        unit="s",
    )
    reset_slew_time_s: Positive = param(
        2.0, "a position reset is removed from the loop's input with this time constant", unit="s"
    )
    reset_slew_speed_m_s: Positive = param(
        0.5, "... at most this fast (bounds the tilt it causes)", unit="m/s"
    )
    baro_timeout_s: Positive = param(
        0.5, "no barometer reading for this long: reported, altitude on GPS alone", unit="s"
    )


# -- two IMUs and a vote (docs/failsafes.md, "IMU voting") -----------------------------------------
@schema(ControllerConfigError, "controller.imu_vote")
class ImuVoteConfig:
    """The vote between IMU 0 (HIGHRES_IMU id 0) and IMU 1 (id 1), `hexftc.control.imu_vote`:
    the primary is flown while healthy; a stale, silent or inconsistent one is found by PX4's
    checks (DataValidator staleness and timeout, the EKF2 selector's accumulated
    inconsistency), told apart by each IMU's residual against the AHRS attitude (gyro) and GPS
    velocity (accelerometer), and the healthy one is flown; both faulty, or a disagreement the
    references cannot attribute: the best guess is flown and the vehicle lands."""

    enabled: Flag = param(
        True, "vote (false: fly IMU 0 alone, unchecked, as with one IMU before the vote)"
    )
    stale_samples: Integer = param(
        20,
        "an IMU whose six values repeat bit for bit this many samples in a row while the "
        "other's change is stale (PX4 DataValidator: 100 equal axis values)",
        ge=2,
        le=100000,
    )
    timeout_s: Positive = param(
        0.05, "IMU 1 heard once, then silent this long: timed out (PX4: 40 ms)", unit="s", le=10
    )
    inconsistency_tau_s: Positive = param(
        0.03, "low-pass time constant of the squared difference of the two IMUs", unit="s", le=10
    )
    gyro_rate_threshold_rad_s: Positive = param(
        0.1,
        "an RMS gyro difference (or a gyro's residual against the AHRS) above this "
        "accumulates (PX4 EKF2_SEL_IMU_RAT: 7 deg/s on the difference to the mean)",
        unit="rad/s",
        le=10,
    )
    gyro_angle_threshold_rad: Positive = param(
        0.05,
        "... (excess x time) beyond this: a gyro fault (PX4 EKF2_SEL_IMU_ANG: 15 deg)",
        unit="rad",
        le=10,
    )
    accel_threshold_m_s2: Positive = param(
        1.0,
        "an RMS accelerometer difference (or an accelerometer's residual against GPS "
        "velocity) above this accumulates (PX4 EKF2_SEL_IMU_ACC: 1 m/s^2 to the mean)",
        unit="m/s^2",
        le=100,
    )
    accel_velocity_threshold_m_s: Positive = param(
        0.3,
        "... (excess x time) beyond this: an accelerometer fault (PX4 EKF2_SEL_IMU_VEL: 2 m/s)",
        unit="m/s",
        le=100,
    )
    gyro_reference_tau_s: Positive = param(
        1.0,
        "low-pass time constant of each gyro's residual against the AHRS rate (its noise: "
        "the AHRS angle noise / tau)",
        unit="s",
        le=60,
    )
    accel_reference_tau_s: Positive = param(
        1.0,
        "... of each accelerometer's residual against GPS velocity (noise: the GPS velocity "
        "noise / tau)",
        unit="s",
        le=60,
    )
    isolate_ratio: Number = param(
        0.5,
        "a disagreement is put on IMU i when the references give it this share of it "
        "(s = (e0 + e1).D / |D|^2 beyond +-ratio: 0.5 = 75 % of D)",
        gt=0,
        lt=1,
    )
    isolate_timeout_s: Positive = param(
        1.0,
        "a disagreement not attributed for this long: 'cannot tell', land on the one flown",
        unit="s",
        le=60,
    )
    recover_s: Positive = param(
        5.0,
        "a failed IMU passing every check this long is a healthy standby again (flown again "
        "only if the one in use fails: PX4 lowers a failed sensor's priority)",
        unit="s",
        le=3600,
    )


# -- the controller -----------------------------------------------------------------------------
@schema(ControllerConfigError, "controller")
class ControllerConfig:
    """The controller's settings: a scenario's `[controller]` table, nested tables for the
    loops, the estimator and the navigation filter."""

    dt_s: Number = param(0.003, "control period", unit="s", ge=0.0005, le=0.05)
    allocator: AllocatorName = param(
        DEFAULT_ALLOCATOR, "control allocation method (docs/allocation.md)"
    )
    allocator_options: dict[str, Any] = param(
        default_factory=dict,
        description="keyword options of the chosen allocator (tables below); only the keys "
        "given are passed, the others keep the allocator's defaults",
    )
    nss: Flag = param(
        True, "null-space shaping eqs. (21)-(23) in the estimator that drives the allocator"
    )
    shadow_estimator: Flag = param(
        False, "run the other NSS setting alongside (Fig. 6 from one run)"
    )
    estimator_mode: EstimatorMode = param(
        "adaptive",
        "what drives the allocation: the estimate (adaptive), the true effectiveness from the "
        "in-process loop (oracle: perfect fault detection; flies as nominal over MAVLink) or "
        "lam_hat held at 1 (nominal)",
    )
    position: PositionConfig = param(
        default_factory=PositionConfig, description="position loop eqs. (6)-(7) (table below)"
    )
    attitude: AttitudeConfig = param(
        default_factory=AttitudeConfig, description="attitude loop eqs. (9)-(12) (table below)"
    )
    estimator: EstimatorConfig = param(
        default_factory=EstimatorConfig,
        description="effectiveness estimator eqs. (19)-(23) (table below)",
    )
    navigation: NavConfig = param(
        default_factory=NavConfig, description="navigation filter (table below)"
    )
    sensor_loss: SensorLossConfig = param(
        default_factory=SensorLossConfig,
        description="the answer to a lost GPS fix or barometer: altitude hold on the barometer, "
        "landing (table below)",
    )
    imu_vote: ImuVoteConfig = param(
        default_factory=ImuVoteConfig,
        description="two IMUs: which one is flown, when one is failed, the failsafe when both "
        "are (docs/failsafes.md, IMU voting)",
    )

    @model_validator(mode="before")
    @classmethod
    def _no_computed_limits(cls, data):
        """A table may not set what the controller computes from the vehicle (it would be
        overwritten without a word)."""
        if isinstance(data, dict):
            for section, key in COMPUTED:
                table = data.get(section)
                if isinstance(table, dict) and key in table:
                    fail(
                        (section, key),
                        table[key],
                        "is set from the vehicle by the controller (90 % of full thrust); "
                        "not a setting",
                    )
        return data

    def settings(self) -> dict:
        """The configuration as the data of a `[controller]` table (JSON types), without what
        the controller computes from the vehicle: `controller_config` accepts it back."""
        data = dataclasses.asdict(self)
        for section, key in COMPUTED:
            data[section].pop(key, None)
        return data

    @model_validator(mode="after")
    def _allocator_options(self):
        cls = ALLOCATOR_OPTIONS[self.allocator]
        try:
            opts = adapter(cls).validate_python(self.allocator_options)
        except ValidationError as exc:
            nest(exc, cls, ("allocator_options",))
        given = {k: getattr(opts, k) for k in self.allocator_options}
        object.__setattr__(self, "allocator_options", given)
        return self


def controller_config(scenario, overrides: dict | None = None) -> ControllerConfig:
    """The scenario's `[controller]` table, then the non-None `overrides` on top (CLI flags),
    validated. Raises ControllerConfigError, one line naming the setting (`controller.x = v:
    why`). `hexftc sim`, `hexftc launch` (before it starts any process) and the companion call
    it; the plant side never imports it."""
    merged = dict(getattr(scenario, "controller", {}) or {})
    merged.update({k: v for k, v in (overrides or {}).items() if v is not None})
    cfg = validate(ControllerConfig, merged)
    vehicle = getattr(scenario, "vehicle", None)
    if vehicle is not None:
        check_rotor_count(cfg, vehicle.n_rotors)
    return cfg


def check_rotor_count(cfg: ControllerConfig, n_rotors: int) -> None:
    """The per-rotor settings (estimator.lam_hat_init, allocator_options.u_pref) have one
    value per rotor of the vehicle; ControllerConfigError (one line) otherwise."""
    lam0 = cfg.estimator.lam_hat_init
    if isinstance(lam0, tuple) and len(lam0) != n_rotors:
        raise ControllerConfigError(
            f"controller.estimator.lam_hat_init = {list(lam0)!r}: must be a number or "
            f"{n_rotors} numbers (the vehicle's rotors)"
        )
    u_pref = cfg.allocator_options.get("u_pref")
    if u_pref is not None and len(u_pref) != n_rotors:
        raise ControllerConfigError(
            f"controller.allocator_options.u_pref = {list(u_pref)!r}: must be {n_rotors} "
            "numbers (the vehicle's rotors)"
        )


__all__ = [
    "ALLOCATOR_NAMES",
    "ALLOCATOR_OPTIONS",
    "DEFAULT_ALLOCATOR",
    "DEFAULT_MU",
    "DEFAULT_W",
    "ESTIMATOR_MODES",
    "GAIN_MODES",
    "ImuVoteConfig",
    "RECORD_RULES",
    "AllocatorName",
    "EstimatorMode",
    "AttitudeConfig",
    "ControllerConfig",
    "ControllerConfigError",
    "EstimatorConfig",
    "EstimatorError",
    "NavConfig",
    "NavConfigError",
    "NewtonOptions",
    "PaperOptions",
    "PinvOptions",
    "PositionConfig",
    "SensorLossConfig",
    "WlsOptions",
    "controller_config",
]
