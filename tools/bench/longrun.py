"""5. Long run (issue 11, memory bounded): `hexftc launch` of a lockstep hover for H hours of
simulated time (`python tools/bench.py --long-run [--hours H]`), reporting each process's RSS
over the run and the output sizes.

RSS: VmRSS (and the peak, VmHWM) of the plant and companion processes from /proc/PID/status,
sampled every `sample_s` of wall time together with the plant's simulation time (ATTITUDE
time_boot_ms of its ground-station telemetry, sent to a socket of this process). Growth =
RSS at the end (the last sample before the process exits) minus RSS at REF_SIM_S of simulated
time (start-up, warm-up and the first chunks done). The launcher's own peak (VmHWM, the merge
into trace.npz after the flight holds the whole trace) is reported apart.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import ROOT

HOVER = ROOT / "sitl" / "scenarios" / "hover.toml"
REF_SIM_S = 60.0  # growth is measured from here (after start-up)
OUTPUTS = (
    "telemetry.tlog",
    "plant_trace.npy",
    "companion_trace.npy",
    "trace.npz",
    "summary.json",
    "plant_stats.json",
    "companion_stats.json",
)


def _status_kb(pid: int) -> dict[str, int]:
    """VmRSS, VmHWM (kB) of a live process, {} once it is gone."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, val = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(val.split()[0])
    except (OSError, ValueError):
        return {}
    return out


def launch_children(pid: int) -> dict[str, int]:
    """{"plant" | "companion": pid} of launch's children (scanning /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes().decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            if "sitl.autopilot.node" in cmd:
                out["plant"] = int(d.name)
            elif "hexftc.companion.process" in cmd:
                out["companion"] = int(d.name)
    return out


def long_run(hours: float = 1.0, sample_s: float = 5.0, keep: str | None = None) -> dict:
    """Fly the hover for `hours` of simulated time in lockstep; RSS series and sizes."""
    from hexftc.link import transport, wire

    duration_s = float(hours) * 3600.0
    tmp = None if keep else tempfile.TemporaryDirectory(prefix="hexftc_longrun_")
    out = Path(keep or tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    gport = transport.free_port_base(n=1)
    gcs = transport.udp_socket(gport)
    parser = wire.DatagramParser()
    cmd = [sys.executable, "-m", "hexftc.cli", "launch", str(HOVER), "--out", str(out)]
    cmd += ["--lockstep", "--no-figures", "--duration", repr(duration_s)]
    cmd += ["--port-base", str(transport.free_port_base()), "--gcs", f"udp:127.0.0.1:{gport}"]
    wall0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    pids: dict[str, int] = {}
    series: list[dict] = []
    launch_hwm = 0
    sim_s = 0.0
    try:
        next_sample = 0.0
        while proc.poll() is None:
            for data, _ in transport.recv_all(gcs):
                for m in parser.parse(data):
                    if m.get_type() == "ATTITUDE":
                        sim_s = max(sim_s, m.time_boot_ms * 1e-3)
            now = time.perf_counter() - wall0
            if now >= next_sample:
                next_sample = now + sample_s
                if len(pids) < 2:
                    pids.update(launch_children(proc.pid))
                row = {"wall_s": round(now, 2), "sim_s": sim_s}
                for who, pid in pids.items():
                    st = _status_kb(pid)
                    if st:
                        row[f"{who}_rss_kb"] = st["VmRSS"]
                        row[f"{who}_hwm_kb"] = st["VmHWM"]
                launch_hwm = max(launch_hwm, _status_kb(proc.pid).get("VmHWM", 0))
                series.append(row)
            time.sleep(0.05)
        err = proc.stderr.read().decode(errors="replace")
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    wall = time.perf_counter() - wall0
    res: dict = {
        "hours": hours,
        "simulated_s": duration_s,
        "wall_s": wall,
        "launch_rc": proc.returncode,
        "sample_s": sample_s,
        "ref_sim_s": REF_SIM_S,
        "launch_peak_rss_mb": launch_hwm / 1024.0,
    }
    for who in ("plant", "companion"):
        key = f"{who}_rss_kb"
        rows = [r for r in series if key in r]
        ref = next((r for r in rows if r["sim_s"] >= REF_SIM_S), rows[0] if rows else None)
        if ref is None:
            res[who] = {"reason": "no RSS samples"}
            continue
        end = rows[-1]
        res[who] = {
            "rss_at_ref_mb": ref[key] / 1024.0,
            "rss_end_mb": end[key] / 1024.0,
            "rss_growth_mb": (end[key] - ref[key]) / 1024.0,
            "rss_max_mb": max(r[key] for r in rows) / 1024.0,
            "peak_hwm_mb": end[f"{who}_hwm_kb"] / 1024.0,
            "sim_s_at_ref": ref["sim_s"],
            "sim_s_at_end": end["sim_s"],
        }
    res["sizes_mb"] = {n: (out / n).stat().st_size / 1e6 for n in OUTPUTS if (out / n).exists()}
    try:
        s = json.loads((out / "summary.json").read_text())
        ps = s.get("link", {}).get("plant", {})
        res["realtime_factor"] = ps.get("realtime_factor")
        res["exit_reason"] = ps.get("exit_reason")
        res["incomplete"] = s.get("incomplete")
        res["tlog_records"] = ps.get("tlog_records")
    except (OSError, ValueError) as exc:
        res["reason"] = f"no summary.json: {exc}; launch stderr: {err[-500:]}"
    # decimated series: ~100 points
    step = max(1, len(series) // 100)
    res["series"] = series[::step] + ([series[-1]] if series and len(series) % step else [])
    if tmp is not None:
        tmp.cleanup()
    return res


def table(res: dict) -> str:
    lines = [
        f"long run: {res['hours']} h simulated (lockstep hover) in {res['wall_s'] / 60:.1f} min "
        f"wall, realtime factor {res.get('realtime_factor')}, exit {res.get('exit_reason')}, "
        f"launch rc {res['launch_rc']}",
        f"  {'process':10s} {'RSS @ref':>10s} {'RSS end':>10s} {'growth':>10s} {'max':>10s}"
        f"   (MB; ref = {res['ref_sim_s']:.0f} s simulated)",
    ]
    for who in ("plant", "companion"):
        r = res.get(who, {})
        if "rss_end_mb" not in r:
            lines.append(f"  {who:10s} {r.get('reason')}")
            continue
        lines.append(
            f"  {who:10s} {r['rss_at_ref_mb']:10.1f} {r['rss_end_mb']:10.1f} "
            f"{r['rss_growth_mb']:+10.1f} {r['rss_max_mb']:10.1f}"
        )
    lines.append(f"  launch peak RSS (merge after the flight): {res['launch_peak_rss_mb']:.0f} MB")
    lines.append("  outputs: " + ", ".join(f"{k} {v:.1f} MB" for k, v in res["sizes_mb"].items()))
    return "\n".join(lines)


def trace_cost(n_rows: int = 20_000) -> dict:
    """Per-row cost of the trace recorder in the loop (us): `append` of today's in-memory
    recorder vs the streamed one, and the streamed one's `tick` by kind (idle check, the chunk
    write), on rows of a real closed loop (the
    companion's, 18 keys), GC off as in the shells (GcPacer)."""
    import gc

    import numpy as np

    from hexftc.control.controller import build_controller
    from hexftc.outputs.trace import TraceRecorder, controller_row
    from hexftc.scenario import load_scenario
    from sitl.build import build_plant

    sc = load_scenario(HOVER)
    ctrl = build_controller(sc, {"shadow_estimator": True})
    plant, sensors = build_plant(sc)
    rows = []
    for k in range(1000):
        imu, att, gps = sensors.sample(plant, k * 3000)
        u = ctrl.step(imu, att, gps)
        rows.append(controller_row(ctrl, k * 0.003))
        plant.step(u, 0.003)
    rows = [dict(r, t_s=k * 0.003) for k, r in enumerate(rows * (n_rows // len(rows)))]
    pc = time.perf_counter
    out: dict = {"rows": len(rows), "keys": len(rows[0])}
    was = gc.isenabled()
    gc.disable()
    try:
        with tempfile.TemporaryDirectory(prefix="hexftc_trace_") as tmp:
            mem, st = TraceRecorder(), TraceRecorder(Path(tmp) / "c.npy")
            t_mem, t_app = np.empty(len(rows)), np.empty(len(rows))
            kinds: dict[str, list] = {"idle": [], "write": []}
            for i, r in enumerate(rows):
                t0 = pc()
                mem.append(r)
                t1 = pc()
                st.append(r)
                t2 = pc()
                before = st.chunks_written
                st.tick()
                t3 = pc()
                kind = "write" if st.chunks_written != before else "idle"
                t_mem[i], t_app[i] = t1 - t0, t2 - t1
                kinds[kind].append(t3 - t2)
            st.close()
            t0 = pc()
            mem.arrays()
            out["in_memory_arrays_at_end_us_per_row"] = (pc() - t0) / len(rows) * 1e6
    finally:
        if was:
            gc.enable()
    out["append_in_memory_us"] = {
        "median": np.median(t_mem) * 1e6,
        "p99": np.percentile(t_mem, 99) * 1e6,
    }
    out["append_streamed_us"] = {
        "median": np.median(t_app) * 1e6,
        "p99": np.percentile(t_app, 99) * 1e6,
    }
    for k, v in kinds.items():
        v = np.asarray(v) * 1e6
        out[f"tick_{k}_us"] = {
            "n": int(v.size),
            "median": float(np.median(v)),
            "p99": float(np.percentile(v, 99)),
            "max": float(v.max()),
        }
    total = sum(np.sum(v) for v in kinds.values()) * 1e6 / len(rows)
    out["tick_total_us_per_row"] = float(total)
    return out


def trace_table(t: dict) -> str:
    a, b = t["append_in_memory_us"], t["append_streamed_us"]
    lines = [
        f"trace recorder, {t['rows']} rows of {t['keys']} keys (us): append in memory "
        f"{a['median']:.2f} (p99 {a['p99']:.2f}), streamed {b['median']:.2f} (p99 {b['p99']:.2f})",
        f"  tick per row on average {t['tick_total_us_per_row']:.2f}; in-memory arrays() at the "
        f"end {t['in_memory_arrays_at_end_us_per_row']:.2f} per row",
    ]
    for k in ("idle", "write"):
        v = t[f"tick_{k}_us"]
        lines.append(
            f"  tick {k:8s} n {v['n']:6d} median {v['median']:8.2f} p99 {v['p99']:8.2f} "
            f"max {v['max']:8.1f}"
        )
    return "\n".join(lines)
