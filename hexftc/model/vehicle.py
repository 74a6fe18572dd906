"""The one vehicle model: rotors, mass properties, rotor constants and limits.

Plant (`sitl`) and controller (`hexftc`) both read a `Vehicle`; a scenario may override any field
(`Vehicle.from_overrides`). The class is a schema (`hexftc.model.config`): each field's unit,
range and description are in its declaration. A vehicle is a list of rotors
(`hexftc.model.airframe.Rotor`: position, thrust axis, spin direction, own constants) plus mass,
inertia and the shared rotor constants; `airframe = "NAME"` or `"path/to/file.toml"` starts
from an airframe file (docs/airframes.md), whose fields the given ones override. A built
vehicle holds every field, so `dataclasses.replace` never reads the file again (and replacing
`airframe` alone only relabels it: build `Vehicle(airframe=...)` to change airframes). Defaults are
the AscTec Firefly as published in RotorS' `firefly.xacro` (mass, arm, inertia, k_T, k_M, max
speed, rotor radius); the idle speed and the aerodynamic coefficients are our choices,
documented per field. `hexftc/model/airframes/firefly.toml` is the same vehicle as a file.

Frames: body FRD. The Firefly's rotor numbering as in the paper's Fig. 1 and B matrix eq. (5):
rotor 1 front-right (30 deg), then clockwise seen from above: 2 right, 3 rear-right,
4 rear-left, 5 left, 6 front-left. Rotors 1, 3, 5 spin clockwise seen from above and give yaw
moment -k_M u, rotors 2, 4, 6 counter-clockwise, +k_M u.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BeforeValidator, ValidationError, ValidationInfo, model_validator
from pydantic_core import ArgsKwargs, PydanticCustomError

from hexftc.model import airframe as af
from hexftc.model import jit
from hexftc.model.config import (
    ConfigError,
    Number,
    Text,
    Vec3,
    adapter,
    error_line,
    fail,
    param,
    schema,
)

G_M_S2 = 9.80665
# MAVLink's MAV_TYPE by rotor count (common dialect; other counts: GENERIC_MULTIROTOR)
MAV_TYPES = {
    4: "QUADROTOR", 6: "HEXAROTOR", 8: "OCTOROTOR", 10: "DECAROTOR", 12: "DODECAROTOR"
}  # fmt: skip


@functools.cache
def truth_layout(n_rotors: int):
    """The plant's trace row (`sitl.plant.Plant.trace_tuple`) for n_rotors rotors, read by name
    everywhere (`jit.slices`): p position NED (m), v velocity NED (m/s), q quaternion wxyz
    (body FRD -> NED), w body rates FRD (rad/s), lam effectiveness (N), rotor speeds (N, rad/s),
    nu nu_true (T N, L, M, N N m), wind NED (m/s)."""
    return jit.layout("PlantTruth", p=3, v=3, q=4, w=3, lam=n_rotors, rotor=n_rotors, nu=4, wind=3)


# The Firefly's rotors: azimuth in the body x-y plane, measured from body x towards body y
# (FRD), deg, and the sign of each rotor's drag moment about body z (eq. 5, row N): +1 for a
# rotor spinning counter-clockwise seen from above.
ROTOR_AZIMUTH_DEG = (30.0, 90.0, 150.0, 210.0, 270.0, 330.0)
ROTOR_YAW_SIGN = (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0)
FIREFLY_ROTORS = tuple(
    af.Rotor(azimuth_deg=a, direction="ccw" if s > 0 else "cw")
    for a, s in zip(ROTOR_AZIMUTH_DEG, ROTOR_YAW_SIGN, strict=True)
)
FIREFLY_DESCRIPTION = "AscTec Firefly hexacopter, PNPNPN (the paper's; RotorS firefly.xacro)"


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
    """Multirotor parameters (SI units). Derived matrices are computed once at construction."""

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
    # The airframe (docs/airframes.md).
    airframe: Text | None = param(
        None,
        'a shipped airframe ("quad_x", ...) or an airframe file (relative to the scenario); '
        "the other [vehicle] keys override the file's",
        min_length=1,
    )
    description: Text = param(FIREFLY_DESCRIPTION, "what the airframe is (free text)")
    rotors: tuple[af.Rotor, ...] = param(
        default_factory=lambda: FIREFLY_ROTORS,
        description=f"the rotors, numbered 1..N in this order ([[rotors]]; {af.MIN_ROTORS} to "
        f"{af.MAX_ROTORS}; table in docs/airframes.md)",
        shown_default="the Firefly's six",
    )
    rotor_radius_m: Number = param(
        0.1,
        "propeller radius (RotorS' Firefly): two rotors' discs must not collide "
        "(docs/airframes.md)",
        unit="m",
        gt=0,
    )

    @model_validator(mode="before")
    @classmethod
    def _from_airframe(cls, data, info: ValidationInfo):
        """`airframe` given: the file's fields, then the given ones over them."""
        kwargs = data.kwargs if isinstance(data, ArgsKwargs) else data
        if not isinstance(kwargs, dict) or kwargs.get("airframe") is None:
            return data
        if isinstance(data, ArgsKwargs) and data.args:
            return data  # positional fields: no file (the schema refuses the mix below)
        name = kwargs["airframe"]
        if not isinstance(name, str) or not name:
            return data  # the field's own validation says what is wrong
        if {f.name for f in dataclasses.fields(cls)} <= kwargs.keys():
            return data  # every field given (dataclasses.replace): the file adds nothing
        base_dir = (info.context or {}).get("base_dir") if info is not None else None
        try:
            path = af.airframe_path(name, base_dir)
            table = af.read_table(path)
        except af.AirframeError as e:
            fail(("airframe",), name, str(e))
        try:  # an airframe file is a complete, valid vehicle by itself
            adapter(cls).validate_python(table)
        except ValidationError as exc:
            fail(("airframe",), name, f"{path}: {error_line(exc, cls)}")
        merged = {**table, **kwargs, "airframe": name if af.is_name(name) else str(path)}
        return ArgsKwargs((), merged) if isinstance(data, ArgsKwargs) else merged

    @model_validator(mode="after")
    def _check_and_derive(self):
        if not self.omega_min_rad_s < self.omega_max_rad_s:
            fail(
                ("omega_min_rad_s",),
                self.omega_min_rad_s,
                f"must be < omega_max_rad_s = {self.omega_max_rad_s!r}",
            )
        _check_rotors(self)
        J = np.array(self.inertia_kg_m2, dtype=float)
        if not np.allclose(J, J.T) or np.any(np.linalg.eigvalsh(J) <= 0):
            fail(
                ("inertia_kg_m2",),
                self.inertia_kg_m2,
                "must be a symmetric positive definite 3x3 matrix",
            )
        derived = _derive(self, J)
        lift = float(derived["B_nu_omega"][0] @ derived["u_max"])  # all rotors at full speed
        if not lift > self.mass_kg * G_M_S2:
            fail(
                ("mass_kg",),
                self.mass_kg,
                f"the rotors lift at most {lift:.4g} N at full speed, not the weight m g = "
                f"{self.mass_kg * G_M_S2:.4g} N: it cannot fly",
            )
        for k, v in derived.items():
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

    @property
    def truth_layout(self):
        """The plant's trace row for this vehicle's rotor count (`truth_layout`)."""
        return truth_layout(self.n_rotors)

    @property
    def mav_type(self) -> str:
        """The MAVLink MAV_TYPE name of this rotor count (HEARTBEAT.type)."""
        return MAV_TYPES.get(self.n_rotors, "GENERIC_MULTIROTOR")

    @property
    def airframe_name(self) -> str:
        """A short name: the shipped airframe's, an airframe file's stem, "firefly" for the
        default, "inline" for rotors given in a scenario."""
        if self.airframe is None:
            return "firefly" if self.rotors == FIREFLY_ROTORS else "inline"
        return self.airframe if af.is_name(self.airframe) else Path(self.airframe).stem

    @property
    def kind(self) -> str:
        """What the vehicle is, for messages: "octorotor octo_x", "hexarotor firefly"."""
        t = MAV_TYPES.get(self.n_rotors)
        return f"{t.lower() if t else f'{self.n_rotors}-rotor'} {self.airframe_name}"


def _own(v: Vehicle, name: str) -> list[float]:
    """Per rotor: the rotor's own value of `name`, else the vehicle's."""
    shared = getattr(v, name)
    return [shared if getattr(r, name) is None else getattr(r, name) for r in v.rotors]


def _check_rotors(v: Vehicle) -> None:
    n = len(v.rotors)
    if not af.MIN_ROTORS <= n <= af.MAX_ROTORS:
        fail(
            ("rotors",), n, f"must be {af.MIN_ROTORS} to {af.MAX_ROTORS} rotors ([[rotors]] tables)"
        )
    lo, hi = _own(v, "omega_min_rad_s"), _own(v, "omega_max_rad_s")
    for i in range(n):
        if not lo[i] < hi[i]:
            fail(("rotors", i, "omega_min_rad_s"), lo[i], f"must be < omega_max_rad_s = {hi[i]!r}")
    pos = af.rotor_positions(v.rotors, v.arm_length_m)
    hit = af.first_overlap(pos, v.rotor_radius_m)
    if hit is not None:
        i, j, dxy, dz = hit
        fail(
            ("rotors", j),
            [round(float(x), 4) for x in pos[j]],
            f"rotor {j + 1} collides with rotor {i + 1}: hubs {dxy:.3g} m apart in plan view "
            f"(discs of radius rotor_radius_m = {v.rotor_radius_m:g} m need "
            f"{2 * v.rotor_radius_m:g} m) and {dz:.3g} m in height (coaxial rotors need "
            f"{af.COAXIAL_MIN_GAP_RADII * v.rotor_radius_m:g} m)",
        )


def _derive(v: Vehicle, J: np.ndarray) -> dict:
    n = len(v.rotors)
    kM = v.k_M_m * v.k_T_N_s2  # the shared drag-moment coefficient
    kT = np.array(_own(v, "k_T_N_s2"))
    k_M_m = np.array(_own(v, "k_M_m"))
    rotor_pos = af.rotor_positions(v.rotors, v.arm_length_m)
    axes = af.rotor_axes(v.rotors)
    yaw_sign = af.spin_sign(v.rotors)
    W = af.wrench_effectiveness(rotor_pos, axes, kT, k_M_m * yaw_sign)
    # eq. (5): thrust T = -F_z, moment r_i x (k_T a_i u_i) plus drag moment (rows L, M, N).
    B = np.vstack([-W[2], W[3:]])
    B[np.abs(B) < af.ZERO_EPS] = 0.0
    u_min = np.array([w**2 for w in _own(v, "omega_min_rad_s")])
    u_max = np.array([w**2 for w in _own(v, "omega_max_rad_s")])
    S = np.diag(u_max - u_min)  # eq. (16)
    # the common speed at which every rotor together gives T = m g
    omega_hover = math.sqrt(v.mass_kg * G_M_S2 / math.fsum(B[0]))
    return {
        "n_rotors": n,
        "k_M_N_m_s2": kM,
        "J": J.copy(),
        "J_inv": np.linalg.inv(J),
        "rotor_position_frd_m": rotor_pos,  # (N, 3)
        "rotor_axis_frd": axes,  # (N, 3), unit
        "rotor_yaw_sign": yaw_sign,  # +1 ccw, -1 cw
        "rotor_k_T_N_s2": kT,
        "rotor_k_M_N_m_s2": kT * k_M_m,
        "rotor_T_act_s": np.array(_own(v, "T_act_s")),
        "B_wrench_omega": W,  # (6, N): Fx, Fy, Fz, L, M, N per squared speed (PX4's)
        "B_nu_omega": B,  # eq. (5), rows T, L, M, N; columns rotors 1..N
        "B_T_omega": B[:1].copy(),
        "B_M_omega": B[1:].copy(),
        "u_min": u_min,  # squared speeds, (rad/s)^2
        "u_max": u_max,
        "S": S,
        "B_bar": B @ S,  # eq. (16)
        "omega_hover_rad_s": omega_hover,
        "u_bar_hover": (omega_hover**2 - u_min[0]) / (u_max[0] - u_min[0]),  # rotor 1's
        "u_bar_hover_rotors": (omega_hover**2 - u_min) / (u_max - u_min),
    }
