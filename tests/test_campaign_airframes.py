"""Campaigns over airframes (issue 16 item 4): the `airframe` axis, rotor-set shorthands checked
per airframe, self-contained case files, the ACAI columns and the per-airframe report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from hexftc.analysis.acai import failure_case
from hexftc.campaign import SpecError, generate_cases, load_spec
from hexftc.campaign.report import build
from hexftc.campaign.spec import expand_rotor_sets
from hexftc.model.airframe import AIRFRAME_DIR
from hexftc.model.vehicle import Vehicle
from hexftc.scenario import load_scenario

HOVER = ROOT / "sitl" / "scenarios" / "hover.toml"


def _spec(tmp_path: Path, grid: str, extra: str = "") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(
        f"[campaign]\nbase = {json.dumps(str(HOVER))}\nduration_s = 6.0\n{extra}\n[grid]\n"
        f"onset_s = 2.0\n{grid}"
    )
    return p


def test_shorthands_expand_per_airframe():
    assert expand_rotor_sets(["all_single"], 4) == [(1,), (2,), (3,), (4,)]
    pairs = expand_rotor_sets(["all_pairs"], 4)
    assert pairs == [(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]
    assert expand_rotor_sets([[2], "all_single", [3, 1]], 3) == [(2,), (1,), (3,), (1, 3)]


def test_airframe_axis_cases_are_self_contained_and_carry_the_acai(tmp_path):
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "my_quad.toml").write_text((AIRFRAME_DIR / "quad_x.toml").read_text())
    p = _spec(tmp_path, 'airframe = ["octo_x", "frames/my_quad.toml"]\nrotors = ["all_single", '
              '"all_pairs"]\neffectiveness = [0.0, 0.5]\n')  # fmt: skip
    spec = load_spec(p)
    cases = generate_cases(spec)
    assert len(cases) == (8 + 28) * 2 + (4 + 6) * 2
    by_frame = {}
    for c in cases:
        by_frame.setdefault(c.inputs["airframe"], []).append(c)
    assert set(by_frame) == {"octo_x", "frames/my_quad.toml"}
    assert by_frame["frames/my_quad.toml"][0].case_id.startswith("my_quad_r1_e0_")
    quad = Vehicle(airframe="quad_x")
    for c in by_frame["frames/my_quad.toml"][:3] + by_frame["octo_x"][-3:]:
        # the case file alone, without the airframe file or the spec: the same vehicle
        path = tmp_path / "elsewhere" / f"{c.case_id}.toml"
        path.parent.mkdir(exist_ok=True)
        path.write_text(c.toml)
        assert "airframe" not in c.toml.split("[vehicle]")[1].split("[[")[0]
        sc = load_scenario(path)
        ref = quad if c.inputs["airframe"].endswith("my_quad.toml") else Vehicle(airframe="octo_x")
        assert np.array_equal(sc.vehicle.B_nu_omega, ref.B_nu_omega)
        assert np.array_equal(sc.vehicle.J, ref.J) and sc.vehicle.mass_kg == ref.mass_kg
        rotors = [int(r) for r in c.inputs["rotors"].split("+")]
        want = failure_case(ref, rotors, c.inputs["effectiveness"])
        assert c.inputs["acai_full"] == want["acai_full"]
        assert c.inputs["acai_yaw_free"] == want["acai_yaw_free"]
    # effectiveness 0.5 keeps more authority than a total failure
    oc = {(c.inputs["rotors"], c.inputs["effectiveness"]): c.inputs for c in by_frame["octo_x"]}
    assert oc[("1", 0.5)]["acai_full"] > oc[("1", 0.0)]["acai_full"] > 0


@pytest.mark.parametrize(
    "grid, needle",
    [
        ('airframe = ["octo_x", "quad_x"]\nrotors = [[5]]\n',
         "grid.rotors[0][0] = 5: must be 1..4 (airframe 'quad_x' has 4 rotors)"),
        ('rotors = [[7]]\n', "grid.rotors[0][0] = 7: must be 1..6 (the base vehicle's rotors)"),
        ('airframe = ["octo_y"]\n', "grid.airframe[0] = 'octo_y': unknown airframe (shipped:"),
        ('airframe = ["frames/none.toml"]\n', "grid.airframe[0] = 'frames/none.toml': "),
        ('airframe = ["quad_x", "quad_x"]\n', "grid.airframe"),
        ('rotors = "all_triples"\n', "grid.rotors[0] = 'all_triples'"),
        ('airframe = ["quad_x"]\nrotors = [[1, 2, 3, 4, 5]]\n',
         "grid.rotors[0][4] = 5: must be 1..4"),
    ],
)  # fmt: skip
def test_bad_airframe_specs_are_one_line(tmp_path, grid, needle):
    with pytest.raises(SpecError) as exc:
        generate_cases(load_spec(_spec(tmp_path, grid)))
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg, msg


def test_the_report_has_per_airframe_matrices_beside_the_acai(tmp_path):
    spec = load_spec(_spec(tmp_path, 'airframe = ["octo_x", "quad_x"]\nrotors = "all_single"\n'
                           'estimator = ["adaptive", "nominal"]\n'))  # fmt: skip
    rows = []
    for c in generate_cases(spec):
        ok = c.inputs["airframe"] == "octo_x" and c.inputs["estimator"] == "adaptive"
        rows.append({**c.inputs, "case_id": c.case_id, "survived": ok, "crashed": not ok,
                     "max_altitude_loss_m": 0.1, "max_horizontal_drift_m": 0.1,
                     "recovery_time_s": 1.0, "lambda_hat_settle_time_s": 1.0,
                     "steady_yaw_rate_deg_s": 2.0, "end_yaw_rate_deg_s": 2.0, "end_error_m": 0.2,
                     "max_tilt_deg": 5.0, "wall_s": 0.1})  # fmt: skip
    md = build(rows, {"name": "t"}, tmp_path).markdown()
    assert "### `octo_x`" in md and "### `quad_x`" in md
    line = next(x for x in md.splitlines() if x.startswith("| 7 | 0 |"))  # octo_x rotor 7
    assert "| full |" in line and "| 1/1 | 0/1 | held (2) |" in line
    quad_part = md.split("### `quad_x`")[1]
    quad = next(x for x in quad_part.splitlines() if x.startswith("| 4 | 0 |"))
    assert "| none |" in quad and "| 0/1 | 0/1 | - |" in quad
    assert "| octo_x 1 |" in md  # the other sections name the airframe
