"""Controllability before flying (hexftc/analysis/acai.py, `hexftc airframe`): Du et al.'s ACAI
against independent computations (scipy's ConvexHull of the zonotope's vertices, a linear
program for inside / outside, SLSQP for the distance outside), Du et al.'s published findings,
the minimum yaw moment and steady spin against the plant, the command line."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexftc.analysis import acai as A
from hexftc.analysis import controllability as cmd
from hexftc.model.vehicle import Vehicle
from sitl.plant import Plant

ROOT = Path(__file__).resolve().parent.parent
DU = ROOT / "tests" / "data" / "airframes"


# -- independent computations ----------------------------------------------------------------------
def hull_distance(B, f_min, f_max, G) -> float:
    """Signed distance to the boundary from qhull's facets of the vertex set (inside > 0)."""
    from scipy.spatial import ConvexHull  # here, not at collection (every pytest process)

    corners = np.array(list(itertools.product(*zip(f_min, f_max, strict=True))))
    hull = ConvexHull(corners @ B.T)
    n, b = hull.equations[:, :-1], hull.equations[:, -1]  # n.x + b <= 0 inside, |n| = 1
    return float(np.min(-(n @ G + b)))


def in_set_lp(B, f_min, f_max, G) -> bool:
    from scipy.optimize import linprog

    res = linprog(np.zeros(B.shape[1]), A_eq=B, b_eq=G, bounds=list(zip(f_min, f_max, strict=True)),
                  method="highs")  # fmt: skip
    return res.status == 0


def distance_slsqp(B, f_min, f_max, G) -> float:
    from scipy.optimize import minimize

    x0 = 0.5 * (f_min + f_max)
    res = minimize(lambda f: 0.5 * np.sum((B @ f - G) ** 2), x0, jac=lambda f: B.T @ (B @ f - G),
                   bounds=list(zip(f_min, f_max, strict=True)), method="SLSQP",
                   options={"ftol": 1e-16, "maxiter": 500})  # fmt: skip
    return float(np.linalg.norm(B @ res.x - G))


def _random_case(rng, d, k):
    B = rng.normal(size=(d, k)) * np.array([1.0, 0.3, 0.3, 0.05][:d])[:, None]
    B[0] = np.abs(B[0]) + 0.5  # thrust row positive, as every lifting rotor
    f_min = rng.uniform(0.0, 0.5, k)
    f_max = f_min + rng.uniform(1.0, 6.0, k)
    return B, f_min, f_max


@pytest.mark.parametrize("seed", range(40))
def test_acai_against_convex_hull_linear_program_and_slsqp(seed):
    rng = np.random.default_rng(seed)
    d = 4 if seed % 4 else 3
    k = int(rng.integers(d + 1, 10))
    B, f_min, f_max = _random_case(rng, d, k)
    inside = B @ (f_min + rng.uniform(0, 1, k) * (f_max - f_min))
    # a point inside, one pushed out along a random direction, one far out
    for G in (inside, inside + rng.normal(size=d) * 0.5, inside + rng.normal(size=d) * 5.0):
        a = A.acai(B, f_min, f_max, G)
        h = hull_distance(B, f_min, f_max, G)
        assert (a > 0) == in_set_lp(B, f_min, f_max, G) == (h > 1e-9)
        if a > 0:
            assert a == pytest.approx(h, rel=1e-9, abs=1e-12)
        else:
            assert -a == pytest.approx(distance_slsqp(B, f_min, f_max, G), rel=1e-5, abs=1e-9)


def test_acai_of_random_airframes_with_failures_matches_the_hull():
    rng = np.random.default_rng(7)
    for n in (4, 6, 8, 10):
        az = np.sort(rng.uniform(0, 360, n)) if n < 10 else np.arange(n) * 36.0
        rotors = [{"azimuth_deg": float(a), "direction": rng.choice(["cw", "ccw"])} for a in az]
        v = Vehicle(rotors=rotors, arm_length_m=0.5, rotor_radius_m=0.01)
        B = A.thrust_effectiveness(v)
        G = np.array([v.hover_thrust_N, 0, 0, 0])
        for failed in [(), (1,), (2, n)]:
            f_min, f_max = A.thrust_bounds(v, failed)
            a, live = A.acai(B, f_min, f_max, G), [i for i in range(n) if i + 1 not in failed]
            if a > 0:  # the hull of the live rotors' corners (the failed ones add a zero)
                assert a == pytest.approx(hull_distance(B[:, live], f_min[live], f_max[live], G),
                                          rel=1e-9)  # fmt: skip
            else:
                assert not in_set_lp(B, f_min, f_max, G) or a == 0.0


def test_a_flat_set_is_zero_inside_and_minus_the_distance_outside():
    B = np.array([[1.0, 1.0, 1.0], [0.2, -0.2, 0.0], [0.0, 0.1, -0.1], [0.0, 0.0, 0.0]])
    f_min, f_max = np.zeros(3), np.full(3, 2.0)
    assert A.facet_distance(B, f_min, f_max, np.array([3.0, 0, 0, 0])) is None  # no facets in R^4
    assert A.acai(B, f_min, f_max, np.array([3.0, 0.0, 0.0, 0.0])) == 0.0
    assert A.acai(B, f_min, f_max, np.array([3.0, 0.0, 0.0, 0.01])) == pytest.approx(-0.01)


def test_boundary_point_is_zero():
    B = np.eye(4)
    f_min, f_max = np.zeros(4), np.ones(4)
    assert A.acai(B, f_min, f_max, np.array([0.5, 0.5, 0.5, 1.0])) == 0.0
    assert A.acai(B, f_min, f_max, np.array([0.5, 0.5, 0.5, 0.75])) == pytest.approx(0.25)
    assert A.acai(B, f_min, f_max, np.array([0.5, 0.5, 0.5, 1.5])) == pytest.approx(-0.5)


# -- Du et al.'s findings --------------------------------------------------------------------------
def _singles(airframe):
    r = A.analyse(Vehicle(airframe=str(airframe)), "x", max_failed=1)
    return r, [f["verdict"] for f in r["failures"]]


def test_du_et_al_pnpnpn_loses_yaw_after_any_single_failure():
    r, verdicts = _singles(DU / "du2015_pnpnpn.toml")
    assert r["nominal"]["acai_full"] == pytest.approx(1.4861, abs=5e-5)  # their healthy value
    assert all(f["acai_full"] == 0.0 for f in r["failures"])  # on the boundary: uncontrollable
    assert verdicts == ["yaw_free"] * 6


def test_du_et_al_ppnnpn_keeps_yaw_for_four_of_six_single_failures():
    r, verdicts = _singles(DU / "du2015_ppnnpn.toml")
    assert verdicts == ["full"] * 4 + ["yaw_free"] * 2
    assert r["nominal"]["acai_full"] == pytest.approx(1.1295, abs=5e-5)


def test_the_shipped_hexacopters_reproduce_the_finding_with_idle_speed():
    _, ff = _singles("firefly")
    _, ap = _singles("hexa_x_ardupilot")
    _, pp = _singles("hexa_ppnnpn")
    assert ff == ap == ["yaw_free"] * 6  # PNPNPN and its mirror image
    assert pp == ["full"] * 4 + ["yaw_free"] * 2
    _, quad = _singles("quad_x")
    assert quad == ["none"] * 4  # three rotors with idle > 0 cannot trim L = M = 0
    _, octo = _singles("octo_x")
    assert octo == ["full"] * 8


# -- minimum yaw moment and the steady spin --------------------------------------------------------
def test_firefly_single_failure_yaw_moment_and_spin_match_docs_plant():
    """docs/plant.md: rotor 3 dead, T = mg, L = M = 0: N = 5.91e-3 N m, D_yaw = 2.29e-3 N m s,
    148 deg/s (tests/test_plant.py::test_one_rotor_dead_settles_into_steady_spin flies it)."""
    f = A.failure_case(Vehicle(), [3])
    assert f["min_yaw_moment_N_m"] == pytest.approx(5.91e-3, abs=5e-6)
    assert f["yaw_damping_N_m_s"] == pytest.approx(2.29e-3, abs=5e-6)
    assert f["steady_yaw_rate_deg_s"] == pytest.approx(148.0, abs=0.5)


def test_predicted_spin_is_the_plants_steady_yaw_rate():
    """hexa_ppnnpn with rotor 5 off: the rotor speeds of the minimum-|N| hover, held open loop in
    the plant; the yaw rate settles at the predicted spin (T = mg, L = M = 0: no tilt)."""
    v = Vehicle(airframe="hexa_ppnnpn")
    case = A.failure_case(v, [5])
    B = A.thrust_effectiveness(v)
    f_min, f_max = A.thrust_bounds(v, [5])
    lo, hi, f_lo, f_hi = A.yaw_interval(B, f_min, f_max, v.hover_thrust_N)
    f = f_lo if lo > 0 else f_hi
    u = f / v.rotor_k_T_N_s2
    u[4] = v.u_min[4]  # the dead rotor idles, lambda = 0
    p = Plant(v, integration_step_s=0.01, initial_position_ned_m=(0, 0, -1000),
              initial_rotor_speed_rad_s=np.sqrt(u))  # fmt: skip
    p.set_effectiveness(5, 0.0)
    ub = v.u_to_u_bar(u)
    for _ in range(300):  # 7 time constants J_zz / D_yaw
        p.step(ub, 1.0)
    r = np.degrees(p.state.omega_body_rad_s)
    assert abs(r[2]) == pytest.approx(case["steady_yaw_rate_deg_s"], rel=2e-3)
    assert case["steady_yaw_rate_deg_s"] > 1000.0 and np.linalg.norm(r[:2]) < 1e-3


def test_min_yaw_is_zero_and_no_spin_when_yaw_is_held():
    f = A.failure_case(Vehicle(airframe="hexa_ppnnpn"), [1])
    assert f["verdict"] == "full" and f["min_yaw_moment_N_m"] == 0.0
    assert f["steady_yaw_rate_deg_s"] == 0.0
    f = A.failure_case(Vehicle(airframe="quad_x"), [1, 2])
    assert f["verdict"] == "none" and f["min_yaw_moment_N_m"] is None
    # one diagonal left (Mueller and D'Andrea's two-propeller case): the set is flat (ACAI 0
    # at best), but T = mg, L = M = 0 is attainable, with a yaw moment that spins it
    f = A.failure_case(Vehicle(airframe="quad_x"), [1, 3])
    assert f["verdict"] == "none" and f["acai_yaw_free"] == 0.0
    assert f["min_yaw_moment_N_m"] > 0.1 and f["steady_yaw_rate_deg_s"] > 1000


def test_twelve_rotors_with_pairs_is_quick():
    import time

    rotors = [{"azimuth_deg": 30.0 * k, "direction": "cw" if k % 2 else "ccw"} for k in range(12)]
    v = Vehicle(rotors=rotors, arm_length_m=0.45)
    t0 = time.process_time()
    r = A.analyse(v, "dodeca", 2)
    assert len(r["failures"]) == 12 + 66 and time.process_time() - t0 < 20.0
    assert all(f["verdict"] == "full" for f in r["failures"][:12])


# -- the command line ------------------------------------------------------------------------------
def _run(*args):
    return subprocess.run([sys.executable, "-m", "hexftc.cli", "airframe", *args],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip


@pytest.mark.pair
def test_cli_prints_the_table_and_writes_the_issues_json(tmp_path):
    out = tmp_path / "pp.json"
    r = _run("hexa_ppnnpn", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "1 failed: 6 sets: 4 full, 2 yaw_free, 0 none" in r.stdout
    j = json.loads(out.read_text())
    assert list(j) == ["airframe", "n_rotors", "hover_thrust_N", "nominal", "failures"]
    assert j["airframe"] == "hexa_ppnnpn" and j["n_rotors"] == 6
    assert set(j["nominal"]) == {"acai_full", "acai_yaw_free"}
    assert len(j["failures"]) == 6 + 15 and j["failures"][0]["rotors"] == [1]
    for f in j["failures"]:
        assert {"rotors", "acai_full", "acai_yaw_free", "min_yaw_moment_N_m", "verdict"} <= set(f)
        assert f["verdict"] in ("full", "yaw_free", "none")
        assert f["verdict"] == A.verdict(f["acai_full"], f["acai_yaw_free"])
    assert [f["rotors"] for f in j["failures"][6:8]] == [[1, 2], [1, 3]]


@pytest.mark.pair
def test_cli_file_and_one_failure(tmp_path):
    r = _run(str(DU / "du2015_pnpnpn.toml"), "--failures", "1", "--json", str(tmp_path / "j.json"))
    assert r.returncode == 0 and "1 failed: 6 sets: 0 full, 6 yaw_free" in r.stdout
    j = json.loads((tmp_path / "j.json").read_text())
    assert j["airframe"] == "du2015_pnpnpn" and len(j["failures"]) == 6


@pytest.mark.parametrize(
    "args, needle",
    [
        (["octo_y"], "unknown airframe (shipped: firefly,"),
        (["missing/frame.toml"], "cannot read"),
        (["quad_x", "--failures", "3"], "invalid choice: 3"),
        (["quad_x", "--json", "/nonexistent/dir/x.json"], "cannot write"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(args, needle, capsys):
    from hexftc import cli

    try:
        rc = cli.main(["airframe", *args])
    except SystemExit as e:  # argparse: usage line + one error line
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].count(needle) == 1


@pytest.mark.pair
def test_cli_bad_airframe_file_is_one_line_exit_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[[rotors]]\nazimuth_deg = 0.0\ndirection = 'cw'\n" * 4)
    r = _run(str(p))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "rotor 2 collides" in r.stderr


def test_text_report_summarises_each_size():
    rep = A.analyse(Vehicle(airframe="octo_x"), "octo_x", 2)
    t = cmd.text(rep)
    assert "1 failed: 8 sets: 8 full, 0 yaw_free, 0 none" in t and "2 failed: 28 sets" in t


def test_docs_airframe_tables_are_up_to_date():
    import airframe_docs  # tools/ (pytest pythonpath)

    assert airframe_docs.main(["--check"]) == 0, "run: .venv/bin/python tools/airframe_docs.py"
    for name in airframe_docs.names():  # every shipped airframe is drawn and tabulated
        assert (ROOT / "docs" / "img" / f"airframe_{name}.png").is_file()
        assert f"<!-- acai-table: {name} -->" in airframe_docs.DOC.read_text()
