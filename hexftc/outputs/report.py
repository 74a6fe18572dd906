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

from hexftc.outputs.run import PINV_SUBSAMPLE, SAT_TOL, lam_hat_of_interest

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
    measured against the mean error of the second before (as `hexftc.outputs.metrics` does)."""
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


def report_numbers(run) -> dict:
    """Numbers of the report (floats, None where not defined), from summary and trace."""

    s, tr, t = run.summary, run.tr, run.t
    dt = float(np.median(np.diff(t)))
    out: dict = {"summary": s, "dt_s": dt}
    # saturation: seconds with any u_bar at a bound, per phase kind
    sat_opt = saturated(tr["u_bar_cmd"], SAT_TOL)
    idx, u_p, nu_p = run.pinv()
    sat_p = saturated(u_p, SAT_TOL)
    live = tr["lam_hat"] >= DEAD_LAM
    at_b = (tr["u_bar_cmd"] <= SAT_TOL) | (tr["u_bar_cmd"] >= 1 - SAT_TOL)
    sat_opt_eff = np.any(at_b & live, axis=1)
    sat_p_eff = np.any(((u_p <= SAT_TOL) | (u_p >= 1 - SAT_TOL)) & live[idx], axis=1)
    sat = {}
    for kind in ("all", "nominal", "degraded", "failed"):
        m = _phase_mask(run, t, kind)
        mp = m[idx]
        dur = float(np.sum(m) * dt)
        if dur <= 0:
            continue
        sat[kind] = {
            "duration_s": dur,
            # ignoring rotors the estimate calls dead (their command has no effect)
            "optimal_effective_frac": float(np.mean(sat_opt_eff[m])),
            "pinv_effective_frac": float(np.mean(sat_p_eff[mp])) if np.any(mp) else None,
            "optimal_s": float(np.sum(sat_opt & m) * dt),
            "pinv_s": float(np.mean(sat_p[mp]) * dur) if np.any(mp) else None,
            "optimal_frac": float(np.mean(sat_opt[m])),
            "pinv_frac": float(np.mean(sat_p[mp])) if np.any(mp) else None,
            "pinv_rotor_frac": (
                [float(x) for x in np.mean((u_p[mp] <= SAT_TOL) | (u_p[mp] >= 1 - SAT_TOL), 0)]
                if np.any(mp)
                else None
            ),
        }
        m_opt = (tr["u_bar_cmd"][m] <= SAT_TOL) | (tr["u_bar_cmd"][m] >= 1 - SAT_TOL)
        sat[kind]["optimal_rotor_frac"] = [float(x) for x in np.mean(m_opt, axis=0)]
        # virtual-control error under lam_hat, RMS per axis (T [N], L, M, N [N m])
        if "nu_alloc" in tr:
            e_o = tr["nu_alloc"][m] - tr["nu_d"][m]
            sat[kind]["nu_rms_optimal"] = [float(x) for x in np.sqrt(np.mean(e_o**2, axis=0))]
        if np.any(mp):
            e_p = nu_p[mp] - tr["nu_d"][idx[mp]]
            sat[kind]["nu_rms_pinv"] = [float(x) for x in np.sqrt(np.mean(e_p**2, axis=0))]
    out["saturation"] = sat
    # estimation accuracy, each estimator
    est = {}
    lt = tr["lambda_true"]
    settled = _settled_mask(run, t)
    i_f = run.rotor - 1
    healthy = [i for i in range(lt.shape[1]) if i != i_f]
    for key, name in (("lam_hat_nss", "with NSS"), ("lam_hat_no_nss", "without NSS")):
        lam = tr.get(key)
        if lam is None or not np.all(np.isfinite(lam)):
            continue
        err = lam - lt
        est[name] = {
            "rms_all": float(np.sqrt(np.mean(err**2))),
            "rms_all_settled": float(np.sqrt(np.mean(err[settled] ** 2))),
            "rms_faulted": float(np.sqrt(np.mean(err[:, i_f] ** 2))),
            "rms_healthy": float(np.sqrt(np.mean(err[:, healthy] ** 2))),
            "max_abs_healthy": float(np.max(np.abs(err[:, healthy]))),
        }
    out["estimation"] = est
    # paper comparison: first degradation event and first total failure
    evs = s.get("events", [])
    deg = next((e for e in evs if 0.0 < e["effectiveness"] < 1.0), None)
    fail = next((e for e in evs if e["effectiveness"] <= 0.0), None)
    out["degradation_event"], out["failure_event"] = deg, fail
    if fail is not None:
        k = evs.index(fail)
        t_next = evs[k + 1]["t_s"] if k + 1 < len(evs) else math.inf
        from hexftc.outputs.metrics import EVENT_WINDOW_S

        t_end = min(t_next, fail["t_s"] + EVENT_WINDOW_S, float(t[-1]) + 1e-9)
        out["failure_drift_bearing_deg"] = drift_direction_deg(tr, fail["t_s"], t_end)
    return out


# ---------------------------------------------------------------- document blocks


def _blocks(run, num: dict, pngs: list[Path]) -> list[tuple]:
    from hexftc.outputs.figures import FIGURES

    s = num["summary"]
    B: list[tuple] = []
    B.append(("h1", f"Run report: {s.get('scenario', '?')} (seed {s.get('seed', '?')})"))
    B.append(
        (
            "p",
            f"Allocator **{s.get('allocator', '?')}**, NSS {'on' if s.get('nss') else 'off'}, "
            f"{fmt(s.get('duration_s'), 1)} s simulated, crashed: **{s.get('crashed')}**. "
            f"Position RMSE {fmt(s.get('position_rmse_m'))} m, max position error "
            f"{fmt(s.get('max_position_error_m'))} m, max yaw rate "
            f"{fmt(s.get('max_yaw_rate_deg_s'), 0)} deg/s. Controller step median "
            f"{fmt((s.get('controller_step_us') or {}).get('median'), 0)} us.",
        )
    )
    # --- beside the paper
    rows = []
    deg, fail = num["degradation_event"], num["failure_event"]

    def ev_name(e):
        return f"t = {fmt(e['t_s'], 1)} s, λ{e['rotor']} → {fmt(e['effectiveness'])}"

    if deg is not None:
        rows.append(
            [
                f"height loss at degradation ({ev_name(deg)})",
                f"{fmt(deg['max_altitude_loss_m'])} m",
                "about 2 m",
            ]  # fmt: skip
        )
    if fail is not None:
        rows.append(
            [
                f"height loss at total failure ({ev_name(fail)})",
                f"{fmt(fail['max_altitude_loss_m'])} m",
                "about 2 m",
            ]  # fmt: skip
        )
        b = num.get("failure_drift_bearing_deg")
        where = "" if b is None else f", toward bearing {fmt(b, 0)} deg ({_bearing_name(b)})"
        rows.append(
            [
                "horizontal drift at total failure",
                f"{fmt(fail['max_horizontal_drift_m'])} m{where}",
                "about 2 m south",
            ]  # fmt: skip
        )
        rows.append(
            [
                "steady yaw rate in total failure (mean abs(r), last 5 s of the event window)",
                f"{fmt(fail['mean_yaw_rate_deg_s'], 0)} deg/s "
                f"(max in run {fmt(s.get('max_yaw_rate_deg_s'), 0)} deg/s)",
                "about 200 deg/s",
            ]  # fmt: skip
        )
    est = num["estimation"]
    if est:
        cell = "; ".join(
            f"{k}: {fmt(v['rms_all'], 3)} (settled {fmt(v['rms_all_settled'], 3)})"
            for k, v in est.items()
        )
        rows.append(["estimation error, RMS of λ̂ − λ over all rotors [-]", cell,
                     "NSS more accurate than without"])  # fmt: skip
    sat = num["saturation"]
    if "failed" in sat:
        f = sat["failed"]
        rotors = f["pinv_rotor_frac"]
        many = sum(x > 0.5 for x in rotors) if rotors else 0
        rows.append(
            [
                "time saturated during total failure (any ū at 0 or 1)",
                f"{s.get('allocator')}: {fmt(f['optimal_s'], 1)} s of {fmt(f['duration_s'], 1)} s; "
                f"pinv: {fmt(f['pinv_s'], 1)} s ({many} of 6 rotors saturated > 50 % of the time)",
                "pinv saturated most of the time for 4 of 6 rotors",
            ]  # fmt: skip
        )
    B.append(("h2", "Beside the paper"))
    if rows:
        B.append(("table", ["quantity", "this run", "paper (Falconí et al., section 5)"], rows))
    else:
        B.append(("p", "No fault in this run: nothing to compare with the paper's events."))
    B.append(
        (
            "p",
            "Altitude loss and drift are the change of the true-position error against the "
            "reference x_d since the second before the event (GPS wander removed, see "
            "hexftc/metrics.py); the paper's numbers are read from its flight-test plots.",
        )
    )
    # --- events from summary.json
    B.append(("h2", "Fault events (summary.json)"))
    ev_rows = []
    for e in s.get("events", []):
        ev_rows.append(
            [
                fmt(e["t_s"], 1),
                str(e["rotor"]),
                fmt(e["effectiveness"]),
                fmt(e.get("max_altitude_loss_m")),
                fmt(e.get("max_horizontal_drift_m")),
                fmt(e.get("recovery_time_s")),
                fmt(e.get("lambda_hat_settle_time_s")),
                fmt(e.get("mean_yaw_rate_deg_s"), 1),
            ]  # fmt: skip
        )
    if ev_rows:
        B.append(
            (
                "table",
                [
                    "t [s]",
                    "rotor",
                    "λ new",
                    "alt. loss [m]",
                    "drift [m]",
                    "recovery [s]",
                    "λ̂ settle [s]",
                    "yaw rate [deg/s]",
                ],
                ev_rows,
            )  # fmt: skip
        )
    else:
        B.append(("p", "No fault events."))
    # --- saturation table
    B.append(("h2", "Time saturated under each allocator"))
    B.append(
        (
            "p",
            f"A row counts as saturated when any ū is within {SAT_TOL:g} of 0 or 1. The flown "
            f"allocator ({s.get('allocator')}) is measured on every trace row; the pseudo-inverse "
            f"allocation sat(pinv(B Λ̂) ν_d) is recomputed offline on every "
            f"{run_pinv_step()}-th row with the same ν_d and λ̂ (it was not flown).",
        )
    )
    sat_rows = [
        [k, fmt(v["duration_s"], 1),
         f"{fmt(v['optimal_s'], 1)} ({fmt(100 * v['optimal_frac'], 0)} %)",
         "-" if v["pinv_s"] is None
         else f"{fmt(v['pinv_s'], 1)} ({fmt(100 * v['pinv_frac'], 0)} %)",
         fmt(100 * v["optimal_effective_frac"], 0),
         fmt(None if v["pinv_effective_frac"] is None else 100 * v["pinv_effective_frac"], 0)]
        for k, v in sat.items()
    ]  # fmt: skip
    alloc_name = s.get("allocator")
    B.append(("table", ["phase", "duration [s]", f"{alloc_name} [s]", "pinv [s]",
                        f"{alloc_name}, live rotors only [%]", "pinv, live rotors only [%]"],
              sat_rows))  # fmt: skip
    B.append(("p", f"'Live rotors only' ignores rotors with λ̂ < {DEAD_LAM:g}: their command "
                   "has no effect (the allocators park a dead rotor anywhere)."))  # fmt: skip
    per_rotor = [
        [f"{k}: {name}"] + [fmt(100 * x, 0) for x in v[key]]
        for k, v in sat.items()
        if k != "all"
        for name, key in ((s.get("allocator"), "optimal_rotor_frac"), ("pinv", "pinv_rotor_frac"))
        if v.get(key) is not None
    ]
    if per_rotor:
        B.append(("p", "Share of the phase each rotor's ū sits at a bound [%]:"))
        B.append(("table", ["phase: allocator"] + [f"ū{i + 1}" for i in range(6)], per_rotor))
    nu_rows = [
        [f"{k}: {name}"] + [fmt(x, 3) for x in v[key]]
        for k, v in sat.items()
        if k != "all"
        for name, key in ((s.get("allocator"), "nu_rms_optimal"), ("pinv", "nu_rms_pinv"))
        if v.get(key) is not None
    ]
    if nu_rows:
        B.append(("p", "Virtual-control error under Λ̂, RMS of ν_achieved − ν_d (Fig. 10):"))
        B.append(("table", ["phase: allocator", "T [N]", "L [N m]", "M [N m]", "N [N m]"],
                  nu_rows))  # fmt: skip
    # --- estimation table
    B.append(("h2", "Estimation accuracy with and without NSS"))
    if est:
        B.append(
            (
                "p",
                "One run: the controller flies one estimator and runs the other NSS setting as a "
                f"shadow on the same data. Faulted rotor: {run.rotor}. 'Settled' leaves out "
                f"{fmt(SETTLE_EXCLUDE_S, 1)} s after each change of λ.",
            )
        )
        B.append(
            ("table", ["estimator", "RMS all [-]", "RMS all, settled [-]",
                       f"RMS rotor {run.rotor} [-]", "RMS healthy [-]", "max abs err healthy [-]"],
             [[k, fmt(v["rms_all"], 3), fmt(v["rms_all_settled"], 3), fmt(v["rms_faulted"], 3),
               fmt(v["rms_healthy"], 3), fmt(v["max_abs_healthy"], 3)] for k, v in est.items()])
        )  # fmt: skip
    else:
        B.append(("p", "The trace holds no estimator comparison (shadow estimator not run)."))
    # --- figures
    B.append(("h2", "Figures"))
    t_star, lam = lam_hat_of_interest(run)
    captions = {
        FIGURES[0]: "Fig. 3: AVCS slice at T = m g in (L, M, N): nominal, rotor 3 failed, and "
        f"this run's λ̂ at t = {t_star:.1f} s.",
        FIGURES[1]: "Fig. 4: AVCS slice at L = M = 0 in (T, N).",
        FIGURES[2]: "Fig. 6: effectiveness estimates without and with NSS (one run, shadow "
        "estimator), true values dashed.",
        FIGURES[3]: "Fig. 7: position per axis (height up).",
        FIGURES[4]: "Fig. 8: velocity per axis (climb rate up).",
        FIGURES[5]: "Fig. 9: attitude and yaw rate.",
        FIGURES[
            6
        ]: "Fig. 10: virtual controls desired vs achieved (flown allocator, offline pinv).",
        FIGURES[7]: "Fig. 11: normalised rotor commands.",
        FIGURES[8]: "Ground track with fault onsets.",
    }
    for p in pngs:
        B.append(("img", captions.get(p.name, p.name), p))
    return B


def run_pinv_step() -> int:

    return PINV_SUBSAMPLE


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


def write_report(run, pngs: list[Path], html: bool = True) -> list[Path]:
    """Write DIR/report.md (and DIR/report.html); returns the paths written."""
    num = report_numbers(run)
    blocks = _blocks(run, num, list(pngs))
    d = Path(run.out_dir)
    md = d / "report.md"
    md.write_text(render_markdown(blocks, d))
    out = [md]
    if html:
        h = d / "report.html"
        h.write_text(render_html(blocks))
        out.append(h)
    return out
