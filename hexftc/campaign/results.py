"""Per-case results (`DIR/results/CASE_ID.json`, written atomically as each case completes) and
`DIR/results.csv` assembled from them.

A row's metrics come from the case's `summary.json` dict (`hexftc.analysis.metrics.summarize`,
the same numbers `hexftc sim DIR/cases/CASE_ID.toml` writes), from the fault events at the
onset (rotors failing together share one window):

- crashed: the plant recorded a crash (hard impact or excessive tilt on the ground);
- survived: not crashed, and over the last `FINAL_WINDOW_S` (2 s) of the event window (15 s
  after the onset, or the end of the flight) the position error, counted from the second before
  the onset, stays within `SURVIVAL_RADIUS_M` (2 m) of the reference x_d of (6);
- max_altitude_loss_m, max_horizontal_drift_m, recovery_time_s (back within 0.5 m and staying
  there; empty if not by the end of the window), max_tilt_deg: of that window;
- lambda_hat_settle_time_s: the latest of the failed rotors' lam_hat settling times (within 0.1
  of the true effectiveness; empty if any does not settle);
- steady_yaw_rate_deg_s: mean |yaw rate| over the window's last 5 s;
- end_yaw_rate_deg_s, end_error_m: the mean |yaw rate| over the flight's last 5 s and the
  largest position error (as above) over its last 2 s: where a long spin-up has settled (the
  event window ends 15 s after the onset);
- thrust_loss_after_s: ArduCopter's cases only: from the onset to its first "Potential Thrust
  Loss" (empty if none within 15 s; docs/ardupilot.md);
- wall_s: the case's seconds in its worker (build, flight and summary; kernel loading excluded).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

from hexftc.campaign.cases import ACAI_COLUMNS, AIRFRAME_COLUMNS, BASE_INPUTS, EXTRA_INPUTS, Case

SURVIVAL_RADIUS_M = 2.0
METRICS = (
    "crashed",
    "survived",
    "max_altitude_loss_m",
    "max_horizontal_drift_m",
    "recovery_time_s",
    "lambda_hat_settle_time_s",
    "steady_yaw_rate_deg_s",
    "end_yaw_rate_deg_s",
    "end_error_m",
    "max_tilt_deg",
    "wall_s",
)
ARDUCOPTER_METRICS = ("thrust_loss_after_s",)  # columns only when ArduCopter flies cases


def columns(present: set, arducopter: bool = False) -> list[str]:
    """results.csv columns: case_id, the airframe, the issue's inputs, the extra axes the spec
    names, the failure's ACAI, metrics (thrust_loss_after_s only when ArduCopter flies cases)."""
    extra = ARDUCOPTER_METRICS if arducopter else ()
    inputs = (*AIRFRAME_COLUMNS, *BASE_INPUTS, *(a for a in EXTRA_INPUTS if a in present))
    return ["case_id", *inputs, *ACAI_COLUMNS, *METRICS, *extra]


def case_metrics(summary: dict, onset_s: float) -> dict:
    """The row metrics (all but wall_s) of a case from its summary dict."""
    evs = [e for e in summary.get("events", []) if abs(e["t_s"] - onset_s) < 1e-9]
    crashed = bool(summary.get("crashed", False))
    if not evs:
        raise ValueError(f"summary has no fault event at the onset t = {onset_s} s")
    e = evs[0]
    settle = [x["lambda_hat_settle_time_s"] for x in evs]
    final = e.get("final_error_m")
    out = {
        "crashed": crashed,
        "survived": (not crashed) and final is not None and final <= SURVIVAL_RADIUS_M,
        "max_altitude_loss_m": e["max_altitude_loss_m"],
        "max_horizontal_drift_m": e["max_horizontal_drift_m"],
        "recovery_time_s": e["recovery_time_s"],
        "lambda_hat_settle_time_s": None if any(x is None for x in settle) else max(settle),
        "steady_yaw_rate_deg_s": e["mean_yaw_rate_deg_s"],
        "end_yaw_rate_deg_s": e.get("end_yaw_rate_deg_s"),
        "end_error_m": e.get("end_error_m"),
        "max_tilt_deg": e.get("max_tilt_deg"),
    }
    for k in ARDUCOPTER_METRICS:  # ArduCopter's summaries only
        if k in e:
            out[k] = e[k]
    return out


def make_row(case: Case, result: dict) -> dict:
    row = {"case_id": case.case_id, **case.inputs}
    row.update(case_metrics(result["summary"], case.onset_s))
    row["wall_s"] = float(result["wall_s"])
    return row


def _atomic_write(path: Path, text: str) -> None:
    """Write-then-rename in the same directory: a reader sees the old file or the whole new
    one, never a part (also after kill -9 or a power loss: fsync before the rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_result(out: Path, case: Case, result: dict, row: dict) -> None:
    doc = {
        "case_id": case.case_id,
        "case_sha256": case.sha256,
        "row": row,
        "cpu_s": result.get("cpu_s"),
        "summary": result["summary"],
    }
    _atomic_write(out / "results" / f"{case.case_id}.json", json.dumps(doc, indent=1) + "\n")


def load_result(out: Path, case: Case) -> dict | None:
    """The stored row of a case, or None if absent, unreadable or for another case file."""
    p = out / "results" / f"{case.case_id}.json"
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("case_sha256") != case.sha256:
        return None
    row = doc.get("row")
    return row if isinstance(row, dict) else None


def _cell(x) -> str:
    if x is None:
        return ""
    if isinstance(x, bool):
        return "True" if x else "False"
    if isinstance(x, float):
        return repr(x) if math.isfinite(x) else ""
    return str(x)


def write_csv(path: Path, rows: list[dict], cols: list[str]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    _atomic_write(path, buf.getvalue())


def read_csv(path) -> list[dict]:
    """results.csv back as dicts with typed values (floats, ints, bools, None for empty)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        t = {}
        for k, v in r.items():
            if k in ("case_id", "airframe", "rotors", "allocator", "estimator"):
                t[k] = v
            elif k in ("nss", "crashed", "survived"):
                t[k] = v == "True"
            elif k == "seed":
                t[k] = int(v)
            else:
                t[k] = float(v) if v != "" else None
        out.append(t)
    return out
