"""ArduPilot's multirotor frames as data, and the map from its motor outputs to our rotors.

ArduCopter mixes for a frame given by FRAME_CLASS and FRAME_TYPE. For the regular frames each
motor is an angle (degrees from the nose, clockwise seen from above: 90 = right, as our
`azimuth`) and a yaw factor: +1 for a propeller turning counter-clockwise seen from above
(its drag pushes the body clockwise: +N in body FRD, our rotor_yaw_sign +1), -1 for clockwise.
Motor k (1-based, the list order here) is ArduPilot's output SERVO k, so pwm[k - 1] of its
servo datagram. The tables restate AP_MotorsMatrix's setup_*_matrix for the listed frames;
H, V, Y6, coaxial and other raw-factor frames are not here (no airframe of ours is one).

`motor_map(frame, vehicle)` finds how the frame sits on an airframe: a yaw offset beta (the
frame's nose points at our azimuth beta) and, for each ArduPilot motor, the rotor at azimuth
angle + beta with the same spin. beta = 0 when the airframe is the frame (an airframe file
in ArduPilot's layout); the Firefly (PNPNPN: rotor 1 at 30 deg clockwise) is ArduPilot's Hexa
X turned by -60 deg: every Hexa X propeller turns the other way from the Firefly's at the
same place, and the Firefly turned by 60 deg matches it (docs/ardupilot.md). Offsets are tried
smallest first, ties towards negative. Pure: numbers and tuples only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CW, CCW = -1.0, 1.0
ANGLE_TOL_DEG = 0.5  # a rotor's azimuth matches a motor's angle (+ offset) to within this
RADIUS_REL_TOL = 0.01  # the frames are regular: every hub at the same distance, to 1 %


@dataclass(frozen=True)
class Frame:
    """One ArduPilot frame: its name, FRAME_CLASS and FRAME_TYPE, the heartbeat MAV_TYPE it
    reports, and its motors (angle deg, yaw factor), in ArduPilot's motor order."""

    name: str
    frame_class: int
    frame_type: int
    mav_type: int
    motors: tuple[tuple[float, float], ...]
    defaults_file: str | None = None  # ArduPilot's autotest defaults of the class, if any

    @property
    def n_motors(self) -> int:
        return len(self.motors)


# AP_MotorsMatrix::setup_quad_matrix / setup_hexa_matrix / setup_octa_matrix (PLUS = type 0,
# X = type 1); MAV_TYPE 2 quadrotor, 13 hexarotor, 14 octorotor.
FRAMES = (
    Frame("quad_plus", 1, 0, 2, ((90, CCW), (-90, CCW), (0, CW), (180, CW))),
    Frame("quad_x", 1, 1, 2, ((45, CCW), (-135, CCW), (-45, CW), (135, CW))),
    Frame(
        "hexa_plus",
        2,
        0,
        13,
        ((0, CW), (180, CCW), (-120, CW), (60, CCW), (-60, CCW), (120, CW)),
        "copter-hexa.parm",
    ),
    Frame(
        "hexa_x",
        2,
        1,
        13,
        ((90, CW), (-90, CCW), (-30, CW), (150, CCW), (30, CCW), (-150, CW)),
        "copter-hexa.parm",
    ),
    Frame(
        "octa_plus",
        3,
        0,
        14,
        ((0, CW), (180, CW), (45, CCW), (135, CCW), (-45, CCW), (-135, CCW), (-90, CW), (90, CW)),
        "copter-octa.parm",
    ),
    Frame(
        "octa_x",
        3,
        1,
        14,
        (
            (22.5, CW),
            (-157.5, CW),
            (67.5, CCW),
            (157.5, CCW),
            (-22.5, CCW),
            (-112.5, CCW),
            (-67.5, CW),
            (112.5, CW),
        ),
        "copter-octa.parm",
    ),
)
FRAMES_BY_NAME = {f.name: f for f in FRAMES}
# The frame each rotor count is flown as by default (ArduPilot's usual X layouts).
DEFAULT_FRAME = {4: "quad_x", 6: "hexa_x", 8: "octa_x"}


class FrameError(ValueError):
    """No ArduPilot frame fits the airframe (one line)."""


@dataclass(frozen=True)
class MotorMap:
    """ArduPilot motor k (1-based) drives our rotor `rotor_of_motor[k - 1]` (1-based); the
    frame's body x axis points at our azimuth `yaw_offset_deg` (body FRD, clockwise from our
    x seen from above), so a vector v in our body axes is Rz(-beta) v in ArduPilot's."""

    frame: Frame
    yaw_offset_deg: float
    rotor_of_motor: tuple[int, ...]

    @property
    def motor_of_rotor(self) -> tuple[int, ...]:
        """Our rotor i (1-based) is ArduPilot motor `motor_of_rotor[i - 1]` (1-based)."""
        out = [0] * len(self.rotor_of_motor)
        for k, r in enumerate(self.rotor_of_motor):
            out[r - 1] = k + 1
        return tuple(out)

    def as_dict(self) -> dict:
        return {
            "frame": self.frame.name,
            "FRAME_CLASS": self.frame.frame_class,
            "FRAME_TYPE": self.frame.frame_type,
            "yaw_offset_deg": self.yaw_offset_deg,
            "rotor_of_motor": list(self.rotor_of_motor),
        }


def wrap_deg(a: float) -> float:
    """a in (-180, 180]."""
    a = math.fmod(a, 360.0)
    if a > 180.0:
        a -= 360.0
    elif a <= -180.0:
        a += 360.0
    return a


def rotor_layout(vehicle) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(azimuth deg, hub distance m, spin +1 ccw / -1 cw) of each rotor of a vehicle, from its
    rotor positions (body FRD) and yaw signs."""
    pos = np.asarray(vehicle.rotor_position_frd_m, dtype=float)
    az = tuple(math.degrees(math.atan2(p[1], p[0])) for p in pos)
    r = tuple(math.hypot(p[0], p[1]) for p in pos)
    spin = tuple(1.0 if s > 0 else -1.0 for s in np.asarray(vehicle.rotor_yaw_sign, dtype=float))
    return az, r, spin


def layout_problem(vehicle) -> str | None:
    """Why no regular ArduPilot frame can fly this airframe's rotors (None: one may)."""
    pos = np.asarray(vehicle.rotor_position_frd_m, dtype=float)
    axes = getattr(vehicle, "rotor_axis_frd", None)
    if axes is not None and np.any(np.abs(np.asarray(axes)[:, :2]) > 1e-9):
        return "tilted rotor axes"
    if np.ptp(pos[:, 2]) > 1e-9:
        return "rotors at different heights (coaxial)"
    _, r, _ = rotor_layout(vehicle)
    if max(r) - min(r) > RADIUS_REL_TOL * max(r):
        return "hubs at different distances from the centre"
    return None


def motor_map(frame: Frame, vehicle) -> MotorMap | None:
    """How `frame` sits on the vehicle's rotors (docstring of the module), or None."""
    az, _, spin = rotor_layout(vehicle)
    n = len(az)
    if frame.n_motors != n or layout_problem(vehicle) is not None:
        return None
    a0 = frame.motors[0][0]
    offsets = sorted({round(wrap_deg(a - a0), 6) for a in az}, key=lambda b: (abs(b), b))
    for beta in offsets:
        rotors = []
        for angle, yaw in frame.motors:
            hit = [
                i
                for i in range(n)
                if abs(wrap_deg(az[i] - angle - beta)) < ANGLE_TOL_DEG and spin[i] == yaw
            ]
            if len(hit) != 1:
                break
            rotors.append(hit[0] + 1)
        if len(rotors) == n and len(set(rotors)) == n:
            return MotorMap(frame, float(beta) + 0.0, tuple(rotors))  # + 0.0: no -0.0
    return None


def engine_order(vehicle) -> tuple[int, ...]:
    """Our rotor (1-based) at the place of ArduPilot motor k (1-based, k - 1 the list index) of
    the default X frame of the vehicle's rotor count, matched by azimuth alone (spin ignored, as
    ArduPilot SITL's SIM_ENGINE_FAIL bit k - 1 names servo output k): the Firefly's (30 + 60 k
    deg) is (2, 5, 6, 3, 1, 4). An airframe with no such frame, or whose rotors are not at its
    angles, keeps its own order (1, 2, ..., N)."""
    az, _, _ = rotor_layout(vehicle)
    n = len(az)
    own = tuple(range(1, n + 1))
    if n not in DEFAULT_FRAME:
        return own
    out = []
    for angle, _yaw in FRAMES_BY_NAME[DEFAULT_FRAME[n]].motors:
        hit = [i + 1 for i in range(n) if abs(wrap_deg(az[i] - angle)) < ANGLE_TOL_DEG]
        if len(hit) != 1:
            return own
        out.append(hit[0])
    return tuple(out) if len(set(out)) == n else own


def frame_for(vehicle, name: str | None = None) -> MotorMap:
    """The motor map of frame `name` (default: DEFAULT_FRAME of the rotor count, else the first
    frame that fits) on the vehicle. FrameError (one line) when none fits."""
    n = len(vehicle.rotor_position_frd_m)
    if name is not None:
        if name not in FRAMES_BY_NAME:
            raise FrameError(f"frame {name!r}: unknown (known: {', '.join(FRAMES_BY_NAME)})")
        candidates = [FRAMES_BY_NAME[name]]
    else:
        first = [FRAMES_BY_NAME[DEFAULT_FRAME[n]]] if n in DEFAULT_FRAME else []
        candidates = first + [f for f in FRAMES if f not in first]
    why = layout_problem(vehicle)
    if why is not None:
        raise FrameError(f"no ArduPilot frame for this airframe: {why}")
    for f in candidates:
        m = motor_map(f, vehicle)
        if m is not None:
            return m
    tried = ", ".join(f.name for f in candidates)
    az, _, spin = rotor_layout(vehicle)
    rotors = ", ".join(
        f"{a:g} deg {'ccw' if s > 0 else 'cw'}" for a, s in zip(az, spin, strict=True)
    )
    raise FrameError(
        f"no ArduPilot frame ({tried}) has this airframe's {n} rotors ({rotors}) at its angles "
        "and spin directions"
    )
