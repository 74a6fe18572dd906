"""Where each process of the lockstep pair spends its CPU: both processes of the paper scenario run
under cProfile (the loop only: warm-up and start-up left out), and each function's own time is
put into a part of the shell (MAVLink decode / encode, security gate, socket calls, telemetry,
tlog, sensors, controller, trace, ...). A table of us of CPU per period by part, scaled so that
each process's parts add up to the CPU it spent per period in a run without the profiler (the
stats files' `cpu_time_s`, from a second, unprofiled flight of the same length): cProfile
inflates Python calls more than C calls, so the shares are an estimate, the totals measured.
cProfile times by the wall clock: the loop's idle time (wall minus CPU: blocked in select,
waiting for the other process) is taken out of the select calls.

    python -m tools.bench.pair_profile [--duration S] [--top N] [--no-plain]

Numbers of one machine at one load: compare runs of the same session, interleaved.
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"

# (part, test on "file:function") in order: the first match names a function's part.
PARTS = (
    ("socket calls (select, recv, send)", ("select", "recvfrom", "sendto", "'poll'")),
    ("GC pacing", ("gcpacer", "gc.collect", "gc.get_count")),
    ("security gate (signing, ids, times)", ("link/security.py",)),
    ("MAVLink decode / encode", ("link/wire.py", "mavlink_compat", "pymavlink", "_struct")),
    ("link bookkeeping (stats, runstats)", ("link/transport.py", "runstats", "companion_link")),
    ("ground-station telemetry", ("autopilot/telemetry.py", "battery.py")),
    ("tlog", ("autopilot/record.py:log", "TlogWriter", "write_many", "'write'")),
    ("trace rows and streaming", ("outputs/trace.py", "controller_row", "plant_row", "record.py")),
    ("sensors", ("sitl/sensors", "sensing.py")),
    ("plant physics", ("sitl/plant", "sitl/dynamics", "sitl/rotor", "rotation.py")),
    ("land detector, failsafe, navigator", ("landing.py", "failsafe.py", "navigator.py")),
    ("timeline, scenario", ("scenario_driver", "timeline", "scenario/")),
    ("controller (command, learn)", ("hexftc/control", "numba", "fastpath", "linalg")),
    ("routing, handlers", ("routing.py", "companion/process.py", "node.py", "params.py")),
)


def part_of(key: str) -> str:
    for name, tests in PARTS:
        if any(t in key for t in tests):
            return name
    return "other (Python runtime, numpy glue)"


def child(which: str, out: str, argv: list[str]) -> int:
    """One process of the pair with cProfile around its loop; stats dumped to `out`."""
    import cProfile

    if which == "plant":
        import sitl.autopilot.node as main_mod

        owner, loop = main_mod.PlantNode, "_run_lockstep"
    else:
        import hexftc.companion.process as main_mod

        owner, loop = main_mod.CompanionNode, "_loop"
    run_loop = getattr(owner, loop)
    prof = cProfile.Profile()

    def profiled(self, *a, **k):
        w0, c0 = time.perf_counter(), time.process_time()
        prof.enable()
        try:
            return run_loop(self, *a, **k)
        finally:
            prof.disable()
            prof.dump_stats(out)
            idle = (time.perf_counter() - w0) - (time.process_time() - c0)
            Path(out + ".idle").write_text(repr(max(0.0, idle)))

    setattr(owner, loop, profiled)
    return main_mod.main(argv)


def _flight(duration_s: float, out: Path, profile: bool) -> tuple[dict, dict]:
    from hexftc.link import transport

    base = str(transport.free_port_base())
    common = [str(PAPER), "--port-base", base, "--lockstep"]
    py = [sys.executable]

    def cmd(which: str, mod: str) -> list[str]:
        if profile:
            return [*py, "-m", "tools.bench.pair_profile", "--child", which,
                    str(out / f"{which}.prof"), *common]  # fmt: skip
        return [*py, "-m", mod, *common]

    comp = cmd("companion", "hexftc.companion.process")
    comp += ["--stats", str(out / "companion_stats.json"), "--trace", str(out / "c.npy")]
    plant = cmd("plant", "sitl.autopilot.node")
    plant += ["--stats", str(out / "plant_stats.json"), "--trace", str(out / "p.npy")]
    plant += ["--tlog", str(out / "t.tlog"), "--duration", str(duration_s)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    c = subprocess.Popen(comp, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
    try:
        subprocess.run(plant, cwd=ROOT, env=env, stderr=subprocess.DEVNULL, check=True)
    finally:
        c.terminate()
        c.wait(30)
    ps = json.loads((out / "plant_stats.json").read_text())
    cs = json.loads((out / "companion_stats.json").read_text())
    return ps, cs


def parts(prof_path: Path, top: int) -> tuple[dict, float, list]:
    """Own time by part (s), their total and the `top` functions. cProfile's clock is the wall
    clock: the time blocked in select (the loop's wall time minus its CPU time) is taken out of
    the socket calls, so the parts are CPU."""
    st = pstats.Stats(str(prof_path))
    idle = float(Path(str(prof_path) + ".idle").read_text())
    acc: dict = defaultdict(float)
    rows = []
    total = 0.0
    for (file, line, fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        key = f"{file}:{fn}"
        if "select.select" in key or "'poll'" in key:
            tt = max(0.0, tt - idle)
        acc[part_of(key)] += tt
        total += tt
        rows.append((tt, f"{Path(file).name}:{line}:{fn}" if line else fn))
    rows.sort(reverse=True)
    return acc, total, rows[:top]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(argv[1], argv[2], argv[3:])
    p = argparse.ArgumentParser(prog="pair_profile", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="simulated s (default 30)")
    p.add_argument("--top", type=int, default=12, help="functions listed per process")
    p.add_argument("--no-plain", action="store_true", help="no unprofiled flight (cProfile CPU)")
    p.add_argument("--json", default=None, help="write the table here")
    a = p.parse_args(argv)
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="pair_profile_") as tmp:
        out = Path(tmp)
        ps, cs = _flight(a.duration, out, profile=True)
        steps = cs["steps"]
        if not a.no_plain:
            pps, pcs = _flight(a.duration, out, profile=False)
            res["plain"] = {
                "wall_s": pps["wall_time_s"],
                "realtime_factor": pps["realtime_factor"],
                "plant_cpu_us": pps["cpu_time_s"] / pcs["steps"] * 1e6,
                "companion_cpu_us": pcs["cpu_time_s"] / pcs["steps"] * 1e6,
            }
        for side in ("plant", "companion"):
            acc, total, rows = parts(out / f"{side}.prof", a.top)
            plain = res.get("plain", {}).get(f"{side}_cpu_us")
            cpu = (ps if side == "plant" else cs)["cpu_time_s"] / steps * 1e6
            scale = (plain if plain else cpu) / (total / steps * 1e6)
            res[side] = {
                "profiled_cpu_us": cpu,
                "parts_us": {
                    k: v / steps * 1e6 * scale
                    for k, v in sorted(acc.items(), key=lambda kv: -kv[1])
                },
                "top_us": [(f, tt / steps * 1e6 * scale) for tt, f in rows],
            }
    if "plain" in res:
        pl = res["plain"]
        print(
            f"unprofiled: flight {pl['wall_s']:.2f} s, {pl['realtime_factor']:.2f}x, CPU per "
            f"period plant {pl['plant_cpu_us']:.0f} us, companion {pl['companion_cpu_us']:.0f} us"
        )
    for side in ("plant", "companion"):
        r = res[side]
        print(f"{side} (us of CPU per period, scaled; profiled {r['profiled_cpu_us']:.0f} us):")
        for k, v in r["parts_us"].items():
            print(f"  {k:40s} {v:7.1f}")
        print("  top functions (own time):")
        for f, v in r["top_us"]:
            print(f"    {f:60s} {v:7.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
