"""The one vehicle model: geometry, mass properties, rotor constants and limits.

Plant (`sitl`) and controller (`hexftc`) both read a `Vehicle`; a scenario may override any field
(`Vehicle.from_overrides`). The class is a schema (`hexftc.model.config`): each field's unit,
range and description are in its declaration. Defaults are the AscTec Firefly as published in
RotorS' `firefly.xacro` (mass, arm, inertia, k_T, k_M, max speed); the idle speed and the
aerodynamic coefficients are our choices, documented per field.

Frames: body FRD. Rotor numbering as in the paper's Fig. 1 and B matrix eq. (5): rotor 1 front-right
(30 deg), then clockwise seen from above: 2 right, 3 rear-right, 4 rear-left, 5 left, 6 front-left.
Rotors 1, 3, 5 give yaw moment -k_M u, rotors 2, 4, 6 give +k_M u.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

import numpy as np
from pydantic import BeforeValidator, model_validator
from pydantic_core import PydanticCustomError

from hexftc.model.config import ConfigError, Number, Vec3, fail, param, schema

N_ROTORS = 6
G_M_S2 = 9.80665

# Rotor azimuth in the body x-y plane, measured from body x towards body y (FRD), deg.
ROTOR_AZIMUTH_DEG = (30.0, 90.0, 150.0, 210.0, 270.0, 330.0)
# Sign of each rotor's drag moment about body z (eq. 5, row N).
ROTOR_YAW_SIGN = (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0)


class VehicleError(ConfigError):
    """A vehicle field override is unknown or out of its valid range."""


def _diag3(a: float, b: float, c: float) -> tuple:
    return ((a, 0.0, 0.0), (0.0, b, 0.0), (0.0, 0.0, c))


def _inertia_input(value):
    """3 numbers (the diagonal) or a 3x3 matrix (nested lists, tuples or an array)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise PydanticCustomError("config", "must be 3 numbers (the diagonal) or a 3x3 matrix")
    if not any(isinstance(x, list | tuple) for x in value):
        return _diag3(*value)
    return value


Matrix3 = Annotated[tuple[Vec3, Vec3, Vec3], BeforeValidator(_inertia_input)]


@schema(VehicleError, "vehicle")
class Vehicle:
    """Hexacopter parameters (SI units). Derived matrices are computed once at construction."""

    mass_kg: Number = param(1.5, "vehicle mass", unit="kg", gt=0)
    arm_length_m: Number = param(0.215, "rotor arm length (hub to rotor axis)", unit="m", gt=0)
    inertia_kg_m2: Matrix3 = param(
        _diag3(0.0347563, 0.0458929, 0.0977),
        "inertia about the centre of mass, body FRD; 3 numbers (diagonal) or a symmetric "
        "positive definite 3x3 matrix",
        unit="kg m^2",
    )
    k_T_N_s2: Number = param(
        8.54858e-06, "thrust per squared rotor speed", unit="N/(rad/s)^2", gt=0
    )
    k_M_m: Number = param(0.016, "drag-moment to thrust ratio: k_M = k_M_m * k_T", unit="m", gt=0)
    omega_min_rad_s: Number = param(
        120.0,
        "idle (armed) rotor speed, ~1150 rpm; ESCs do not stop the rotor; < omega_max",
        unit="rad/s",
        ge=0,
    )
    omega_max_rad_s: Number = param(838.0, "maximum rotor speed", unit="rad/s", gt=0)
    T_act_s: Number = param(
        0.08, "first-order time constant of the squared rotor speed (Table 1)", unit="s", gt=0
    )
    # Aerodynamics (plant only). Rotor drag as in RotorS' motor model: each rotor feels
    # F = -k_D * omega_i * v_perp (hub air velocity perpendicular to the rotor axis). It yields
    # both translational drag and the yaw damping that makes a one-rotor failure settle into a
    # steady spin. RotorS' Firefly value is 8.06428e-05, which with the ~0.006 N m of yaw moment
    # left after a rotor failure would give a ~60 deg/s spin; 1.5e-05 gives a yaw damping of
    # ~0.0023 N m s/rad and a spin of the order of the paper's flight (see docs/plant.md).
    rotor_drag_k_D_N_s_m: Number = param(
        1.5e-05,
        "rotor drag F = -k_D omega_i v_perp (plant only; docs/plant.md)",
        unit="N s/m",
        ge=0,
    )
    body_drag_coeff_N_s2_m2: Number = param(
        0.04,
        "quadratic fuselage drag F = -c |v| v, c = Cd A rho / 2 (plant only)",
        unit="N s^2/m^2",
        ge=0,
    )
    rot_damping_N_m_s: Number = param(
        0.0005,
        "linear fuselage rotational damping about each body axis (plant only)",
        unit="N m s",
        ge=0,
    )

    @model_validator(mode="after")
    def _check_and_derive(self):
        if not self.omega_min_rad_s < self.omega_max_rad_s:
            fail(
                ("omega_min_rad_s",),
                self.omega_min_rad_s,
                f"must be < omega_max_rad_s = {self.omega_max_rad_s!r}",
            )
        J = np.array(self.inertia_kg_m2, dtype=float)
        if not np.allclose(J, J.T) or np.any(np.linalg.eigvalsh(J) <= 0):
            fail(
                ("inertia_kg_m2",),
                self.inertia_kg_m2,
                "must be a symmetric positive definite 3x3 matrix",
            )
        for k, v in _derive(self, J).items():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
            object.__setattr__(self, k, v)
        return self

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    # -- allocation helpers, eqs. (15)-(16) ----------------------------------------------------
    def nu_offset(self, lam) -> np.ndarray:
        """nu_offset = B_nu_omega Lambda u_min of eq. (16), (4,)."""
        return self.B_nu_omega @ (np.asarray(lam, dtype=float) * self.u_min)

    def u_bar_to_u(self, u_bar) -> np.ndarray:
        """Squared rotor speeds (rad/s)^2 from normalised commands, eq. (15)."""
        return self.u_min + (self.u_max - self.u_min) * np.asarray(u_bar, dtype=float)

    def u_to_u_bar(self, u) -> np.ndarray:
        """Inverse of eq. (15), not clipped."""
        return (np.asarray(u, dtype=float) - self.u_min) / (self.u_max - self.u_min)

    @property
    def hover_thrust_N(self) -> float:
        return self.mass_kg * G_M_S2


def _derive(v: Vehicle, J: np.ndarray) -> dict:
    kT, kM, l = v.k_T_N_s2, v.k_M_m * v.k_T_N_s2, v.arm_length_m
    az = np.radians(ROTOR_AZIMUTH_DEG)
    rotor_pos = np.stack([l * np.cos(az), l * np.sin(az), np.zeros(N_ROTORS)], axis=1)
    yaw_sign = np.array(ROTOR_YAW_SIGN)
    # eq. (5): thrust along -z_B, moment r_i x (0, 0, -k_T u_i) plus drag moment.
    B = np.zeros((4, N_ROTORS))
    B[0] = kT
    B[1] = -kT * rotor_pos[:, 1]
    B[2] = kT * rotor_pos[:, 0]
    B[3] = kM * yaw_sign
    B[np.abs(B) < 1e-15] = 0.0
    u_min = np.full(N_ROTORS, v.omega_min_rad_s**2)
    u_max = np.full(N_ROTORS, v.omega_max_rad_s**2)
    S = np.diag(u_max - u_min)  # eq. (16)
    omega_hover = math.sqrt(v.mass_kg * G_M_S2 / (N_ROTORS * kT))
    return {
        "k_M_N_m_s2": kM,
        "J": J.copy(),
        "J_inv": np.linalg.inv(J),
        "rotor_position_frd_m": rotor_pos,
        "rotor_yaw_sign": yaw_sign,
        "B_nu_omega": B,  # eq. (5), rows T, L, M, N; columns rotors 1..6
        "B_T_omega": B[:1].copy(),
        "B_M_omega": B[1:].copy(),
        "u_min": u_min,  # squared speeds, (rad/s)^2
        "u_max": u_max,
        "S": S,
        "B_bar": B @ S,  # eq. (16)
        "omega_hover_rad_s": omega_hover,
        "u_bar_hover": (omega_hover**2 - u_min[0]) / (u_max[0] - u_min[0]),
    }
