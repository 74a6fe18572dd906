"""Where the paper's attitude loop stops coping with a spin (issue 16, docs/airframes.md "The
spin limit"): the Firefly with rotor 1 totally failed, its drag-moment ratio k_M scaled by
`--scales` (the yaw moment left after the failure grows with it, and so does the predicted
steady spin, min |N| over the yaw damping, `hexftc airframe`; the allocation's trade-offs do
not change: every yaw moment and the yaw range scale together) and its yaw damping (rotor drag
k_D and fuselage d_rot) by `--damping` (the spin grows as 1 / damping, the spin-up time J_zz /
D_yaw with it: a flight then sweeps the spin rates it passes through on the way up); each flown
in hover by `hexftc sim` (the paper's controller, estimator adaptive) for `--duration` or until
it crashed.

    .venv/bin/python tools/spin_limit.py [--scales 1 2 4 ...] [--damping 1] [--duration 155]
                                         [--json FILE]

Prints one row per case: predicted spin, measured spin (last 5 s / highest), the position error
at the end, crashed (and the yaw rate then) or survived.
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


def fly(
    scale: float, duration_s: float, rotor: int = 1, airframe: str = "firefly",
    damping: float = 1.0,
    t_act_s: float | None = None,
) -> dict:  # fmt: skip
    """One flight: the airframe with k_M_m x scale and its yaw damping x damping (and its motor
    time constant t_act_s if given), `rotor` off at ONSET_S, hover."""
    base = Vehicle(airframe=airframe)
    veh = dataclasses.replace(
        base,
        k_M_m=base.k_M_m * scale,
        rotor_drag_k_D_N_s_m=base.rotor_drag_k_D_N_s_m * damping,
        rot_damping_N_m_s=base.rot_damping_N_m_s * damping,
        T_act_s=base.T_act_s if t_act_s is None else t_act_s,
    )
    pred = failure_case(veh, [rotor])
    sc = dataclasses.replace(
        load_scenario(HOVER),
        name=f"spin_{airframe}_kM{scale:g}_D{damping:g}",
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
    before = (t >= ONSET_S) & (t <= (crash_t if crash_t is not None else t[-1]))
    return {
        "airframe": airframe,
        "rotor": rotor,
        "k_M_scale": scale,
        "damping_scale": damping,
        "T_act_s": veh.T_act_s,
        "spin_up_s": float(veh.J[2, 2] / pred["yaw_damping_N_m_s"]),
        "k_M_m": veh.k_M_m,
        "min_yaw_moment_N_m": pred["min_yaw_moment_N_m"],
        "predicted_spin_deg_s": pred["steady_yaw_rate_deg_s"],
        "crashed": bool(s["crashed"]),
        "crash_t_s": None if crash_t is None else crash_t - ONSET_S,
        "end_yaw_rate_deg_s": ev.get("end_yaw_rate_deg_s"),
        "max_yaw_rate_deg_s": float(np.max(r[before])),
        "end_error_m": ev.get("end_error_m"),
        "final_error_15s_m": ev.get("final_error_m"),
        "max_tilt_deg": ev.get("max_tilt_deg"),
        "wall_s": time.perf_counter() - t0,
    }


def table(rows: list[dict]) -> str:
    out = [
        "| k_M x | damping x | T_act (s) | min \\|N\\| (N m) | predicted spin (deg/s) "
        "| spin-up J_zz/D (s) | measured: end / max (deg/s) | end error (m) | outcome |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        pred, end, err = r["predicted_spin_deg_s"], r["end_yaw_rate_deg_s"], r["end_error_m"]
        what = (
            f"crashed {r['crash_t_s']:.1f} s after the failure, at {r['max_yaw_rate_deg_s']:.0f}"
            " deg/s"
            if r["crashed"]
            else ("survived" if (err or math.inf) <= 2.0 else "flying, off by > 2 m")
        )
        out.append(
            f"| {r['k_M_scale']:g} | {r['damping_scale']:g} | {r['T_act_s']:g} | "
            f"{r['min_yaw_moment_N_m']:.4g} | "
            f"{'-' if pred is None else f'{pred:.0f}'} | {r['spin_up_s']:.0f} | "
            f"{'-' if end is None else f'{end:.0f}'} / {r['max_yaw_rate_deg_s']:.0f} | "
            f"{'-' if err is None else f'{err:.2f}'} | {what} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scales", nargs="+", type=float, default=SCALES, help="factors on k_M_m")
    p.add_argument("--duration", type=float, default=155.0, help="flight length, s")
    p.add_argument("--damping", type=float, default=1.0, help="factor on k_D and d_rot")
    p.add_argument("--t-act", type=float, default=None, help="motor time constant, s")
    p.add_argument("--airframe", default="firefly", help="a shipped airframe (default firefly)")
    p.add_argument("--rotor", type=int, default=1, help="the failed rotor")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args(argv)
    rows = [fly(s, a.duration, a.rotor, a.airframe, a.damping, a.t_act) for s in a.scales]
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
