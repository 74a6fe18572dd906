"""Compile (or load) every cached kernel once, before a test run or a campaign starts many
processes at once: each process that finds numba's cache cold compiles the kernels itself
(~40 s of CPU each on this machine), so a cold `make test` would compile them in both pytest
workers and in every early `hexftc launch` process.

    .venv/bin/python tools/warm_kernels.py     # prints the seconds it took (~2 s when warm)

Once every kernel is in the cache it leaves a marker there (`warm_kernels.done`: numba's and
Python's versions and the CPU model); a later run that finds it returns at once.

Measured on this 2-core machine, cold cache: 46 s with the plant's kernels compiled in a
second process beside the controller's, 69 s one after the other.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hexftc.model import jit  # noqa: E402 (light: numba is imported by the first kernel)

PLANT_SIDE = (  # Ctrl-C is the parent's to handle: it terminates this one
    "import signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "from sitl.build import warm_up_plant; from hexftc.scenario import load_scenario; "
    "warm_up_plant(load_scenario(sys.argv[1]))"
)


MARKER = "warm_kernels.done"  # in the cache directory, once every kernel below is in it


def _key() -> str:
    """What else the cached code depends on: numba's and Python's versions and the CPU (the
    directory's name is the digest of the kernels' sources)."""
    import importlib.metadata
    import platform

    try:
        numba = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        numba = None
    cpu = platform.machine()
    try:  # numba compiles for this CPU's model and features: another CPU, another warm-up
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        cpu = next(ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"numba {numba}, python {platform.python_version()}, {cpu}\n"


def _warm_already() -> bool:
    try:
        return (jit.cache_dir() / MARKER).read_text() == _key()
    except OSError:
        return False


def main() -> int:
    t0 = time.perf_counter()
    if not jit.AVAILABLE:
        print("warm_kernels: numba off or absent: nothing to compile")
        return 0
    if _warm_already():  # a warm checkout: ~2 s less before every `make test`
        print(f"warm_kernels: warm ({_key().strip()}; cache {jit.cache_dir()})")
        return 0
    from hexftc.companion.warmup import warm_up_controller
    from hexftc.control.allocation import make_allocator
    from hexftc.scenario import load_scenario
    from hexftc.sim import warm_up

    paper = ROOT / "sitl" / "scenarios" / "paper.toml"
    # numba compiles on one core: the plant's kernels in a second process while this one
    # compiles the controller's (a cold cache in ~half the time; ~1 s more when it is warm)
    plant = subprocess.Popen([sys.executable, "-c", PLANT_SIDE, str(paper)], cwd=ROOT)
    try:
        warm_up_controller(load_scenario(paper))
        rc = plant.wait()
    except KeyboardInterrupt:  # Ctrl-C: both stop, no traceback (a half-written cache is
        plant.terminate()  # numba's to redo: it writes each entry whole)
        plant.wait()
        print("warm_kernels: interrupted", file=sys.stderr)
        return 130
    if rc != 0:
        print("warm_kernels: the plant's warm-up failed (see above)", file=sys.stderr)
        return 1
    for name in ("paper.toml", "octo_hover.toml"):  # the Firefly and an N = 8 vehicle
        warm_up(load_scenario(ROOT / "sitl" / "scenarios" / name))
    for name in ("paper", "newton"):  # the other allocators' kernels (the scenarios fly `wls`)
        make_allocator(name).warm_up()
    try:
        (jit.cache_dir() / MARKER).write_text(_key())
    except OSError:  # a read-only cache: numba's own (beside the sources); warmed every time
        pass
    dt = time.perf_counter() - t0
    print(f"warm_kernels: {dt:.1f} s ({jit.describe()}, cache {jit.cache_dir()})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
