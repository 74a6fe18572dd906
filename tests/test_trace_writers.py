"""The compiled trace-row writers (`plant_writer`, `controller_writer`: `Plant.trace_writer`,
`Controller.trace_writer`) write exactly the rows of the reference `plant_values` /
`controller_values`, every period of flights with faults (N = 6 and an octorotor, with and
without the shadow estimator, nss on and off, before the first GPS fix and before any command),
and `TraceRecorder.next_row` keeps the recorder's rows and files as before."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hexftc import sim
from hexftc.model import jit
from hexftc.outputs import trace as trace_mod
from hexftc.outputs.trace import (
    TraceRecorder,
    controller_layout,
    controller_values,
    load_trace,
    plant_layout,
    plant_values,
)
from hexftc.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
compiled_only = pytest.mark.skipif(not jit.AVAILABLE, reason="compiled path off (HEXFTC_JIT=0)")


def _paper():
    return load_scenario(ROOT / "sitl/scenarios/paper.toml")  # rotor 3 at 30 % from 5 s


def _octo_failure():
    data = tomllib.loads((ROOT / "sitl/scenarios/octo_hover.toml").read_text())
    data["commands"].append({"t_s": 2.5, "position_ned_m": [1.5, -1.0, -11.0]})
    data["faults"] = [{"t_s": 1.5, "rotor": 3, "effectiveness": 0.0},
                      {"t_s": 3.0, "rotor": 6, "effectiveness": 0.6}]  # fmt: skip
    return parse_scenario(data, name="octo_failure")


def _no_command():
    """No position command: x_c None until the first fix holds the estimate."""
    data = tomllib.loads((ROOT / "sitl/scenarios/paper.toml").read_text())
    data["commands"] = []
    data["faults"] = [{"t_s": 1.0, "rotor": 2, "effectiveness": 0.5}]
    return parse_scenario(data, name="no_command")


def _fly_checked(monkeypatch, scenario, duration_s, **opts):
    """sim.run with every period's reference rows taken beside the writers' (the same
    instant): (trace arrays, plant reference rows, controller reference rows, recorder)."""
    ref_p, ref_c, made = [], [], []
    append = sim._Recorder.append

    def checked(self, t_s, u):
        if not made:
            made.append(self)
        append(self, t_s, u)
        ref_p.append(plant_values(self.plant, t_s, u, self.sensors))
        ref_c.append(controller_values(self.ctrl, t_s))

    monkeypatch.setattr(sim._Recorder, "append", checked)
    tr, _ = sim.run(scenario, duration_s=duration_s, progress=False, warm=False, **opts)
    return tr, ref_p, ref_c, made[0]


def _assert_rows_equal(tr, layout, ref_rows):
    want = layout.columns(layout.block(ref_rows, len(ref_rows)))
    for k in layout.keys:
        a, b = np.asarray(tr[k]), want[k]
        assert a.shape == b.shape, k
        assert np.array_equal(a, b, equal_nan=True), (k, np.argwhere(~((a == b) | (a != a))))
        assert np.array_equal(np.isnan(a), np.isnan(b)), k


CASES = [
    pytest.param(_paper, 7.0, {}, id="paper_shadow"),
    pytest.param(_paper, 6.0, {"shadow_estimator": False, "nss": False}, id="paper_no_shadow"),
    pytest.param(
        _paper,
        6.0,
        {"controller_overrides": {"estimator_mode": "oracle"}, "allocator": "paper"},
        id="paper_oracle_paper_alloc",
    ),
    pytest.param(_octo_failure, 4.5, {}, id="octo_failure"),
    pytest.param(_octo_failure, 4.0, {"shadow_estimator": False}, id="octo_no_shadow"),
    pytest.param(_no_command, 2.5, {"nss": False}, id="no_command"),
]


@compiled_only
@pytest.mark.parametrize("make, duration_s, opts", CASES)
def test_compiled_rows_equal_the_reference_values_every_period(monkeypatch, make, duration_s, opts):
    tr, ref_p, ref_c, rec = _fly_checked(monkeypatch, make(), duration_s, **opts)
    # the compiled writers flew (not the reference fallback)
    assert "trace_writer" in rec._write_p.__qualname__
    assert "trace_writer" in rec._write_c.__qualname__
    n = rec.plant.n_rotors
    assert len(ref_p) == len(tr["t_s"]) == round(duration_s / 0.003) + 1
    _assert_rows_equal(tr, plant_layout(n), ref_p)
    _assert_rows_equal(tr, controller_layout(n), ref_c)
    # the cases the rows must cover: before the first fix (no reference), the estimate, faults
    ref = tr["pos_ref_ned_m"]
    assert np.isnan(ref[0]).all() and np.isfinite(ref[-1]).all()
    assert tr["lambda_true"].min() < 1.0
    shadow = opts.get("shadow_estimator", True)
    nss = opts.get("nss", True)
    lam_sh = tr["lam_hat_no_nss" if nss else "lam_hat_nss"]
    assert np.isnan(lam_sh).all() != shadow
    if make is _no_command:
        assert np.isnan(tr["pos_cmd_ned_m"][0]).all() and np.isfinite(tr["pos_cmd_ned_m"][-1]).all()


@compiled_only
def test_writers_equal_the_reference_on_a_single_row_and_write_nothing_else():
    """One row of each side into a NaN-padded buffer: the row's numbers exactly, nothing past it
    (the kernels write only their layout's width)."""
    from hexftc.control.controller import build_controller
    from sitl.build import build_plant

    sc = _octo_failure()
    plant, sensors = build_plant(sc, 0)
    ctrl = build_controller(sc, {"shadow_estimator": True})
    n = plant.n_rotors
    for writer, lay, ref in (
        (trace_mod.plant_writer(plant, sensors), plant_layout(n),
         lambda: plant_values(plant, 0.25, (0.5,) * n, sensors)),
        (trace_mod.plant_writer(plant), plant_layout(n, False),
         lambda: plant_values(plant, 0.25, (0.5,) * n)),
        (trace_mod.controller_writer(ctrl), controller_layout(n),
         lambda: controller_values(ctrl, 0.25)),
    ):  # fmt: skip
        buf = np.full(lay.width + 5, 7.0)
        if lay is controller_layout(n):
            writer(buf[: lay.width], 0.25)
        else:
            writer(buf[: lay.width], 0.25, (0.5,) * n)
            writer(buf[: lay.width], 0.25, np.full(n, 0.5))  # an array u_bar: the same
        assert np.array_equal(buf[: lay.width], np.array(ref(), float), equal_nan=True)
        assert (buf[lay.width :] == 7.0).all()


@compiled_only
def test_one_compiled_signature_for_every_rotor_count():
    """A writer's arguments have no N in their types (u_bar an array, the controller's floats
    one tuple of X_SIZE): a quadrotor, the Firefly and an octorotor share the compiled code
    (a per-N signature compiled ~10 s at each new airframe's first flight)."""
    from hexftc.control import tracerow
    from hexftc.control.controller import build_controller
    from sitl import plant as plant_mod
    from sitl.build import build_plant

    for name in ("quad_hover_test", "paper", "octo"):
        if name == "octo":
            sc = _octo_failure()
        else:
            data = tomllib.loads((ROOT / "sitl/scenarios/paper.toml").read_text())
            if name == "quad_hover_test":
                data["vehicle"] = {"airframe": "quad_x"}
                data["faults"] = []
            sc = parse_scenario(data, name=name)
        plant, sensors = build_plant(sc, 0)
        n = plant.n_rotors
        row = np.empty(plant_layout(n).width)
        trace_mod.plant_writer(plant, sensors)(row, 0.0, [0.5] * n)  # a list, as from MAVLink
        trace_mod.plant_writer(plant, sensors)(row, 0.0, (0.5,) * n)
        trace_mod.controller_writer(build_controller(sc))(np.empty(controller_layout(n).width), 0.0)
    from numba import types

    for sig in plant_mod._TRACE_ROW_J.signatures:
        assert isinstance(sig[4], types.Array) and sig[4].dtype == types.float64, sig  # u_bar
    for sig in tracerow.CONTROLLER_ROW_J.signatures:
        assert sig[2] == types.UniTuple(types.float64, tracerow.X_SIZE), sig  # x


def test_pure_path_writers_fall_back_to_the_reference(monkeypatch):
    from hexftc.control.controller import build_controller
    from sitl.build import build_plant

    monkeypatch.setattr(jit, "ENABLED", False)
    sc = _paper()
    plant, sensors = build_plant(sc, 0)
    ctrl = build_controller(sc)
    assert plant.trace_writer(sensors) is None and ctrl.trace_writer() is None
    row = np.empty(plant_layout(6).width)
    trace_mod.plant_writer(plant, sensors)(row, 0.0, (0.5,) * 6)
    assert np.array_equal(row, plant_values(plant, 0.0, (0.5,) * 6, sensors))
    row = np.empty(controller_layout(6).width)
    trace_mod.controller_writer(ctrl)(row, 0.0)
    assert np.array_equal(row, np.array(controller_values(ctrl, 0.0)), equal_nan=True)


def _rows(n: int, width: int = 4) -> np.ndarray:
    a = np.arange(n * width, dtype=float).reshape(n, width)
    a[:, 0] = np.arange(n) * 0.003  # t_s
    a[3, 2] = math.nan
    return a


LAY = trace_mod.RowLayout([("t_s", ()), ("x", (2,)), ("y", ())])


@pytest.mark.parametrize("path", [None, "s.npy"])
def test_next_row_append_values_and_append_mix_in_one_recorder(tmp_path, path):
    """Rows by next_row, append_values and append (dict) interleaved, over several blocks:
    the same arrays, in memory and streamed (ticked, then a file that np.load reads)."""
    want = _rows(1234)
    rec = TraceRecorder(None if path is None else tmp_path / path, chunk_rows=100, layout=LAY)
    for i, r in enumerate(want):
        if i % 3 == 0:
            rec.next_row()[:] = r
        elif i % 3 == 1:
            rec.append_values(r.tolist())
        else:
            rec.append(LAY.as_dict(r.tolist()))
        rec.tick()
        assert path is None or rec.held_rows <= 100  # streamed: one chunk at most
    assert len(rec) == len(want)
    got = rec.arrays()
    for k, v in LAY.columns(want).items():
        assert np.array_equal(got[k], v, equal_nan=True), k
    if path is not None:
        rec.close()
        assert rec.chunks_written > 10  # written as it went
        assert np.load(tmp_path / path).shape == (len(want),)
        assert np.array_equal(load_trace(tmp_path / path)["x"], want[:, 1:3], equal_nan=True)
    rec.next_row()[:] = want[0]  # in memory: appending after arrays() goes on
    assert len(rec) == len(want) + 1


def test_hard_cap_never_writes_a_row_not_filled_yet(tmp_path):
    """Nobody ticks: at CHUNK_ROWS * HARD_CAP_CHUNKS held rows the recorder writes them all
    before it hands out the next row, so the file never holds a row still NaN."""
    rec = TraceRecorder(tmp_path / "c.npy", chunk_rows=10, layout=LAY)
    want = _rows(10 * trace_mod.HARD_CAP_CHUNKS * 2 + 3)
    for r in want:
        rec.next_row()[:] = r
    assert rec.rows_written == 2 * 10 * trace_mod.HARD_CAP_CHUNKS and rec.held_rows == 3
    on_disk = load_trace(tmp_path / "c.npy")
    assert np.array_equal(on_disk["t_s"], want[: rec.rows_written, 0])
    rec.close()
    assert np.array_equal(load_trace(tmp_path / "c.npy")["y"], want[:, 3])


def test_bad_values_are_a_clear_error_and_not_appended():
    rec = TraceRecorder(layout=LAY)
    rec.append_values([0.0, 1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="not numbers"):
        rec.append_values([0.003, "x", 2.0, 3.0])
    with pytest.raises(ValueError, match="4"):
        rec.append_values([0.003, 1.0])
    with pytest.raises(ValueError, match="needs a layout"):
        TraceRecorder().next_row()
    rec.append_values([0.006, None, 2.0, 3.0])  # None -> NaN
    got = rec.arrays()
    assert len(rec) == 2 and np.isnan(got["x"][1, 0]) and got["t_s"].tolist() == [0.0, 0.006]
