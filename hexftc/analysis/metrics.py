"""Run summary (`summary.json`) from a trace: the numbers the paper reports, per fault event.

Errors are true position against the reference position x_d of eq. (6), so a commanded step is not
counted as drift. Event window: from the event to the next event or 15 s, whichever is first.

Faults at the same time (rotors failing together) share one window, to the next later event.
Per event, altitude loss, drift and recovery are measured on the change of that error since the
second before the event (`pre_event_error_ned_m`, reported): the GPS wander (Gauss-Markov,
~1 m vertical, tau ~200 s) offsets the whole flight by a slowly varying amount that no GPS-based
controller can see, and it is not what the fault did. `max_true_altitude_error_m` gives the
raw number too. `final_error_m`: the largest error (same reference) over the window's last 2 s
(the campaigns' survival test); `max_tilt_deg`: the largest angle of the body z axis from the
vertical in the window.

`MetricsRecorder` records only the trace columns `summarize` reads (`hexftc.sim.run(trace=
False)`, the campaigns): the same summary from 30 floats per row.

A trace merged from the two processes (`hexftc launch`) holds every row either wrote, the other
side's columns NaN where it wrote none: the numbers of a side are taken over its rows (errors
against the reference where both are there), `duration_s` runs to the last row of either,
`lambda_*_final` are each side's last row, and "record" says which process wrote which span.

Process events (`meta["events"]`: dicts t_s, source, kind, detail from the sensor suite, the
controller and the plant) give "sensor_faults" (windows t0_s, t1_s, sensor, kind, with what the
vehicle did in them) and "failsafes" (every other event: activations and recoveries, in time
order; events marked "record" (ground-station commands, parameters, rotor faults, mission
progress) are kept in "event_log" only). Without events, the windows come from the
scenario's [[sensor_faults]].
"""

from __future__ import annotations

import array
import json
import math

import numpy as np

from hexftc.outputs.trace import missing_spans, row_sources

EVENT_WINDOW_S = 15.0
SENSOR_FAULT_POST_S = 5.0  # a sensor-fault window is measured until this long after its end
WINDOW_KINDS = ("sensor_fault", "sensor_fault_end")
_DETECTS = {"gps": ("gps_", "no_gps"), "baro": ("baro_",), "imu": ("imu_",)}
RECOVERY_RADIUS_M = 0.5
FINAL_WINDOW_S = 2.0  # `final_error_m`: the largest error over the event window's last 2 s
SETTLE_TOLERANCE = 0.1
STEADY_YAW_WINDOW_S = 5.0


def _degrees(x):
    return None if x is None else float(np.degrees(x))


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _tilt_deg(q) -> np.ndarray:
    """Angle of the body z axis from the vertical [deg] per row of quaternions (N, 4)."""
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))


def _max_or_none(x):
    """max over the finite values (rows one process did not write are NaN), None if none."""
    x = np.asarray(x)
    x = x[np.isfinite(x)]
    return float(np.max(x)) if len(x) else None


def _last_finite(a) -> list | None:
    """The last row of (N, k) `a` with every value finite, as floats (None if there is none)."""
    ok = np.flatnonzero(np.all(np.isfinite(a), axis=1))
    return [float(x) for x in a[ok[-1]]] if len(ok) else None


def record_coverage(tr: dict) -> dict:
    """summary["record"]: which process wrote which rows of the (merged) trace: row counts, the
    span of each side, and the spans of at least trace.MIN_GAP_S with no row of the controller
    (the plant flew alone: its fallback after the companion's death) or of the plant."""
    t = tr["t_s"]
    has_p, has_c = row_sources(tr)

    def span(ok):
        k = np.flatnonzero(ok)
        return [float(t[k[0]]), float(t[k[-1]])] if len(k) else None

    return {
        "rows": int(len(t)),
        "plant_rows": int(np.sum(has_p)),
        "controller_rows": int(np.sum(has_c)),
        "plant_t_s": span(has_p),
        "controller_t_s": span(has_c),
        "without_controller": [list(x) for x in missing_spans(t, has_c)],
        "without_plant": [list(x) for x in missing_spans(t, has_p)],
    }


def _settle_time(t, ok, t0):
    """Time after t0 from which `ok` holds until the end of the window (None if not at the end)."""
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    if len(bad) == 0:
        return 0.0
    return float(t[bad[-1] + 1] - t0) if bad[-1] + 1 < len(t) else None


def event_metrics(
    tr: dict, t_event: float, t_end: float, rotor: int, t_stop: float | None = None
) -> dict:
    """The metrics of the event window [t_event, t_end); `t_stop` (the next event or the end
    of the flight, beyond the 15 s window) for `end_yaw_rate_deg_s` and `end_error_m`."""
    t = tr["t_s"]
    m = (t >= t_event) & (t < t_end)
    end = _end_metrics(tr, t_event, t_end if t_stop is None else t_stop)
    if not np.any(m):
        return {
            "pre_event_error_ned_m": None,
            "max_true_altitude_error_m": None,
            "max_altitude_loss_m": None,
            "max_horizontal_drift_m": None,
            "recovery_time_s": None,
            "lambda_hat_settle_time_s": None,
            "mean_yaw_rate_deg_s": None,
            "max_tilt_deg": None,
            "final_error_m": None,
            **end,
        }
    raw = tr["pos_true_ned_m"] - tr["pos_ref_ned_m"]
    finite = np.all(np.isfinite(raw), axis=1)  # a reference flown and the truth recorded
    pre_m = (t >= t_event - 1.0) & (t < t_event) & finite
    pre = np.mean(raw[pre_m], axis=0) if np.any(pre_m) else np.zeros(3)
    m_err = m & finite
    tw = t[m_err] if np.any(m_err) else t[m]
    err_raw = raw[m_err] if np.any(m_err) else np.zeros((len(tw), 3))
    err = err_raw - pre
    alt_loss = float(np.max(err[:, 2]))  # NED: positive down = below the reference
    horiz = np.hypot(err[:, 0], err[:, 1])
    dist = np.linalg.norm(err, axis=1)
    recovery = _settle_time(tw, dist < RECOVERY_RADIUS_M, t_event)
    final = float(np.max(dist[tw >= tw[-1] - FINAL_WINDOW_S]))
    i = rotor - 1
    lam_hat, lam = tr["lam_hat"][m, i], tr["lambda_true"][m, i]
    est = np.isfinite(lam_hat) & np.isfinite(lam)  # rows the controller wrote (merged trace)
    lam_ok = np.abs(lam_hat[est] - lam[est]) < SETTLE_TOLERANCE
    settle = _settle_time(t[m][est], lam_ok, t_event)
    # Mean |yaw rate| over the last seconds before the next event (steady spin after a failure).
    t_next = min(t_end, float(t[-1]))
    y = (t >= max(t_event, t_next - STEADY_YAW_WINDOW_S)) & (t <= t_next)
    r = tr["omega_true_body_rad_s"][y, 2]
    r = r[np.isfinite(r)]
    yaw = float(np.degrees(np.mean(np.abs(r)))) if len(r) else None
    tilt = None
    if "quat_true_wxyz" in tr:  # angle of body z from the vertical: cos = 1 - 2 (qx^2 + qy^2)
        tilt = _max_or_none(_tilt_deg(tr["quat_true_wxyz"][m]))
    return {
        "pre_event_error_ned_m": [float(x) for x in pre],
        "max_true_altitude_error_m": float(np.max(err_raw[:, 2])),
        "max_altitude_loss_m": max(alt_loss, 0.0),
        "max_horizontal_drift_m": float(np.max(horiz)),
        "recovery_time_s": recovery,
        "lambda_hat_settle_time_s": settle,
        "mean_yaw_rate_deg_s": yaw,
        "max_tilt_deg": tilt,
        "final_error_m": final,
        **end,
    }


def _end_metrics(tr: dict, t_event: float, t_stop: float) -> dict:
    """Where the vehicle is at the end of the event's span (the next event or the end of the
    flight): mean |yaw rate| over its last STEADY_YAW_WINDOW_S (a settled spin), and the
    largest position error over its last FINAL_WINDOW_S, counted as `final_error_m` (from the
    second before the event)."""
    t = tr["t_s"]
    t_last = min(t_stop, float(t[-1])) if len(t) else t_stop
    y = (t >= max(t_event, t_last - STEADY_YAW_WINDOW_S)) & (t <= t_last)
    r = tr["omega_true_body_rad_s"][y, 2]
    r = r[np.isfinite(r)]
    yaw = float(np.degrees(np.mean(np.abs(r)))) if len(r) else None
    raw = tr["pos_true_ned_m"] - tr["pos_ref_ned_m"]
    finite = np.all(np.isfinite(raw), axis=1)
    pre_m = (t >= t_event - 1.0) & (t < t_event) & finite
    pre = np.mean(raw[pre_m], axis=0) if np.any(pre_m) else np.zeros(3)
    w = (t >= max(t_event, t_last - FINAL_WINDOW_S)) & (t <= t_last) & finite
    err = float(np.max(np.linalg.norm(raw[w] - pre, axis=1))) if np.any(w) else None
    return {"end_yaw_rate_deg_s": yaw, "end_error_m": err}


def fault_list(scenario, events=()) -> list[dict]:
    """Rotor faults of a run, by time: the scenario's [[faults]] (source "scenario") and those
    a ground station injected (plant events of kind "rotor_fault", source "gcs": PARAM
    SIM_MOTn_EFF, SIM_ENGINE_*, MAV_CMD_INJECT_FAILURE), each {t_s, rotor, effectiveness,
    source[, detail]}."""
    out = [
        {"t_s": float(f.t_s), "rotor": int(f.rotor), "effectiveness": float(f.effectiveness),
         "source": "scenario"}
        for f in getattr(scenario, "faults", [])
    ]  # fmt: skip
    for e in events or ():
        if e.get("kind") == "rotor_fault" and e.get("source") not in (None, "scenario"):
            out.append(
                {"t_s": float(e["t_s"]), "rotor": int(e["rotor"]),
                 "effectiveness": float(e["effectiveness"]), "source": str(e["source"]),
                 "detail": str(e.get("detail", ""))}
            )  # fmt: skip
    return sorted(out, key=lambda f: f["t_s"])  # stable: a scenario's file order kept


def failsafe_events(events) -> list[dict]:
    """The summary's "failsafes": the processes' events that are neither sensor-fault windows
    nor flight records (`"record": true`, set where they are made: ground-station commands and
    parameters, rotor faults, the navigator's arming, modes and mission progress), as
    {t_s, source, kind, detail}, in time order."""
    fs = [
        {k: e.get(k) for k in ("t_s", "source", "kind", "detail")}
        for e in (events or ())
        if isinstance(e, dict) and e.get("kind") not in WINDOW_KINDS and not e.get("record")
    ]
    return sorted(fs, key=lambda e: e["t_s"] if isinstance(e["t_s"], (int, float)) else 0.0)


def summarize(tr: dict, scenario, meta: dict) -> dict:
    """The summary.json dict. `meta` holds scenario name, seed, allocator, nss, crashed, ..."""
    t = tr["t_s"]
    err = tr["pos_true_ned_m"] - tr["pos_ref_ned_m"]
    dist = np.linalg.norm(err, axis=1)
    valid = np.all(np.isfinite(err), axis=1)
    steps = tr["controller_step_us"]
    steps = steps[np.isfinite(steps) & (steps > 0)]
    out = {
        "scenario": meta.get("scenario", getattr(scenario, "name", "")),
        "seed": int(meta.get("seed", getattr(scenario, "seed", 0))),
        "allocator": meta.get("allocator", ""),
        "nss": bool(meta.get("nss", True)),
        "estimator_mode": meta.get("estimator_mode", "adaptive"),
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "crashed": bool(meta.get("crashed", False)),
        "position_rmse_m": float(np.sqrt(np.mean(dist[valid] ** 2))) if np.any(valid) else None,
        "max_position_error_m": float(np.max(dist[valid])) if np.any(valid) else None,
        "max_yaw_rate_deg_s": _degrees(_max_or_none(np.abs(tr["omega_true_body_rad_s"][:, 2]))),
        "lambda_hat_final": _last_finite(tr["lam_hat"]),  # the controller's last row
        "lambda_true_final": _last_finite(tr["lambda_true"]),  # the plant's last row
        "events": [],
        "commands": [],
        "controller_step_us": {
            "median": float(np.median(steps)) if len(steps) else None,
            "p99": float(np.percentile(steps, 99)) if len(steps) else None,
        },
    }
    faults = fault_list(scenario, meta.get("events", ()))
    t_last = float(t[-1]) if len(t) else 0.0
    for f in faults:  # the window ends at the next later event (same-time faults share one)
        t_next = min((g["t_s"] for g in faults if g["t_s"] > f["t_s"]), default=math.inf)
        t_end = min(t_next, f["t_s"] + EVENT_WINDOW_S, t_last + 1e-9)
        ev = dict(f)
        t_stop = min(t_next, t_last + 1e-9)
        ev.update(event_metrics(tr, f["t_s"], t_end, f["rotor"], t_stop))
        out["events"].append(ev)
    if meta.get("events"):
        out["event_log"] = list(meta["events"])  # everything the processes recorded
    # Position commands: error of the true position against x_c over the last 2 s of each hold.
    cmds = list(getattr(scenario, "commands", []))
    for k, c in enumerate(cmds):
        t_next = cmds[k + 1].t_s if k + 1 < len(cmds) else t_last
        m = (t >= t_next - 2.0) & (t <= t_next) & (t >= c.t_s)
        e = g = None
        m &= np.all(np.isfinite(tr["pos_true_ned_m"]), axis=1)  # the plant's rows
        if np.any(m):
            d = tr["pos_true_ned_m"][m] - np.asarray(c.position_ned_m)
            e = float(np.mean(np.linalg.norm(d, axis=1)))
            if "gps_error_ned_m" in tr:
                g = float(np.mean(np.linalg.norm(tr["gps_error_ned_m"][m], axis=1)))
        out["commands"].append(
            {
                "t_s": float(c.t_s),
                "position_ned_m": [float(x) for x in c.position_ned_m],
                "final_error_m": _finite(e),
                "gps_error_m": _finite(g),
            }
        )
    events = meta.get("events")
    out["record"] = record_coverage(tr)
    out["sensor_faults"] = sensor_fault_windows(tr, scenario, events)
    out["failsafes"] = failsafe_events(events)
    ref_ok = np.all(np.isfinite(tr["pos_ref_ned_m"]), axis=1) if len(t) else np.zeros(0, bool)
    landed = [e["t_s"] for e in (events or ()) if e.get("kind") == "landed"]
    out["navigation"] = {
        "position_control_fraction": float(np.mean(ref_ok)) if len(t) else 0.0,
        "no_position_fix": not bool(np.any(ref_ok)),  # never a position fix: no position control
        "landed_t_s": float(landed[0]) if landed else None,
    }
    for key in ("wall_time_s", "warm_up_s", "realtime_factor", "crash", "allocator_stats", "link"):
        if key in meta:
            out[key] = meta[key]
    return out


def _windows(scenario, events, t_last: float) -> list[dict]:
    """(t0_s, t1_s, sensor, kind, source, params) of each fault window, from the sensor suite's
    events (start / end pairs) or else the scenario's [[sensor_faults]]."""
    if events is None:
        out = []
        for f in getattr(scenario, "sensor_faults", ()):
            w = {"t0_s": float(f.t_s), "t1_s": float(f.end_s(t_last)), "sensor": f.sensor,
                 "kind": f.kind, "source": "scenario", "params": dict(f.params)}  # fmt: skip
            if f.sensor == "imu":
                w["instance"] = f.instance
            out.append(w)
        return out
    out, open_ = [], {}
    for e in events:
        unit = (e.get("sensor"), e.get("instance"))  # an IMU: which one
        if e.get("kind") == "sensor_fault":
            w = {
                "t0_s": float(e["t_s"]),
                "t1_s": t_last,
                "sensor": e.get("sensor"),
                "kind": e.get("fault"),
                "source": e.get("source"),
                "params": e.get("params"),
            }
            if "instance" in e:
                w["instance"] = e["instance"]
            open_[unit] = w
            out.append(w)
        elif e.get("kind") == "sensor_fault_end" and unit in open_:
            open_.pop(unit)["t1_s"] = float(e["t_s"])
    return out


def sensor_fault_windows(tr: dict, scenario, events) -> list[dict]:
    """Each sensor-fault window with what the vehicle did from its start until
    SENSOR_FAULT_POST_S after its end (or a landing the controller began, or the end):
    true position change against the reference (or against the start, where no reference was
    flown) since the second before, tilt, and when the controller first reported it."""
    t = tr["t_s"]
    t_last = float(t[-1]) if len(t) else 0.0
    wins = _windows(scenario, events, t_last)
    if not len(t):
        return wins
    tilt = _tilt_deg(tr["quat_true_wxyz"])
    ref = tr["pos_ref_ned_m"]
    for w in wins:
        t0 = w["t0_s"]
        prefixes = _DETECTS.get(w["sensor"], ("?",))
        reports = [
            e
            for e in (events or ())
            if e.get("source") == "companion"
            and e["t_s"] >= t0
            and e.get("kind", "").startswith(prefixes)
            and e.get("imu", w.get("instance")) == w.get("instance")  # that IMU's (or both)
        ]
        lands = [
            e["t_s"]
            for e in (events or ())
            if e.get("kind") in ("gps_land", "imu_land", "landed") and e["t_s"] >= t0
        ]
        t_end = min(w["t1_s"] + SENSOR_FAULT_POST_S, t_last + 1e-9, *lands)
        m = (t >= t0) & (t <= t_end)
        w["measured_until_s"] = float(t_end)
        w["reported_after_s"] = (
            float(reports[0]["t_s"] - t0) if reports and reports[0]["t_s"] <= t_end else None
        )
        w["report"] = reports[0].get("detail") if reports else None
        if not np.any(m):
            w.update(max_altitude_deviation_m=None, max_horizontal_excursion_m=None)
            w["max_tilt_deg"] = None
            continue
        pre_m = (t >= t0 - 1.0) & (t < t0)
        flown = np.all(np.isfinite(ref[m]), axis=1)
        if np.all(flown) and np.all(np.isfinite(ref[pre_m])):
            base = tr["pos_true_ned_m"] - np.where(np.isfinite(ref), ref, 0.0)
        else:  # no reference through the window (no position fix): change of the true position
            base = tr["pos_true_ned_m"] - tr["pos_true_ned_m"][np.argmax(t >= t0)]
            pre_m = np.zeros_like(pre_m)
        pre = np.mean(base[pre_m], axis=0) if np.any(pre_m) else np.zeros(3)
        dev = base[m] - pre
        w["max_altitude_deviation_m"] = _max_or_none(np.abs(dev[:, 2]))
        w["max_horizontal_excursion_m"] = _max_or_none(np.hypot(dev[:, 0], dev[:, 1]))
        w["max_tilt_deg"] = _max_or_none(tilt[m])
    return wins


def metric_keys(n_rotors: int) -> tuple:
    """The trace keys `summarize` reads (with `quat_true_wxyz` for the tilt), and their widths
    for a vehicle of n_rotors rotors."""
    return (
        ("t_s", 1),
        ("pos_true_ned_m", 3),
        ("quat_true_wxyz", 4),
        ("omega_true_body_rad_s", 3),
        ("lambda_true", n_rotors),
        ("pos_ref_ned_m", 3),
        ("lam_hat", n_rotors),
        ("controller_step_us", 1),
        ("gps_error_ned_m", 3),
    )


_NAN3 = (math.nan,) * 3


class MetricsRecorder:
    """Only the columns of `metric_keys(n_rotors)`, at full rate, in one flat float buffer
    (30 floats, 240 bytes per row for six rotors, against ~110 Python floats in tuples per row
    of the full trace): `summarize` of its `arrays()` equals `summarize` of the full trace bit
    for bit (same values, same numpy operations).

    Reads a `sitl.plant.Plant` through `trace_tuple()` by the names of its `trace_layout`
    (position, then quaternion, body rates and lambda, which follow each other) and the
    controller as `controller_row`. A row goes into a Python list first (list.extend of the
    tuples: ~4x cheaper per row than array.extend), moved into the flat array every `_CHUNK`
    floats (array.fromlist, one C loop), so memory stays ~240 bytes per row.
    """

    _CHUNK = 30 * 1024  # floats held as Python objects at most (~1 MB)

    def __init__(self, n_rotors: int = 6) -> None:
        self.keys = metric_keys(n_rotors)
        self._width = sum(n for _, n in self.keys)
        self._buf = array.array("d")
        self._rows: list[float] = []
        self._ext, self._app = self._rows.extend, self._rows.append
        self._p = self._qwl = None

    def append(self, plant, ctrl, t_s: float, sensors) -> None:
        v = plant.trace_tuple()
        if self._p is None:
            L = plant.trace_layout  # q, w, lam follow each other: one slice
            self._p, self._qwl = slice(L.p, L.p + 3), slice(L.q, L.lam + (L.rotor - L.lam))
        ext = self._ext
        self._app(t_s)
        ext(v[self._p])
        ext(v[self._qwl])
        ext(ctrl.position.x_d if ctrl.position_started else _NAN3)
        ext(ctrl.lam_hat.tolist())
        self._app(ctrl.step_time_us)
        ext(sensors.gps_error_ned_m)
        if len(self._rows) >= self._CHUNK:
            self._flush()

    def _flush(self) -> None:
        self._buf.fromlist(self._rows)
        self._rows.clear()

    def __len__(self) -> int:
        return (len(self._buf) + len(self._rows)) // self._width

    def arrays(self) -> dict[str, np.ndarray]:
        self._flush()
        a = np.frombuffer(self._buf, dtype=np.float64).reshape(-1, self._width)
        out, i = {}, 0
        for key, n in self.keys:
            out[key] = a[:, i].copy() if n == 1 else a[:, i : i + n].copy()
            i += n
        return out


def format_summary(s: dict) -> str:
    """The terminal lines of a run's summary (hexftc sim, hexftc launch)."""
    lines = []

    def f(x, fmt="{:.2f}"):
        return "-" if x is None else fmt.format(x)

    lines.append(
        f"{s['scenario']}: seed {s['seed']}, allocator {s['allocator']}, nss {s['nss']}, "
        f"{s['duration_s']:.1f} s, crashed {s['crashed']}"
    )
    lines.append(
        f"  position rmse {f(s['position_rmse_m'])} m, max error {f(s['max_position_error_m'])} m, "
        f"max yaw rate {f(s['max_yaw_rate_deg_s'], '{:.0f}')} deg/s, "
        f"controller step median {f(s['controller_step_us']['median'], '{:.0f}')} us"
    )
    for e in s["events"]:
        lines.append(
            f"  t={e['t_s']:6.1f} s rotor {e['rotor']} -> {e['effectiveness']:.2f}"
            f" ({e.get('source', 'scenario')}): "
            f"alt loss {f(e['max_altitude_loss_m'])} m, drift {f(e['max_horizontal_drift_m'])} m, "
            f"recovery {f(e['recovery_time_s'], '{:.1f}')} s, "
            f"lam settle {f(e['lambda_hat_settle_time_s'], '{:.1f}')} s, "
            f"yaw {f(e.get('mean_yaw_rate_deg_s'), '{:.0f}')} deg/s"
        )
    for w in s.get("sensor_faults", ()):
        lines.append(
            f"  {w['sensor']} {w['kind']} {w['t0_s']:.1f}-{w['t1_s']:.1f} s: "
            f"alt dev {f(w.get('max_altitude_deviation_m'))} m, "
            f"excursion {f(w.get('max_horizontal_excursion_m'))} m, "
            f"tilt {f(w.get('max_tilt_deg'), '{:.1f}')} deg, "
            f"reported after {f(w.get('reported_after_s'))} s"
        )
    for e in s.get("failsafes", ()):
        what = e.get("detail") or e.get("kind")
        lines.append(f"  t={e['t_s']:6.1f} s {e['source']}: {what}")
    if s.get("navigation", {}).get("no_position_fix"):
        lines.append("  no position fix in the whole run: no position control")
    rec = s.get("record") or {}
    for t0, t1 in rec.get("without_controller", ()):
        lines.append(f"  t={t0:6.1f}-{t1:.1f} s no controller rows: the plant flew alone")
    for t0, t1 in rec.get("without_plant", ()):
        lines.append(f"  t={t0:6.1f}-{t1:.1f} s no plant rows (lost with the plant)")
    lam = s.get("lambda_hat_final")
    lines.append(
        "  lam_hat final " + ("-" if lam is None else json.dumps([round(x, 3) for x in lam]))
    )
    return "\n".join(lines)
