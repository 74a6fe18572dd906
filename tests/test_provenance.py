"""Provenance (issue 10 item 6): a run's summary.json and trace.npz say which commit, which
configuration, which compiled path, packages and machine made it, and the recorded controller
configuration rebuilds the same controller."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hexftc import sim
from hexftc.control.controller import build_controller
from hexftc.model import jit
from hexftc.outputs import provenance as pv
from hexftc.outputs.files import jsonable
from hexftc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
OVERRIDES = {"allocator": "paper", "nss": False, "position": {"K_x": [0.4, 0.45, 0.5]}}


def _git(*args, cwd=ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    sc = dataclasses.replace(load_scenario(ROOT / "sitl/scenarios/hover.toml"), duration_s=0.3)
    out = tmp_path_factory.mktemp("prov")
    sim.run(sc, out_dir=out, seed=7, controller_overrides=OVERRIDES, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "trace.npz") as z:  # plain np.load: no pickle needed
        from_npz = pv.from_trace(z)
    return sc, summary["provenance"], from_npz


def test_sim_run_records_commit_jit_versions_machine(sim_run):
    _, prov, from_npz = sim_run
    assert from_npz == prov  # the same record in both files
    code = prov["code"]
    if (ROOT / ".git").exists():
        assert code["source"] == "git" and code["commit"] == _git("rev-parse", "HEAD")
        assert isinstance(code["dirty"], bool)
    assert code["version"] == "0.1.0"
    assert prov["jit"]["controller"] == {"compiled": jit.use_jit(), "describe": jit.describe()}
    assert prov["jit"]["plant"]["compiled"] == jit.use_jit()
    for name in ("python", "numpy", "scipy", "numba", "pymavlink", "matplotlib"):
        assert name in prov["packages"]
    assert prov["packages"]["numpy"] == np.__version__
    assert prov["machine"]["cores"] >= 1 and prov["machine"]["cpu"]


def test_resolved_configuration_round_trips(sim_run):
    sc, prov, _ = sim_run
    assert prov["seed"] == 7
    assert prov["scenario"]["name"] == sc.name and prov["scenario"]["duration_s"] == 0.3
    assert prov["scenario"]["vehicle"]["mass_kg"] == sc.vehicle.mass_kg
    assert not any(k.startswith("_") for k in prov["scenario"])  # derived caches left out
    flown = build_controller(sc, {**OVERRIDES, "shadow_estimator": True}).cfg
    assert prov["controller"]["allocator"] == "paper"
    assert prov["controller"]["position"]["K_x"] == [0.4, 0.45, 0.5]
    # from the recorded data alone, on another scenario's [controller] table
    other = load_scenario(ROOT / "sitl/scenarios/paper.toml")
    assert build_controller(other, prov["controller"]).cfg == flown


def test_pure_path_is_recorded(monkeypatch, tmp_path):
    monkeypatch.setattr(jit, "ENABLED", False)
    sc = dataclasses.replace(load_scenario(ROOT / "sitl/scenarios/hover.toml"), duration_s=0.03)
    _, summary = sim.run(sc, progress=False, warm=False)
    assert summary["provenance"]["jit"]["controller"]["compiled"] is False
    assert "off" in summary["provenance"]["jit"]["controller"]["describe"] or not jit.AVAILABLE


def test_code_outside_and_inside_a_checkout(tmp_path):
    outside = pv.code(root=tmp_path)
    assert outside["source"] == "package" and outside["commit"] is None
    assert outside["version"] == "0.1.0"
    assert pv.commit_label(outside) == "hexftc 0.1.0"
    # a checkout of its own: clean, then a change under hexftc/ makes it dirty, elsewhere not
    repo = tmp_path / "repo"
    (repo / "hexftc").mkdir(parents=True)
    (repo / "hexftc" / "a.py").write_text("x = 1\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "x"], check=True)
    clean = pv.code(root=repo)
    head = _git("rev-parse", "HEAD", cwd=repo)
    assert clean["source"] == "git" and clean["commit"] == head and clean["dirty"] is False
    assert pv.commit_label(clean) == head[: len(clean["commit_short"])]
    (repo / "notes.txt").write_text("not code\n")
    assert pv.code(root=repo)["dirty"] is False
    (repo / "hexftc" / "a.py").write_text("x = 2\n")
    dirty = pv.code(root=repo)
    assert dirty["dirty"] is True and pv.commit_label(dirty).endswith("+dirty")
    # a directory inside a checkout (an installed package under .venv) is not that checkout
    (repo / "sub").mkdir()
    assert pv.code(root=repo / "sub")["source"] == "package"


def test_merge_keeps_each_process_part():
    base = {"code": {"commit": "c"}, "scenario": {"name": "launch's"}, "seed": 3}
    plant = pv.plant_part(None, 5)
    comp = {"controller": {"allocator": "wls"}, "jit": {"controller": {"compiled": False}}}
    m = pv.merge(base, plant, comp, None)
    assert m["scenario"] == {"name": "launch's"}  # the plant reported none: kept
    assert m["seed"] == 5 and m["controller"] == {"allocator": "wls"}
    assert set(m["jit"]) == {"plant", "controller"} and m["jit"]["controller"]["compiled"] is False
    assert m["code"] == {"commit": "c"}


def test_as_data_dataclasses_models_and_others():
    @dataclasses.dataclass(frozen=True)
    class Inner:
        gains: tuple = (1.0, float("inf"))

    @dataclasses.dataclass(frozen=True)
    class Outer:
        inner: Inner = Inner()
        _cache: tuple = ()

    assert pv.as_data(Outer()) == {"inner": {"gains": [1.0, None]}}

    class Model:  # what a pydantic v2 model offers
        def model_dump(self):
            return {"dt_s": 0.003, "position": {"K_x": (0.5, 0.5, 0.5)}}

    assert jsonable(Model()) == {"dt_s": 0.003, "position": {"K_x": [0.5, 0.5, 0.5]}}
    assert pv.as_data(object())["repr"].startswith("<object")
    assert jsonable(Outer) is Outer  # a class is not an instance


def test_pydantic_model_dump():
    pydantic = pytest.importorskip("pydantic")

    class Cfg(pydantic.BaseModel):
        dt_s: float = 0.003
        K_x: tuple[float, float, float] = (0.5, 0.5, 0.5)

    assert pv.as_data(Cfg()) == {"dt_s": 0.003, "K_x": [0.5, 0.5, 0.5]}
