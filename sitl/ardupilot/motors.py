"""ArduPilot's motor pwm -> the plant's normalised command u_bar (eq. (15)), and the MOT_*
parameters that make ArduCopter's thrust model the plant's.

ArduCopter turns a motor's thrust demand t in [0, 1] into an actuator value: with its thrust
curve expo e (MOT_THST_EXPO) it solves t = (1 - e) s + e s^2 for s, then outputs
a = MOT_SPIN_MIN + (MOT_SPIN_MAX - MOT_SPIN_MIN) s and pwm = MOT_PWM_MIN + (MOT_PWM_MAX -
MOT_PWM_MIN) a. Armed on the ground it idles at a = MOT_SPIN_ARM; disarmed it sends
MOT_PWM_MIN.

Our ESC model: the pwm sets the rotor speed, linearly over ArduPilot's flight range,
    s = clip((a - MOT_SPIN_MIN) / (MOT_SPIN_MAX - MOT_SPIN_MIN), 0, 1)
    omega = omega_min + (omega_max - omega_min) s
(below MOT_SPIN_MIN, at ground idle and disarmed, the rotor runs at the plant's idle speed
omega_min, which the plant's motor model never goes below). The plant's motors are first order
on u = omega^2 with u_bar = (u - u_min) / (u_max - u_min) (eq. (15), unchanged), so
    u_bar = (1 - e) s + e s^2,   e = (omega_max - omega_min) / (omega_max + omega_min),
which is ArduPilot's own thrust curve: with MOT_THST_EXPO = e (0.7495 for the Firefly's 120 and
838 rad/s) ArduCopter's linearisation inverts the plant exactly, and its thrust demand t is
the plant's u_bar. Why speed and not u_bar linear in pwm: hobby ESCs command a speed (or a
voltage, which sets the speed), not a thrust, and ArduPilot's expo exists to undo the square
law; a thrust-linear ESC would be MOT_THST_EXPO = 0 and no real one. MOT_SPIN_MIN..MAX span the
plant's whole speed range, so ArduCopter has the same thrust authority as our controller
(u_bar 0..1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MotorOutput:
    """ArduPilot's motor output settings (written to its parameters) and the plant's rotor
    speed limits (rad/s, per rotor, our rotor order); `u_bar(pwm)` is the ESC model above."""

    omega_min_rad_s: tuple[float, ...]
    omega_max_rad_s: tuple[float, ...]
    pwm_min: float = 1000.0  # MOT_PWM_MIN (us)
    pwm_max: float = 2000.0  # MOT_PWM_MAX (us)
    spin_arm: float = 0.10  # MOT_SPIN_ARM (ArduPilot's default)
    spin_min: float = 0.15  # MOT_SPIN_MIN (default)
    spin_max: float = 0.95  # MOT_SPIN_MAX (default)

    def __post_init__(self) -> None:
        if not 0.0 <= self.spin_arm <= self.spin_min < self.spin_max <= 1.0:
            raise ValueError("need 0 <= MOT_SPIN_ARM <= MOT_SPIN_MIN < MOT_SPIN_MAX <= 1")
        if not self.pwm_min < self.pwm_max:
            raise ValueError("need MOT_PWM_MIN < MOT_PWM_MAX")
        lo, hi = np.asarray(self.omega_min_rad_s), np.asarray(self.omega_max_rad_s)
        if lo.shape != hi.shape or np.any(lo < 0) or np.any(hi <= lo):
            raise ValueError("need 0 <= omega_min < omega_max for every rotor")
        e = (hi - lo) / (hi + lo)
        object.__setattr__(self, "_e", tuple(float(x) for x in e))
        a0 = self.pwm_min + (self.pwm_max - self.pwm_min) * self.spin_min  # pwm at MOT_SPIN_MIN
        object.__setattr__(self, "_a0", a0)
        span = (self.pwm_max - self.pwm_min) * (self.spin_max - self.spin_min)
        object.__setattr__(self, "_inv_span", 1.0 / span)

    @classmethod
    def for_vehicle(cls, vehicle, **settings) -> MotorOutput:
        """The plant's speed limits from the vehicle's u_min, u_max (squared speeds)."""
        lo = tuple(float(math.sqrt(u)) for u in np.asarray(vehicle.u_min, dtype=float))
        hi = tuple(float(math.sqrt(u)) for u in np.asarray(vehicle.u_max, dtype=float))
        return cls(lo, hi, **settings)

    @property
    def thrust_expo(self) -> float:
        """MOT_THST_EXPO that linearises the plant: (omega_max - omega_min) / (omega_max +
        omega_min) of rotor 1 (ArduPilot has one expo for all motors)."""
        return self._e[0]

    def speed_fraction(self, pwm: float) -> float:
        """s in [0, 1]: the rotor's place between idle and full speed for a pwm (us)."""
        s = (pwm - self._a0) * self._inv_span
        return 0.0 if s < 0.0 else 1.0 if s > 1.0 else s

    def u_bar(self, pwm: float, rotor: int) -> float:
        """The plant's command of `rotor` (0-based, our order) for a pwm (us)."""
        s = self.speed_fraction(pwm)
        e = self._e[rotor]
        return (1.0 - e) * s + e * s * s

    def pwm_for_u_bar(self, u_bar: float, rotor: int = 0) -> float:
        """The inverse on the flight range: the pwm that gives u_bar in [0, 1] (tests, docs)."""
        e = self._e[rotor]
        s = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * u_bar)) / (2.0 * e) if e else u_bar
        return self._a0 + s / self._inv_span

    def parameters(self, hover_u_bar: float | None = None) -> dict[str, float]:
        """ArduPilot's MOT_* parameters for this output (MOT_THST_HOVER: the plant's hover
        u_bar, ArduCopter's starting estimate of the hover thrust, which it learns on)."""
        out = {
            "MOT_PWM_MIN": self.pwm_min,
            "MOT_PWM_MAX": self.pwm_max,
            "MOT_SPIN_ARM": self.spin_arm,
            "MOT_SPIN_MIN": self.spin_min,
            "MOT_SPIN_MAX": self.spin_max,
            "MOT_THST_EXPO": round(self.thrust_expo, 4),
        }
        if hover_u_bar is not None:
            out["MOT_THST_HOVER"] = round(float(hover_u_bar), 4)
        return out
