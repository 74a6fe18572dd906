"""Provenance of a run: the code, configuration, compiled path, packages and machine behind it.

`hexftc sim` and `hexftc launch` write it into summary.json ("provenance") and trace.npz (key
`provenance_json`: a 1-element string array holding the same dict as JSON; `from_trace` reads
it back); tools/bench quotes the same commit and machine. In `hexftc launch` each process
contributes what only it knows, through its stats file: the companion `controller_part` (the
resolved controller configuration and its compiled-path flag), the plant `plant_part` (the
parsed scenario, the seed, its compiled-path flag); launch adds `base()` and `merge`s them.

Schema (`SCHEMA` 1):
    code        {version, commit, commit_short, describe, dirty, source}: source "git" when the
                package runs from a git checkout (dirty: uncommitted changes under hexftc/ or
                sitl/), else "package" (version only, the other fields null)
    packages    {python, numpy, scipy, numba, pymavlink, matplotlib}: versions, null if absent
    machine     {platform, cpu, cores}
    jit         {controller: {compiled, describe}, plant: {compiled, describe}}
    scenario    the parsed scenario as data (every field, defaults filled in)
    seed        the seed the plant and sensors ran with
    controller  the resolved controller configuration as data: `build_controller(scenario, it)`
                builds a controller with an equal configuration

Configuration objects become data through `hexftc.outputs.files.jsonable` (dataclasses and
pydantic models alike). Collecting runs `git` a few times (~10-20 ms): call it outside timed
loops.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from hexftc.model import jit
from hexftc.outputs.files import jsonable

SCHEMA = 1
TRACE_KEY = "provenance_json"
ROOT = Path(__file__).resolve().parents[2]  # the checkout, when running from one
CODE_PATHS = ("hexftc", "sitl")  # what a run executes: a change here makes the tree "dirty"
PACKAGES = ("numpy", "scipy", "numba", "pymavlink", "matplotlib")


def _git(root: Path, *args: str) -> str | None:
    """stdout of `git -C root args...`, or None if git is missing or fails."""
    try:
        p = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


@functools.cache  # a process runs the versions it imported: read once
def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def code(root: Path = ROOT, paths: tuple[str, ...] = CODE_PATHS) -> dict:
    """Which code ran: the git commit when `root` is the top of a git checkout, else only the
    installed package version."""
    out = {
        "version": _version("hexftc"),
        "commit": None,
        "commit_short": None,
        "describe": None,
        "dirty": None,
        "source": "package",
    }
    # top, commit and short commit in one call (fails without a commit: then no git source)
    got = _git(root, "rev-parse", "--show-toplevel", "HEAD", "--short", "HEAD")
    lines = (got or "").splitlines()
    if len(lines) != 3 or Path(lines[0]).resolve() != Path(root).resolve():
        return out  # installed elsewhere (a site-packages inside some repository is not it)
    status = _git(root, "status", "--porcelain", "--", *paths)
    out.update(
        commit=lines[1],
        commit_short=lines[2],
        describe=_git(root, "describe", "--always", "--tags"),
        dirty=None if status is None else bool(status),
        source="git",
    )
    return out


def commit_label(c: dict) -> str | None:
    """'abc1234' or 'abc1234+dirty' from `code()`; 'hexftc 0.1.0' outside a checkout."""
    if c.get("commit_short"):
        return c["commit_short"] + ("+dirty" if c.get("dirty") else "")
    return f"hexftc {c['version']}" if c.get("version") else None


def packages() -> dict:
    """Python and the versions of the packages a run's numbers depend on (None: absent)."""
    return {"python": platform.python_version(), **{n: _version(n) for n in PACKAGES}}


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


@functools.cache
def _machine() -> tuple:
    return platform.platform(), cpu_model(), os.cpu_count()


def machine() -> dict:
    plat, cpu, cores = _machine()
    return {"platform": plat, "cpu": cpu, "cores": cores}


def compiled_path() -> dict:
    """Whether kernels built now run compiled (numba) or as plain Python (`hexftc.model.jit`)."""
    return {"compiled": jit.use_jit(), "describe": jit.describe()}


def as_data(obj):
    """A configuration object (dataclass or pydantic model, nested) as JSON data; an object
    that is neither gives {"repr": repr(obj)} rather than an unwritable summary."""
    data = jsonable(obj)
    try:
        json.dumps(data, allow_nan=False)
    except (TypeError, ValueError):
        return {"repr": repr(obj)}
    return data


def controller_part(config) -> dict:
    """What the controller's process knows: its resolved configuration and compiled path."""
    settings = getattr(config, "settings", None)  # ControllerConfig: without derived limits
    return {
        "controller": None if config is None else as_data(settings() if settings else config),
        "jit": {"controller": compiled_path()},
    }


def plant_part(scenario, seed) -> dict:
    """What the plant's process knows: the parsed scenario, the seed, its compiled path."""
    return {
        "scenario": None if scenario is None else as_data(scenario),
        "seed": None if seed is None else int(seed),
        "jit": {"plant": compiled_path()},
    }


def base() -> dict:
    """Code, packages and machine (the parts every process of a run shares)."""
    return {"schema": SCHEMA, "code": code(), "packages": packages(), "machine": machine()}


def merge(into: dict, *parts: dict | None) -> dict:
    """`into` updated with each part in turn; "jit" tables are merged, not replaced; missing
    parts (None) and None values do not overwrite what is there."""
    out = dict(into)
    for part in parts:
        for k, v in (part or {}).items():
            if k == "jit" and isinstance(v, dict):
                out["jit"] = {**out.get("jit", {}), **v}
            elif v is not None or k not in out:
                out[k] = v
    return out


def collect(scenario=None, seed=None, controller=None) -> dict:
    """The whole provenance of a one-process run (`hexftc sim`)."""
    return merge(base(), plant_part(scenario, seed), controller_part(controller))


def trace_entry(prov: dict) -> np.ndarray:
    """The trace.npz value of `prov`: a 1-element unicode array (no pickle needed to load)."""
    return np.array([json.dumps(jsonable(prov), sort_keys=True, allow_nan=False)])


def from_trace(trace) -> dict | None:
    """The provenance dict stored in a trace (dict of arrays or an open npz), or None."""
    keys = trace.files if hasattr(trace, "files") else trace
    if TRACE_KEY not in keys:
        return None
    return json.loads(str(trace[TRACE_KEY][0]))
