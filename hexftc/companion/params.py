"""The companion's parameters (component 191): the controller's user-facing settings as
MAVLink PARAMs (REAL32; enumerations and switches as integer values), readable and settable
from a ground station. Ranges are the pydantic schemas' (hexftc.control.config): a set is
validated by building the new ControllerConfig, and a refusal names the field and the range
(STATUSTEXT) and is answered with the value in force, as PX4 answers.

In flight (the plant engaged) only the position loop's gains may change (applied at once, the
loop's state kept); the others change the estimator or the allocator and are refused unless
the vehicle is on the ground with the motors held (then the controller is rebuilt; its
navigation filter starts again from the next GPS fix). Docs: docs/mavlink.md.
"""

from __future__ import annotations

import dataclasses
import math

from hexftc.control.config import ALLOCATOR_NAMES, ControllerConfig, ControllerConfigError
from hexftc.link import wire
from hexftc.model import jit

m2 = wire.mavlink2


def _axes(section: str, key: str, horizontal: bool):
    """(get, set) of the N/E pair (horizontal) or the D entry of a per-axis gain."""

    def get(cfg):
        v = getattr(getattr(cfg, section), key)
        return float(v[0] if horizontal else v[2])

    def put(cfg, x):
        v = list(getattr(getattr(cfg, section), key))
        if horizontal:
            v[0] = v[1] = x
        else:
            v[2] = x
        return {section: {key: tuple(v)}}

    return get, put


def _scalar(section: str | None, key: str, cast=float):
    def get(cfg):
        obj = getattr(cfg, section) if section else cfg
        v = getattr(obj, key)
        return float(ALLOCATOR_NAMES.index(v)) if key == "allocator" else float(v)

    def put(cfg, x):
        if key == "allocator":
            i = int(x)
            val = ALLOCATOR_NAMES[i] if x == i and 0 <= i < len(ALLOCATOR_NAMES) else f"index {x!r}"
        elif cast is bool:
            val = bool(x) if x in (0.0, 1.0) else x
        else:
            val = cast(x)
        return {section: {key: val}} if section else {key: val}

    return get, put


# name -> (get, put, in_flight)
PARAMS = {
    "FTC_ALLOC": (*_scalar(None, "allocator"), False),
    "FTC_NSS": (*_scalar(None, "nss", bool), False),
    "FTC_LAM_TH": (*_scalar("estimator", "lambda_TH"), False),
    "FTC_GAMMA0": (*_scalar("estimator", "gamma_0"), False),
    "FTC_POS_KX_XY": (*_axes("position", "K_x", True), True),
    "FTC_POS_KX_Z": (*_axes("position", "K_x", False), True),
    "FTC_POS_KV_XY": (*_axes("position", "K_v", True), True),
    "FTC_POS_KV_Z": (*_axes("position", "K_v", False), True),
    "FTC_POS_KI_XY": (*_axes("position", "K_i", True), True),
    "FTC_POS_KI_Z": (*_axes("position", "K_i", False), True),
    "FTC_POS_W_XY": (*_axes("position", "ref_omega_n_rad_s", True), True),
    "FTC_POS_W_Z": (*_axes("position", "ref_omega_n_rad_s", False), True),
    "FTC_TILT_MAX": (*_scalar("position", "max_tilt_deg"), True),
}
NAMES = tuple(PARAMS)


class CompanionParams:
    """PARAM_* of a `CompanionNode` (its controller `ctrl`, sender, statustext, events)."""

    def __init__(self, node) -> None:
        self.node = node

    @property
    def cfg(self):
        return getattr(self.node.ctrl, "cfg", None)

    def handle(self, msg) -> None:
        node = self.node
        if getattr(msg, "target_component", 0) not in (0, wire.COMPID_COMPANION):
            return
        if self.cfg is None or not isinstance(self.cfg, ControllerConfig):
            return  # a stand-in controller: no parameters
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            node.send([self._value(i) for i in range(len(NAMES))])
        elif t == "PARAM_REQUEST_READ":
            i = self._index(msg.param_id, msg.param_index)
            if i is not None:
                node.send([self._value(i)])
        elif t == "PARAM_SET":
            i = self._index(msg.param_id, -1)
            if i is not None:
                v = float(msg.param_value)
                self._set(i, float(f"{v:.7g}") if math.isfinite(v) else v)  # REAL32 -> decimal
                node.send([self._value(i)])

    def _index(self, param_id, index: int):
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        name = name.rstrip("\x00")
        if name in PARAMS:
            return NAMES.index(name)
        if name == "" and 0 <= index < len(NAMES):
            return index
        return None

    def _value(self, i: int) -> bytes:
        name = NAMES[i]
        v = PARAMS[name][0](self.cfg)
        mav = self.node.mav
        msg = mav.param_value_encode(name.encode(), v, m2.MAV_PARAM_TYPE_REAL32, len(NAMES), i)
        return wire.pack(mav, msg)

    def _set(self, i: int, value: float) -> None:
        node, name = self.node, NAMES[i]
        get, put, in_flight = PARAMS[name]
        cfg = self.cfg
        if not math.isfinite(value):
            node.statustext(f"companion: {name} = {value!r} refused: must be finite")
            return
        if get(cfg) == value:
            return
        if not in_flight and not node.held:
            node.statustext(f"companion: {name} may change on the ground only (motors held)")
            return
        try:
            new = ControllerConfig.from_overrides(put(cfg, value), base=cfg)
        except (ControllerConfigError, ValueError) as exc:
            node.statustext(f"companion: {name} = {value:g} refused: {exc}")
            return
        if in_flight:
            _retune_position(node.ctrl, new)
        else:
            ctrl = node.ctrl
            node.ctrl = type(ctrl)(vehicle=ctrl.vehicle, config=new, home_lla=ctrl.home_lla)
        node.events.append(
            {"t_s": node.last_t_us * 1e-6, "source": "gcs", "kind": "param",
             "detail": f"{name} = {value:g}", "name": name, "value": value, "record": True}
        )  # fmt: skip
        node.statustext(f"companion: {name} = {value:g}")


def _retune_position(ctrl, cfg: ControllerConfig) -> None:
    """New position-loop gains in flight: a loop built from them, with the old loop's state
    (reference x_d, v_d, vdot_d; integral e_xi kept within the new authority)."""
    from hexftc.control import position as position_mod  # (the kernels: not at import)

    old = ctrl.position
    pc = dataclasses.replace(
        cfg.position, max_specific_thrust_m_s2=old.cfg.max_specific_thrust_m_s2
    )
    new = position_mod.PositionLoop(pc)
    L = position_mod._L  # the loop's buffer layout (state fields copied by name)
    lim = pc.integral_limit_m_s2
    e_max = [lim[k] / g if g > 0 else 0.0 for k, g in enumerate(pc.K_i)]
    e_xi = [max(-e_max[k], min(e_max[k], x)) for k, x in enumerate(old.e_xi)]
    jit.fill(new._b, L, x_d=old.x_d, v_d=old.v_d, vdot_d=old.vdot_d, e_xi=e_xi)
    new.a_c = old.a_c
    ctrl.position = new
    ctrl.cfg = cfg
