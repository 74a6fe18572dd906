"""Campaign report from results.csv rows: `campaign.md`, a self-contained `campaign.html`
(figures inlined) and the PNG heatmaps.

- survival per rotor set and effectiveness, hover and step apart, every estimator and
  allocator side by side;
- the envelope's boundary: per rotor set, the least effectiveness survived;
- the cost of online estimation: adaptive against oracle on paired cases (same inputs but
  the estimator): altitude loss, drift, recovery time, median and worst;
- survival by every other swept axis;
- heatmaps: survival rate and median altitude loss, rotor set x effectiveness, one panel per
  estimator (a row of panels per allocator setting);
- per airframe: the failure sets x survival of each estimator beside Du et al.'s ACAI of the
  failure and its verdict, and the yaw rate at the end of the flights (held or given up).
  With several airframes the other sections name each rotor set with its airframe.
"""

from __future__ import annotations

import base64
import html
import statistics
from collections import defaultdict
from pathlib import Path

from hexftc.analysis.metrics import EVENT_WINDOW_S, FINAL_WINDOW_S
from hexftc.campaign.results import METRICS, SURVIVAL_RADIUS_M
from hexftc.campaign.spec import ARDUCOPTER, ESTIMATORS

_MED_WORST = ("median", "worst")
FIGURES = ("survival_heatmap.png", "altitude_loss_heatmap.png")


YAW_HELD_DEG_S = 10.0  # a steady |yaw rate| below this: yaw held (issue 16)


def _rotor_key(label: str):
    """Sort key of a rotor-set label "1+2" (or "AIRFRAME 1+2" when airframes vary)."""
    frame, _, rotors = label.rpartition(" ")
    parts = [int(p) for p in rotors.split("+")]
    return (frame, len(parts), parts)


def _config(r: dict, nss_varies: bool) -> str:
    return r["allocator"] + ("" if not nss_varies else (" NSS" if r["nss"] else " no-NSS"))


def _label(c: str, e: str) -> str:
    """A column's name: estimator (configuration); ArduCopter has no allocator of ours."""
    return "ArduCopter" if e == ARDUCOPTER else f"{e} ({c})"


def _manoeuvre(r: dict) -> str:
    s = r["step_north_m"]
    if not s:
        return "hover"
    lead = r.get("step_before_onset_s") or 0.0
    return f"step {s:g} m north" + (f" {lead:g} s before the onset" if lead else " at the onset")


def _fmt(x, f="{:.2f}") -> str:
    return "-" if x is None else f.format(x)


class _Doc:
    """Sections rendered both as Markdown and as HTML."""

    def __init__(self) -> None:
        self.items: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.items.append(("h", level, text))

    def p(self, text: str) -> None:
        self.items.append(("p", text))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        self.items.append(("table", header, rows))

    def img(self, path: Path, alt: str) -> None:
        self.items.append(("img", path, alt))

    def markdown(self) -> str:
        out = []
        for it in self.items:
            if it[0] == "h":
                out.append("#" * it[1] + " " + it[2])
            elif it[0] == "p":
                out.append(it[1])
            elif it[0] == "table":
                out.append("| " + " | ".join(it[1]) + " |")
                out.append("|" + "---|" * len(it[1]))
                out.extend("| " + " | ".join(r) + " |" for r in it[2])
            elif it[0] == "img":
                out.append(f"![{it[2]}]({it[1].name})")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        out = [
            "<!DOCTYPE html><html><head><meta charset='utf-8'>",
            f"<title>{html.escape(title)}</title><style>",
            "body{font-family:sans-serif;max-width:75em;margin:1em auto;padding:0 1em}",
            "table{border-collapse:collapse;margin:0.5em 0 1em}",
            "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}",
            "th{background:#eee}td:first-child,th:first-child{text-align:left}",
            "img{max-width:100%}</style></head><body>",
        ]
        for it in self.items:
            if it[0] == "h":
                out.append(f"<h{it[1]}>{html.escape(it[2])}</h{it[1]}>")
            elif it[0] == "p":
                out.append(f"<p>{html.escape(it[1]).replace('`', '')}</p>")
            elif it[0] == "table":
                out.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in it[1]))
                for r in it[2]:
                    out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>")
                out.append("</table>")
            elif it[0] == "img":
                data = base64.b64encode(it[1].read_bytes()).decode()
                out.append(
                    f"<p><img alt='{html.escape(it[2])}' src='data:image/png;base64,{data}'>"
                )
        out.append("</body></html>")
        return "\n".join(out)


def _rate(rows) -> str:
    n = len(rows)
    return "-" if n == 0 else f"{sum(r['survived'] for r in rows)}/{n}"


def _stats(values):
    v = [x for x in values if x is not None]
    return (statistics.median(v), max(v)) if v else (None, None)


def analyse(rows: list[dict]) -> dict:
    """The numbers of the report (also the closing note's): survival, boundary and cost."""
    nss_varies = len({r["nss"] for r in rows}) > 1
    configs = sorted({_config(r, nss_varies) for r in rows})
    estimators = [e for e in ESTIMATORS if any(r["estimator"] == e for r in rows)]
    rotor_sets = sorted({r["rotors"] for r in rows}, key=_rotor_key)
    effs = sorted({r["effectiveness"] for r in rows})
    groups = defaultdict(list)  # (config, estimator, rotors, effectiveness, manoeuvre) -> rows
    for r in rows:
        key = (_config(r, nss_varies), r["estimator"], r["rotors"], r["effectiveness"])
        groups[key + (_manoeuvre(r),)].append(r)
        groups[key + ("all",)].append(r)
    boundary = {}
    for c in configs:
        for e in estimators:
            for rs in rotor_sets:
                ok = [
                    (x, all(r["survived"] for r in groups[(c, e, rs, x, "all")]))
                    for x in effs
                    if groups[(c, e, rs, x, "all")]
                ]
                any_ok = [
                    x for x in effs if any(r["survived"] for r in groups[(c, e, rs, x, "all")])
                ]
                every = None  # least e from which every case at e and above survived
                for x, good in reversed(ok):
                    if not good:
                        break
                    every = x
                boundary[(c, e, rs)] = (min(any_ok) if any_ok else None, every)
    # Adaptive against oracle on paired cases.
    skip = {"case_id", "estimator"} | set(METRICS)
    pairs = defaultdict(dict)
    for r in rows:
        key = tuple(sorted((k, v) for k, v in r.items() if k not in skip))
        pairs[key][r["estimator"]] = r
    cost = {}
    for c in configs:
        ps = [
            (p["adaptive"], p["oracle"])
            for p in pairs.values()
            if "adaptive" in p and "oracle" in p and _config(p["adaptive"], nss_varies) == c
        ]
        both = [(a, o) for a, o in ps if a["survived"] and o["survived"]]
        entry = {
            "pairs": len(ps),
            "both": len(both),
            "oracle_only": sum(o["survived"] and not a["survived"] for a, o in ps),
            "adaptive_only": sum(a["survived"] and not o["survived"] for a, o in ps),
            "metrics": {},
        }
        for m in ("max_altitude_loss_m", "max_horizontal_drift_m", "recovery_time_s"):
            ok = [(a[m], o[m]) for a, o in both if a[m] is not None and o[m] is not None]
            entry["metrics"][m] = {
                "n": len(ok),
                "adaptive": _stats([a for a, _ in ok]),
                "oracle": _stats([o for _, o in ok]),
                "difference": _stats([a - o for a, o in ok]),
            }
        cost[c] = entry
    return {
        "configs": configs,
        "estimators": estimators,
        "rotor_sets": rotor_sets,
        "effectiveness": effs,
        "groups": groups,
        "boundary": boundary,
        "cost": cost,
        "nss_varies": nss_varies,
    }


def _matrix(a: dict, c: str, e: str, what: str):
    import numpy as np

    rs, effs = a["rotor_sets"], a["effectiveness"]
    m = np.full((len(rs), len(effs)), np.nan)
    for y, r in enumerate(rs):
        for x, ef in enumerate(effs):
            g = a["groups"][(c, e, r, ef, "all")]
            if not g:
                continue
            if what == "survival":
                m[y, x] = sum(q["survived"] for q in g) / len(g)
            else:
                v = [q["max_altitude_loss_m"] for q in g if q["max_altitude_loss_m"] is not None]
                m[y, x] = statistics.median(v) if v else np.nan
    return m


def heatmaps(out: Path, a: dict) -> list[Path]:
    """survival_heatmap.png and altitude_loss_heatmap.png in `out` (one colour scale per
    figure, shared by its panels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    paths = []
    rs, effs, confs, ests = a["rotor_sets"], a["effectiveness"], a["configs"], a["estimators"]
    for fname, what in zip(FIGURES, ("survival", "loss"), strict=True):
        ms = {(c, e): _matrix(a, c, e, what) for c in confs for e in ests}
        if what == "survival":
            vmax, cmap = 1.0, "RdYlGn"
        else:
            finite = [float(np.nanmax(m)) for m in ms.values() if np.any(np.isfinite(m))]
            vmax, cmap = max([1.0, *finite]), "magma_r"
        row_in = min(0.32, 24.0 / max(1, len(rs) * len(confs)))  # many sets: thinner rows
        fig, axes = plt.subplots(
            len(confs),
            len(ests),
            figsize=(
                1.2 + 0.55 * len(effs) * len(ests) + 1.0,
                0.9 + row_in * len(rs) * len(confs),
            ),
            squeeze=False,
            constrained_layout=True,
        )
        for i, c in enumerate(confs):
            for j, e in enumerate(ests):
                m, ax = ms[(c, e)], axes[i][j]
                im = ax.imshow(m, vmin=0, vmax=vmax, cmap=cmap, aspect="auto")
                for y in range(len(rs)):
                    for x in range(len(effs)):
                        if not np.isfinite(m[y, x]):
                            continue
                        if what == "survival":
                            txt, dark = f"{100 * m[y, x]:.0f}", False
                        else:
                            txt, dark = f"{m[y, x]:.1f}", m[y, x] > 0.55 * vmax
                        ax.text(
                            x, y, txt, ha="center", va="center", fontsize=7,
                            color="white" if dark else "black",
                        )  # fmt: skip
                ax.set_xticks(range(len(effs)), [f"{x:g}" for x in effs], fontsize=7)
                ax.set_yticks(range(len(rs)), rs, fontsize=7)
                ax.set_title(_label(c, e), fontsize=9)
        fig.supxlabel("effectiveness of the failed rotors", fontsize=8)
        fig.supylabel("failed rotors", fontsize=8)
        label = "survival rate (%)" if what == "survival" else "median altitude loss (m)"
        cb = fig.colorbar(im, ax=axes, shrink=0.8)
        cb.set_label(label, fontsize=8)
        if what == "survival":
            cb.set_ticks([0, 0.5, 1], labels=["0", "50", "100"])
        p = out / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def _airframes(rows: list[dict]) -> list[str]:
    """The airframes of the rows, in the order they first appear."""
    out: list[str] = []
    for r in rows:
        f = r.get("airframe") or "-"
        if f not in out:
            out.append(f)
    return out


def _verdict(r: dict) -> str:
    full, free = r.get("acai_full"), r.get("acai_yaw_free")
    if full is None or free is None:
        return "-"
    return "full" if full > 0.0 else ("yaw_free" if free > 0.0 else "none")


def _yaw(rows: list[dict]) -> str:
    """The yaw rate at the end of the surviving flights (median |r|, deg/s): held or given up."""
    ys = [r.get("end_yaw_rate_deg_s") for r in rows if r["survived"]]
    ys = [y for y in ys if y is not None]
    if not ys:
        return "-"
    y = statistics.median(ys)
    return f"held ({y:.0f})" if y < YAW_HELD_DEG_S else f"given up ({y:.0f})"


def airframe_section(d: _Doc, rows: list[dict], nss_varies: bool, level: int = 2) -> None:
    """Per airframe: rotor set x effectiveness, the failure's ACAI and verdict, survival per
    estimator (and allocator setting), and the yaw rate at the end of the adaptive flights."""
    configs = sorted({_config(r, nss_varies) for r in rows})
    ests = [e for e in ESTIMATORS if any(r["estimator"] == e for r in rows)]
    cols = [(c, e) for c in configs for e in ests]
    yaw_est = "adaptive" if "adaptive" in ests else ests[0]
    d.h(level, "Airframes: failures survived beside the controllability index")
    d.p(
        "Per airframe and failure (rotor set at its effectiveness): Du et al.'s ACAI of the "
        "failure, with yaw (acai_full) and yaw given up (acai_yaw_free), its verdict, the "
        f"flights survived / flown per estimator, and the {yaw_est} flights' yaw rate over "
        f"the last 5 s of the flight (median of the survivors, deg/s): held below "
        f"{YAW_HELD_DEG_S:g} deg/s, else given up."
    )
    for frame in _airframes(rows):
        fr = [r for r in rows if (r.get("airframe") or "-") == frame]
        d.h(level + 1, f"`{frame}`")
        sets = sorted({r["rotors"] for r in fr}, key=_rotor_key)
        effs = sorted({r["effectiveness"] for r in fr})
        table = []
        for rs in sets:
            for ef in effs:
                g = [r for r in fr if r["rotors"] == rs and r["effectiveness"] == ef]
                if not g:
                    continue
                cells = [
                    _rate([r for r in g if r["estimator"] == e and _config(r, nss_varies) == c])
                    for c, e in cols
                ]
                a0 = g[0]
                table.append(
                    [rs, f"{ef:g}", _fmt(a0.get("acai_full"), "{:+.4f}"),
                     _fmt(a0.get("acai_yaw_free"), "{:+.4f}"), _verdict(a0), *cells,
                     _yaw([r for r in g if r["estimator"] == yaw_est])]
                )  # fmt: skip
        d.table(
            ["rotors", "effectiveness", "acai_full", "acai_yaw_free", "verdict"]
            + [_label(c, e) for c, e in cols]
            + [f"yaw ({yaw_est})"],
            table,
        )


def build(rows: list[dict], meta: dict, out: Path) -> _Doc:
    frames = _airframes(rows)
    all_rows = rows
    if len(frames) > 1:  # the other sections name each set with its airframe
        rows = [{**r, "rotors": f"{r.get('airframe') or '-'} {r['rotors']}"} for r in rows]
    a = analyse(rows)
    figs = heatmaps(out, a)
    d = _Doc()
    d.h(1, f"Campaign {meta.get('name', '')}")
    d.p(
        f"{len(rows)} flights of {meta.get('duration_s', 0):g} s from `{meta.get('spec', '')}` "
        f"(base `{meta.get('base', '')}`); engine {meta.get('engine', '?')}, "
        f"wall time {meta.get('elapsed_s', 0):.0f} s for the cases flown now, "
        f"{sum(r['wall_s'] for r in rows):.0f} s of worker time in all."
    )
    d.p(
        f"Survived: not crashed, and over the last {FINAL_WINDOW_S:g} s of the event window "
        f"(the {EVENT_WINDOW_S:g} s after the onset) the position error, counted from the "
        f"second before the onset, stays within {SURVIVAL_RADIUS_M:g} m of the reference x_d. "
        "Cells: survived / flown, over every other swept axis (seeds, wind, onsets, ...)."
    )
    header_cols = [(c, e) for c in a["configs"] for e in a["estimators"]]
    head = ["rotors", "effectiveness"] + [_label(c, e) for c, e in header_cols]
    manoeuvres = sorted({_manoeuvre(r) for r in rows}, key=lambda m: (m != "hover", m))
    for man in manoeuvres:
        d.h(2, f"Survival: {man}")
        table = []
        for rs in a["rotor_sets"]:
            for ef in a["effectiveness"]:
                cells = [_rate(a["groups"][(c, e, rs, ef, man)]) for c, e in header_cols]
                if any(x != "-" for x in cells):
                    table.append([rs, f"{ef:g}"] + cells)
        d.table(head, table)
    airframe_section(d, all_rows, a["nss_varies"])
    d.h(2, "Envelope boundary: the least effectiveness survived")
    d.p(
        "Per rotor set: the least effectiveness at which any case survived, and in brackets "
        "the least from which every case (at that effectiveness and above) survived."
    )
    table = []
    for rs in a["rotor_sets"]:
        row = [rs]
        for c, e in header_cols:
            lo, every = a["boundary"][(c, e, rs)]
            row.append(f"{_fmt(lo, '{:g}')} ({_fmt(every, '{:g}')})")
        table.append(row)
    d.table(["rotors"] + [_label(c, e) for c, e in header_cols], table)
    if any(v["pairs"] for v in a["cost"].values()):
        d.h(2, "Cost of online estimation: adaptive against oracle")
        d.p(
            "Paired cases (the same inputs, estimator adaptive or oracle); metrics over the "
            "pairs where both survived (recovery time: where both recovered within 0.5 m). "
            "Difference: adaptive minus oracle, per pair."
        )
        for c, v in a["cost"].items():
            if not v["pairs"]:
                continue
            d.h(3, c)
            d.p(
                f"{v['pairs']} pairs: both survived {v['both']}, only the oracle "
                f"{v['oracle_only']}, only adaptive {v['adaptive_only']}."
            )
            t = []
            for m, s in v["metrics"].items():
                t.append(
                    [m, str(s["n"])]
                    + [_fmt(x) for k in ("adaptive", "oracle", "difference") for x in s[k]]
                )
            d.table(
                ["metric", "pairs"]
                + [
                    f"{k} {q}"
                    for k in ("adaptive", "oracle", "difference")
                    for q in ("median", "worst")
                ],
                t,
            )
    axes = [
        k
        for k in ("onset_s", "step_north_m", "step_before_onset_s", "wind_m_s", "turbulence_m_s")
        + ("gps_noise_scale", "mass_scale", "seed")
        if k in rows[0] and len({r[k] for r in rows}) > 1
    ]
    if axes:
        d.h(2, "Survival by condition")
        for k in axes:
            table = []
            for v in sorted({r[k] for r in rows}):
                cells = [
                    _rate(
                        [
                            r
                            for r in rows
                            if r[k] == v
                            and r["estimator"] == e
                            and _config(r, a["nss_varies"]) == c
                        ]
                    )
                    for c, e in header_cols
                ]
                table.append([f"{k} = {v:g}"] + cells)
            d.table([k] + [_label(c, e) for c, e in header_cols], table)
    d.h(2, "Heatmaps")
    for p, alt in zip(figs, ("survival rate", "median altitude loss"), strict=True):
        d.img(p, alt)
    return d


def write_report(out: Path, rows: list[dict], meta: dict) -> list[Path]:
    """campaign.md, campaign.html and the heatmaps in `out`; returns their paths."""
    d = build(rows, meta, out)
    md, page = out / "campaign.md", out / "campaign.html"
    md.write_text(d.markdown())
    page.write_text(d.html(f"Campaign {meta.get('name', '')}"))
    return [md, page, *(out / f for f in FIGURES)]
