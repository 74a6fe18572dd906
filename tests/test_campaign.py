"""Fault campaigns (`hexftc campaign`, issue 12): the spec and its errors, case files that
`hexftc sim` reproduces exactly, the estimator baselines (oracle, nominal), the local pool and
a real Dask cluster (scheduler and worker processes on 127.0.0.1) giving identical results, and
a campaign interrupted (SIGINT, kill -9 of a worker) then resumed giving the same results."""

from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import env

from hexftc import sim
from hexftc.analysis.metrics import summarize
from hexftc.campaign.cases import generate_cases, wind_direction_rad
from hexftc.campaign.command import run_campaign
from hexftc.campaign.results import METRICS, case_metrics, columns, read_csv
from hexftc.campaign.spec import SpecError, load_spec
from hexftc.cli import main as cli_main
from hexftc.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGNS = ROOT / "sitl" / "campaigns"
HOVER = ROOT / "sitl" / "scenarios" / "hover.toml"
PY = sys.executable
ISSUE_COLUMNS = [
    "case_id",
    "airframe",
    "rotors",
    "effectiveness",
    "onset_s",
    "step_north_m",
    "wind_m_s",
    "allocator",
    "estimator",
    "nss",
    "seed",
    "acai_full",
    "acai_yaw_free",
    "crashed",
    "survived",
    "max_altitude_loss_m",
    "max_horizontal_drift_m",
    "recovery_time_s",
    "lambda_hat_settle_time_s",
    "steady_yaw_rate_deg_s",
    "end_yaw_rate_deg_s",
    "end_error_m",
    "max_tilt_deg",
    "wall_s",
]
# 16 cases of 6 s: long enough to be interrupted midway, short enough for the suite.
N_RESUME = 16
RESUME_SPEC = f"""
[campaign]
base = {json.dumps(str(HOVER))}
duration_s = 6.0
seeds = [1, 2]
[grid]
rotors = [[3], [1, 4]]
effectiveness = [0.0, 0.5]
onset_s = 3.0
wind_m_s = [2.0]
estimator = ["adaptive", "oracle"]
"""


def _csv_without_wall(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    i = lines[0].split(",").index("wall_s")
    return [",".join(c for k, c in enumerate(line.split(",")) if k != i) for line in lines]


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def smoke_local(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke_local")
    assert run_campaign(CAMPAIGNS / "smoke.toml", out, workers=2, progress=False) == 0
    return out


@pytest.fixture(scope="module")
def resume_reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("resume_ref")
    spec = _write(d, "resume.toml", RESUME_SPEC)
    out = d / "out"
    assert run_campaign(spec, out, workers=2, progress=False, report=False) == 0
    return spec, out


# -- spec and cases -----------------------------------------------------------------------------
def test_smoke_results_have_the_issue_columns_and_the_report(smoke_local):
    header = (smoke_local / "results.csv").read_text().splitlines()[0].split(",")
    assert header == ISSUE_COLUMNS
    rows = read_csv(smoke_local / "results.csv")
    spec = load_spec(CAMPAIGNS / "smoke.toml")
    assert [r["case_id"] for r in rows] == [c.case_id for c in generate_cases(spec)]
    assert {r["estimator"] for r in rows} == {"adaptive", "oracle", "nominal"}
    for r in rows:
        assert not (r["survived"] and r["crashed"]) and r["wall_s"] > 0
    # The paper's case (rotor 3 at 0): fault tolerance survives it, no fault tolerance does not.
    r3 = {r["estimator"]: r for r in rows if r["rotors"] == "3"}
    assert r3["adaptive"]["survived"] and r3["oracle"]["survived"]
    assert not r3["nominal"]["survived"]
    assert r3["oracle"]["lambda_hat_settle_time_s"] == 0.0
    assert r3["nominal"]["lambda_hat_settle_time_s"] is None
    md = (smoke_local / "campaign.md").read_text()
    assert "Survival: hover" in md and "adaptive against oracle" in md
    assert "least effectiveness survived" in md
    page = (smoke_local / "campaign.html").read_text()
    assert page.count("data:image/png;base64,") == 2 and "src='http" not in page
    for f in ("survival_heatmap.png", "altitude_loss_heatmap.png"):
        assert (smoke_local / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_row_equals_hexftc_sim_of_its_case_file(smoke_local, tmp_path):
    rows = {r["case_id"]: r for r in read_csv(smoke_local / "results.csv")}
    for case_id in ("r3_e0_t1.5_n0_w0_wls_adaptive_nss_s1", "r1+4_e0_t1.5_n0_w0_wls_oracle_nss_s1"):
        out = tmp_path / case_id
        case_file = smoke_local / "cases" / f"{case_id}.toml"
        assert cli_main(["sim", str(case_file), "--out", str(out), "--no-figures"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        row = rows[case_id]
        got = case_metrics(summary, row["onset_s"])
        assert got == {k: row[k] for k in METRICS if k != "wall_s"}
        ev = summary["events"][0]  # the same numbers as the sim's own event metrics
        for k in ("max_altitude_loss_m", "max_horizontal_drift_m", "recovery_time_s"):
            assert ev[k] == row[k]
        assert summary["crashed"] == row["crashed"]


def test_no_trace_mode_gives_the_same_summary_as_the_full_trace():
    sc = parse_scenario(
        {
            "name": "t",
            "duration_s": 5.0,
            "seed": 3,
            "initial_position_ned_m": [0, 0, -10],
            "commands": [{"t_s": 2.0, "position_ned_m": [1.0, 0, -10]}],
            "faults": [
                {"t_s": 2.0, "rotor": 2, "effectiveness": 0.0},
                {"t_s": 2.0, "rotor": 5, "effectiveness": 0.2},
            ],
            "wind": {"mean_ned_m_s": [2.0, 1.0, 0.0], "turbulence_sigma_m_s": 0.5},
        }
    )
    full_tr, full = sim.run(sc, progress=False)
    lean_tr, lean = sim.run(sc, progress=False, trace=False, shadow_estimator=False)
    assert set(lean_tr) < set(full_tr)
    for k, v in lean_tr.items():
        if k != "controller_step_us":  # wall-clock timing
            np.testing.assert_array_equal(v, full_tr[k], err_msg=k)
    timing = {"wall_time_s", "warm_up_s", "realtime_factor", "controller_step_us"}
    timing |= {"provenance"}  # records the runs' options (shadow estimator on in the first)
    a = {k: v for k, v in full.items() if k not in timing | {"allocator_stats"}}
    b = {k: v for k, v in lean.items() if k not in timing | {"allocator_stats"}}
    assert a == b
    # Same-time faults share their window: both events have numbers (not an empty window).
    assert [e["max_altitude_loss_m"] is not None for e in lean["events"]] == [True, True]
    assert summarize(lean_tr, sc, {"crashed": False})["events"] == lean["events"]


def test_case_files_are_plain_scenarios_with_the_swept_values(tmp_path):
    spec_file = _write(
        tmp_path,
        "s.toml",
        f"""
[campaign]
base = {json.dumps(str(HOVER))}
duration_s = 12.0
seeds = [4, 5]
[grid]
rotors = "1+2"
effectiveness = 0.25
onset_s = 6.0
step_north_m = [0.0, 2.5]
step_before_onset_s = 1.0
wind_m_s = 3.0
gps_noise_scale = 2.0
mass_scale = 1.2
allocator = "pinv"
estimator = ["adaptive", "nominal"]
nss = false
""",
    )
    spec = load_spec(spec_file)
    cases = generate_cases(spec)
    assert len(cases) == 2 * 2 * 2  # steps x seeds x estimators; scalars are one value
    assert columns(spec.present)[11:17] == [
        "step_before_onset_s",
        "gps_noise_scale",
        "mass_scale",
        "acai_full",
        "acai_yaw_free",
        "crashed",
    ]
    base = load_scenario(HOVER)
    for c in cases:
        path = tmp_path / f"{c.case_id}.toml"
        path.write_text(c.toml)
        sc = load_scenario(path)  # what `hexftc sim` reads
        assert sc.name == c.case_id and sc.duration_s == 12.0 and sc.seed == c.inputs["seed"]
        assert [(f.t_s, f.rotor, f.effectiveness) for f in sc.faults] == [
            (6.0, 1, 0.25),
            (6.0, 2, 0.25),
        ]
        assert sc.controller == {
            "allocator": "pinv",
            "nss": False,
            "estimator_mode": c.inputs["estimator"],
        }
        a = wind_direction_rad(sc.seed)
        np.testing.assert_allclose(sc.wind.mean_ned_m_s, (3 * math.cos(a), 3 * math.sin(a), 0))
        assert sc.sensors.gps_white_sigma_h_m == 2.0 * base.sensors.gps_white_sigma_h_m
        assert sc.sensors.gps_markov_sigma_v_m == 2.0 * base.sensors.gps_markov_sigma_v_m
        assert sc.vehicle.mass_kg == pytest.approx(1.2 * base.vehicle.mass_kg)
        held = base.commands[0].position_ned_m
        if c.inputs["step_north_m"]:  # commanded 1 s before the onset, 2.5 m north
            assert sc.command_at(4.99).position_ned_m == held
            assert sc.command_at(5.0).position_ned_m == (held[0] + 2.5, held[1], held[2])
        else:
            assert sc.commands == base.commands
    # The wind direction depends on the seed alone.
    assert wind_direction_rad(4) != wind_direction_rad(5)
    assert wind_direction_rad(4) == wind_direction_rad(4)


def test_random_samples_are_deterministic_and_within_their_ranges(tmp_path):
    text = f"""
[campaign]
base = {json.dumps(str(HOVER))}
duration_s = 20.0
[grid]
rotors = [[1], [2]]
effectiveness = [0.0]
estimator = ["adaptive", "oracle"]
[random]
samples = 7
seed = 11
effectiveness = {{min = 0.1, max = 0.9}}
onset_s = [5.0, 6.0]
wind_m_s = {{min = 0.0, max = 4.0}}
"""
    spec = load_spec(_write(tmp_path, "r.toml", text))
    a, b = generate_cases(spec), generate_cases(load_spec(tmp_path / "r.toml"))
    assert [c.sha256 for c in a] == [c.sha256 for c in b]
    assert len(a) == (2 + 7) * 2  # grid + samples, each under both estimators
    rnd = [c.inputs for c in a[4:]]
    assert all(0.1 <= x["effectiveness"] <= 0.9 for x in rnd)
    assert all(x["onset_s"] in (5.0, 6.0) and 0 <= x["wind_m_s"] <= 4 for x in rnd)
    assert all(x["rotors"] in ("1", "2") for x in rnd)
    assert len({x["effectiveness"] for x in rnd}) > 3
    assert "wind_m_s" in spec.present


@pytest.mark.slow
def test_shipped_envelope_spec_is_the_issue_s_envelope():
    spec = load_spec(CAMPAIGNS / "envelope.toml")
    cases = generate_cases(spec)
    assert len(cases) >= 1000 and spec.duration_s == 30.0
    inputs = [c.inputs for c in cases]
    assert {x["rotors"] for x in inputs} >= {"1", "2", "3", "4", "5", "6", "1+4", "2+5", "3+6"}
    effs = {x["effectiveness"] for x in inputs}
    assert min(effs) == 0.0 and max(effs) == 0.9
    assert {x["estimator"] for x in inputs} == {"adaptive", "oracle", "nominal"}
    assert {x["step_north_m"] for x in inputs} >= {0.0, 2.5}
    assert len({x["wind_m_s"] for x in inputs}) > 1 and len({x["seed"] for x in inputs}) > 1
    paper = [x for x in inputs if x["rotors"] == "3" and x["effectiveness"] == 0.0]
    assert {x["step_north_m"] for x in paper} >= {0.0, 2.5}


BAD_SPECS = [
    ("[grid]\neffectiveness = 0.5\n", "campaign: missing"),
    ('[campaign]\nbase = "nope.toml"\n', "campaign.base = 'nope.toml'"),
    ("[campaign]\nbase = BASE\n[grid]\neffectiveness = [0.0, 1.5]\n", "grid.effectiveness[1]"),
    ("[campaign]\nbase = BASE\n[grid]\nrotors = [[7]]\n", "grid.rotors[0][0] = 7"),
    ("[campaign]\nbase = BASE\n[grid]\nrotors = [[1, 1]]\n", "grid.rotors[0]"),
    ("[campaign]\nbase = BASE\n[grid]\nrotors = [[1], [1]]\n", "grid.rotors"),
    ('[campaign]\nbase = BASE\n[grid]\nestimator = ["magic"]\n', "grid.estimator[0] = 'magic'"),
    ('[campaign]\nbase = BASE\n[grid]\nallocator = "foo"\n', "grid.allocator[0] = 'foo'"),
    ("[campaign]\nbase = BASE\n[grid]\nrotor = [[1]]\n", "grid.rotor"),
    ("[campaign]\nbase = BASE\n[grids]\n", "grids"),
    ("[campaign]\nbase = BASE\nseeds = [-1]\n", "campaign.seeds[0] = -1"),
    ("[campaign]\nbase = BASE\nduration_s = -5.0\n", "campaign.duration_s = -5.0"),
    ("[campaign]\nbase = BASE\nduration_s = 6.0\n", "grid.onset_s = 8.0"),
    ("[campaign]\nbase = BASE\n[grid]\nwind_m_s = nan\n", "grid.wind_m_s = nan"),
    ('[campaign]\nbase = BASE\n[grid]\nwind_m_s = "strong"\n', "grid.wind_m_s[0] = 'strong'"),
    ("[campaign]\nbase = BASE\n[grid]\nnss = 1\n", "grid.nss[0] = 1"),
    ("[campaign]\nbase = BASE\n[grid]\nmass_scale = 5.0\n", "grid.mass_scale[0] = 5.0"),
    (
        "[campaign]\nbase = BASE\n[random]\nsamples = 3\neffectiveness = {min = 0.8, max = 0.2}\n",
        "random.effectiveness",
    ),
    ("[campaign]\nbase = BASE\n[random]\neffectiveness = [0.1]\n", "random.samples: missing"),
    # a random range is checked against the axis' own bounds (the grid's, written once)
    (
        "[campaign]\nbase = BASE\n[random]\nsamples = 3\neffectiveness = {min = 0.2, max = 1.5}\n",
        "random.effectiveness.max = 1.5: must be within 0..1",
    ),
    (
        "[campaign]\nbase = BASE\n[random]\nsamples = 3\nmass_scale = {min = 0.1, max = 1}\n",
        "random.mass_scale.min = 0.1: must be within 0.5..2",
    ),
    ("[campaign]\nbase = BASE\n[random]\nsamples = 3\nrotors = [[2, 2]]\n", "random.rotors[0]"),
    ("[campaign]\nbase = BASE\nseeds = [1, 1]\n", "campaign.seeds = [1, 1]: duplicate value 1"),
    (
        "[campaign]\nbase = BASE\nduration_s = 20.0\n[grid]\nonset_s = 5.0\n"
        "step_before_onset_s = 6.0\n",
        "grid.step_before_onset_s = 6.0: is more than onset_s = 5 s",
    ),
    ("[campaign\nbase = 1\n", "not valid TOML"),
]


@pytest.mark.parametrize("text,expect", BAD_SPECS)
def test_a_bad_spec_gives_one_clear_line_and_exit_code_2(tmp_path, capsys, text, expect):
    spec = _write(tmp_path, "bad.toml", text.replace("BASE", json.dumps(str(HOVER))))
    with pytest.raises(SpecError, match=None) as err:
        load_spec(spec)
    assert expect in str(err.value) and "\n" not in str(err.value)
    assert cli_main(["campaign", str(spec), "--out", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0] and lines[0].startswith("hexftc campaign: ")
    assert not (tmp_path / "o").exists()


def test_bad_engine_flags_exit_2(tmp_path, capsys):
    for extra in (["--workers", "0"], ["--dask", "localhost"], ["--workers", "x"]):
        with pytest.raises(SystemExit) as exc:
            cli_main(["campaign", str(CAMPAIGNS / "smoke.toml"), "--out", str(tmp_path), *extra])
        assert exc.value.code == 2
        assert extra[0] in capsys.readouterr().err.strip().splitlines()[-1]


# -- estimator baselines --------------------------------------------------------------------
def _fault_scenario(mode: str):
    return parse_scenario(
        {
            "name": mode,
            "duration_s": 4.0,
            "seed": 2,
            "initial_position_ned_m": [0, 0, -10],
            "faults": [
                {"t_s": 1.5, "rotor": 3, "effectiveness": 0.0},
                {"t_s": 2.5, "rotor": 5, "effectiveness": 0.6},
            ],
            "controller": {"estimator_mode": mode},
        }
    )


def _record_allocator_inputs(monkeypatch):
    """Wrap the allocator of the controller sim.run builds: (lam given, estimator's lam_hat,
    true lambda of the plant) at every allocation."""
    calls = []
    build = sim.build_controller

    def wrapped(scenario, overrides=None):
        ctrl = build(scenario, overrides)
        ctrl._fast = None  # every period through allocate_fast (the same flight as with the
        # fast path, which calls the allocation's kernel directly: tests/test_fastpath.py)
        inner = ctrl.allocator.allocate_fast

        def allocate_fast(nu_d, lam, u_prev):
            calls.append((tuple(lam), tuple(ctrl.estimator.lam_hat)))
            return inner(nu_d, lam, u_prev)

        ctrl.allocator.allocate_fast = allocate_fast
        return ctrl

    monkeypatch.setattr(sim, "build_controller", wrapped)
    return calls


@pytest.mark.parametrize("mode", ["oracle", "nominal", "adaptive"])
def test_estimator_modes_feed_the_allocator_as_defined(monkeypatch, mode):
    calls = _record_allocator_inputs(monkeypatch)
    sc = _fault_scenario(mode)
    tr, s = sim.run(sc, progress=False, shadow_estimator=False)
    assert s["estimator_mode"] == mode
    dt = 0.003
    truth = [sc.effectiveness_at(k * dt + 1e-9) for k in range(len(calls))]
    given = [c[0] for c in calls]
    assert len(calls) == len(tr["t_s"]) and truth[-1] == (1, 1, 0, 1, 0.6, 1)
    if mode == "oracle":  # the true effectiveness from the onset on, never lam_hat
        assert given == truth
        np.testing.assert_array_equal(tr["lam_hat"], tr["lambda_true"])
    elif mode == "nominal":  # lam_hat held at 1, the estimator never moves
        assert all(g == (1.0,) * 6 for g in given)
        assert all(c[1] == (1.0,) * 6 for c in calls)
        assert np.all(tr["lam_hat"] == 1.0) and np.any(tr["lambda_true"] < 1.0)
    else:  # the estimate of (19)-(23): learnt, not given
        assert all(g == c[1] for g, c in zip(given, calls, strict=True))
        k = round(1.5 / dt)
        assert given[k] != truth[k] and given[-1][2] < 0.2


def test_oracle_needs_the_oracle_mode():
    from hexftc.control.controller import Controller, ControllerConfigError

    with pytest.raises(ValueError, match="adaptive"):
        Controller().set_effectiveness_oracle([1, 1, 0, 1, 1, 1])
    ctrl = Controller(config={"estimator_mode": "oracle"})
    with pytest.raises(ValueError, match="6 numbers"):
        ctrl.set_effectiveness_oracle([1, 1, math.nan, 1, 1, 1])
    with pytest.raises(ControllerConfigError, match="controller.estimator_mode = 'x'"):
        Controller(config={"estimator_mode": "x"})


# -- engines ----------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask_bin() -> str:
    exe = Path(PY).parent / "dask"
    return str(exe) if exe.exists() else (shutil.which("dask") or "dask")


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A real scheduler and two worker processes on 127.0.0.1, torn down after."""
    distributed = pytest.importorskip("distributed")
    d = tmp_path_factory.mktemp("dask")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    log = open(d / "dask.log", "w")  # noqa: SIM115
    try:
        procs.append(
            subprocess.Popen(
                [_dask_bin(), "scheduler", "--host", "127.0.0.1", "--port", str(port)]
                + ["--no-dashboard"],
                env=env(),
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )
        for i in range(2):
            procs.append(
                subprocess.Popen(
                    [_dask_bin(), "worker", addr, "--nworkers", "1", "--nthreads", "1"]
                    + ["--no-dashboard", "--local-directory", str(d / f"w{i}")]
                    + ["--host", "127.0.0.1", "--name", f"w{i}"],
                    env=env(),
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
        client = distributed.Client(addr, timeout="60s")
        client.wait_for_workers(2, timeout=120)
        client.close()
        yield addr, procs[1:]
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()


def _campaign(spec, out, *extra, wait=True):
    cmd = [PY, "-m", "hexftc.cli", "campaign", str(spec), "--out", str(out), *extra]
    if wait:
        return subprocess.run(cmd, capture_output=True, text=True, env=env(), timeout=600)
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env())


@pytest.mark.pair
@pytest.mark.slow
def test_smoke_on_a_dask_cluster_equals_the_local_pool(smoke_local, dask_cluster, tmp_path):
    addr, _ = dask_cluster
    r = _campaign(CAMPAIGNS / "smoke.toml", tmp_path / "dask", "--dask", addr)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _csv_without_wall(tmp_path / "dask" / "results.csv") == _csv_without_wall(
        smoke_local / "results.csv"
    )


def _results(out: Path) -> int:
    return len(list((out / "results").glob("*.json"))) if (out / "results").exists() else 0


def _wait_for(cond, timeout_s=300.0):
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout_s, "timed out"
        time.sleep(0.02)


@pytest.mark.pair
@pytest.mark.slow
def test_dask_worker_killed_midway_loses_nothing(resume_reference, dask_cluster, tmp_path):
    psutil = pytest.importorskip("psutil")
    spec, ref = resume_reference
    addr, workers = dask_cluster
    out = tmp_path / "out"
    proc = _campaign(spec, out, "--dask", addr, wait=False)
    _wait_for(lambda: _results(out) >= 2)
    victims = [  # the worker process the nanny (`dask worker`) started
        v
        for v in psutil.Process(workers[0].pid).children(recursive=True)
        if "resource_tracker" not in " ".join(v.cmdline())
    ]
    assert victims
    for v in victims:
        v.send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert _csv_without_wall(out / "results.csv") == _csv_without_wall(ref / "results.csv")


@pytest.mark.pair
@pytest.mark.slow
def test_interrupted_then_resumed_gives_the_uninterrupted_results(
    resume_reference, tmp_path, capsys
):
    psutil = pytest.importorskip("psutil")
    spec, ref = resume_reference
    out = tmp_path / "out"
    proc = _campaign(spec, out, "--workers", "2", wait=False)
    _wait_for(lambda: _results(out) >= 2)
    # kill -9 a worker process of the pool (a child of the pool's forkserver)
    kids = psutil.Process(proc.pid).children(recursive=True)
    workers = [k for k in kids if k.ppid() != proc.pid]
    assert workers, [k.cmdline() for k in kids]
    workers[0].send_signal(signal.SIGKILL)
    n_killed = _results(out)
    _wait_for(lambda: _results(out) >= n_killed + 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    done = _results(out)
    assert proc.returncode == 130, err[-3000:]
    assert 0 < done < N_RESUME, err
    assert "interrupted" in err and "Traceback" not in err
    for p in (out / "results").glob("*.json"):  # every result file is whole
        json.loads(p.read_text())
    assert not list((out / "results").glob(".*.tmp"))
    partial = read_csv(out / "results.csv")
    assert len(partial) == done
    assert run_campaign(spec, out, workers=2, progress=False, report=False) == 0
    assert f"{done} already done, {N_RESUME - done} to fly" in capsys.readouterr().err
    assert _csv_without_wall(out / "results.csv") == _csv_without_wall(ref / "results.csv")
    # A third run flies nothing.
    assert run_campaign(spec, out, workers=1, progress=False, report=False) == 0
    assert f"{N_RESUME} already done, 0 to fly" in capsys.readouterr().err


def test_a_changed_case_file_is_flown_again_a_renamed_spec_is_not(smoke_local, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(smoke_local, out)
    text = (CAMPAIGNS / "smoke.toml").read_text()
    text = text.replace('"../scenarios/hover.toml"', json.dumps(str(HOVER)))
    renamed = _write(tmp_path, "renamed.toml", text)  # same cases: nothing to fly
    assert run_campaign(renamed, out, workers=1, progress=False, report=False) == 0
    assert "6 already done, 0 to fly" in capsys.readouterr().err
    # The duration is in no case id but in every case file: every stored result is stale.
    longer = _write(tmp_path, "longer.toml", text.replace("duration_s = 4.0", "duration_s = 4.5"))
    old = {c.case_id: c.sha256 for c in generate_cases(load_spec(renamed))}
    new = {c.case_id: c.sha256 for c in generate_cases(load_spec(longer))}
    assert old.keys() == new.keys() and all(old[k] != new[k] for k in old)
    assert run_campaign(longer, out, workers=2, progress=False, report=False) == 0
    assert "0 already done, 6 to fly" in capsys.readouterr().err
    rows = read_csv(out / "results.csv")
    assert len(rows) == 6
    assert _csv_without_wall(out / "results.csv") != _csv_without_wall(smoke_local / "results.csv")


@pytest.mark.slow
def test_progress_lines_without_a_terminal(smoke_local, tmp_path, capsys):
    shutil.copytree(smoke_local, tmp_path / "o")
    for p in list((tmp_path / "o" / "results").glob("*.json"))[:3]:
        p.unlink()
    assert run_campaign(CAMPAIGNS / "smoke.toml", tmp_path / "o", workers=1, progress=False) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if "ETA" in x]
    assert lines and lines[-1].startswith("campaign: 6/6 cases (100 %)")
    assert "3 already done, 3 to fly" in err
    assert _csv_without_wall(tmp_path / "o" / "results.csv") == _csv_without_wall(
        smoke_local / "results.csv"
    )


def test_report_boundary_and_paired_cost_on_known_rows():
    from hexftc.campaign.report import analyse

    def row(est, eff, seed, survived, loss):
        return {
            "case_id": f"{est}{eff}{seed}",
            "rotors": "1",
            "effectiveness": eff,
            "onset_s": 8.0,
            "step_north_m": 0.0,
            "wind_m_s": 0.0,
            "allocator": "wls",
            "estimator": est,
            "nss": True,
            "seed": seed,
            "crashed": not survived,
            "survived": survived,
            "max_altitude_loss_m": loss,
            "max_horizontal_drift_m": 0.1,
            "recovery_time_s": None,
            "lambda_hat_settle_time_s": None,
            "steady_yaw_rate_deg_s": 0.0,
            "max_tilt_deg": 1.0,
            "wall_s": 0.1,
        }

    rows = [
        row("adaptive", 0.0, 1, False, 9.0),
        row("adaptive", 0.0, 2, True, 0.8),
        row("adaptive", 0.5, 1, True, 0.5),
        row("adaptive", 0.5, 2, True, 0.4),
        row("oracle", 0.0, 1, True, 0.3),
        row("oracle", 0.0, 2, True, 0.2),
        row("oracle", 0.5, 1, True, 0.1),
        row("oracle", 0.5, 2, True, 0.1),
    ]
    a = analyse(rows)
    assert a["boundary"][("wls", "adaptive", "1")] == (0.0, 0.5)  # any survived / all from
    assert a["boundary"][("wls", "oracle", "1")] == (0.0, 0.0)
    c = a["cost"]["wls"]
    assert (c["pairs"], c["both"], c["oracle_only"], c["adaptive_only"]) == (4, 3, 1, 0)
    loss = c["metrics"]["max_altitude_loss_m"]
    assert loss["adaptive"] == (0.5, 0.8) and loss["oracle"] == (0.1, 0.2)
    assert loss["difference"] == pytest.approx((0.4, 0.6))  # 0.8-0.2, 0.5-0.1, 0.4-0.1


@pytest.mark.pair
@pytest.mark.slow
def test_sigterm_abandons_the_cases_in_flight_and_leaves_whole_files(resume_reference, tmp_path):
    psutil = pytest.importorskip("psutil")
    spec, ref = resume_reference
    out = tmp_path / "out"
    proc = _campaign(spec, out, "--workers", "2", wait=False)
    _wait_for(lambda: _results(out) >= 1)
    kids = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert "abandoning" in err
    psutil.wait_procs(kids, timeout=30)
    assert not [k for k in kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]
    rows = {r["case_id"]: r for r in read_csv(out / "results.csv")}
    ref_rows = {r["case_id"]: r for r in read_csv(ref / "results.csv")}
    assert 0 < len(rows) < N_RESUME
    for k, r in rows.items():  # what was written is whole and right
        assert {c: v for c, v in r.items() if c != "wall_s"} == {
            c: v for c, v in ref_rows[k].items() if c != "wall_s"
        }


_FORKED_WARM = """
import multiprocessing, sys
from concurrent.futures import ProcessPoolExecutor

def loaded():  # the compiled kernels a worker has before any initializer or case ran
    from sitl import plant
    return len(plant._STEP_J.signatures)

if __name__ == "__main__":
    ctx = multiprocessing.get_context("forkserver")
    if sys.argv[1] == "preload":
        ctx.set_forkserver_preload(["hexftc.campaign.preload"])
    with ProcessPoolExecutor(1, mp_context=ctx) as ex:
        print(ex.submit(loaded).result())
"""


@pytest.mark.pair
@pytest.mark.slow
def test_local_pool_workers_fork_from_a_forkserver_with_the_kernels_loaded(tmp_path):
    pytest.importorskip("numba")
    from hexftc.model import jit

    if not jit.use_jit():
        pytest.skip("numba off (HEXFTC_JIT=0)")
    script = tmp_path / "forked.py"
    script.write_text(_FORKED_WARM)
    counts = {}
    for mode in ("preload", "plain"):
        r = subprocess.run([PY, str(script), mode], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 0, r.stderr
        counts[mode] = int(r.stdout.strip())
    assert counts == {"preload": 1, "plain": 0}  # the plant's step kernel, loaded in the server


def test_each_axis_bound_is_written_once():
    """A [random] axis (its {min, max} table and its list) takes its bounds from the same item
    type as the [grid] axis: one definition per axis."""
    from hexftc.campaign.spec import CONTINUOUS_AXES, GridTable, RandomTable
    from hexftc.model.config import json_schema, schema_node

    g, r = json_schema(GridTable), json_schema(RandomTable)
    for axis in CONTINUOUS_AXES:
        item = schema_node(schema_node(g["properties"][axis], g)["items"], g)
        grid = (item["minimum"], item["maximum"])
        options = schema_node(r["properties"][axis], r)["anyOf"]
        table, choices = (schema_node(o, r) for o in options if o.get("type") != "null")
        got = {(schema_node(n, r)["minimum"], schema_node(n, r)["maximum"])
               for n in (*table["properties"].values(), choices["items"])}  # fmt: skip
        assert got == {grid}, axis
