"""No data lost, memory bounded (issue 11 item 4), in process: the streamed trace equals the
in-memory one and survives a torn write, the recorder holds a bounded number of rows over a
30 s flight, streaming statistics match NumPy within their stated tolerance, the tlog is
flushed by simulated time and read by mavlogdump.py when cut mid-record, and the output files
are replaced atomically. The same with real processes killed by SIGKILL: test_data_kill.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from hexftc.control.controller import build_controller
from hexftc.link import runstats, transport, wire
from hexftc.link.runstats import IntervalStats, RunningStats
from hexftc.outputs import files
from hexftc.outputs import trace as trace_mod
from hexftc.outputs.trace import (
    TraceRecorder,
    controller_row,
    load_trace,
    plant_row,
    row_sources,
)
from hexftc.scenario import load_scenario
from sitl.build import build_plant

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sitl" / "scenarios"
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def _closed_loop_rows(n: int = 700):
    sc = load_scenario(SCEN / "rotor_fail.toml")
    ctrl = build_controller(sc, {"shadow_estimator": True})
    plant, sensors = build_plant(sc)
    plant.set_effectiveness(2, 0.4)
    rows_p, rows_c = [], []
    for k in range(n):
        t_s = k * 0.003
        imu, att, gps = sensors.sample(plant, round(t_s * 1e6))
        u = ctrl.step(imu, att, gps)
        rows_p.append(plant_row(plant, t_s, u, sensors))
        rows_c.append(controller_row(ctrl, t_s))
        plant.step(u, 0.003)
    return rows_p, rows_c


@pytest.fixture(scope="module")
def rows():
    return _closed_loop_rows()


def _assert_same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype == np.float64, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ---------------------------------------------------------------- streamed trace


def test_streamed_trace_equals_the_in_memory_one_key_by_key(rows, tmp_path):
    for name, rr in zip(("plant", "controller"), rows, strict=True):
        mem, st = TraceRecorder(), TraceRecorder(tmp_path / f"{name}.npy")
        for r in rr:
            mem.append(r)
            st.append(r)
            st.tick()
        assert 0 < st.rows_written < len(rr)  # streamed during the loop, not at the end
        st.close()
        want = mem.arrays()
        _assert_same(st.arrays(), want)
        _assert_same(load_trace(tmp_path / f"{name}.npy"), want)
        plain = np.load(tmp_path / f"{name}.npy")  # a plain .npy: numpy alone reads it
        assert plain.shape == (len(rr),) and plain.dtype.names == tuple(want)
        np.testing.assert_array_equal(plain["t_s"], want["t_s"])


def test_torn_chunk_after_a_kill_leaves_the_rows_of_the_last_header(rows, tmp_path):
    """A kill between a chunk's data and its header update: the old count stands and the
    bytes past it (the torn chunk, any length) are ignored."""
    path = tmp_path / "p.npy"
    rec = TraceRecorder(path, chunk_rows=100)
    for r in rows[0][:350]:
        rec.append(r)
        rec.tick()
    rec.flush()
    n = rec.rows_written
    assert n == 350
    clean = path.read_bytes()
    rec._header = lambda n: (_ for _ in ()).throw(KeyboardInterrupt)  # dies before the count
    for r in rows[0][350:420]:
        rec.append(r)
    with pytest.raises(KeyboardInterrupt):
        rec.flush()
    rec._fh.close()
    assert path.stat().st_size == len(clean) + 70 * 360  # the chunk is on disk...
    got = load_trace(path)
    assert len(got["t_s"]) == n  # ...but not counted
    want = TraceRecorder()
    for r in rows[0][:350]:
        want.append(r)
    _assert_same(got, want.arrays())
    for cut in (1, 7, 359, 361, 5000):  # torn at any byte
        path.write_bytes(clean + os.urandom(cut))
        assert len(load_trace(path)["t_s"]) == n


def test_npy_header_keeps_its_length_for_any_row_count(rows, tmp_path):
    rec = TraceRecorder(tmp_path / "c.npy")
    rec.append(rows[1][0])
    rec.flush()
    for n in (0, 1, 10**6, 10**20):  # NumPy reserves GROWTH_AXIS_MAX_DIGITS = 21 digits
        rec._header(n)
    rec._header(1)
    rec.close()
    assert len(load_trace(tmp_path / "c.npy")["t_s"]) == 1


def test_recorder_ticks_write_a_chunk_once_the_rows_span_the_sim_time(rows, tmp_path):
    rec = TraceRecorder(tmp_path / "c.npy", chunk_rows=10**6)  # rows never trigger
    t_sim = 0.0
    for r in rows[1]:
        rec.append(r)
        rec.tick()
        if rec.chunks_written:
            t_sim = r["t_s"]
            break
    n_rows = round(trace_mod.FLUSH_SIM_S / 0.003) + 1
    # written by the tick after the row that made the held rows span FLUSH_SIM_S (the rows are
    # float64 as they are appended: nothing to convert first)
    assert t_sim == pytest.approx(trace_mod.FLUSH_SIM_S, abs=1e-9)
    assert rec.rows_written == n_rows and rec.held_rows == 0


def test_recorder_with_a_large_chunk_allocates_rows_as_they_come(tmp_path):
    """chunk_rows only says when a chunk is written: the rows are held in blocks of at most
    BLOCK_ROWS (a recorder of chunk_rows = 10**7 once allocated 10**7 rows, 3.3 GB here, at its
    first row), and every row still reaches the file."""
    import tracemalloc

    lay = trace_mod.plant_layout(6)
    rec = TraceRecorder(tmp_path / "big.npy", chunk_rows=10**7, layout=lay)
    tracemalloc.start()
    for k in range(3 * trace_mod.BLOCK_ROWS + 5):
        row = rec.next_row()
        row[:] = k
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * (4 * trace_mod.BLOCK_ROWS) * lay.width * 1.5
    rec.close()
    t = load_trace(tmp_path / "big.npy")["t_s"]
    assert t.tolist() == list(range(3 * trace_mod.BLOCK_ROWS + 5))


def test_merge_files_equals_merge_by_time_reading_blocks(rows, tmp_path, monkeypatch):
    """The launcher's merge reads the parts block by block (block of 64 rows here, so every
    boundary case occurs) and gives merge_by_time's dict bit for bit: an outer join, every
    row of either side, the other side's columns NaN where it wrote none."""
    monkeypatch.setattr(trace_mod, "READ_BLOCK_ROWS", 64)
    rp, rc = rows
    keep_c = [r for k, r in enumerate(rc) if k % 7 != 3 and k < 650]  # lost and late rows
    keep_p = rp[5:]
    for path, rr in ((tmp_path / "p.npy", keep_p), (tmp_path / "c.npy", keep_c)):
        rec = TraceRecorder(path, chunk_rows=100)
        for r in rr:
            rec.append(r)
            rec.tick()
        rec.close()
    want = trace_mod.merge_by_time(load_trace(tmp_path / "p.npy"), load_trace(tmp_path / "c.npy"))
    got = trace_mod.merge_files(tmp_path / "p.npy", tmp_path / "c.npy")
    _assert_same(got, want)
    # plant rows 5..699, controller rows k < 650 with k % 7 != 3: all but k = 3 (in neither)
    ks = [k for k in range(700) if k != 3]
    assert len(got["t_s"]) == len(ks)
    np.testing.assert_allclose(got["t_s"], np.array(ks) * 0.003, atol=1e-12)
    has_p, has_c = trace_mod.row_sources(got)
    np.testing.assert_array_equal(has_p, [k >= 5 for k in ks])
    np.testing.assert_array_equal(has_c, [k < 650 and k % 7 != 3 for k in ks])
    for k in ("pos_true_ned_m", "lambda_true", "u_bar_applied"):  # plant columns
        assert np.all(np.isnan(got[k][~has_p])) and np.all(np.isfinite(got[k][has_p])), k
    for k in ("lam_hat", "nu_d", "u_bar_cmd"):  # controller columns
        assert np.all(np.isnan(got[k][~has_c])) and np.all(np.isfinite(got[k][has_c])), k
    i = ks.index(100)  # a row of both: each side's own values
    np.testing.assert_array_equal(got["lam_hat"][i], rc[100]["lam_hat"])
    np.testing.assert_array_equal(got["pos_true_ned_m"][i], rp[100]["pos_true_ned_m"])
    spans = trace_mod.missing_spans(got["t_s"], has_c)  # single lost rows are not listed
    assert spans == [(pytest.approx(650 * 0.003), pytest.approx(699 * 0.003))]
    full = load_trace(tmp_path / "c.npy")
    idx = np.array([500, 3, 3, 64, 63, 127, 128, 0])  # any order, repeats
    part = load_trace(tmp_path / "c.npy", keys=("lam_hat", "t_s"), rows=idx)
    assert list(part) == ["lam_hat", "t_s"]
    np.testing.assert_array_equal(part["lam_hat"], full["lam_hat"][idx])
    raw = (tmp_path / "c.npy").read_bytes()  # cut inside the counted rows: an error, not junk
    (tmp_path / "cut.npy").write_bytes(raw[: len(raw) - 1000])
    with pytest.raises(ValueError, match="shorter than"):
        load_trace(tmp_path / "cut.npy")


def test_merge_joins_a_restarted_companions_rows_again(rows, tmp_path):
    """Two controller parts (a companion killed at row 300, a new one from row 420): one trace,
    the first part's rows, a gap of NaN controller columns with the plant's rows, the second
    part's rows; merge_files of the three files gives the same."""
    rp, rc = rows
    parts = {"p": rp, "c0": rc[:300], "c1": rc[420:]}
    for name, rr in parts.items():
        rec = TraceRecorder(tmp_path / f"{name}.npy")
        for r in rr:
            rec.append(r)
        rec.close()
    got = trace_mod.merge_files(tmp_path / "p.npy", [tmp_path / "c0.npy", tmp_path / "c1.npy"])
    want = trace_mod.merge_by_time(
        load_trace(tmp_path / "p.npy"), [load_trace(tmp_path / f"{c}.npy") for c in ("c0", "c1")]
    )
    _assert_same(got, want)
    assert len(got["t_s"]) == len(rp)
    has_p, has_c = trace_mod.row_sources(got)
    assert has_p.all() and has_c[:300].all() and not has_c[300:420].any() and has_c[420:].all()
    np.testing.assert_array_equal(got["lam_hat"][500], rc[500]["lam_hat"])
    gap = trace_mod.missing_spans(got["t_s"], has_c)
    assert gap == [(pytest.approx(0.9), pytest.approx(419 * 0.003))]
    assert trace_mod.missing_spans(got["t_s"], has_c, min_s=1.0) == []


def test_launch_merges_every_companion_part_of_the_run(rows, tmp_path):
    """launch's merge takes companion_trace.npy and those of companions restarted into the run
    (companion_trace.N.npy, in the order of N), skipping an unreadable part."""
    from hexftc import launch

    rp, rc = rows
    for name, rr in (
        ("plant_trace", rp),
        ("companion_trace", rc[:200]),
        ("companion_trace.2", rc[600:]),
        ("companion_trace.1", rc[400:500]),
    ):
        rec = TraceRecorder(tmp_path / f"{name}.npy")
        for r in rr:
            rec.append(r)
        rec.close()  # fmt: skip
    (tmp_path / "companion_trace.x.npy").write_bytes(b"not a trace")
    names = [p.name for p in launch.companion_parts(tmp_path)]
    assert names == ["companion_trace.npy", "companion_trace.1.npy", "companion_trace.2.npy",
                     "companion_trace.x.npy"]  # fmt: skip

    class Factory:
        @staticmethod
        def summarize(tr, scenario, meta):
            return {"n": len(tr["t_s"]), "controller_rows": int(row_sources(tr)[1].sum())}

    s = launch.merge_outputs(tmp_path, Factory, None, {})
    assert s == {"n": len(rp), "controller_rows": 200 + 100 + 100}
    got = load_trace(tmp_path / "trace.npz")
    assert trace_mod.missing_spans(got["t_s"], row_sources(got)[1]) == [
        (pytest.approx(200 * 0.003), pytest.approx(399 * 0.003)),
        (pytest.approx(500 * 0.003), pytest.approx(599 * 0.003)),
    ]


def test_empty_and_missing_traces(tmp_path):
    rec = TraceRecorder(tmp_path / "never.npy")
    rec.close()
    assert not (tmp_path / "never.npy").exists() and rec.arrays() == {}
    rec = TraceRecorder(tmp_path / "one.npy")
    rec.append({"t_s": 0.0, "x": (1.0, None)})  # None -> NaN, as np.asarray
    rec.close()
    got = load_trace(tmp_path / "one.npy")
    assert got["x"].shape == (1, 2) and np.isnan(got["x"][0, 1])
    with pytest.raises(ValueError, match="'x'"):
        r = TraceRecorder(tmp_path / "bad.npy")
        r.append({"t_s": 0.0, "x": (1.0, 2.0)})
        r.append({"t_s": 0.1, "x": (1.0, 2.0, 3.0)})
        r.close()


@pytest.mark.slow
def test_recorder_memory_is_bounded_over_a_30_s_flight(tmp_path, monkeypatch):
    """`hexftc sim --out` streams: over 30 s (10,000 rows per recorder, 40 chunks) the rows held in
    memory never exceed one chunk, and the file has them all."""
    from hexftc import sim

    made: list = []

    class Watched(TraceRecorder):
        def __init__(self, path=None, **kw):
            super().__init__(path, **kw)
            self.held_history: list[int] = []
            made.append(self)

        def tick(self):
            super().tick()
            self.held_history.append(self.held_rows)

    monkeypatch.setattr(sim, "TraceRecorder", Watched)
    sc = load_scenario(SCEN / "hover.toml")
    tr, _ = sim.run(sc, out_dir=tmp_path, duration_s=30.0, progress=False, warm=False)
    n = round(30.0 / 0.003) + 1
    assert len(tr["t_s"]) == n and len(made) == 2
    bound = trace_mod.CHUNK_ROWS  # a chunk (written by the tick that finds it due)
    for rec in made:
        h = rec.held_history
        # every tick of the flight, the first second as the last: no growth with time
        assert rec.rows_written == n and len(h) >= n - 1 and max(h) <= bound
    assert not (tmp_path / "plant_trace.npy").exists()  # merged into trace.npz, removed
    saved = load_trace(tmp_path / "trace.npz")
    saved.pop("provenance_json")
    _assert_same(saved, tr)


# ---------------------------------------------------------------- streaming statistics


@pytest.mark.parametrize(
    "name",
    ["lognormal_step", "uniform_period", "constant", "zeros_and_exponential", "three", "wide"],
)
def test_running_stats_equal_numpy_within_tolerance(name):
    rng = np.random.default_rng(7)
    x = {
        "lognormal_step": rng.lognormal(np.log(1.2e-3), 0.6, 20_000),
        "uniform_period": rng.uniform(2.9e-3, 3.1e-3, 5_555),
        "constant": np.full(3000, 3e-3),
        "zeros_and_exponential": np.r_[np.zeros(400), rng.exponential(2e-4, 3000)],
        "three": np.array([1e-3, 2e-3, 1.5e-3]),
        "wide": 10 ** rng.uniform(-6.5, 2.5, 10_000),
    }[name]
    s = RunningStats(over=(1e-3,))
    for v in rng.permutation(x):
        s.append(float(v))
    d = s.summary_ms()
    assert d["n"] == len(x) == len(s)
    assert d["mean"] == pytest.approx(np.mean(x) * 1e3, rel=1e-12, abs=1e-15)
    assert d["std"] == pytest.approx(np.std(x) * 1e3, rel=1e-9, abs=1e-12)
    assert d["max"] == np.max(x) * 1e3
    for q in (50, 99):
        want = np.percentile(x, q) * 1e3
        assert abs(d[f"p{q}"] - want) <= runstats.REL_TOL * want + 1e-12, q
    assert s.count_over(1e-3) == int(np.sum(x * 1e3 > 1.0))
    assert s._counts.size == runstats.N_BINS + 2 and len(s._buf) < runstats.BLOCK


def test_interval_stats_are_the_stats_of_np_diff():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(2.5e-3, 3.5e-3, 4000))
    s = IntervalStats()
    for v in t:
        s.append(float(v))
    per = np.diff(t)
    d = s.summary_ms()
    assert d["n"] == per.size and s.std == pytest.approx(np.std(per), rel=1e-9)
    assert abs(d["p99"] - np.percentile(per, 99) * 1e3) <= runstats.REL_TOL * d["p99"]
    assert RunningStats().summary_ms() == {"n": 0} == transport.stats_ms([])


# ---------------------------------------------------------------- tlog


def _tlog(path: Path, n: int, flush_every_s: float | None = None):
    mav = wire.make_mav(1, 1)
    w = transport.TlogWriter(path)
    sizes = []
    for k in range(n):
        t_us = k * 3000
        w.write(1_700_000_000_000_000 + t_us, wire.pack(mav, mav.heartbeat_encode(13, 0, 0, 0, 4)))
        w.write(1_700_000_000_000_100 + t_us, wire.pack_u_bar(mav, t_us, [0.5] * 6))
        w.tick(t_us)
        sizes.append(path.stat().st_size)
    return w, sizes


def _records(raw: bytes) -> list[int]:
    """Offsets of whole records (8-byte stamp + MAVLink 2 packet)."""
    k, ends = 0, []
    while k + 10 < len(raw) and raw[k + 8] == 0xFD:
        end = k + 8 + 12 + raw[k + 9] + (13 if raw[k + 10] & 1 else 0)
        if end > len(raw):
            break
        ends.append(end)
        k = end
    return ends


@pytest.mark.pair
def test_tlog_flush_by_simulated_time_and_mavlogdump_reads_a_cut_tlog(tmp_path, monkeypatch):
    monkeypatch.setattr(transport.TlogWriter, "FLUSH_WALL_S", 1e9)  # simulated time only
    path = tmp_path / "a.tlog"
    w, sizes = _tlog(path, 1200)  # 3.6 s
    ends = _records(path.read_bytes())
    # on disk after t = 1, 2, 3 s: every record written up to that step (one flush per second)
    for k_step in (334, 667, 1000):
        assert sizes[k_step] == ends[2 * k_step + 1], k_step
    assert sizes[333] < sizes[334]  # not before: the buffer holds the rest
    assert w.flushes == 3 and sizes[1199] == sizes[1000]
    w.close()
    raw = path.read_bytes()
    ends = _records(raw)
    assert ends[-1] == len(raw) and len(ends) == 2400
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    last = ends[-2]
    for cut in (last + 3, last + 9, last + 15, len(raw) - 1):  # in the stamp, header, payload
        p = tmp_path / f"cut{cut}.tlog"
        p.write_bytes(raw[:cut])
        r = subprocess.run(
            [sys.executable, str(MAVLOGDUMP), "--types", "ACTUATOR_OUTPUT_STATUS", str(p)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.count("ACTUATOR_OUTPUT_STATUS") == 1199, cut  # all but the cut one
        log = mavutil.mavlink_connection(str(p))
        n = 0
        while log.recv_match() is not None:
            n += 1
        assert n == 2399, cut


# ---------------------------------------------------------------- atomic files


@pytest.mark.slow
def test_a_reader_never_sees_a_partial_json(tmp_path):
    path = tmp_path / "summary.json"
    big = {"rows": list(range(20_000)), "text": "x" * 100_000}
    files.write_json_atomic(path, {"k": 0, **big})
    stop = threading.Event()
    seen, errors = [], []

    def reader():
        while not stop.is_set():
            try:
                seen.append(json.loads(path.read_text())["k"])
            except ValueError as exc:  # a partial file
                errors.append(exc)

    th = threading.Thread(target=reader)
    th.start()
    try:
        for k in range(1, 60):
            files.write_json_atomic(path, {"k": k, **big})
    finally:
        stop.set()
        th.join()
    assert not errors and len(seen) > 10 and seen == sorted(seen)
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temp left


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    path = tmp_path / "stats.json"
    files.write_json_atomic(path, {"ok": 1})

    def half(fh):
        fh.write(b'{"ok": ')
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        files.replace_atomically(path, half)
    with pytest.raises(TypeError):
        files.write_json_atomic(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stats.json"]


@pytest.mark.parametrize("compressed", [True, False])
def test_savez_atomic_is_the_npz_numpy_writes_and_reads(tmp_path, compressed):
    """The same members, values, dtypes and shapes as np.savez(_compressed), deflated (at
    NPZ_COMPRESSLEVEL) or stored; no temporary file left."""
    import zipfile

    rng = np.random.default_rng(3)
    arrays = {"t_s": np.arange(5000) * 0.003, "u_bar": rng.random((5000, 6)),
              "step_us": rng.integers(0, 99, 5000), "provenance_json": np.array('{"a": 1}'),
              "flags": rng.random(7) > 0.5, "empty": np.zeros((0, 3))}  # fmt: skip
    files.savez_atomic(tmp_path / "ours.npz", arrays, compressed=compressed)
    (np.savez_compressed if compressed else np.savez)(tmp_path / "numpy.npz", **arrays)
    with np.load(tmp_path / "ours.npz") as ours, np.load(tmp_path / "numpy.npz") as ref:
        assert ours.files == ref.files == list(arrays)
        for k in arrays:
            assert ours[k].dtype == ref[k].dtype and ours[k].shape == ref[k].shape, k
            np.testing.assert_array_equal(ours[k], ref[k], err_msg=k)
    with zipfile.ZipFile(tmp_path / "ours.npz") as zf:
        kinds = {i.compress_type for i in zf.infolist()}
        assert kinds == {zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["numpy.npz", "ours.npz"]


def test_sim_writes_summary_and_trace_through_temp_and_replace(tmp_path, monkeypatch):
    from hexftc import sim

    calls = []
    real = os.replace

    def spy(src, dst):
        src, dst = Path(src), Path(dst)
        assert src.parent == dst.parent and src.name.startswith(f".{dst.name}.")
        assert json.loads(src.read_text()) if dst.suffix == ".json" else src.stat().st_size
        calls.append(dst.name)
        real(src, dst)

    monkeypatch.setattr(files.os, "replace", spy)
    sim.run(load_scenario(SCEN / "hover.toml"), out_dir=tmp_path, duration_s=0.3, warm=False)
    assert calls == ["trace.npz", "summary.json"]
