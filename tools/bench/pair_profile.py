"""Where each process of the lockstep pair spends its CPU: both processes of the paper scenario run
under cProfile (the loop only: warm-up and start-up left out), and each function's own time is
put into a part of the shell (MAVLink decode / encode, security gate, socket calls, telemetry,
tlog, sensors, controller, trace, ...). A table of us of CPU per period by part, scaled so that
each process's parts add up to the CPU it spent per period in a run without the profiler (the
stats files' `cpu_time_s`, from a second, unprofiled flight of the same length): cProfile
inflates Python calls more than C calls, so the shares are an estimate, the totals measured.
cProfile times by the wall clock, and every wait (for the other process, for a core) happens
inside a socket call: those are counted by calls x their CPU cost on loopback (measured here).

    python -m tools.bench.pair_profile [--duration S] [--top N] [--no-plain] [--tree DIR]

`--tree DIR`: the processes of another checkout (its .venv's python, its modules), e.g. main
for a before / after table.

Numbers of one machine at one load: compare runs of the same session, interleaved.
"""

from __future__ import annotations

import argparse
import json
import pstats
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "sitl" / "scenarios" / "paper.toml"

# (part, test on "file:function") in order: the first match names a function's part.
SOCKET = "socket calls (select, recv, send)"
PARTS = (
    (SOCKET, ("select", "recvfrom", "sendto", "'poll'")),
    ("GC pacing", ("gcpacer", "gc.collect", "gc.get_count")),
    ("security gate (signing, ids, times)", ("link/security.py",)),
    ("MAVLink decode / encode", ("link/wire.py", "mavlink_compat", "pymavlink", "_struct")),
    ("tlog", ("record.py:log", "transport.py:write", "transport.py:tick", "'write'")),
    ("link bookkeeping (stats, runstats)", ("link/transport.py", "runstats", "companion_link")),
    ("ground-station telemetry", ("autopilot/telemetry.py", "battery.py")),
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


def _flight(duration_s: float, out: Path, profile: bool, tree: Path) -> tuple[dict, dict]:
    from hexftc.link import transport

    base = str(transport.free_port_base())
    common = [str(tree / PAPER.relative_to(ROOT)), "--port-base", base, "--lockstep"]
    venv = tree / ".venv" / "bin" / "python"
    py = [str(venv) if venv.exists() else sys.executable]

    def cmd(which: str, mod: str) -> list[str]:
        if profile:  # this file run by path: the tree's own modules profiled
            return [*py, str(Path(__file__).resolve()), "--child", which,
                    str(out / f"{which}.prof"), *common]  # fmt: skip
        return [*py, "-m", mod, *common]

    from .common import fly_pair  # (not at the top: the children run this file by path)

    comp, plant = cmd("companion", "hexftc.companion.process"), cmd("plant", "sitl.autopilot.node")
    return fly_pair(comp, plant, out, duration_s, tree)


def syscall_costs(n: int = 3000) -> dict:
    """CPU s per call of the socket calls the loops make, on loopback, in this process (no
    peer to wake): sendto of a 150-byte datagram, recvfrom of one, recvfrom of an empty
    non-blocking socket (EAGAIN), select on a ready socket."""
    import select
    import socket

    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (a, b):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        addr, data = b.getsockname(), bytes(150)
        out = {}
        c0 = time.process_time()
        for _ in range(n):
            a.sendto(data, addr)
        out["sendto"] = (time.process_time() - c0) / n
        c0 = time.process_time()
        for _ in range(n):
            select.select([b], [], [], 0.0)
        out["select"] = (time.process_time() - c0) / n
        c0 = time.process_time()
        for _ in range(n):
            b.recvfrom(65535)
        out["recvfrom"] = (time.process_time() - c0) / n
        c0 = time.process_time()
        for _ in range(n):
            try:
                b.recvfrom(65535)
            except BlockingIOError:
                pass
        out["recvfrom_empty"] = (time.process_time() - c0) / n
        return out
    finally:
        a.close()
        b.close()


def parts(prof_path: Path, top: int, costs: dict) -> tuple[dict, float, list, float]:
    """Own time by part (s), their total (socket calls left out), the `top` functions and the
    socket calls' CPU (s: calls x `costs`, the loopback cost of each call without a peer).
    cProfile's clock is the wall clock, and the loop's waits (for the other process, for a
    core: the peer woken by a send often runs first) all happen inside the socket calls, so
    their own time is not CPU: they are counted by calls instead."""
    st = pstats.Stats(str(prof_path))
    acc: dict = defaultdict(float)
    rows = []
    total = sock = 0.0
    for (file, line, fn), (_cc, nc, tt, _ct, _callers) in st.stats.items():
        key = f"{file}:{fn}"
        part = part_of(key)
        if part == SOCKET:
            kind = next((k for k in ("sendto", "select", "recvfrom") if k in key), None)
            if kind is not None:  # an empty read costs about as much as one that gets data
                sock += nc * costs[kind]
            continue
        acc[part] += tt
        total += tt
        rows.append((tt, f"{Path(file).name}:{line}:{fn}" if line else fn))
    return acc, total, sorted(rows, reverse=True)[:top], sock


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(argv[1], argv[2], argv[3:])
    p = argparse.ArgumentParser(prog="pair_profile", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="simulated s (default 30)")
    p.add_argument("--top", type=int, default=12, help="functions listed per process")
    p.add_argument("--no-plain", action="store_true", help="no unprofiled flight (cProfile CPU)")
    p.add_argument("--json", default=None, help="write the table here")
    p.add_argument("--tree", default=str(ROOT), help="profile this checkout (its .venv)")
    p.add_argument("--keep", default=None, help="keep the .prof files in this directory")
    a = p.parse_args(argv)
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="pair_profile_") as tmp:
        out = Path(a.keep or tmp)
        out.mkdir(parents=True, exist_ok=True)
        tree = Path(a.tree).resolve()
        ps, cs = _flight(a.duration, out, profile=True, tree=tree)
        steps = cs["steps"]
        if not a.no_plain:
            pps, pcs = _flight(a.duration, out, profile=False, tree=tree)
            res["plain"] = {
                "wall_s": pps["wall_time_s"],
                "realtime_factor": pps["realtime_factor"],
                "plant_cpu_us": pps["cpu_time_s"] / pcs["steps"] * 1e6,
                "companion_cpu_us": pcs["cpu_time_s"] / pcs["steps"] * 1e6,
            }
        costs = syscall_costs()
        res["syscall_us"] = {k: v * 1e6 for k, v in costs.items()}
        for side in ("plant", "companion"):
            acc, total, rows, sock = parts(out / f"{side}.prof", a.top, costs)
            plain = res.get("plain", {}).get(f"{side}_cpu_us")
            cpu = (ps if side == "plant" else cs)["cpu_time_s"] / steps * 1e6
            sock_us = sock / steps * 1e6
            scale = ((plain if plain else cpu) - sock_us) / (total / steps * 1e6)
            parts_us = {k: v / steps * 1e6 * scale for k, v in acc.items()}
            parts_us[SOCKET] = sock_us
            res[side] = {
                "profiled_cpu_us": cpu,
                "parts_us": dict(sorted(parts_us.items(), key=lambda kv: -kv[1])),
                "top_us": [(f, tt / steps * 1e6 * scale) for tt, f in rows],
            }
    if "plain" in res:
        pl = res["plain"]
        print(
            f"unprofiled: flight {pl['wall_s']:.2f} s, {pl['realtime_factor']:.2f}x, CPU per "
            f"period plant {pl['plant_cpu_us']:.0f} us, companion {pl['companion_cpu_us']:.0f} us"
        )
    print("socket calls, CPU us per call:", {k: round(v, 1) for k, v in res["syscall_us"].items()})
    for side in ("plant", "companion"):
        r = res[side]
        print(f"{side} (us of CPU per period, scaled; profiled {r['profiled_cpu_us']:.0f} us):")
        for k, v in r["parts_us"].items():
            print(f"  {k:40s} {v:7.1f}")
        print("  top functions (own time, the socket calls left out):")
        for f, v in r["top_us"]:
            print(f"    {f:60s} {v:7.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
