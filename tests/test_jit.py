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

    seen, todo = {}, []
    for mod in _project_modules():
        todo += [v for v in vars(mod).values() if isinstance(v, CPUDispatcher)]
    while todo:  # kernels and every compiled function they call by name
        d = todo.pop()
        if id(d) in seen:
            continue
        seen[id(d)] = d
        code = d.py_func.__code__
        for name in code.co_names:
            v = d.py_func.__globals__.get(name)
            if isinstance(v, CPUDispatcher):
                todo.append(v)
    assert numba is not None
    return list(seen.values())


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba not installed or HEXFTC_JIT=0")
def test_every_kernel_source_is_covered_by_the_cache_digest():
    files = {str((ROOT / rel).resolve()) for rel in jit.KERNEL_SOURCES}
    kernels = _dispatchers()
    assert len(kernels) >= 5
    outside = sorted(
        f"{d.py_func.__module__}.{d.py_func.__name__}"
        for d in kernels
        if str(Path(d.py_func.__code__.co_filename).resolve()) not in files
    )
    assert not outside, f"kernels defined outside jit.KERNEL_SOURCES (stale-cache risk): {outside}"


def test_every_core_is_defined_in_a_kernel_source():
    """`jit.core` functions are compiled into the kernels that call them: an edit to one must
    start a fresh cache too, so they must live in KERNEL_SOURCES files."""
    list(_project_modules())  # import everything, so that every core is registered
    files = {str((ROOT / rel).resolve()) for rel in jit.KERNEL_SOURCES}
    assert len(jit.CORES) >= 5
    outside = sorted(
        f"{f.__module__}.{f.__name__}"
        for f in jit.CORES
        if str(Path(f.__code__.co_filename).resolve()) not in files
    )
    assert not outside, f"cores defined outside jit.KERNEL_SOURCES (stale-cache risk): {outside}"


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
