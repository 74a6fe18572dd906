"""Where a lockstep step of the MAVLink pair goes: both processes of the paper scenario run with
wall-clock accumulators around the methods of each phase (one `perf_counter` pair per call, not
a profiler: the rest runs at full speed), then a table of the mean time per call and per step.

    python -m tools.bench.pair_phases [--duration S] [--out DIR]

The plant: sensor sampling and packing, the send, the wait for the answer, parsing, the plant
step, the land detector, the navigator, telemetry, the trace; the companion: parsing, the
controller's command and learn, the send, the trace row, telemetry. Warm-up calls are left out
(the accumulators start with the loops). Numbers of one machine at one load: compare runs of the
same session, interleaved.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"

PLANT_PHASES = (  # (module, class or None, attribute, label)
    ("sitl.autopilot.node", "PlantNode", "_sensor_packets", "sensors sampled and packed"),
    ("sitl.sensors", "SensorSuite", "sample", "  of which SensorSuite.sample"),
    ("sitl.autopilot.companion_link", "CompanionLink", "send_sample", "sensor datagram sent"),
    ("sitl.autopilot.node", "PlantNode", "_await_answer", "waiting for the answer (all)"),
    ("hexftc.link.wire", "DatagramParser", "parse", "datagrams parsed"),
    ("sitl.autopilot.routing", "Router", "from_companion", "companion message handled"),
    ("sitl.plant", "Plant", "step", "plant step (3 ms)"),
    ("sitl.autopilot.node", "PlantNode", "_landing_tick", "land detector"),
    ("sitl.autopilot.scenario_driver", "ScenarioDriver", "tick", "timeline and navigator"),
    ("sitl.autopilot.telemetry", "Telemetry", "tick", "ground-station telemetry"),
    ("sitl.autopilot.node", "PlantNode", "_row", "trace row"),
    ("sitl.autopilot.record", "PlantRecord", "tick", "trace / tlog streaming slice"),
)
COMPANION_PHASES = (
    ("hexftc.link.wire", "DatagramParser", "parse", "datagrams parsed"),
    ("hexftc.companion.process", "CompanionNode", "handle", "message handled"),
    ("hexftc.companion.process", "CompanionNode", "step", "step (all, to the trace)"),
    ("hexftc.control.controller", "Controller", "command", "  Controller.command"),
    ("hexftc.companion.process", "CompanionNode", "send", "  datagram sent"),
    ("hexftc.control.controller", "Controller", "learn", "  Controller.learn"),
    ("hexftc.outputs.trace", None, "controller_values", "  trace row"),
    ("hexftc.companion.process", "CompanionNode", "telemetry", "  telemetry"),
)


def _instrument(phases, on: list) -> dict:
    """Wrap each phase's callable; accumulators count only while on[0] (the loop runs)."""
    import importlib

    acc = defaultdict(lambda: [0.0, 0])
    pc = time.perf_counter
    for mod, cls, attr, label in phases:
        owner = importlib.import_module(mod)
        owner = getattr(owner, cls) if cls else owner
        f = getattr(owner, attr)

        def wrapped(*a, _f=f, _a=acc[label], **k):
            if not on[0]:
                return _f(*a, **k)
            t = pc()
            try:
                return _f(*a, **k)
            finally:
                _a[0] += pc() - t
                _a[1] += 1

        setattr(owner, attr, wrapped)
    return acc


def child(which: str, out: str, argv: list[str]) -> int:
    """One process of the pair, instrumented; its accumulators into `out` (JSON) at the end."""
    on = [False]
    if which == "plant":
        import sitl.autopilot.node as main_mod

        acc = _instrument(PLANT_PHASES, on)
        loop_owner, loop = main_mod.PlantNode, "_run_lockstep"
    else:
        import hexftc.companion.process as main_mod

        acc = _instrument(COMPANION_PHASES, on)
        loop_owner, loop = main_mod.CompanionNode, "_loop"
    run_loop = getattr(loop_owner, loop)

    def counted(self, *a, **k):
        on[0] = True
        try:
            return run_loop(self, *a, **k)
        finally:
            on[0] = False

    setattr(loop_owner, loop, counted)
    try:
        return main_mod.main(argv)
    finally:
        Path(out).write_text(json.dumps({k: v for k, v in acc.items()}))


def run(duration_s: float, out: Path) -> dict:
    from hexftc.link import transport

    base = str(transport.free_port_base())
    common = [str(PAPER), "--port-base", base, "--lockstep"]
    me = [sys.executable, "-m", "tools.bench.pair_phases", "--child"]
    from .common import fly_pair

    comp = [*me, "companion", str(out / "companion_phases.json"), *common]
    plant = [*me, "plant", str(out / "plant_phases.json"), *common]
    ps, cs = fly_pair(comp, plant, out, duration_s, ROOT)
    steps = cs["steps"]
    res = {"steps": steps, "wall_s": ps["wall_time_s"], "realtime_factor": ps["realtime_factor"]}
    for side in ("plant", "companion"):
        st = ps if side == "plant" else cs
        res[f"{side}_cpu_us_per_step"] = st["cpu_time_s"] / steps * 1e6
        ph = json.loads((out / f"{side}_phases.json").read_text())
        res[side] = {
            k: {
                "calls": n,
                "us_per_call": s / n * 1e6 if n else 0.0,
                "us_per_step": s / steps * 1e6,
            }
            for k, (s, n) in ph.items()
        }
    return res


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(argv[1], argv[2], argv[3:])
    p = argparse.ArgumentParser(prog="pair_phases", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="simulated s (default 30)")
    p.add_argument("--out", default=None, help="keep the run's files here")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="pair_phases_") as tmp:
        out = Path(a.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        r = run(a.duration, out)
    print(f"{r['steps']} steps, wall {r['wall_s']:.2f} s, {r['realtime_factor']:.2f}x real time")
    for side in ("plant", "companion"):
        print(f"{side}: CPU {r[side + '_cpu_us_per_step']:.0f} us per step")
        for k, v in r[side].items():
            n, per_call, per_step = v["calls"], v["us_per_call"], v["us_per_step"]
            print(f"  {k:34s} {n:7d} calls {per_call:8.1f} us  {per_step:7.1f} us/step")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
