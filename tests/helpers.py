"""What many test modules share: paths, the environment of a child process, `hexftc launch`
in a subprocess, reading a run's files. Importable from every test (pytest's `pythonpath`
puts tests/ and tools/ on sys.path); fixtures live in conftest.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from hexftc.link import transport

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
TOOLS = ROOT / "tools"
SCEN = ROOT / "sitl" / "scenarios"
PY = sys.executable


def env(*first: Path | str, **extra: str) -> dict:
    """os.environ for a child process that imports this checkout (and tests/ for the
    stand-in factories), with `first` ahead on PYTHONPATH and `extra` variables set."""
    e = dict(os.environ)
    paths = [*map(str, first), str(TESTS), str(ROOT)]
    if e.get("PYTHONPATH"):
        paths.append(e["PYTHONPATH"])
    e["PYTHONPATH"] = os.pathsep.join(paths)
    e.update(extra)
    return e


def launch_cmd(out: Path, scenario=None, *extra: str, gcs: str | None = "none",
               figures: bool = False, port_base: int | None = None) -> list[str]:  # fmt: skip
    """`python -m hexftc.launch [SCENARIO] --out OUT --port-base B [--gcs GCS] [--no-figures]
    EXTRA...` on a free port base."""
    cmd = [PY, "-m", "hexftc.launch"] + ([str(scenario)] if scenario is not None else [])
    base = transport.free_port_base() if port_base is None else port_base
    cmd += ["--out", str(out), "--port-base", str(base)]
    if gcs is not None and "--gcs" not in extra:
        cmd += ["--gcs", gcs]
    if not figures:
        cmd.append("--no-figures")
    return [*cmd, *extra]


def launch_realtime_bg(tmp_path: Path, scenario, gcs_port: int, *extra: str,
                       figures: bool = False) -> subprocess.Popen:  # fmt: skip
    """`hexftc launch SCENARIO --realtime EXTRA...` in the background into tmp_path/run, a ground
    station expected at udp 127.0.0.1:gcs_port; stdout discarded, stderr to tmp_path/launch.err
    (what the real-time client tests read when they fail)."""
    err = (Path(tmp_path) / "launch.err").open("w")
    return launch_bg(Path(tmp_path) / "run", scenario, "--realtime", *extra,
                     gcs=f"udp:127.0.0.1:{gcs_port}", figures=figures,
                     stdout=subprocess.DEVNULL, stderr=err)  # fmt: skip


def launch(out: Path, scenario=None, *extra: str, timeout_s: float = 240.0, **kw):
    """Run `hexftc launch` to its end; asserts exit 0; (summary.json dict, CompletedProcess)."""
    r = subprocess.run(launch_cmd(out, scenario, *extra, **kw), env=env(), timeout=timeout_s,
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((Path(out) / "summary.json").read_text()), r


def launch_bg(out: Path, scenario=None, *extra: str, stdout=None, stderr=subprocess.PIPE,
              **kw) -> subprocess.Popen:  # fmt: skip
    """`hexftc launch` started in the background (text; stderr piped unless given)."""
    return subprocess.Popen(launch_cmd(out, scenario, *extra, **kw), env=env(), stdout=stdout,
                            stderr=stderr, text=True)  # fmt: skip


def load_npz(path: Path) -> dict:
    """Every array of an .npz file (e.g. a run's trace.npz), read into memory."""
    path = Path(path)
    with np.load(path / "trace.npz" if path.is_dir() else path) as z:
        return {k: z[k] for k in z.files}


_SIGNATURES_TAIL = """
import json
from hexftc import sim
before = [sorted(map(str, k.signatures)) for k in kernels]
sim.run(scn, duration_s=2.0, warm=False, shadow_estimator=False, progress=False)
after = [sorted(map(str, k.signatures)) for k in kernels]
print(json.dumps([before, after]))
"""


def kernel_signatures_around_a_flight(setup: str) -> tuple[list, list]:
    """In a fresh interpreter: run `setup` (Python that warms kernels up and defines `scn`, a
    scenario, and `kernels`, compiled dispatchers), fly 2 s of `scn`; the numba signatures of
    each kernel before and after the flight (a signature the warm-up missed appears after)."""
    out = subprocess.run([PY, "-c", setup + _SIGNATURES_TAIL], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True).stdout  # fmt: skip
    before, after = json.loads(out.strip().splitlines()[-1])
    return before, after


def cached_standalone(twin):
    """A compiled twin called from Python, compiled once to numba's disk cache: an inline twin
    (`njit(inline="always")`) compiles afresh, uncached, in every process that calls it from
    Python (~8 s of CPU for the plant's cores). The same function (code object and globals)."""
    from hexftc.model import jit

    return jit.njit(twin.py_func)


def shipped_flight(cache_dir: Path, name: str):
    """(trace, summary) of the shipped scenario `name` flown by `hexftc sim` with its defaults,
    from cache_dir when another test (or worker) flew it already; the trace's arrays read-only.
    The conftest fixture `shipped_flight` gives it its run-wide directory."""
    import fcntl
    import pickle

    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"{name}.pickle"
    with open(cache_dir / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one worker flies it, the others wait and read it
        if not path.exists():
            from hexftc import sim
            from hexftc.scenario import load_scenario

            result = sim.run(load_scenario(SCEN / name), progress=False)
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
            tmp.replace(path)
        tr, summary = pickle.loads(path.read_bytes())
    for v in tr.values():
        if isinstance(v, np.ndarray):
            v.flags.writeable = False
    return tr, summary
