"""The plant's PARAM protocol (component 1): simulated faults and navigator settings.

- `SIM_MOT1_EFF` .. `SIM_MOTN_EFF` (ours; N the vehicle's rotors): rotor effectiveness
  lambda_i (the airframe's numbering), 0..1.
- `SIM_ENGINE_FAIL` / `SIM_ENGINE_MUL` (ArduPilot SITL's convention, as its parameter docs
  say: "mask of motors which SIM_ENGINE_MUL will be applied to" / "engine failure thrust
  scaler"): bit k is ArduPilot's servo output k+1, i.e. motor k+1 of its X frame of N rotors
  (quad, hexa, octa X), which sits where our rotor `engine_order[k]` sits
  (`sitl.ardupilot.frames.engine_order`; the Firefly: ArduPilot MOT_1 at +90 deg is our rotor
  2, ...; airframes off those angles: our own order). Bits N.. are refused. Setting either
  applies lambda = SIM_ENGINE_MUL to the motors of the mask and restores lambda = 1 on motors
  that leave it. The mask is a REAL32 holding an integer (every parameter here is REAL32:
  AUTOPILOT_VERSION says PARAM_FLOAT, no integer encodings).
- navigator settings under the PX4 names (MIS_TAKEOFF_ALT, MPC_XY_CRUISE, ...): the fields of
  the scenario's `[navigator]` (`NavSettings`), within the ranges its schema declares.

A set outside the range is refused: answered with the value in force (as PX4) and a STATUSTEXT.
"""

from __future__ import annotations

import dataclasses
import math

from hexftc.link import wire
from hexftc.model.config import bounds
from hexftc.scenario.config import NavSettings
from sitl.ardupilot.frames import engine_order

m2 = wire.mavlink2
# PX4 parameter name -> NavSettings field (the range is the schema's)
NAV_PARAMS = (
    ("MIS_TAKEOFF_ALT", "takeoff_alt_m"),
    ("MPC_XY_CRUISE", "cruise_speed_m_s"),
    ("MPC_TKO_SPEED", "climb_speed_m_s"),
    ("MPC_LAND_SPEED", "land_speed_m_s"),
    ("NAV_ACC_RAD", "acceptance_radius_m"),
    ("RTL_RETURN_ALT", "rtl_alt_m"),
    ("COM_DISARM_LAND", "disarm_after_land_s"),
)


class PlantParams:
    """PARAM_REQUEST_LIST / _READ / PARAM_SET of a `PlantNode`."""

    def __init__(self, node) -> None:
        self.node = node
        self.engine_mul = 1.0
        self.engine_fail = 0
        n = self.n_rotors = int(getattr(node, "n_rotors", 6))
        vehicle = getattr(node.plant, "vehicle", None)
        # ArduPilot motor k + 1 -> our rotor (a stand-in plant without a vehicle: our order)
        self.engine_order = engine_order(vehicle) if vehicle is not None else tuple(range(1, n + 1))
        self.table: list[tuple] = []  # (name, get, set, lo, hi)
        for i in range(n):
            self.table.append(
                (
                    f"SIM_MOT{i + 1}_EFF",
                    lambda i=i: float(node.plant.effectiveness[i]),
                    lambda v, i=i: node.set_rotor(i + 1, v, f"PARAM SIM_MOT{i + 1}_EFF"),
                    0.0,
                    1.0,
                )
            )
        self.table.append(
            (
                "SIM_ENGINE_FAIL",
                lambda: float(self.engine_fail),
                self._set_fail,
                0.0,
                float((1 << n) - 1),
            )  # fmt: skip
        )
        self.table.append(("SIM_ENGINE_MUL", lambda: self.engine_mul, self._set_mul, 0.0, 1.0))
        for name, attr in NAV_PARAMS:
            self.table.append(
                (
                    name,
                    lambda a=attr: float(getattr(node.navigator.settings, a)),
                    lambda v, a=attr: self._set_nav(a, v),
                    *bounds(NavSettings, attr),
                )
            )
        self.names = [row[0] for row in self.table]

    def handle(self, msg) -> None:
        node, t = self.node, msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            node.send_gcs([self.value(i) for i in range(len(self.table))])
        elif t == "PARAM_REQUEST_READ":
            i = self.index(msg.param_id, msg.param_index)
            if i is None:
                node.drop("unknown_param")
            else:
                node.send_gcs([self.value(i)])
        elif t == "PARAM_SET":
            self.param_set(msg)

    def param_set(self, msg) -> None:
        node = self.node
        i = self.index(msg.param_id, -1)
        if i is None:
            node.drop("unknown_param")
            return
        name, _get, put, lo, hi = self.table[i]
        v = float(msg.param_value)
        v = float(f"{v:.7g}") if math.isfinite(v) else v  # the REAL32's decimal value
        if name == "SIM_ENGINE_FAIL" and math.isfinite(v) and v != int(v):
            v = math.nan  # a mask is an integer
        if math.isfinite(v) and lo <= v <= hi:
            put(v)
            node.log_command(f"PARAM_SET {name} = {v:g}", msg)
        else:
            node.drop("bad_param_value")
            node.statustext(f"plant: {name} = {v!r} refused: must be in {lo:g}..{hi:g}")
        node.send_gcs([self.value(i)])  # the value now in force, as PX4 answers

    def index(self, param_id, index: int) -> int | None:
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        name = name.rstrip("\x00")
        if name in self.names:
            return self.names.index(name)
        if name == "" and 0 <= index < len(self.table):
            return index
        return None

    def value(self, i: int) -> bytes:
        node = self.node
        name, get, *_ = self.table[i]
        msg = node.mav.param_value_encode(
            name.encode(), float(get()), m2.MAV_PARAM_TYPE_REAL32, len(self.table), i
        )
        return node.pack(msg)

    def _set_nav(self, attr: str, v: float) -> None:
        nav = self.node.navigator
        nav.settings = dataclasses.replace(nav.settings, **{attr: v})

    # -- ArduPilot's engine failure ------------------------------------------------------------
    def _apply_engine(self, old_mask: int) -> None:
        node = self.node
        for k in range(1, self.n_rotors + 1):
            rotor, bit = self.engine_order[k - 1], 1 << (k - 1)
            if self.engine_fail & bit:
                node.set_rotor(rotor, self.engine_mul, f"SIM_ENGINE_FAIL bit {k - 1}")
            elif old_mask & bit:
                node.set_rotor(rotor, 1.0, f"SIM_ENGINE_FAIL bit {k - 1} cleared")

    def _set_fail(self, v: float) -> None:
        old, self.engine_fail = self.engine_fail, int(v)
        self._apply_engine(old)

    def _set_mul(self, v: float) -> None:
        self.engine_mul = float(v)
        self._apply_engine(self.engine_fail)
