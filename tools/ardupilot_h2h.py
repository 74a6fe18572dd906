"""The head-to-head table of docs/ardupilot.md from a campaign's results.csv.

    .venv/bin/hexftc campaign sitl/campaigns/arducopter.toml --out runs/ap_h2h --workers 1
    .venv/bin/python tools/ardupilot_h2h.py runs/ap_h2h/results.csv

One row per rotor, effectiveness and manoeuvre; per controller (the paper's adaptive
estimator, the oracle, ArduCopter): cases survived over the seeds, then the mean over the
seeds of the altitude loss, horizontal drift and steady yaw rate (m, m, deg/s), and for
ArduCopter the time from the fault to its first "Potential Thrust Loss" (s; "-": none within
15 s) and the rotor it named.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.campaign.results import read_csv  # noqa: E402

CONTROLLERS = (
    ("adaptive", "paper's controller"),
    ("oracle", "oracle"),
    ("arducopter", "ArduCopter"),
)


def _mean(values, fmt="{:.2f}"):
    v = [x for x in values if x is not None]
    return "-" if not v else fmt.format(statistics.fmean(v))


def _named_rotors(results_dir: Path, case_ids) -> str:
    """The rotors ArduCopter's thrust-loss messages named (from the case result files)."""
    named = []
    for cid in case_ids:
        try:
            summary = json.loads((results_dir / f"{cid}.json").read_text())["summary"]
        except (OSError, KeyError, ValueError):
            continue
        ev = summary["events"][0] if summary.get("events") else {}
        named.append(ev.get("thrust_loss_rotor"))
    got = sorted({r for r in named if r is not None})
    return "-" if not got else ",".join(map(str, got))


def table(rows: list[dict], results_dir: Path) -> str:
    groups = defaultdict(list)
    for r in rows:
        manoeuvre = "hover" if not r["step_north_m"] else f"{r['step_north_m']:g} m step"
        groups[(r["rotors"], r["effectiveness"], manoeuvre, r["estimator"])].append(r)
    keys = sorted(
        {k[:3] for k in groups},
        key=lambda k: (int(k[0].split("+")[0]), k[1], k[2] != "hover", k[2]),
    )
    head = ["rotor", "lambda", "manoeuvre"]
    for _, name in CONTROLLERS:
        head += [f"{name}: survived", "alt loss m", "drift m", "yaw deg/s"]
    head += ["ArduCopter: thrust loss after s", "rotor named"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in keys:
        cells = [k[0], f"{k[1]:g}", k[2]]
        for est, _ in CONTROLLERS:
            g = groups.get(k + (est,), [])
            if not g:
                cells += ["", "", "", ""]
                continue
            cells.append(f"{sum(r['survived'] for r in g)}/{len(g)}")
            cells.append(_mean(r["max_altitude_loss_m"] for r in g))
            cells.append(_mean(r["max_horizontal_drift_m"] for r in g))
            cells.append(_mean((r["steady_yaw_rate_deg_s"] for r in g), "{:.0f}"))
        ap = groups.get(k + ("arducopter",), [])
        cells.append(_mean((r.get("thrust_loss_after_s") for r in ap), "{:.2f}"))
        cells.append(_named_rotors(results_dir, [r["case_id"] for r in ap]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", help="a campaign's results.csv")
    a = p.parse_args(argv)
    path = Path(a.results)
    print(table(read_csv(path), path.parent / "results"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
