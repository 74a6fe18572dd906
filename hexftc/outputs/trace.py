"""Full-rate traces of a run: one row per control period, saved as `trace.npz`.

Plant-side rows (truth) and controller-side rows (estimates, commands) are recorded separately,
so the MAVLink pair can record each in its own process and the launcher merge them by time.

Keys (N rows; NED in m and m/s, body FRD in rad/s, nu = (T [N], L, M, N [N m])):
  plant:      t_s, pos_true_ned_m (N,3), vel_true_ned_m_s (N,3), quat_true_wxyz (N,4),
              euler_true_rad (N,3), omega_true_body_rad_s (N,3), lambda_true (N,6),
              rotor_speed_rad_s (N,6), nu_true (N,4), u_bar_applied (N,6), wind_ned_m_s (N,3),
              gps_error_ned_m (N,3) (GPS position error at that instant, from the sensor model)
  controller: t_s, pos_est_ned_m, vel_est_ned_m_s, pos_cmd_ned_m, pos_ref_ned_m,
              vel_ref_ned_m_s, yaw_rate_cmd_rad_s (N,), gyro_rad_s (N,3),
              omega_cmd_body_rad_s (N,3), z_des_ned (N,3), euler_est_rad (N,3), lam_hat (N,6),
              lam_hat_nss (N,6), lam_hat_no_nss (N,6) (NaN when that estimator did not run),
              nu_d (N,4), nu_alloc (N,4) (B Lambda_hat u: achieved under the estimate),
              u_bar_cmd (N,6), controller_step_us (N,)
"""

from __future__ import annotations

import math

import numpy as np

from hexftc.model.rotation import quat_to_euler

_NAN6 = (math.nan,) * 6
_NAN3 = (math.nan,) * 3


class TraceRecorder:
    """Append rows (dicts of scalars / short sequences, the same keys in the same order every
    row) fast: one tuple of the row's values per row; `arrays()` stacks them per key."""

    def __init__(self) -> None:
        self._keys: tuple[str, ...] | None = None
        self._rows: list[tuple] = []

    def append(self, row: dict) -> None:
        keys = tuple(row)
        if keys != self._keys:
            if self._keys is not None:
                raise ValueError(f"trace row keys {keys} differ from the first row's {self._keys}")
            self._keys = keys
        self._rows.append(tuple(row.values()))

    def __len__(self) -> int:
        return len(self._rows)

    def arrays(self) -> dict[str, np.ndarray]:
        """{key: array (N,) or (N, k)}, float64."""
        if self._keys is None:
            return {}
        cols = zip(*self._rows, strict=True)
        return {k: np.asarray(c, dtype=float) for k, c in zip(self._keys, cols, strict=True)}


def _tup(x) -> tuple | list:
    """A short vector as a tuple (numpy arrays through tolist: Python floats, same values)."""
    return x.tolist() if type(x) is np.ndarray else tuple(x)


def plant_row(plant, t_s: float, u_bar_applied, sensors=None) -> dict:
    """Truth at t_s; with `sensors` (a `SensorSuite`) also the GPS error it had then.

    A `sitl.plant.Plant` is read through `trace_tuple()` (no arrays); any other plant through
    `state`, `effectiveness`, `nu_true`, `wind_ned_m_s`. Same values either way.
    """
    trace_tuple = getattr(plant, "trace_tuple", None)
    if trace_tuple is not None:
        v = trace_tuple()
        q = v[6:10]
        row = {
            "t_s": t_s,
            "pos_true_ned_m": v[0:3],
            "vel_true_ned_m_s": v[3:6],
            "quat_true_wxyz": q,
            "euler_true_rad": quat_to_euler(q),
            "omega_true_body_rad_s": v[10:13],
            "lambda_true": v[13:19],
            "rotor_speed_rad_s": v[19:25],
            "nu_true": v[25:29],
            "u_bar_applied": _tup(u_bar_applied),
            "wind_ned_m_s": v[29:32],
        }
    else:
        s = plant.state
        q = tuple(s.quaternion_wxyz)
        row = {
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
        }
    if sensors is not None:
        row["gps_error_ned_m"] = tuple(sensors.gps_error_ned_m)
    return row


def controller_row(ctrl, t_s: float) -> dict:
    pos = ctrl.position
    att = ctrl.attitude
    lam = _tup(ctrl.lam_hat)
    shadow = _tup(ctrl.shadow.lam_hat) if ctrl.shadow is not None else _NAN6
    R = ctrl.R_IB
    started = ctrl.position_started
    x_c = ctrl.x_c if ctrl.x_c is not None else _NAN3
    x_d = tuple(pos.x_d) if started else _NAN3
    v_d = tuple(pos.v_d) if started else _NAN3
    return {
        "t_s": t_s,
        "pos_est_ned_m": tuple(ctrl.nav.position_ned_m),
        "vel_est_ned_m_s": tuple(ctrl.nav.velocity_ned_m_s),
        "pos_cmd_ned_m": tuple(x_c),
        "pos_ref_ned_m": x_d,
        "vel_ref_ned_m_s": v_d,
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
        "nu_d": _tup(ctrl.nu_d),
        "nu_alloc": _tup(ctrl.nu_alloc),
        "u_bar_cmd": _tup(ctrl.u_bar),
        "controller_step_us": ctrl.step_time_us,
    }


def merge_by_time(plant: dict, controller: dict) -> dict:
    """Join plant and controller arrays on t_s (rows present in both), for the MAVLink pair."""
    tp = np.round(plant["t_s"] * 1e6).astype(np.int64)
    tc = np.round(controller["t_s"] * 1e6).astype(np.int64)
    common, ip, ic = np.intersect1d(tp, tc, return_indices=True)
    out = {k: v[ip] for k, v in plant.items()}
    out.update({k: v[ic] for k, v in controller.items() if k != "t_s"})
    out["t_s"] = common * 1e-6
    return out


def save_trace(path, arrays: dict) -> None:
    np.savez_compressed(path, **arrays)


def load_trace(path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
