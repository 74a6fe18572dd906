"""hexftc.model.jit: the stale-kernel guard and the buffer layouts every kernel uses."""

from __future__ import annotations

import importlib
import pkgutil
import shutil
from pathlib import Path

import pytest

from hexftc.model import jit

ROOT = Path(__file__).resolve().parent.parent


def _project_modules():
    import hexftc
    import sitl

    for pkg in (hexftc, sitl):
        yield pkg
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            try:
                yield importlib.import_module(info.name)
            except ImportError:  # an optional dependency (e.g. dask) missing
                continue


def _dispatchers():
    numba = pytest.importorskip("numba")
    from numba.core.registry import CPUDispatcher

    def compiled(v) -> bool:  # a kernel, or a scalar core (jit.core) a kernel calls
        return isinstance(v, CPUDispatcher) or getattr(v, "hexftc_core", False)

    seen, todo = {}, []
    for mod in _project_modules():
        todo += [v for v in vars(mod).values() if isinstance(v, CPUDispatcher)]
    while todo:  # kernels and every compiled function they call by name (module attributes too)
        d = todo.pop()
        if id(d) in seen:
            continue
        seen[id(d)] = d
        fn = getattr(d, "py_func", d)
        for name in fn.__code__.co_names:
            v = fn.__globals__.get(name)
            if compiled(v):
                todo.append(v)
            elif getattr(v, "__name__", "").startswith(("hexftc", "sitl")):  # e.g. jit.sumprod_at
                todo += [w for w in vars(v).values() if compiled(w)]
    assert numba is not None
    return list(seen.values())


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba not installed or HEXFTC_JIT=0")
def test_every_kernel_source_is_covered_by_the_cache_digest():
    files = {str((ROOT / rel).resolve()) for rel in jit.KERNEL_SOURCES}
    kernels = _dispatchers()
    assert len(kernels) >= 5
    fns = [getattr(d, "py_func", d) for d in kernels]
    assert any(getattr(f, "hexftc_core", False) for f in fns)  # the cores are walked too
    outside = sorted(
        f"{f.__module__}.{f.__name__}"
        for f in fns
        if str(Path(f.__code__.co_filename).resolve()) not in files
    )
    assert not outside, f"kernels defined outside jit.KERNEL_SOURCES (stale-cache risk): {outside}"


def test_the_cache_digest_changes_with_any_kernel_source(tmp_path, monkeypatch):
    for rel in jit.KERNEL_SOURCES:
        dst = tmp_path / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, dst)
    monkeypatch.setattr(jit, "_ROOT", tmp_path)
    base = jit.sources_digest()
    assert base == jit.sources_digest()
    for rel in jit.KERNEL_SOURCES:
        p = tmp_path / rel
        text = p.read_text()
        p.write_text(text + "\n# edited\n")
        assert jit.sources_digest() != base, f"editing {rel} must start a fresh kernel cache"
        p.write_text(text)
    assert jit.sources_digest() == base


def test_layout_offsets_and_buffers():
    L = jit.layout("Demo", a=1, U=6, H=36, none=0, b=2)
    assert (L.a, L.U, L.H, L.none, L.b, L.size) == (0, 1, 7, 43, 43, 45)
    pure = jit.new_buffer(L, compiled=False)
    assert isinstance(pure, list) and len(pure) == L.size and pure[L.b + 1] == 0.0
    ints = jit.new_buffer(L, compiled=False, dtype=int)
    assert isinstance(ints[0], int)
    arr = jit.new_buffer(L, compiled=True)
    assert arr.shape == (L.size,) and arr.dtype.name == "float64"
    with pytest.raises(ValueError, match="Bad.x"):
        jit.layout("Bad", x=-1)


def test_fill_and_read_by_field_name():
    L = jit.layout("Demo", a=1, U=3, b=2)
    for compiled in (False, True) if jit.AVAILABLE else (False,):
        buf = jit.new_buffer(L, compiled)
        jit.fill(buf, L, a=2, U=(1, 2, 3), b=[0.5, -1])
        assert jit.read(buf, L.U, 3) == [1.0, 2.0, 3.0] and jit.read(buf, 0, 1) == [2.0]
        assert all(type(x) is float for x in jit.read(buf, 0, L.size))
        with pytest.raises(ValueError, match=r"Demo.U: 2 values for size 3"):
            jit.fill(buf, L, U=(1, 2))
        with pytest.raises(ValueError, match=r"Demo.b: 1 values for size 2"):
            jit.fill(buf, L, b=1.0)


def test_core_is_the_plain_function_and_compiles_inside_a_kernel():
    def twice(x):
        return 2.0 * x

    core = jit.core(twice)
    assert core is twice and core.hexftc_core  # CPython calls the function itself
    if jit.AVAILABLE:

        def kern(x):
            return twice(x) + 1.0

        assert jit.njit(kern)(3.0) == 7.0


_CAPSULES_CHECK = """
import sys
import numpy as np
from hexftc.companion.warmup import warm_up_controller
from hexftc.scenario import load_scenario
warm_up_controller(load_scenario("sitl/scenarios/paper.toml"))  # every controller kernel, LAPACK's
assert "scipy.linalg" not in sys.modules, "the package's __init__ ran"
assert all(n in sys.modules for n in ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack"))
import scipy.linalg
import scipy.linalg.cython_blas as cb
assert scipy.linalg.cython_lapack is sys.modules["scipy.linalg.cython_lapack"] and cb.__pyx_capi__
print(scipy.linalg.eigvalsh(np.diag([2.0, 1.0])).tolist())
"""


@pytest.mark.pair
def test_kernels_load_the_lapack_capsules_without_scipy_linalgs_init():
    """numba's BLAS check wants scipy.linalg.cython_blas/cython_lapack: loaded alone (not the
    package, ~0.25 s a process); the controller's LAPACK kernel runs on them, and a later
    `import scipy.linalg` is the whole package with them as its attributes."""
    pytest.importorskip("numba")
    import subprocess

    from helpers import PY, env

    p = subprocess.run([PY, "-c", _CAPSULES_CHECK], cwd=ROOT, env=env(), capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "[1.0, 2.0]"


_LEAN_LOADS_CHECK = """
import sys
import numpy as np
from hexftc.model import jit
numba = jit._load_numba()
from numba.core import base, caching
refreshes, misses = [], []
refresh, load = base.BaseContext.refresh, caching.Cache._load_overload
def counted_refresh(self):
    refreshes.append(1)
    return refresh(self)
def counted_load(self, sig, ctx):
    cres = load(self, sig, ctx)
    misses.extend([] if cres is not None else [sig])
    return cres
base.BaseContext.refresh, caching.Cache._load_overload = counted_refresh, counted_load
from hexftc.companion.warmup import warm_up_controller
from hexftc.control.controller import build_controller
from hexftc.scenario import load_scenario
from sitl.build import build_plant, warm_up_plant
sc = load_scenario("sitl/scenarios/rotor_fail.toml")
warm_up_controller(sc)
warm_up_plant(sc)
ctrl = build_controller(sc, {"shadow_estimator": False})
plant, sensors = build_plant(sc, 1)
out = []
for k in range(400):
    imu, att, gps = sensors.sample(plant, k * 3000)
    u = ctrl.step(imu, att, gps)
    plant.step(u, 0.003)
    out.append((tuple(float(x) for x in u), plant.state_tuple()))
loaded = (len(refreshes), len(misses), "numba.np.arraymath" in sys.modules)
twice = numba.njit(lambda x: np.sum(2.0 * x))(np.arange(4.0))  # a compile: refreshes itself
print(repr((loaded, twice, len(refreshes) > loaded[0], out)))
"""


@pytest.mark.pair
def test_kernels_load_from_the_cache_without_numbas_target_refresh():
    """A process that only loads cached kernels never runs numba's target refresh (its lowering
    and typing registries: ~0.18 s of CPU a process) and flies bit for bit as with it
    (HEXFTC_NUMBA_REFRESH=1: numba's own loads); a compile afterwards still refreshes."""
    pytest.importorskip("numba")
    import ast
    import subprocess

    from helpers import PY, env

    def run(**extra):
        p = subprocess.run([PY, "-c", _LEAN_LOADS_CHECK], cwd=ROOT, env={**env(), **extra},
                           capture_output=True, text=True, timeout=300)  # fmt: skip
        assert p.returncode == 0, p.stderr[-2000:]
        return ast.literal_eval(p.stdout.strip())

    lean = run()
    if lean[0][1]:  # a cold cache: the kernels compiled (and refreshed); now they are stored
        lean = run()
    (refreshes, misses, registries), twice, compile_refreshed, flight = lean
    assert (refreshes, misses, registries) == (0, 0, False)
    assert twice == 12.0 and compile_refreshed
    (refreshes, misses, _), _, _, numba_flight = run(HEXFTC_NUMBA_REFRESH="1")
    assert refreshes > 0 and misses == 0
    assert flight == numba_flight  # the same commands and states, bit for bit (repr: exact)


def test_warm_kernels_marker_matches_only_its_numba_python_and_machine(tmp_path, monkeypatch):
    """tools/warm_kernels.py returns at once only where it left its marker for this numba,
    Python and machine (in the cache directory, itself named by the kernels' sources)."""
    import warm_kernels as wk

    monkeypatch.setenv("HEXFTC_CACHE_DIR", str(tmp_path))
    assert not wk._warm_already()  # no marker
    d = jit.cache_dir()
    d.mkdir(parents=True)
    (d / wk.MARKER).write_text("numba 0.1, python 2.7, vax\n")
    assert not wk._warm_already()  # another numba or Python: warmed again
    (d / wk.MARKER).write_text(wk._key())
    assert wk._warm_already() and d.name == f"numba-{jit.sources_digest()}"
