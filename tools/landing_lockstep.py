"""Every single rotor x every landing path through the MAVLink pair in lockstep (issue 17): the
flights of `tests/test_landing.py::test_lockstep_pair_lands_and_disarms` (its scenarios and its
pymavlink ground station, imported from tests/), for all six rotors, with the table that
docs/failsafes.md shows.

    .venv/bin/python tools/landing_lockstep.py --out runs/landing [--json FILE] [--rotors 1 2]

Paths: LAND command and RTL sent by the ground station (COMMAND_LONG), a mission LAND item and
the GPS-loss landing from the scenario. The link-loss fallback has no lockstep form (the plant
waits for the companion instead of flying on: docs/failsafes.md), so its row stays in process
and in real time. Exit 1 if any flight did not land, disarm and stay down.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import numpy as np  # noqa: E402
from helpers import launch, load_npz  # noqa: E402
from test_landing import LIFTOFF_M, SCRIPTS, _Watch, scenario_text  # noqa: E402

from hexftc.link import wire  # noqa: E402

m2 = wire.mavlink2
PATHS = ("land_command", "mission_land", "rtl", "gps_loss")
LABEL = {"land_command": "LAND command", "mission_land": "mission LAND", "rtl": "RTL",
         "gps_loss": "GPS-loss landing"}  # fmt: skip


def fly(out: Path, path: str, rotor: int) -> dict:
    """One lockstep flight; its numbers (touchdown time and speed, landed and disarmed after
    touchdown, highest point after it, what the ground station saw last)."""
    out.mkdir(parents=True, exist_ok=True)
    scen = out / "land.toml"
    scen.write_text(scenario_text(path, rotor))
    t0 = time.monotonic()
    with _Watch(SCRIPTS.get(path)) as gcs:
        s, _ = launch(out / "run", scen, gcs=gcs.url())
        time.sleep(0.5)
    wall = time.monotonic() - t0
    ev = [e for e in s["event_log"] if e["source"] == "plant"]
    t_of = {k: next((e["t_s"] for e in ev if e["kind"] == k), None) for k in ("landed", "disarmed")}
    tr = load_npz(out / "run")
    t, d, vd = tr["t_s"], tr["pos_true_ned_m"][:, 2], tr["vel_true_ned_m_s"][:, 2]
    on = (d >= -LIFTOFF_M) & (vd < 0.1)
    i = int(np.argmax(on)) if on.any() else None
    n = {"path": path, "rotor": rotor, "crashed": bool(s["crashed"]), "wall_s": round(wall, 2)}
    if i is None or t_of["landed"] is None or t_of["disarmed"] is None:
        return n | {"ok": False, "events": [(e["t_s"], e["kind"]) for e in ev]}
    speed = float(tr["vel_true_ned_m_s"][max(i - 1, 0), 2])  # down, the row before the contact
    h_after = float(-d[i:].min())
    idle = bool(np.all(tr["u_bar_applied"][t > t_of["landed"] + 0.01] == 0.0))
    seen = (gcs.last("landed_state"), gcs.last("system_status"), gcs.last("armed"))
    ok = not s["crashed"] and h_after < LIFTOFF_M and idle
    ok = ok and seen == (m2.MAV_LANDED_STATE_ON_GROUND, m2.MAV_STATE_STANDBY, 0)
    return n | {
        "ok": bool(ok),
        "touchdown_s": float(t[i]),
        "touchdown_speed_m_s": speed,
        "landed_after_s": t_of["landed"] - float(t[i]),
        "disarmed_after_s": t_of["disarmed"] - float(t[i]),
        "max_height_after_m": h_after,
    }


def table(results: list[dict], rotors) -> str:
    rows = ["| path | " + " | ".join(f"rotor {r}" for r in rotors) + " |",
            "|---|" + "---|" * len(rotors)]  # fmt: skip
    by = {(r["path"], r["rotor"]): r for r in results}
    for p in PATHS:
        cells = []
        for r in rotors:
            x = by.get((p, r))
            if x is None:
                cells.append("-")
            elif not x["ok"]:
                cells.append("**did not land**" if "touchdown_s" not in x else "**failed**")
            else:
                h_mm = max(x["max_height_after_m"], 0.0) * 1e3 + 0.0  # no -0.00 on the ground
                cells.append(f"{x['touchdown_speed_m_s']:.2f} m/s, {x['landed_after_s']:.2f} s, "
                             f"{x['disarmed_after_s']:.2f} s, {h_mm:.2f} mm")  # fmt: skip
        rows.append(f"| {LABEL[p]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for the runs")
    ap.add_argument("--json", type=Path, help="write the numbers here")
    ap.add_argument("--rotors", type=int, nargs="+", default=list(range(1, 7)))
    ap.add_argument("--paths", nargs="+", choices=PATHS, default=list(PATHS))
    a = ap.parse_args(argv)
    if any(not 1 <= r <= 6 for r in a.rotors):
        ap.error("--rotors: 1 to 6 (the Firefly's)")
    results = []
    for p in a.paths:
        for r in a.rotors:
            x = fly(a.out / f"{p}_r{r}", p, r)
            results.append(x)
            print(json.dumps(x), flush=True)
    print(table(results, a.rotors))
    if a.json:
        a.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0 if all(x["ok"] for x in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
