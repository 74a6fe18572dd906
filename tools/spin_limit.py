"""Where the paper's attitude loop stops coping with a spin (issue 16, docs/airframes.md "The
spin limit"): the Firefly with rotor 1 totally failed, its drag-moment ratio k_M scaled so that
the yaw moment left after the failure (and with it the predicted steady spin, min |N| over the
yaw damping, `hexftc airframe`) grows from the paper's ~150 deg/s to thousands of deg/s; each
flown in hover by `hexftc sim` (the paper's controller, estimator adaptive) until the spin has
settled (J_zz / D_yaw ~ 43 s: 150 s by default) or the vehicle crashed.

    .venv/bin/python tools/spin_limit.py [--scales 1 2 4 ...] [--duration 150] [--json FILE]

Prints one row per scale: predicted spin, measured spin over the last 5 s (or at the crash),
the position error at the end, crashed or survived.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hexftc import sim  # noqa: E402
from hexftc.analysis.acai import failure_case  # noqa: E402
from hexftc.model.vehicle import Vehicle  # noqa: E402
from hexftc.scenario import FaultEvent, load_scenario  # noqa: E402

HOVER = ROOT / "sitl" / "scenarios" / "hover.toml"
SCALES = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)
ONSET_S = 5.0


def fly(scale: float, duration_s: float, rotor: int = 1, airframe: str = "firefly") -> dict:
    """One flight: the airframe with k_M_m x scale, `rotor` off at ONSET_S, hover."""
    base = Vehicle(airframe=airframe)
    veh = dataclasses.replace(base, k_M_m=base.k_M_m * scale)
    pred = failure_case(veh, [rotor])
    sc = dataclasses.replace(
        load_scenario(HOVER),
        name=f"spin_{airframe}_kM{scale:g}",
        duration_s=duration_s,
        vehicle=veh,
        faults=(FaultEvent(ONSET_S, rotor, 0.0),),
    )
    t0 = time.perf_counter()
    tr, s = sim.run(sc, progress=False, trace=False, shadow_estimator=False)
    ev = s["events"][0]
    t = tr["t_s"]
    r = np.degrees(np.abs(tr["omega_true_body_rad_s"][:, 2]))
    crash_t = s["crash"][0]["t_s"] if s.get("crash") else None
    return {
        "airframe": airframe,
        "rotor": rotor,
        "k_M_scale": scale,
        "k_M_m": veh.k_M_m,
        "min_yaw_moment_N_m": pred["min_yaw_moment_N_m"],
        "predicted_spin_deg_s": pred["steady_yaw_rate_deg_s"],
        "crashed": bool(s["crashed"]),
        "crash_t_s": None if crash_t is None else crash_t - ONSET_S,
        "end_yaw_rate_deg_s": ev.get("end_yaw_rate_deg_s"),
        "max_yaw_rate_deg_s": float(np.max(r[t >= ONSET_S])),
        "end_error_m": ev.get("end_error_m"),
        "final_error_15s_m": ev.get("final_error_m"),
        "max_tilt_deg": ev.get("max_tilt_deg"),
        "wall_s": time.perf_counter() - t0,
    }


def table(rows: list[dict]) -> str:
    out = [
        "| k_M x | min \\|N\\| (N m) | predicted spin (deg/s) | measured: end / max (deg/s) "
        "| end error (m) | outcome |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        pred, end, err = r["predicted_spin_deg_s"], r["end_yaw_rate_deg_s"], r["end_error_m"]
        what = (
            f"crashed {r['crash_t_s']:.1f} s after the failure"
            if r["crashed"]
            else ("survived" if (err or math.inf) <= 2.0 else "flying, off by > 2 m")
        )
        out.append(
            f"| {r['k_M_scale']:g} | {r['min_yaw_moment_N_m']:.4g} | "
            f"{'-' if pred is None else f'{pred:.0f}'} | "
            f"{'-' if end is None else f'{end:.0f}'} / {r['max_yaw_rate_deg_s']:.0f} | "
            f"{'-' if err is None else f'{err:.2f}'} | {what} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scales", nargs="+", type=float, default=SCALES, help="factors on k_M_m")
    p.add_argument("--duration", type=float, default=150.0, help="flight length, s")
    p.add_argument("--airframe", default="firefly", help="a shipped airframe (default firefly)")
    p.add_argument("--rotor", type=int, default=1, help="the failed rotor")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args(argv)
    rows = [fly(s, a.duration, a.rotor, a.airframe) for s in a.scales]
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
