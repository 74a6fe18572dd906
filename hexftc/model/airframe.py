"""The airframe as data: rotors (position, thrust axis, spin direction, own constants), the
shipped airframe files, and the effectiveness they make (docs/airframes.md).

A vehicle (`hexftc.model.vehicle.Vehicle`) is a list of `Rotor`s plus mass, inertia and the
shared rotor constants. This module holds what is per rotor and the pure functions that turn
the rotors into geometry and effectiveness; it imports nothing of the project but the schema
base, so both sides read it.

Conventions (PX4's control allocator, `ActuatorEffectivenessRotors`):
- body FRD: x forward, y right, z down; positions from the centre of mass, m;
- rotors numbered 1..N in file order;
- thrust axis a: the direction of the rotor's force on the body, a unit vector (normalised
  here, as PX4 does); a lifting rotor points up, a_z < 0; default (0, 0, -1);
- spin direction seen from above: the drag moment on the body is -k_M k_T u a for a "ccw" rotor
  and +k_M k_T u a for a "cw" one (PX4: CA_ROTORn_KM > 0 for CCW). For a = (0, 0, -1) a CCW
  rotor gives +N (yaw to the right, clockwise seen from above), as rotors 2, 4, 6 of the paper's
  Firefly (+k_M in eq. (5)).

Effectiveness per squared rotor speed u_i = omega_i^2 ((rad/s)^2), column i:
force F_i = k_T,i a_i, moment M_i = k_T,i (p_i x a_i) - k_T,i k_M,i s_i a_i with s_i = +1 (ccw),
-1 (cw): the 6xN `wrench` (Fx, Fy, Fz, L, M, N). The paper's B_nu_omega eq. (5) is its rows
(T = -Fz, L, M, N).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, Strict, model_validator

from hexftc.model.config import ConfigError, Number, fail, param, schema

AIRFRAME_DIR = Path(__file__).resolve().parent / "airframes"
MIN_ROTORS, MAX_ROTORS = 4, 12
MAX_FILE_BYTES = 1 << 20
MAX_OFFSET_M = 10.0  # |x|, |y|, |z| of a hub, m
AXIS_MIN_NORM = 1e-6  # a thrust axis shorter than this is "zero"
# Two rotors collide when their discs (radius rotor_radius_m, taken in the body x-y plane)
# overlap in plan view and their hubs are closer than this fraction of the radius in height:
# coaxial rotors need at least that gap.
COAXIAL_MIN_GAP_RADII = 0.25
ZERO_EPS = 1e-15  # effectiveness entries below this are rounding noise (cos 90 deg): set to 0

Offset = Annotated[float, Strict(), Field(ge=-MAX_OFFSET_M, le=MAX_OFFSET_M)]
AxisComponent = Annotated[float, Strict(), Field(ge=-100.0, le=100.0)]
PositiveOrAbsent = Annotated[float, Strict(), Field(gt=0)] | None
NonNegativeOrAbsent = Annotated[float, Strict(), Field(ge=0)] | None


class AirframeError(ConfigError):
    """An airframe file cannot be found or read; the message is one line."""


@schema(ConfigError)
class Rotor:
    """One rotor ([[rotors]] of an airframe file, [[vehicle.rotors]] of a scenario): where it
    is, where it pushes, which way it spins, and its own constants where they differ from the
    vehicle's shared ones. Position: `position_m`, or `azimuth_deg` (and `z_m`) at the
    vehicle's `arm_length_m`."""

    direction: Literal["ccw", "cw"] = param(
        description='spin seen from above: "ccw" (drag moment +N on an upright rotor, PX4 '
        'KM > 0) or "cw"'
    )
    position_m: tuple[Offset, Offset, Offset] | None = param(
        None, "hub position from the centre of mass, body FRD (z down)", unit="m"
    )
    azimuth_deg: Number | None = param(
        None,
        "instead of position_m: the hub at arm_length_m, this angle from body x towards body y "
        "(clockwise seen from above; 90 = right)",
        unit="deg",
        ge=-360,
        le=360,
    )
    z_m: Offset | None = param(
        None,
        "with azimuth_deg: hub height, body z (down; a lower coaxial rotor has z > 0)",
        unit="m",
    )
    axis: tuple[AxisComponent, AxisComponent, AxisComponent] = param(
        (0.0, 0.0, -1.0),
        "thrust direction, body FRD, normalised (PX4 CA_ROTORn_AX/AY/AZ); must point up (z < 0)",
    )
    k_T_N_s2: PositiveOrAbsent = param(
        None, "own thrust per squared speed (absent: the vehicle's k_T_N_s2)", unit="N/(rad/s)^2"
    )
    k_M_m: PositiveOrAbsent = param(
        None, "own drag-moment to thrust ratio (absent: the vehicle's k_M_m)", unit="m"
    )
    omega_min_rad_s: NonNegativeOrAbsent = param(
        None, "own idle speed (absent: the vehicle's)", unit="rad/s"
    )
    omega_max_rad_s: PositiveOrAbsent = param(
        None, "own maximum speed (absent: the vehicle's)", unit="rad/s"
    )
    T_act_s: PositiveOrAbsent = param(
        None, "own motor time constant (absent: the vehicle's T_act_s)", unit="s"
    )

    @model_validator(mode="after")
    def _where(self):
        if (self.position_m is None) == (self.azimuth_deg is None):
            fail(("position_m",), self.position_m, "give exactly one of position_m, azimuth_deg")
        if self.z_m is not None and self.azimuth_deg is None:
            fail(("z_m",), self.z_m, "only with azimuth_deg (position_m has its own z)")
        norm = math.sqrt(sum(a * a for a in self.axis))
        if norm < AXIS_MIN_NORM:
            fail(("axis",), list(self.axis), "must not be zero")
        if not self.axis[2] < 0.0:
            fail(("axis",), list(self.axis), "must point up (z < 0 in body FRD): a lifting rotor")
        return self


# -- geometry and effectiveness ------------------------------------------------------------------
def rotor_positions(rotors, arm_length_m: float) -> np.ndarray:
    """(N, 3) hub positions, body FRD, m. Azimuth rotors: (l cos az, l sin az, z_m), computed
    as one numpy array (the Firefly's positions bit for bit as before airframes were data)."""
    n = len(rotors)
    pos = np.zeros((n, 3))
    idx = [i for i, r in enumerate(rotors) if r.azimuth_deg is not None]
    if idx:
        az = np.radians([rotors[i].azimuth_deg for i in idx])
        z = np.array([rotors[i].z_m or 0.0 for i in idx])
        pos[idx] = np.stack([arm_length_m * np.cos(az), arm_length_m * np.sin(az), z], axis=1)
    for i, r in enumerate(rotors):
        if r.position_m is not None:
            pos[i] = r.position_m
    return pos


def rotor_axes(rotors) -> np.ndarray:
    """(N, 3) unit thrust axes, body FRD (normalised as PX4 does; (0, 0, -1) stays exact)."""
    a = np.array([r.axis for r in rotors], dtype=float)
    return a / np.sqrt(np.sum(a * a, axis=1))[:, None]


def spin_sign(rotors) -> np.ndarray:
    """(N,) +1 for "ccw", -1 for "cw": the sign of an upright rotor's drag moment about body z."""
    return np.array([1.0 if r.direction == "ccw" else -1.0 for r in rotors])


def wrench_effectiveness(pos, axes, k_T, k_M_signed) -> np.ndarray:
    """The 6xN effectiveness per squared speed: rows Fx, Fy, Fz (N), L, M, N (N m); columns the
    rotors. PX4's computeEffectivenessMatrix: force = ct a, moment = ct (p x a) - ct km a, with
    ct = k_T (N per (rad/s)^2) and km = s k_M (m, signed by the spin direction)."""
    p, a = np.asarray(pos, dtype=float), np.asarray(axes, dtype=float)
    kT, km = np.asarray(k_T, dtype=float), np.asarray(k_M_signed, dtype=float)
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    drag = kT * km  # ct km
    W = np.empty((6, len(kT)))
    W[0], W[1], W[2] = kT * ax, kT * ay, kT * az
    W[3] = kT * (py * az - pz * ay) - drag * ax  # ct (p x a) - ct km a
    W[4] = kT * (pz * ax - px * az) - drag * ay
    W[5] = kT * (px * ay - py * ax) - drag * az
    W[np.abs(W) < ZERO_EPS] = 0.0
    return W


def first_overlap(pos, radius_m: float):
    """(i, j, plan distance, height difference) of the first pair of rotors (i < j) whose discs
    collide, else None. Discs of radius `radius_m` in the body x-y plane collide when they
    overlap in plan view (hub distance < 2 r) and the hubs are closer than
    COAXIAL_MIN_GAP_RADII r in height."""
    p = np.asarray(pos, dtype=float)
    gap = COAXIAL_MIN_GAP_RADII * radius_m
    for j in range(len(p)):
        for i in range(j):
            dxy = float(math.hypot(p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]))
            dz = float(abs(p[j, 2] - p[i, 2]))
            if dxy < 2.0 * radius_m and dz < gap:
                return i, j, dxy, dz
    return None


# -- shipped airframes and airframe files ----------------------------------------------------------
def shipped_airframes() -> tuple[str, ...]:
    """Names of the airframes shipped in hexftc/model/airframes/ (file stems), sorted."""
    return tuple(sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml")))


def is_name(text: str) -> bool:
    """A shipped airframe's name (no path separator, no .toml suffix), not a path."""
    return "/" not in text and "\\" not in text and not text.endswith(".toml")


def airframe_path(airframe: str, base_dir=None) -> Path:
    """The file of `airframe`: a shipped name, or a path (relative to `base_dir`, else to the
    working directory). Raises AirframeError for an unknown name."""
    if is_name(airframe):
        p = AIRFRAME_DIR / f"{airframe}.toml"
        if not p.is_file():
            known = ", ".join(shipped_airframes())
            raise AirframeError(f"unknown airframe (shipped: {known}; or a path to a .toml file)")
        return p
    p = Path(airframe).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    return p.resolve()


def read_table(path: Path) -> dict:
    """The TOML table of an airframe file; AirframeError (one line) if it cannot be read."""
    try:
        with Path(path).open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise AirframeError(f"{path}: cannot read: {e.strerror or e}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise AirframeError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not an airframe")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise AirframeError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise AirframeError(f"{path}: not valid TOML: {e}") from None
    if "airframe" in data:
        raise AirframeError(
            f"{path}: airframe = {data['airframe']!r}: an airframe file cannot name another one"
        )
    return data
