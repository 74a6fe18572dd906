"""Where a campaign flight's CPU time goes: one case flown as a campaign worker flies it.

    .venv/bin/python tools/case_profile.py [CASE.toml ...] [--repeats 3] [--json FILE]

Default cases: two of the envelope (sitl/campaigns/envelope.toml), rotor 3 failing totally at
10 s with the 2.5 m step, still air and 5 m/s wind, adaptive estimator. Each is flown in
process as `hexftc.campaign.engine.run_case` does (`sim.run` with no full trace, no shadow
estimator; kernels loaded first), with the per-step parts wrapped in thread-CPU timers
(`time.thread_time_ns`; the timer's own cost, measured on an empty call, subtracted): the
controller (`Controller.step`: command and learn), the sensors (`SimSensors.sample`), the plant
(`step`), the metrics recorder (`append`); the rest of the process CPU time is the loop and the
per-case work (parse, build, summary). Best of `--repeats` per part. The flight is the same
with or without the timers (they only wrap the calls).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hexftc import sim  # noqa: E402
from hexftc.analysis.metrics import MetricsRecorder  # noqa: E402
from hexftc.control.controller import Controller  # noqa: E402
from hexftc.scenario import parse_scenario  # noqa: E402

PARTS = {  # part: (class, method)
    "controller step (command + learn)": (Controller, "step"),
    "metrics recorder": (MetricsRecorder, "append"),
}


def _sensor_and_plant_classes():
    from sitl import build

    scn = parse_scenario(_envelope_case(0.0), name="probe")
    plant, sensors = build.build_plant(scn, 1)
    return {"sensors": (type(sensors), "sample"), "plant step": (type(plant), "step")}


def _envelope_case(wind_m_s: float) -> dict:
    """The envelope's r3_e0_t10_n2.5 adaptive case (seed 1), as a scenario dict."""
    from hexftc.campaign.cases import generate_cases
    from hexftc.campaign.spec import load_spec

    spec = load_spec(ROOT / "sitl/campaigns/envelope.toml")
    for case in generate_cases(spec):
        d = tomllib.loads(case.toml)
        name = case.case_id
        if (
            name.startswith("r3_e0_t10_n2.5_")
            and f"_w{wind_m_s:g}_" in name
            and "_adaptive_" in name
            and name.endswith("_s1")
        ):
            return d
    raise SystemExit(f"no envelope case r3_e0_t10_n2.5_w{wind_m_s:g}_..._adaptive_..._s1")


def _timer_cost_ns() -> float:
    clock = time.thread_time_ns
    n = 20000
    t0 = clock()
    for _ in range(n):
        clock()
    return (clock() - t0) / n


def profile_case(data: dict, name: str, repeats: int) -> dict:
    parts = {**PARTS, **_sensor_and_plant_classes()}
    sim.warm_up(parse_scenario(data, name=name))
    cost = _timer_cost_ns()
    best: dict[str, float] = {}
    for _ in range(repeats):
        acc = dict.fromkeys(parts, 0)
        calls = dict.fromkeys(parts, 0)
        saved = []
        for part, (cls, meth) in parts.items():
            orig = getattr(cls, meth)

            def timed(self, *a, _orig=orig, _part=part, _acc=acc, _calls=calls, **kw):
                t0 = time.thread_time_ns()
                out = _orig(self, *a, **kw)
                _acc[_part] += time.thread_time_ns() - t0
                _calls[_part] += 1
                return out

            saved.append((cls, meth, orig))
            setattr(cls, meth, timed)
        try:
            c0 = time.process_time()
            scenario = parse_scenario(data, name=name)
            _, summary = sim.run(scenario, shadow_estimator=False, progress=False, warm=False,
                                 trace=False)  # fmt: skip
            total = time.process_time() - c0
        finally:
            for cls, meth, orig in saved:
                setattr(cls, meth, orig)
        row = {p: (acc[p] - cost * calls[p]) / 1e9 for p in parts}
        row["the loop, per-case work, timers (rest)"] = total - sum(row.values())
        row["total CPU"] = total
        for k, v in row.items():
            best[k] = min(best.get(k, v), v)
    best["steps"] = calls["controller step (command + learn)"]
    best["crashed"] = bool(summary.get("crashed"))
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="*", help="case TOML files (default: two envelope cases)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    if a.cases:
        cases = {Path(c).stem: tomllib.loads(Path(c).read_text()) for c in a.cases}
    else:
        cases = {"still air": _envelope_case(0.0), "wind 5 m/s": _envelope_case(5.0)}
    res = {name: profile_case(d, name, a.repeats) for name, d in cases.items()}
    keys = [k for k in next(iter(res.values())) if k not in ("steps", "crashed")]
    print(f"per flight, CPU ms (best of {a.repeats})" + "".join(f" | {n}" for n in res))
    for k in keys:
        print(f"{k}" + "".join(f" | {1e3 * r[k]:.0f}" for r in res.values()))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
