"""docs/airframes.md from the shipped airframes: a drawing of each (docs/img/airframe_NAME.png,
top view as PX4's airframe reference draws them) and the ACAI tables (`hexftc airframe`).

    .venv/bin/python tools/airframe_docs.py           # redraw the figures, rewrite the tables
    .venv/bin/python tools/airframe_docs.py --check   # exit 1 if the tables are stale (a test)
    .venv/bin/python tools/airframe_docs.py --flights SPIN_DIR CAMPAIGN_DIR HEALTHY_DIR
        # the flights-survived columns from two campaigns' results.csv (airframes_spin.toml,
        # airframes.toml) and a healthy hover of the same length and seed (`hexftc sim
        # sitl/scenarios/hover.toml --duration 155 --seed 1 --out HEALTHY_DIR`: the GPS
        # wander alone) into docs/data/airframe_flights.json, then the tables

The tables sit between `<!-- acai-table: NAME -->` and `<!-- /acai-table -->` markers; edit the
airframes or hexftc/analysis/acai.py, not the tables. The flights-survived columns come from
docs/data/airframe_flights.json (measured, committed with the commit and machine load it was
measured at).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hexftc.analysis.acai import analyse  # noqa: E402
from hexftc.model.airframe import shipped_airframes  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402

DOC = ROOT / "docs" / "airframes.md"
IMG = ROOT / "docs" / "img"
BLOCK = re.compile(r"(<!-- acai-table: ([\w-]+) -->\n)(.*?)(<!-- /acai-table -->)", re.DOTALL)
# the order of the docs: the default first
ORDER = ("firefly", "hexa_ppnnpn", "hexa_x_ardupilot", "hexa_tilted", "hexa_y6", "quad_x",
         "octo_x", "octo_coax_x8")  # fmt: skip
FLIGHTS_JSON = ROOT / "docs" / "data" / "airframe_flights.json"
YAW_HELD_DEG_S = 10.0  # steady |yaw rate| below this: yaw held (issue 16)


def flights() -> dict:
    """The measured flights per airframe (docs/data/airframe_flights.json), {} if absent; each
    airframe's entry also gets the healthy flight's end error ("baseline_end_error_m")."""
    try:
        doc = json.loads(FLIGHTS_JSON.read_text())
        out = doc["airframes"]
    except (OSError, ValueError, KeyError):
        return {}
    for a in out.values():
        a["baseline_end_error_m"] = doc.get("baseline_end_error_m", 0.0)
    return out


def _single_cell(f: dict | None, baseline_m: float = 0.0) -> str:
    """A long hover after one total failure: survived with yaw held / given up, or crashed;
    the position held when the end error is within 2 m of the healthy flight's (the GPS
    wander of the seed, `baseline_m`)."""
    if f is None:
        return "-"
    if f["crashed"]:
        return f"crashed ({f['crash_after_s']:.1f} s)" if f.get("crash_after_s") else "crashed"
    if f["end_error_m"] is None or f["end_error_m"] > baseline_m + 2.0:
        return f"flies, {f['end_error_m']:.1f} m off ({f['end_yaw_rate_deg_s']:.0f} deg/s)"
    yaw = f["end_yaw_rate_deg_s"]
    return f"yes, yaw {'held' if yaw < YAW_HELD_DEG_S else 'given up'} ({yaw:.0f} deg/s)"


def _summary_cell(fl: dict | None) -> str:
    if not fl:
        return "-"
    singles = fl.get("singles", {}).values()
    base = fl.get("baseline_end_error_m", 0.0)
    ok = [f for f in singles if _single_cell(f, base).startswith("yes")]
    held = [f for f in ok if f["end_yaw_rate_deg_s"] < YAW_HELD_DEG_S]
    c = fl.get("campaign", {})
    s, p = c.get("single", [0, 0]), c.get("pair", [0, 0])
    return (
        f"singles {len(ok)}/{len(singles)} ({len(held)} yaw held); campaign, total failure: "
        f"singles {s[0]}/{s[1]}, pairs {p[0]}/{p[1]}"
    )


def names() -> list[str]:
    shipped = shipped_airframes()
    return [n for n in ORDER if n in shipped] + [n for n in shipped if n not in ORDER]


def _f(x, spec=".3f") -> str:
    return "-" if x is None else format(x, spec)


def reports() -> dict[str, dict]:
    return {n: analyse(Vehicle(airframe=n), n, 2) for n in names()}


def summary_table(reps: dict, fl: dict | None = None) -> str:
    rows = [
        "| airframe | N | healthy acai_full / yaw_free | single failures: full / yaw_free / none "
        "| worst single acai_full | single-failure spin (deg/s) | pairs: full / yaw_free / none "
        "| flights survived |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in reps.items():
        n = r["n_rotors"]
        singles, pairs = r["failures"][:n], r["failures"][n:]
        cs, cp = Counter(f["verdict"] for f in singles), Counter(f["verdict"] for f in pairs)
        spins = [f["steady_yaw_rate_deg_s"] for f in singles]
        known = [s for s in spins if s is not None]
        spin = f"{min(known):.0f}-{max(known):.0f}" if known else "-"
        if known and round(min(known)) == round(max(known)):
            spin = f"{min(known):.0f}" + ("" if len(known) == len(spins) else " (others: none)")
        rows.append(
            f"| `{name}` | {n} | {r['nominal']['acai_full']:.3f} / "
            f"{r['nominal']['acai_yaw_free']:.3f} | {cs['full']} / {cs['yaw_free']} / "
            f"{cs['none']} | {min(f['acai_full'] for f in singles):+.4f} | {spin} | "
            f"{cp['full']} / {cp['yaw_free']} / {cp['none']} | "
            f"{_summary_cell((fl or {}).get(name))} |"
        )
    return "\n".join(rows) + "\n"


def singles_table(r: dict, fl: dict | None = None) -> str:
    rows = [
        "| failed rotor | acai_full | acai_yaw_free | verdict | min \\|N\\| (N m) "
        "| yaw damping (N m s) | steady spin (deg/s) | flights survived |",
        "|---|---|---|---|---|---|---|---|",
    ]
    fl = fl or {}
    for f in r["failures"][: r["n_rotors"]]:
        flown = _single_cell(fl.get("singles", {}).get(str(f["rotors"][0])),
                             fl.get("baseline_end_error_m", 0.0))  # fmt: skip
        rows.append(
            f"| {f['rotors'][0]} | {f['acai_full']:+.4f} | {f['acai_yaw_free']:+.4f} | "
            f"{f['verdict']} | {_f(f['min_yaw_moment_N_m'], '.4g')} | "
            f"{_f(f['yaw_damping_N_m_s'], '.3g')} | {_f(f['steady_yaw_rate_deg_s'], '.0f')} | "
            f"{flown} |"
        )
    n = r["n_rotors"]
    pairs = r["failures"][n:]
    full = [f"{a}+{b}" for a, b in (f["rotors"] for f in pairs if f["verdict"] == "full")]
    yf = [f"{a}+{b}" for a, b in (f["rotors"] for f in pairs if f["verdict"] == "yaw_free")]
    rows.append("")
    rows.append(f"Pairs ({len(pairs)}): full: {', '.join(full) or 'none'}; yaw_free: "
                f"{', '.join(yf) or 'none'}; the others none.")  # fmt: skip
    return "\n".join(rows) + "\n"


def tables(reps: dict) -> dict[str, str]:
    fl = flights()
    out = {"summary": summary_table(reps, fl)}
    for name, r in reps.items():
        out[name] = singles_table(r, fl.get(name))
    return out


def healthy_end_error(run_dir: Path, onset_s: float = 5.0) -> float:
    """The end error of a healthy flight as the campaigns count it (last 2 s, from the mean
    error over the second before onset_s): the GPS wander of its seed."""
    with np.load(run_dir / "trace.npz") as z:
        t, err = z["t_s"], z["pos_true_ned_m"] - z["pos_ref_ned_m"]
    ok = np.all(np.isfinite(err), axis=1)
    pre = err[(t >= onset_s - 1.0) & (t < onset_s) & ok].mean(axis=0)
    last = (t >= t[-1] - 2.0) & ok
    return float(np.max(np.linalg.norm(err[last] - pre, axis=1)))


def measure(spin_dir: Path, campaign_dir: Path, healthy_dir: Path) -> dict:
    """docs/data/airframe_flights.json's content from two campaigns' results.csv: per airframe
    the long hovers after each single total failure (airframes_spin.toml: crashed, end yaw
    rate, end error) and, from airframes.toml, the adaptive total-failure flights survived
    (singles, pairs; hover and step, every seed)."""
    from hexftc.campaign import read_csv

    out: dict = {}
    for r in read_csv(spin_dir / "results.csv"):
        if r["estimator"] != "adaptive" or "+" in r["rotors"] or r["effectiveness"] != 0.0:
            continue
        a = out.setdefault(r["airframe"], {"singles": {}, "campaign": {}})
        doc = json.loads((spin_dir / "results" / f"{r['case_id']}.json").read_text())
        crash = (doc["summary"].get("crash") or [{}])[0].get("t_s")
        a["singles"][r["rotors"]] = {
            "crashed": r["crashed"],
            "crash_after_s": None if crash is None else crash - r["onset_s"],
            "survived_window": r["survived"],
            "end_yaw_rate_deg_s": r["end_yaw_rate_deg_s"],
            "end_error_m": r["end_error_m"],
            "steady_yaw_rate_deg_s": r["steady_yaw_rate_deg_s"],
            "max_tilt_deg": r["max_tilt_deg"],
        }
    for r in read_csv(campaign_dir / "results.csv"):
        if r["estimator"] != "adaptive" or r["effectiveness"] != 0.0:
            continue
        a = out.setdefault(r["airframe"], {"singles": {}, "campaign": {}})
        cell = a["campaign"].setdefault("pair" if "+" in r["rotors"] else "single", [0, 0])
        cell[0] += bool(r["survived"])
        cell[1] += 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                            capture_output=True).stdout.strip()  # fmt: skip
    return {"commit": commit, "spin": str(spin_dir), "campaign": str(campaign_dir),
            "baseline_end_error_m": healthy_end_error(healthy_dir),
            "airframes": out}  # fmt: skip


def render(text: str, tabs: dict) -> str:
    return BLOCK.sub(lambda m: m.group(1) + tabs[m.group(2)] + m.group(4), text)


# -- drawings ----------------------------------------------------------------------------------
def draw(name: str, path: Path) -> None:
    """Top view, nose up: arms, rotor discs (coaxial lower ones dashed), numbers, spin arrows
    (green clockwise, blue counter-clockwise seen from above), tilted thrust as arrows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, FancyArrowPatch

    v = Vehicle(airframe=name)
    p, ax_dir = v.rotor_position_frd_m, v.rotor_axis_frd
    r = v.rotor_radius_m
    fig, ax = plt.subplots(figsize=(4.2, 4.6), dpi=110)
    span = float(np.max(np.hypot(p[:, 0], p[:, 1]))) + 1.6 * r
    ax.add_patch(Circle((0, 0), 0.25 * span, color="0.85", zorder=1))
    ax.annotate("", xy=(0, 0.22 * span), xytext=(0, -0.05 * span),
                arrowprops={"arrowstyle": "-|>", "color": "0.35", "lw": 2}, zorder=2)  # fmt: skip
    ax.text(0, -0.13 * span, "front", ha="center", va="center", fontsize=7, color="0.35")
    groups: dict = {}  # rotors sharing a hub in plan view (coaxial), top first
    for i in range(v.n_rotors):
        groups.setdefault((round(float(p[i, 0]), 4), round(float(p[i, 1]), 4)), []).append(i)
    for members in groups.values():
        members.sort(key=lambda j: p[j, 2])  # z down: the top rotor first
    for members in groups.values():
        for k, i in enumerate(members):
            x, y = p[i, 0], p[i, 1]
            lower, coax = k > 0, len(members) > 1
            ax.plot([0, y], [0, x], color="0.5", lw=3, zorder=1, solid_capstyle="round")
            ccw = v.rotors[i].direction == "ccw"
            color = "tab:blue" if ccw else "tab:green"
            rad = r * (1.12 if lower else 1.0)
            ax.add_patch(Circle((y, x), rad, fill=False, ec=color, lw=1.6,
                                ls="--" if lower else "-", zorder=3))  # fmt: skip
            # spin: an arc on the disc's near (top rotor) or far (lower) side, arrow at its end;
            # counter-clockwise on the page (a top view) for "ccw"
            lo, hi = (math.radians(20), math.radians(160)) if lower else (
                math.radians(200), math.radians(340))  # fmt: skip
            t = np.linspace(lo, hi, 24) if ccw else np.linspace(hi, lo, 24)
            rr = rad * 0.75
            ax.plot(y + rr * np.cos(t), x + rr * np.sin(t), color=color, lw=1.2, zorder=4)
            tail = (y + rr * math.cos(t[-3]), x + rr * math.sin(t[-3]))
            head = (y + rr * math.cos(t[-1]), x + rr * math.sin(t[-1]))
            ax.add_patch(FancyArrowPatch(tail, head, arrowstyle="-|>", mutation_scale=9,
                                         color=color, lw=1.2, zorder=4))  # fmt: skip
            dy = (0.3 * r if lower else -0.3 * r) if coax else 0.0
            ax.text(y + dy, x, str(i + 1), ha="center", va="center", fontsize=9,
                    fontweight="bold", zorder=5)  # fmt: skip
            tilt = ax_dir[i, :2]
            if np.linalg.norm(tilt) > 1e-6:  # the thrust's horizontal part, 3 radii per unit
                ax.annotate("", xy=(y + 3 * r * tilt[1], x + 3 * r * tilt[0]), xytext=(y, x),
                            arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 1.3},
                            zorder=6)  # fmt: skip
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_aspect("equal")
    ax.axis("off")
    coax = any(len(m) > 1 for m in groups.values())
    legend = "green: clockwise, blue: counter-clockwise (seen from above)"
    if coax:
        legend += "\ndashed: the lower rotor of a coaxial pair"
    if np.any(np.abs(ax_dir[:, :2]) > 1e-6):
        legend += "\nred: horizontal part of the thrust axis (x3)"
    ax.set_title(f"{name}: {v.n_rotors} rotors", fontsize=10)
    fig.text(0.5, 0.02, legend, ha="center", fontsize=6.5, color="0.3")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the tables are stale")
    p.add_argument(
        "--flights",
        nargs=3,
        type=Path,
        metavar=("SPIN_DIR", "CAMPAIGN_DIR", "HEALTHY_DIR"),
        help="measure the flights-survived columns from these campaigns' outputs",
    )
    args = p.parse_args(argv)
    if args.flights:
        FLIGHTS_JSON.parent.mkdir(parents=True, exist_ok=True)
        FLIGHTS_JSON.write_text(json.dumps(measure(*args.flights), indent=1) + "\n")
        print(f"wrote {FLIGHTS_JSON.relative_to(ROOT)}")
    text = DOC.read_text()
    new = render(text, tables(reports()))
    if args.check:
        if new != text:
            print(f"stale: {DOC.relative_to(ROOT)} (run tools/airframe_docs.py)")
            return 1
        return 0
    IMG.mkdir(parents=True, exist_ok=True)
    for n in names():
        draw(n, IMG / f"airframe_{n}.png")
    if new != text:
        DOC.write_text(new)
        print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
