"""DIR/report.md and a self-contained DIR/report.html: the run's numbers beside the paper's.

Every number comes from summary.json (event metrics, as `metrics.summarize` wrote them)
or from the trace (saturation, estimation accuracy, drift direction), via `report_numbers`.
Both files are rendered from the same block list, so they show the same numbers.
"""

from __future__ import annotations

import base64
import html as html_mod
import math
from pathlib import Path

import numpy as np

from hexftc.analysis.figures import caption
from hexftc.analysis.metrics import EVENT_WINDOW_S
from hexftc.analysis.run import PINV_SUBSAMPLE, SAT_TOL
from hexftc.outputs.trace import row_sources

DEAD_LAM = 0.05  # rotors with lam_hat below this are ignored in "effective" saturation
SETTLE_EXCLUDE_S = 2.0  # "steady" estimation error leaves out this long after each change


def fmt(x, digits: int = 2) -> str:
    """A number for the report: fixed `digits` decimals, '-' for None / non-finite."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{float(x):.{digits}f}"


def _bearing_name(deg: float) -> str:
    names = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
    return names[int(((deg % 360.0) + 22.5) // 45.0) % 8]


def drift_direction_deg(tr: dict, t_event: float, t_end: float) -> float | None:
    """Bearing [deg, 0 = north, 90 = east] of the largest horizontal drift in [t_event, t_end),
    measured against the mean error of the second before (as `hexftc.analysis.metrics` does)."""
    t = tr["t_s"]
    raw = tr["pos_true_ned_m"] - tr["pos_ref_ned_m"]
    pre_m = (t >= t_event - 1.0) & (t < t_event) & np.all(np.isfinite(raw), axis=1)
    m = (t >= t_event) & (t < t_end) & np.all(np.isfinite(raw), axis=1)
    if not np.any(m):
        return None
    pre = np.mean(raw[pre_m], axis=0) if np.any(pre_m) else np.zeros(3)
    e = raw[m] - pre
    k = int(np.argmax(np.hypot(e[:, 0], e[:, 1])))
    return float(np.degrees(np.arctan2(e[k, 1], e[k, 0])) % 360.0)


def saturated(u_bar, tol: float) -> np.ndarray:
    """(N,) bool: any rotor command within tol of 0 or 1."""
    u = np.asarray(u_bar)
    return np.any((u <= tol) | (u >= 1.0 - tol), axis=1)


def _phase_mask(run, t, kind: str) -> np.ndarray:
    m = np.zeros(len(t), bool)
    for j, p in enumerate(run.phases):
        if kind == "all" or p.kind == kind:
            last = j == len(run.phases) - 1  # the final phase includes the final row
            m |= (t >= p.t0_s) & ((t <= p.t1_s) if last else (t < p.t1_s))
    if kind == "all":
        m[:] = True
    return m


def _settled_mask(run, t) -> np.ndarray:
    m = np.ones(len(t), bool)
    for e in run.events:
        m &= ~((t >= e.t_s) & (t < e.t_s + SETTLE_EXCLUDE_S))
    return m


def _at_bound(u) -> np.ndarray:
    """(T, N) bool: u_bar within SAT_TOL of 0 or 1."""
    return (u <= SAT_TOL) | (u >= 1 - SAT_TOL)


def _rms(e) -> list[float]:
    return [float(x) for x in np.sqrt(np.mean(e**2, axis=0))]


def _saturation_numbers(run, dt: float) -> dict:
    """Per phase kind: seconds and shares with any u_bar at a bound (flown allocator on every
    row, offline pinv on every PINV_SUBSAMPLE-th), per rotor, and the nu error RMS per axis."""
    tr, t = run.tr, run.t
    u = tr["u_bar_cmd"]
    ctrl = row_sources(tr)[1]  # the allocators' numbers: over the controller's rows only
    sat_opt = saturated(u, SAT_TOL)
    idx, u_p, nu_p = run.pinv()
    sat_p = saturated(u_p, SAT_TOL)
    live = tr["lam_hat"] >= DEAD_LAM  # ignoring rotors the estimate calls dead (no effect)
    sat_opt_eff = np.any(_at_bound(u) & live, axis=1)
    sat_p_eff = np.any(_at_bound(u_p) & live[idx], axis=1)
    sat = {}
    for kind in ("all", "nominal", "degraded", "failed"):
        m = _phase_mask(run, t, kind) & ctrl
        mp = m[idx]
        dur = float(np.sum(m) * dt)
        if dur <= 0:
            continue
        p = np.any(mp)
        d = sat[kind] = {
            "duration_s": dur,
            "optimal_effective_frac": float(np.mean(sat_opt_eff[m])),
            "pinv_effective_frac": float(np.mean(sat_p_eff[mp])) if p else None,
            "optimal_s": float(np.sum(sat_opt & m) * dt),
            "pinv_s": float(np.mean(sat_p[mp]) * dur) if p else None,
            "optimal_frac": float(np.mean(sat_opt[m])),
            "pinv_frac": float(np.mean(sat_p[mp])) if p else None,
            "pinv_rotor_frac": [float(x) for x in np.mean(_at_bound(u_p[mp]), 0)] if p else None,
            "optimal_rotor_frac": [float(x) for x in np.mean(_at_bound(u[m]), axis=0)],
        }
        # virtual-control error under lam_hat, RMS per axis (T [N], L, M, N [N m])
        if "nu_alloc" in tr:
            d["nu_rms_optimal"] = _rms(tr["nu_alloc"][m] - tr["nu_d"][m])
        if p:
            d["nu_rms_pinv"] = _rms(nu_p[mp] - tr["nu_d"][idx[mp]])
    return sat


def _estimation_numbers(run) -> dict:
    """RMS of lam_hat - lambda per estimator (with / without NSS) that ran the whole run."""
    tr = run.tr
    has_p, has_c = row_sources(tr)
    rows = has_p & has_c  # estimate and truth both recorded
    lt = tr["lambda_true"][rows]
    settled = _settled_mask(run, run.t)[rows]
    i_f = run.rotor - 1
    healthy = [i for i in range(lt.shape[1]) if i != i_f]
    est = {}
    for key, name in (("lam_hat_nss", "with NSS"), ("lam_hat_no_nss", "without NSS")):
        lam = tr.get(key)
        if lam is None or not np.any(rows) or not np.all(np.isfinite(lam[rows])):
            continue  # not run (NaN: a shadow estimator that was off)
        err = lam[rows] - lt
        est[name] = {
            "rms_all": float(np.sqrt(np.mean(err**2))),
            "rms_all_settled": float(np.sqrt(np.mean(err[settled] ** 2))),
            "rms_faulted": float(np.sqrt(np.mean(err[:, i_f] ** 2))),
            "rms_healthy": float(np.sqrt(np.mean(err[:, healthy] ** 2))),
            "max_abs_healthy": float(np.max(np.abs(err[:, healthy]))),
        }
    return est


def _paper_events(run) -> dict:
    """The first degradation and the first total failure of summary.json, and the bearing of
    the failure's largest drift (within its event window)."""
    evs = run.summary.get("events", [])
    deg = next((e for e in evs if 0.0 < e["effectiveness"] < 1.0), None)
    fail = next((e for e in evs if e["effectiveness"] <= 0.0), None)
    out = {"degradation_event": deg, "failure_event": fail}
    if fail is not None:
        k = evs.index(fail)
        t_next = evs[k + 1]["t_s"] if k + 1 < len(evs) else math.inf
        t_end = min(t_next, fail["t_s"] + EVENT_WINDOW_S, float(run.t[-1]) + 1e-9)
        out["failure_drift_bearing_deg"] = drift_direction_deg(run.tr, fail["t_s"], t_end)
    return out


def report_numbers(run) -> dict:
    """Numbers of the report (floats, None where not defined), from summary and trace."""
    dt = float(np.median(np.diff(run.t)))
    out: dict = {"summary": run.summary, "dt_s": dt}
    out["saturation"] = _saturation_numbers(run, dt)
    out["estimation"] = _estimation_numbers(run)
    out.update(_paper_events(run))
    return out


# ---------------------------------------------------------------- document blocks
# A block is ("h1" | "h2" | "p", text), ("table", header, rows) or ("img", caption, path).
# One function per section of the report, each (run, num) -> blocks.


def _title(run, num: dict) -> list[tuple]:
    s = num["summary"]
    return [
        ("h1", f"Run report: {s.get('scenario', '?')} (seed {s.get('seed', '?')})"),
        (
            "p",
            f"Allocator **{s.get('allocator', '?')}**, NSS {'on' if s.get('nss') else 'off'}, "
            f"{fmt(s.get('duration_s'), 1)} s simulated, crashed: **{s.get('crashed')}**. "
            f"Position RMSE {fmt(s.get('position_rmse_m'))} m, max position error "
            f"{fmt(s.get('max_position_error_m'))} m, max yaw rate "
            f"{fmt(s.get('max_yaw_rate_deg_s'), 0)} deg/s. Controller step median "
            f"{fmt((s.get('controller_step_us') or {}).get('median'), 0)} us.",
        ),
    ]


def _event_name(e: dict) -> str:
    return f"t = {fmt(e['t_s'], 1)} s, λ{e['rotor']} → {fmt(e['effectiveness'])}"


def _failure_rows(num: dict, fail: dict) -> list[list[str]]:
    """Paper rows of the first total failure: height loss, drift (and bearing), yaw rate."""
    s = num["summary"]
    b = num.get("failure_drift_bearing_deg")
    where = "" if b is None else f", toward bearing {fmt(b, 0)} deg ({_bearing_name(b)})"
    return [
        [f"height loss at total failure ({_event_name(fail)})",
         f"{fmt(fail['max_altitude_loss_m'])} m", "about 2 m"],
        ["horizontal drift at total failure",
         f"{fmt(fail['max_horizontal_drift_m'])} m{where}", "about 2 m south"],
        ["steady yaw rate in total failure (mean abs(r), last 5 s of the event window)",
         f"{fmt(fail['mean_yaw_rate_deg_s'], 0)} deg/s "
         f"(max in run {fmt(s.get('max_yaw_rate_deg_s'), 0)} deg/s)",
         "about 200 deg/s"],
    ]  # fmt: skip


def _paper_rows(num: dict) -> list[list[str]]:
    """(quantity, this run, paper) for each of the paper's section-5 numbers this run has."""
    s, deg, fail = num["summary"], num["degradation_event"], num["failure_event"]
    rows = []
    if deg is not None:
        rows.append([f"height loss at degradation ({_event_name(deg)})",
                     f"{fmt(deg['max_altitude_loss_m'])} m", "about 2 m"])  # fmt: skip
    if fail is not None:
        rows += _failure_rows(num, fail)
    est = num["estimation"]
    if est:
        cell = "; ".join(
            f"{k}: {fmt(v['rms_all'], 3)} (settled {fmt(v['rms_all_settled'], 3)})"
            for k, v in est.items()
        )
        rows.append(["estimation error, RMS of λ̂ − λ over all rotors [-]", cell,
                     "NSS more accurate than without"])  # fmt: skip
    f = num["saturation"].get("failed")
    if f is not None:
        rotors = f["pinv_rotor_frac"]
        many = sum(x > 0.5 for x in rotors) if rotors else 0
        rows.append(
            ["time saturated during total failure (any ū at 0 or 1)",
             f"{s.get('allocator')}: {fmt(f['optimal_s'], 1)} s of {fmt(f['duration_s'], 1)} s; "
             f"pinv: {fmt(f['pinv_s'], 1)} s ({many} of 6 rotors saturated > 50 % of the time)",
             "pinv saturated most of the time for 4 of 6 rotors"]
        )  # fmt: skip
    return rows


def _beside_the_paper(run, num: dict) -> list[tuple]:
    rows = _paper_rows(num)
    out: list[tuple] = [("h2", "Beside the paper")]
    if rows:
        out.append(("table", ["quantity", "this run", "paper (Falconí et al., section 5)"], rows))
    else:
        out.append(("p", "No fault in this run: nothing to compare with the paper's events."))
    out.append(
        (
            "p",
            "Altitude loss and drift are the change of the true-position error against the "
            "reference x_d since the second before the event (GPS wander removed, see "
            "hexftc/metrics.py); the paper's numbers are read from its flight-test plots.",
        )
    )
    return out


_EVENT_HEADER = ["t [s]", "rotor", "λ new", "alt. loss [m]", "drift [m]", "recovery [s]",
                 "λ̂ settle [s]", "yaw rate [deg/s]", "source"]  # fmt: skip


def _source(e: dict) -> str:
    """Who injected a fault: the scenario, or a ground station (and how)."""
    src = e.get("source", "scenario")
    return f"{src}: {e['detail']}" if e.get("detail") and src != "scenario" else src


def _fault_events(run, num: dict) -> list[tuple]:
    rows = [
        [fmt(e["t_s"], 1), str(e["rotor"]), fmt(e["effectiveness"]),
         fmt(e.get("max_altitude_loss_m")), fmt(e.get("max_horizontal_drift_m")),
         fmt(e.get("recovery_time_s")), fmt(e.get("lambda_hat_settle_time_s")),
         fmt(e.get("mean_yaw_rate_deg_s"), 1), _source(e)]
        for e in num["summary"].get("events", [])
    ]  # fmt: skip
    body = ("table", _EVENT_HEADER, rows) if rows else ("p", "No fault events.")
    return [("h2", "Fault events (summary.json)"), body]


def _per_phase_rows(num: dict, keys: tuple, cell) -> list[list[str]]:
    """One row per (fault phase, allocator) of the per-rotor / per-axis lists in `keys`
    ((flown allocator's key, pinv's key)); `cell` formats one number."""
    s, sat = num["summary"], num["saturation"]
    names = (s.get("allocator"), "pinv")
    return [
        [f"{k}: {name}"] + [cell(x) for x in v[key]]
        for k, v in sat.items()
        if k != "all"
        for name, key in zip(names, keys, strict=True)
        if v.get(key) is not None
    ]


def _saturation(run, num: dict) -> list[tuple]:
    s, sat = num["summary"], num["saturation"]
    alloc = s.get("allocator")
    out: list[tuple] = [("h2", "Time saturated under each allocator")]
    out.append(
        (
            "p",
            f"A row counts as saturated when any ū is within {SAT_TOL:g} of 0 or 1. The flown "
            f"allocator ({alloc}) is measured on every trace row; the pseudo-inverse "
            f"allocation sat(pinv(B Λ̂) ν_d) is recomputed offline on every "
            f"{PINV_SUBSAMPLE}-th row with the same ν_d and λ̂ (it was not flown).",
        )
    )
    rows = [
        [k, fmt(v["duration_s"], 1),
         f"{fmt(v['optimal_s'], 1)} ({fmt(100 * v['optimal_frac'], 0)} %)",
         "-" if v["pinv_s"] is None
         else f"{fmt(v['pinv_s'], 1)} ({fmt(100 * v['pinv_frac'], 0)} %)",
         fmt(100 * v["optimal_effective_frac"], 0),
         fmt(None if v["pinv_effective_frac"] is None else 100 * v["pinv_effective_frac"], 0)]
        for k, v in sat.items()
    ]  # fmt: skip
    out.append(("table", ["phase", "duration [s]", f"{alloc} [s]", "pinv [s]",
                          f"{alloc}, live rotors only [%]", "pinv, live rotors only [%]"],
                rows))  # fmt: skip
    out.append(("p", f"'Live rotors only' ignores rotors with λ̂ < {DEAD_LAM:g}: their command "
                     "has no effect (the allocators park a dead rotor anywhere)."))  # fmt: skip
    per_rotor = _per_phase_rows(
        num, ("optimal_rotor_frac", "pinv_rotor_frac"), lambda x: fmt(100 * x, 0)
    )
    if per_rotor:
        out.append(("p", "Share of the phase each rotor's ū sits at a bound [%]:"))
        n = run.vehicle.n_rotors
        out.append(("table", ["phase: allocator"] + [f"ū{i + 1}" for i in range(n)], per_rotor))
    nu_rows = _per_phase_rows(num, ("nu_rms_optimal", "nu_rms_pinv"), lambda x: fmt(x, 3))
    if nu_rows:
        out.append(("p", "Virtual-control error under Λ̂, RMS of ν_achieved − ν_d (Fig. 10):"))
        out.append(("table", ["phase: allocator", "T [N]", "L [N m]", "M [N m]", "N [N m]"],
                    nu_rows))  # fmt: skip
    return out


def _estimation(run, num: dict) -> list[tuple]:
    est = num["estimation"]
    out: list[tuple] = [("h2", "Estimation accuracy with and without NSS")]
    if not est:
        out.append(("p", "The trace holds no estimator comparison (shadow estimator not run)."))
        return out
    out.append(
        (
            "p",
            "One run: the controller flies one estimator and runs the other NSS setting as a "
            f"shadow on the same data. Faulted rotor: {run.rotor}. 'Settled' leaves out "
            f"{fmt(SETTLE_EXCLUDE_S, 1)} s after each change of λ.",
        )
    )
    out.append(
        ("table", ["estimator", "RMS all [-]", "RMS all, settled [-]",
                   f"RMS rotor {run.rotor} [-]", "RMS healthy [-]", "max abs err healthy [-]"],
         [[k, fmt(v["rms_all"], 3), fmt(v["rms_all_settled"], 3), fmt(v["rms_faulted"], 3),
           fmt(v["rms_healthy"], 3), fmt(v["max_abs_healthy"], 3)] for k, v in est.items()])
    )  # fmt: skip
    return out


def _record(run, num: dict) -> list[tuple]:
    """Which process wrote which rows (summary "record"), the spans the plant flew alone and
    the link failsafe's events: present only when the record is not both sides throughout."""
    rec = num["summary"].get("record") or {}
    alone, lost = rec.get("without_controller") or [], rec.get("without_plant") or []
    if not (alone or lost or run.link_events):
        return []
    pt, ct = rec.get("plant_t_s"), rec.get("controller_t_s")

    def span(x):
        return "none" if not x else f"{fmt(x[0], 2)}-{fmt(x[1], 2)} s"

    out: list[tuple] = [("h2", "The record: who wrote what")]
    out.append(("p", f"{rec.get('rows')} rows: the plant's {rec.get('plant_rows')} "
                     f"({span(pt)}), the controller's {rec.get('controller_rows')} ({span(ct)}). "
                     "Where one process wrote no row its columns are empty (NaN in trace.npz); "
                     "crashed and the truth's numbers cover the whole flight."))  # fmt: skip
    rows = [[span(x), "no controller rows: the plant flew alone (its fallback)"] for x in alone]
    rows += [[span(x), "no plant rows (lost when the plant died)"] for x in lost]
    rows += [[f"{fmt(e['t_s'], 2)} s", f"{e['source']}: {e.get('detail') or e['kind']}"]
             for e in run.link_events]  # fmt: skip
    out.append(("table", ["when", "what"], rows))
    return out


SECTIONS = (_title, _record, _beside_the_paper, _fault_events, _saturation, _estimation)


def _figures(run, figs: dict[str, Path]) -> list[tuple]:
    """The drawn figures (name -> png path, as `figures.make_figures` returns), captioned by
    name from `figures.FIGURES`."""
    out: list[tuple] = [("h2", "Figures")]
    out += [("img", caption(name, run), path) for name, path in figs.items()]
    return out


def _blocks(run, num: dict, figs: dict[str, Path]) -> list[tuple]:
    blocks = [b for section in SECTIONS for b in section(run, num)]
    return blocks + _figures(run, figs)


def render_markdown(blocks, base: Path) -> str:
    out = []
    for b in blocks:
        if b[0] == "h1":
            out.append(f"# {b[1]}\n")
        elif b[0] == "h2":
            out.append(f"## {b[1]}\n")
        elif b[0] == "p":
            out.append(b[1] + "\n")
        elif b[0] == "table":
            head, rows = b[1], b[2]
            out.append("| " + " | ".join(head) + " |")
            out.append("|" + "|".join("---" for _ in head) + "|")
            out.extend("| " + " | ".join(r) + " |" for r in rows)
            out.append("")
        elif b[0] == "img":
            rel = Path(b[2]).relative_to(base).as_posix()
            out.append(f"![{b[1]}]({rel})\n\n*{b[1]}*\n")
    return "\n".join(out) + "\n"


def _inline_md(text: str) -> str:
    parts = html_mod.escape(text).split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))


def render_html(blocks) -> str:
    body = []
    title = "run report"
    for b in blocks:
        if b[0] == "h1":
            title = b[1]
            body.append(f"<h1>{html_mod.escape(b[1])}</h1>")
        elif b[0] == "h2":
            body.append(f"<h2>{html_mod.escape(b[1])}</h2>")
        elif b[0] == "p":
            body.append(f"<p>{_inline_md(b[1])}</p>")
        elif b[0] == "table":
            th = "".join(f"<th>{html_mod.escape(h)}</th>" for h in b[1])
            trs = "".join(
                "<tr>" + "".join(f"<td>{html_mod.escape(c)}</td>" for c in r) + "</tr>"
                for r in b[2]
            )
            body.append(f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>")
        elif b[0] == "img":
            data = base64.b64encode(Path(b[2]).read_bytes()).decode("ascii")
            cap = html_mod.escape(b[1])
            body.append(
                f'<figure><img alt="{cap}" src="data:image/png;base64,{data}">'
                f"<figcaption>{cap}</figcaption></figure>"
            )
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:4px 8px;text-align:left}th{background:#eee}img{max-width:100%}"
        "figcaption{font-style:italic;margin-bottom:2em}"
    )
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html_mod.escape(title)}"
        f"</title><style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def write_report(run, figs: dict[str, Path], html: bool = True) -> list[Path]:
    """Write DIR/report.md (and DIR/report.html) with the figures `figs` (name -> png, as
    `figures.make_figures` returns); returns the paths written."""
    num = report_numbers(run)
    blocks = _blocks(run, num, dict(figs))
    d = Path(run.out_dir)
    md = d / "report.md"
    md.write_text(render_markdown(blocks, d))
    out = [md]
    if html:
        h = d / "report.html"
        h.write_text(render_html(blocks))
        out.append(h)
    return out
