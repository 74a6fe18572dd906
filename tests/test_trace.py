"""Trace rows and recorder (hexftc/trace.py): the fast paths record the same numbers as the
pre-optimisation code (kept here as the reference), every key, exactly."""

import math

import numpy as np
import pytest

from hexftc.control.controller import build_controller
from hexftc.model.rotation import quat_to_euler
from hexftc.outputs.trace import (
    RowLayout,
    TraceRecorder,
    controller_layout,
    controller_row,
    controller_values,
    plant_layout,
    plant_row,
    plant_values,
)
from hexftc.scenario import load_scenario
from sitl.build import build_plant

_NAN6, _NAN3 = (math.nan,) * 6, (math.nan,) * 3


def _reference_plant_row(plant, t_s, u_bar_applied, sensors=None):
    s = plant.state
    q = tuple(s.quaternion_wxyz)
    return {
        "t_s": t_s,
        "pos_true_ned_m": tuple(s.position_ned_m),
        "vel_true_ned_m_s": tuple(s.velocity_ned_m_s),
        "quat_true_wxyz": q,
        "euler_true_rad": quat_to_euler(q),
        "omega_true_body_rad_s": tuple(s.omega_body_rad_s),
        "lambda_true": tuple(plant.effectiveness),
        "rotor_speed_rad_s": tuple(s.rotor_speed_rad_s),
        "nu_true": tuple(plant.nu_true),
        "u_bar_applied": tuple(u_bar_applied),
        "wind_ned_m_s": tuple(plant.wind_ned_m_s),
        **({"gps_error_ned_m": tuple(sensors.gps_error_ned_m)} if sensors is not None else {}),
    }


def _reference_controller_row(ctrl, t_s):
    pos, att, R = ctrl.position, ctrl.attitude, ctrl.R_IB
    lam = tuple(ctrl.lam_hat)
    shadow = tuple(ctrl.shadow.lam_hat) if ctrl.shadow is not None else _NAN6
    started = ctrl.position_started
    return {
        "t_s": t_s,
        "pos_est_ned_m": tuple(ctrl.nav.position_ned_m),
        "vel_est_ned_m_s": tuple(ctrl.nav.velocity_ned_m_s),
        "pos_cmd_ned_m": tuple(ctrl.x_c if ctrl.x_c is not None else _NAN3),
        "pos_ref_ned_m": tuple(pos.x_d) if started else _NAN3,
        "vel_ref_ned_m_s": tuple(pos.v_d) if started else _NAN3,
        "yaw_rate_cmd_rad_s": ctrl.omega_z_c,
        "gyro_rad_s": tuple(ctrl.gyro),
        "omega_cmd_body_rad_s": tuple(att.omega_d),
        "z_des_ned": tuple(att.z_d),
        "euler_est_rad": (
            math.atan2(R[7], R[8]),
            math.asin(max(-1.0, min(1.0, -R[6]))),
            math.atan2(R[3], R[0]),
        ),
        "lam_hat": lam,
        "lam_hat_nss": lam if ctrl.cfg.nss else shadow,
        "lam_hat_no_nss": shadow if ctrl.cfg.nss else lam,
        "nu_d": tuple(ctrl.nu_d),
        "nu_alloc": tuple(ctrl.nu_alloc),
        "u_bar_cmd": tuple(ctrl.u_bar),
        "controller_step_us": ctrl.step_time_us,
    }


class _ArraysOnlyPlant:
    """The plant without `trace_tuple`: plant_row must take its generic path."""

    def __init__(self, plant):
        self._p = plant

    def __getattr__(self, name):
        if name == "trace_tuple":
            raise AttributeError(name)
        return getattr(self._p, name)


def _stack_reference(rows):
    return {k: np.asarray([r[k] for r in rows], dtype=float) for k in rows[0]}


def test_rows_and_arrays_equal_the_reference_in_a_faulted_closed_loop():
    sc = load_scenario("sitl/scenarios/rotor_fail.toml")
    ctrl = build_controller(sc, {"shadow_estimator": True})
    plant, sensors = build_plant(sc)
    plant.set_effectiveness(1, 0.3)
    rec_p, rec_g, rec_c = TraceRecorder(), TraceRecorder(), TraceRecorder()
    # the flat rows (no dict), in memory in blocks of 64 rows
    flat_p = TraceRecorder(layout=plant_layout(6), chunk_rows=64)
    flat_c = TraceRecorder(layout=controller_layout(6), chunk_rows=64)
    ref_p, ref_c = [], []
    for k in range(400):  # 1.2 s: GPS fixes, position loop started, a degraded rotor
        t_s = k * 0.003
        imu, att, gps = sensors.sample(plant, round(t_s * 1e6))
        u = ctrl.step(imu, att, gps)
        rec_p.append(plant_row(plant, t_s, u, sensors))
        rec_g.append(plant_row(_ArraysOnlyPlant(plant), t_s, u, sensors))
        rec_c.append(controller_row(ctrl, t_s))
        flat_p.append_values(plant_values(plant, t_s, u, sensors))
        flat_c.append_values(controller_values(ctrl, t_s))
        ref_p.append(_reference_plant_row(plant, t_s, u, sensors))
        ref_c.append(_reference_controller_row(ctrl, t_s))
        plant.step(u, 0.003)
    assert ctrl.position_started and len(rec_p) == len(rec_c) == 400
    cases = (rec_p, ref_p), (rec_g, ref_p), (rec_c, ref_c), (flat_p, ref_p), (flat_c, ref_c)
    for rec, ref in cases:
        got, want = rec.arrays(), _stack_reference(ref)
        assert list(got) == list(want)  # same keys, same order
        for key in want:
            assert got[key].shape == want[key].shape, key
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_recorder_refuses_rows_with_other_keys():
    rec = TraceRecorder()
    assert rec.arrays() == {} and len(rec) == 0
    rec.append({"t_s": 0.0, "x": (1.0, 2.0)})
    rec.append({"t_s": 0.1, "x": (3.0, 4.0)})
    with pytest.raises(ValueError, match="keys"):
        rec.append({"x": (1.0, 2.0), "t_s": 0.2})
    a = rec.arrays()
    assert len(rec) == 2 and a["x"].shape == (2, 2) and a["x"][1, 0] == 3.0


def test_recorder_refuses_rows_of_another_shape_or_width_with_one_line():
    rec = TraceRecorder()
    rec.append({"t_s": 0.0, "x": (1.0, 2.0), "y": 5.0})
    for bad in ({"t_s": 0.1, "x": (1.0,), "y": 5.0}, {"t_s": 0.1, "x": None, "y": 5.0},
                {"t_s": 0.1, "x": (1.0, 2.0, 3.0), "y": 5.0}):  # fmt: skip
        with pytest.raises(ValueError, match="trace key 'x'"):
            rec.append(bad)
    rec.append({"t_s": 0.2, "x": (3.0, 4.0), "y": None})  # None: NaN
    a = rec.arrays()
    assert len(rec) == 2 and a["x"].tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert a["y"][0] == 5.0 and np.isnan(a["y"][1])
    flat = TraceRecorder(layout=RowLayout([("t_s", ()), ("x", (2,))]))
    with pytest.raises(ValueError, match="4 values, the layout has 3"):
        flat.append_values([0.0, 1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="needs a layout"):
        TraceRecorder().append_values([0.0])
    with pytest.raises(ValueError, match="repeated keys"):
        RowLayout([("t_s", ()), ("t_s", (2,))])
