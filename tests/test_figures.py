"""Figures and report from a short faulted run: every file, report numbers = summary.json."""

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from hexftc.model.rotation import euler_to_quat, quat_to_rot

# matplotlib and the analysis modules: imported by the module's first test, not at collection
# (every pytest process collects every file; ~0.4 s of CPU each)
figures = make = report = run_mod = None


@pytest.fixture(scope="module", autouse=True)
def _analysis():
    global figures, make, report, run_mod  # noqa: PLW0603
    from hexftc.analysis import figures, make, report
    from hexftc.analysis import run as run_mod


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from hexftc import sim
    from hexftc.scenario import load_scenario

    sc = load_scenario("sitl/scenarios/rotor_fail.toml")
    sc = dataclasses.replace(sc, duration_s=9.0)  # fault at 5 s, 4 s of total failure
    out = tmp_path_factory.mktemp("run")
    sim.run(sc, out_dir=out, progress=False)
    paths = make.make_all(out)
    return out, paths


@pytest.mark.slow
def test_every_file_written(run_dir):
    out, paths = run_dir
    names = {p.name for p in paths}
    files = [f.file for f in figures.FIGURES.values()]
    for name in (*files, "report.md", "report.html"):
        assert name in names
    for name in files:
        data = (out / "figures" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(figures.FIGURES)
    assert 'src="figures/' not in html  # self-contained


def test_captions_by_name(run_dir):
    """Each figure appears in the report under its own caption (the catalogue's, by name), in
    the catalogue's order; swapping two entries' files would put a caption on the wrong image."""
    out, _ = run_dir
    run = run_mod.load_run(out)
    md = (out / "report.md").read_text()
    pos = []
    for name, f in figures.FIGURES.items():
        cap = figures.caption(name, run)
        line = f"![{cap}](figures/{f.file})"
        assert line in md, (name, line)
        pos.append(md.index(line))
    assert pos == sorted(pos)
    t_star, _ = run_mod.lam_hat_of_interest(run)
    assert f"λ̂ at t = {t_star:.1f} s." in figures.caption("avcs_T", run)


def _md_table(md: str, first_header: str) -> list[list[str]]:
    lines = md.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(f"| {first_header} |"))
    rows = []
    for ln in lines[i + 2 :]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip("|").split("|")])
    return rows


def _close(cell: str, value, digits: int) -> bool:
    if value is None:
        return cell == "-"
    return abs(float(cell) - value) <= 0.5 * 10**-digits + 1e-12


def test_report_numbers_equal_summary(run_dir):
    out, _ = run_dir
    s = json.loads((out / "summary.json").read_text())
    md = (out / "report.md").read_text()
    rows = _md_table(md, "t [s]")
    assert len(rows) == len(s["events"]) >= 1
    keys = (
        ("t_s", 1), ("rotor", 0), ("effectiveness", 2), ("max_altitude_loss_m", 2),
        ("max_horizontal_drift_m", 2), ("recovery_time_s", 2),
        ("lambda_hat_settle_time_s", 2), ("mean_yaw_rate_deg_s", 1),
    )  # fmt: skip
    for row, ev in zip(rows, s["events"], strict=True):
        for cell, (k, digits) in zip(row[:-1], keys, strict=True):
            assert _close(cell, ev[k], digits), (k, cell, ev[k])
        assert row[-1] == ev.get("source", "scenario")  # who injected the fault
    # the paper-comparison row for the total failure quotes the same numbers
    fail = next(e for e in s["events"] if e["effectiveness"] == 0.0)
    line = next(ln for ln in md.splitlines() if ln.startswith("| height loss at total failure"))
    assert f"{fail['max_altitude_loss_m']:.2f} m" in line
    line = next(ln for ln in md.splitlines() if ln.startswith("| steady yaw rate"))
    assert f"{fail['mean_yaw_rate_deg_s']:.0f} deg/s" in line
    assert f"{s['max_yaw_rate_deg_s']:.0f} deg/s" in line
    assert f"Position RMSE {s['position_rmse_m']:.2f} m" in md
    html = (out / "report.html").read_text()
    assert f"{fail['max_horizontal_drift_m']:.2f} m" in html


def test_report_trace_numbers(run_dir):
    """Saturation and estimation numbers recomputed independently from the trace."""
    out, _ = run_dir
    run = run_mod.load_run(out)
    num = report.report_numbers(run)
    tr = run.tr
    u = tr["u_bar_cmd"]
    sat = np.any((u <= run_mod.SAT_TOL) | (u >= 1 - run_mod.SAT_TOL), axis=1)
    dt = float(np.median(np.diff(tr["t_s"])))
    assert num["saturation"]["all"]["optimal_s"] == pytest.approx(np.sum(sat) * dt)
    failed = tr["lambda_true"][:, 0] == 0.0
    assert num["saturation"]["failed"]["duration_s"] == pytest.approx(np.sum(failed) * dt)
    e = tr["lam_hat_nss"] - tr["lambda_true"]
    assert num["estimation"]["with NSS"]["rms_all"] == pytest.approx(np.sqrt(np.mean(e**2)))
    md = (out / "report.md").read_text()
    row = next(r for r in _md_table(md, "estimator") if r[0] == "with NSS")
    assert _close(row[1], num["estimation"]["with NSS"]["rms_all"], 3)
    # offline pinv reproduces the allocator on a sampled row
    from hexftc.control.allocation import make_allocator

    idx, u_p, nu_p = run.pinv()
    k = idx[len(idx) // 2]
    a = make_allocator("pinv", run.vehicle)
    np.testing.assert_allclose(u_p[len(idx) // 2], a.allocate(tr["nu_d"][k], tr["lam_hat"][k]))


def test_fault_timeline_from_lambda_true():
    t = np.arange(10) * 0.5
    lt = np.ones((10, 6))
    lt[2:5, 2] = 0.3
    lt[5:8, 2] = 0.0
    ev = run_mod.fault_events(t, lt)
    assert [(e.t_s, e.rotor, e.effectiveness) for e in ev] == [
        (1.0, 3, 0.3), (2.5, 3, 0.0), (4.0, 3, 1.0)
    ]  # fmt: skip
    ph = run_mod.fault_phases(t, lt)
    assert [(p.t0_s, p.t1_s, p.kind) for p in ph] == [
        (0.0, 1.0, "nominal"), (1.0, 2.5, "degraded"), (2.5, 4.0, "failed"),
        (4.0, 4.5, "nominal"),
    ]  # fmt: skip


def test_commanded_roll_pitch_inverts_rotation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
        R = quat_to_rot(euler_to_quat(roll, pitch, yaw))
        z = np.array([[R[2], R[5], R[8]]])  # body z axis in NED = third column
        r, p = figures.commanded_roll_pitch(z, np.array([yaw]))
        assert r[0] == pytest.approx(roll, abs=1e-12)
        assert p[0] == pytest.approx(pitch, abs=1e-12)


def test_bad_run_dir(tmp_path):
    with pytest.raises(ValueError, match="trace.npz"):
        run_mod.load_run(tmp_path)


def test_fmt():
    assert report.fmt(None) == "-" and report.fmt(math.nan) == "-"
    assert report.fmt(1.005, 1) == "1.0" and report.fmt(2, 0) == "2"
    assert re.fullmatch(r"-?\d+\.\d{2}", report.fmt(-0.123))


@pytest.mark.slow
def test_figures_of_a_trace_whose_last_rows_lack_the_companion(run_dir, tmp_path):
    """A real-time pair trace ends with plant-only rows (NaN lam_hat after the companion's last
    answer): the AVCS figure takes the last finite lam_hat, and every figure is drawn."""
    out, _ = run_dir
    with np.load(out / "trace.npz") as z:
        tr = {k: z[k] for k in z.files}
    good_t = float(tr["t_s"][-6])
    for key in ("lam_hat", "nu_d"):
        if key in tr:
            tr[key] = tr[key].astype(float)
            tr[key][-5:] = np.nan
    np.savez(tmp_path / "trace.npz", **tr)
    (tmp_path / "summary.json").write_text((out / "summary.json").read_text())
    run = run_mod.load_run(tmp_path)
    t_star, lam = run_mod.lam_hat_of_interest(run)
    assert np.all(np.isfinite(lam)) and t_star <= good_t + 1e-9
    paths = make.make_all(tmp_path)
    assert {f.file for f in figures.FIGURES.values()} <= {p.name for p in paths}


@pytest.mark.slow
def test_a_merged_record_with_spans_of_one_process_only(run_dir, tmp_path):
    """The record of a pair whose companion died at 6 s and came back at 8 s, and whose plant
    lost its last 40 rows: summary, figures and report from it; no fault invented where the
    plant wrote no row, the truth's numbers over every plant row, the spans listed and drawn."""
    from hexftc.analysis import metrics
    from hexftc.outputs.files import jsonable
    from hexftc.outputs.trace import CONTROLLER_MARK, PLANT_MARK, row_sources
    from hexftc.scenario import load_scenario

    out, _ = run_dir
    with np.load(out / "trace.npz") as z:
        tr = {k: z[k].astype(float) for k in z.files if k != "provenance_json"}
    ref = run_mod.load_run(out)
    t = tr["t_s"]
    plant_keys = ("pos_true_ned_m", "vel_true_ned_m_s", "quat_true_wxyz", "euler_true_rad",
                  "omega_true_body_rad_s", "lambda_true", "rotor_speed_rad_s", "nu_true",
                  PLANT_MARK, "wind_ned_m_s", "gps_error_ned_m")  # fmt: skip
    alone = (t >= 6.0) & (t < 8.0)
    lost = np.arange(len(t)) >= len(t) - 40  # 0.117 s: a span (>= 0.1 s)
    for k in tr:
        if k != "t_s":
            tr[k][lost if k in plant_keys else alone] = np.nan
    has_p, has_c = row_sources(tr)
    assert not has_c[alone].any() and not has_p[lost].any() and tr[CONTROLLER_MARK].ndim == 2
    sc = dataclasses.replace(load_scenario("sitl/scenarios/rotor_fail.toml"), duration_s=9.0)
    s = jsonable(metrics.summarize(tr, sc, {"crashed": False}))
    rec = s["record"]
    assert rec["plant_rows"] == len(t) - 40 and rec["controller_rows"] == len(t) - alone.sum()
    assert rec["without_controller"] == [[t[alone][0], t[alone][-1]]]
    assert rec["without_plant"] == [[t[lost][0], t[-1]]]
    assert s["duration_s"] == t[-1] - t[0]
    r = tr["omega_true_body_rad_s"][has_p, 2]
    assert s["max_yaw_rate_deg_s"] == pytest.approx(np.degrees(np.max(np.abs(r))))
    assert s["lambda_true_final"] == list(tr["lambda_true"][has_p][-1])
    assert s["lambda_hat_final"] == list(tr["lam_hat"][has_c][-1])
    (ev,) = s["events"]  # the scenario's fault at 5 s, measured on the rows there are
    assert ev["max_altitude_loss_m"] is not None and ev["mean_yaw_rate_deg_s"] is not None
    d = tmp_path / "merged"
    d.mkdir()
    np.savez(d / "trace.npz", **tr)
    s["failsafes"] = [{"t_s": 6.3, "source": "plant", "kind": "failsafe_link_loss",
                       "detail": "no companion command for 0.300 s: fallback lands"},
                      {"t_s": 8.0, "source": "plant", "kind": "companion_rejoined",
                       "detail": "heard again after 1.7 s"}]  # fmt: skip
    (d / "summary.json").write_text(json.dumps(s))
    paths = make.make_all(d)
    assert {f.file for f in figures.FIGURES.values()} <= {p.name for p in paths}
    run = run_mod.load_run(d)
    assert [(e.t_s, e.rotor, e.effectiveness) for e in run.events] == [
        (e.t_s, e.rotor, e.effectiveness) for e in ref.events
    ]  # no change invented in the rows the plant lost
    assert run.no_controller == [(t[alone][0], t[alone][-1])] and len(run.link_events) == 2
    md = (d / "report.md").read_text()
    assert "## The record: who wrote what" in md and "the plant flew alone" in md
    assert "no plant rows" in md and "heard again after 1.7 s" in md


@pytest.mark.slow
def test_figures_and_report_of_an_octorotor_run(tmp_path):
    """N = 8: the run's vehicle comes back from its summary (the resolved airframe, rotors
    inlined), Fig. 6 draws eight estimates, Fig. 11 eight panels, the report's per-rotor table
    eight columns; the AVCS cases fail the run's rotor."""
    from hexftc import sim
    from hexftc.scenario import FaultEvent, load_scenario

    sc = load_scenario("sitl/scenarios/octo_hover.toml")
    sc = dataclasses.replace(sc, duration_s=5.0, faults=(FaultEvent(2.0, 7, 0.0),))
    sim.run(sc, out_dir=tmp_path, progress=False)
    paths = make.make_all(tmp_path)  # no vehicle given: from summary.json
    run = run_mod.load_run(tmp_path)
    assert run.vehicle.n_rotors == 8 and run.vehicle.airframe == "octo_x" and run.rotor == 7
    md = (tmp_path / "report.md").read_text()
    assert "| ū1 | ū2 | ū3 | ū4 | ū5 | ū6 | ū7 | ū8 |" in md
    cases = figures._avcs_cases(run)
    assert cases[1][0] == "rotor 7 failed" and cases[1][1].tolist() == [1, 1, 1, 1, 1, 1, 0, 1]
    assert {p.name for p in paths} >= {"fig06_effectiveness.png", "fig11_rotor_commands.png"}


def test_avcs_figure_limits_survive_a_degenerate_nominal_slice(tmp_path, monkeypatch):
    """Fig. 3's common axis limits come from the nominal slice: a vertex with a NaN (a
    degenerate hull) or a flat slice must not reach matplotlib's set_xlim (which raises
    "Axis limits cannot be NaN or Inf")."""
    from hexftc.analysis import avcs
    from hexftc.model.vehicle import Vehicle

    v = Vehicle()
    real = avcs.avcs_slice(v, np.ones(6), {"T": v.mass_kg * 9.80665})
    for bad in (np.vstack([real, [np.nan, 0.0, 0.0]]), np.zeros_like(real)):
        monkeypatch.setattr(avcs, "avcs_slice", lambda *a, _b=bad, **k: _b)
        monkeypatch.setattr(avcs, "facets_3d", lambda P: [])
        cases = [("nominal", np.ones(6), "#1f77b4"), ("rotor 3 failed", np.ones(6), "#d62728")]
        out = figures.plot_avcs_T(v, cases, tmp_path / "fig03.png")
        assert out.is_file() and out.stat().st_size > 1000


def test_avcs_figure_ignores_matplotlibs_padding_of_ragged_faces(tmp_path, monkeypatch):
    """Fig. 3's faces have different vertex counts; matplotlib (3.11) pads them into an
    `np.empty` block and its 3-D autoscale reads the padding too, so uninitialised memory
    holding a huge number raised "Axis limits cannot be NaN or Inf" at random (a make test
    run: the margin takes a value near -1.8e308 to -inf). The figure sets its own limits: no
    autoscale. Here the padding is -1.79e308 every time."""
    from mpl_toolkits.mplot3d import art3d

    from hexftc.model.vehicle import Vehicle

    class DirtyEmptyNumpy:  # numpy as art3d sees it, with np.empty's memory holding -1.79e308
        def __getattr__(self, name):
            return getattr(np, name)

        @staticmethod
        def empty(shape, *a, **k):
            out = np.empty(shape, *a, **k)
            if out.dtype == np.float64:
                out.fill(-1.79e308)
            return out

    monkeypatch.setattr(art3d, "np", DirtyEmptyNumpy())
    v = Vehicle()
    failed = np.ones(6)
    failed[2] = 0.0
    cases = [("nominal", np.ones(6), "#1f77b4"), ("rotor 3 failed", failed, "#d62728")]
    out = figures.plot_avcs_T(v, cases, tmp_path / "fig03.png")
    assert out.is_file() and out.stat().st_size > 1000


def test_figures_drawn_by_forked_processes_are_the_files_drawn_here(run_dir, tmp_path):
    """make_all draws with one process per CPU (2 here): byte for byte the figures of one
    process drawing them all, in FIGURES order."""
    from hexftc.analysis.run import load_run

    out, paths = run_dir
    if figures.figure_jobs() < 2:
        pytest.skip("one CPU: the figures are drawn in this process anyway")
    serial = figures.make_figures(load_run(out), tmp_path / "serial", jobs=1)
    assert list(serial) == list(figures.FIGURES)
    for name, f in figures.FIGURES.items():
        assert (out / "figures" / f.file).read_bytes() == serial[name].read_bytes(), name


def test_figure_jobs_fall_back_to_this_process_where_a_fork_is_unsafe(monkeypatch):
    import multiprocessing
    import threading
    from types import SimpleNamespace

    n = len(figures.FIGURES)
    assert figures.figure_jobs(1) == 1 and figures.figure_jobs(50) == min(50, n)
    assert figures.figure_jobs(3, n=2) == 2
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:  # another thread: its locks would be copied as they are
        assert figures.figure_jobs(4) == 1
    finally:
        stop.set()
        other.join()
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    assert figures.figure_jobs(4) == 1
    monkeypatch.undo()
    monkeypatch.setattr(multiprocessing, "current_process", lambda: SimpleNamespace(daemon=True))
    assert figures.figure_jobs(4) == 1  # a daemonic process may not have children


def test_a_drawing_process_that_dies_leaves_the_figures_to_this_one(monkeypatch, tmp_path):
    """BrokenProcessPool (a worker killed: memory, a signal): every figure drawn here, once."""
    import os

    parent = os.getpid()

    def dies_in_a_worker(run, path):
        if os.getpid() != parent:
            os._exit(9)
        path.write_text("drawn here")
        return path

    def fine(run, path):
        path.write_text(f"drawn by {os.getpid()}")
        return path

    fake = {
        "a": figures.Figure("a.txt", "", fine),
        "b": figures.Figure("b.txt", "", dies_in_a_worker),
    }
    monkeypatch.setattr(figures, "FIGURES", fake)
    run = SimpleRun()
    got = figures.make_figures(run, tmp_path, jobs=2)
    assert list(got) == ["a", "b"] and os.getpid() == parent
    assert (tmp_path / "b.txt").read_text() == "drawn here"
    assert (tmp_path / "a.txt").read_text() == f"drawn by {parent}"  # drawn again, here


class SimpleRun:
    """A stand-in run: what make_figures asks of it before drawing."""

    def pinv(self):
        return None


@pytest.mark.pair
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_hexftc_figures_stopped_leaves_no_drawing_process(run_dir, sig):
    """kill -9 of `hexftc figures` takes its drawing processes with it (PR_SET_PDEATHSIG); a
    Ctrl-C (SIGINT to the process group) stops them at once, exit code 130."""
    import os
    import signal
    import subprocess
    import sys
    import time

    if figures.figure_jobs() < 2:
        pytest.skip("one CPU: no drawing processes")
    out, _ = run_dir
    cmd = [sys.executable, "-m", "hexftc.cli", "figures", str(out)]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)  # fmt: skip

    def children() -> list[int]:
        try:
            text = open(f"/proc/{p.pid}/task/{p.pid}/children").read()
        except OSError:
            return []
        return [int(c) for c in text.split()]

    end = time.monotonic() + 60
    while not children() and time.monotonic() < end and p.poll() is None:
        time.sleep(0.02)
    kids = children()
    assert kids, "no drawing process started"
    t0 = time.monotonic()
    if sig == "SIGKILL":
        p.kill()
    else:
        os.killpg(p.pid, signal.SIGINT)
    rc = p.wait(30)
    assert rc == (-9 if sig == "SIGKILL" else 130), p.stderr.read()[-500:]
    while any(os.path.exists(f"/proc/{k}") and "Z" not in _state(k) for k in kids):
        assert time.monotonic() - t0 < 5.0, f"drawing processes left: {kids}"
        time.sleep(0.05)


def _state(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "Z"


_CTRL_C_IN_THE_FORK = """
import os, signal, sys
from pathlib import Path
from hexftc.analysis import figures
from hexftc.analysis.run import load_run
run = load_run(sys.argv[1])
armed = [True]
def ctrl_c_in_the_hook():
    if armed and armed.pop():
        os.kill(os.getpid(), signal.SIGINT)
os.register_at_fork(after_in_parent=ctrl_c_in_the_hook)
try:
    figures.make_figures(run, Path(sys.argv[2]), jobs=2)
except KeyboardInterrupt:
    print("interrupted", armed, len(list(Path(sys.argv[2]).glob("*.png"))))
else:
    print("drawn", armed)
"""


@pytest.mark.pair
def test_a_ctrl_c_while_the_drawing_processes_fork_is_not_lost(run_dir, tmp_path):
    """A SIGINT that lands in the parent's at-fork hooks (logging's) was "ignored" there: the
    drawing went on to the end. make_figures holds SIGINT back while it forks and raises it
    after, and the workers leave Ctrl-C to it. In a process of its own (its signal handling and
    threads are those of a program, not of a test worker)."""
    import subprocess
    import sys

    from helpers import env

    if figures.figure_jobs() < 2:
        pytest.skip("one CPU: no drawing processes")
    out, _ = run_dir
    r = subprocess.run([sys.executable, "-c", _CTRL_C_IN_THE_FORK, str(out), str(tmp_path / "f")],
                       env=env(), capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["interrupted", "[]", "0"], (r.stdout, r.stderr[-2000:])
