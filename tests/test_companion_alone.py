"""The companion ships without the simulator: with `sitl` hidden from its import path it
starts, prints its help and flies a whole lockstep flight, the same flight bit for bit as a
companion that could have imported it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexftc.link import transport

ROOT = Path(__file__).resolve().parent.parent
HIDE = ROOT / "tests" / "hide_sitl"
SCEN = ROOT / "sitl" / "scenarios" / "rotor_fail.toml"


def _env(log: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HIDE), str(ROOT), env.get("PYTHONPATH", "")])
    env["HEXFTC_HIDE_SITL_LOG"] = str(log)
    return env


@pytest.mark.pair
def test_the_hiding_works(tmp_path):
    """The guard itself: a companion-named process cannot import sitl."""
    log = tmp_path / "hidden.log"
    code = "import sitl.plant"
    r = subprocess.run(
        [sys.executable, "-c", code, "hexftc.companion.process"],
        env=_env(log), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode != 0 and "hidden" in r.stderr
    assert log.read_text().count("\n") == 1


@pytest.mark.pair
def test_companion_help_without_sitl(tmp_path):
    log = tmp_path / "hidden.log"
    for cmd in ([sys.executable, "-m", "hexftc.companion.process", "--help"],
                [sys.executable, "-m", "hexftc.cli", "companion", "--help"]):  # fmt: skip
        r = subprocess.run(cmd, env=_env(log), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "--port-base" in r.stdout
    assert log.read_text().count("\n") == 2


def _launch(out: Path, env: dict) -> None:
    cmd = [sys.executable, "-m", "hexftc.launch", str(SCEN), "--out", str(out)]
    cmd += ["--duration", "6", "--port-base", str(transport.free_port_base())]
    cmd += ["--gcs", "none", "--no-figures"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


@pytest.mark.pair
def test_lockstep_flight_with_the_companion_alone(tmp_path):
    """rotor_fail.toml (rotor 1 off at 5 s), 6 s in lockstep: the companion never imports sitl
    and flies exactly the flight of an unguarded companion."""
    log = tmp_path / "hidden.log"
    _launch(tmp_path / "alone", _env(log))
    guarded = [line for line in log.read_text().splitlines() if "hexftc.companion.process" in line]
    assert len(guarded) == 1, log.read_text()  # the companion ran guarded, the plant did not
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    _launch(tmp_path / "full", env)
    with (
        np.load(tmp_path / "alone" / "trace.npz") as a,
        np.load(tmp_path / "full" / "trace.npz") as b,
    ):
        keys = [k for k in a.files if k not in ("provenance_json",) and not k.endswith("_us")]
        assert "lam_hat" in keys and "u_bar_applied" in keys
        for k in keys:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert a["lam_hat"][-1, 0] < 0.5  # the estimator found the failure without the plant
