"""One source per kernel: compiled by numba when it is there, the same code as plain Python.

Every hot algorithm (plant step, estimator step, `wls` allocation, attitude and position loops,
navigation filter, IMU vote) is written once as a *kernel*: a module-level function of floats,
tuples and flat buffers, with no numpy calls, no slicing and no closures. `njit(fn)` compiles
it with numba (nopython, cached on disk, IEEE maths: no fastmath); without numba, or with
HEXFTC_JIT=0, the very same function runs under CPython. A component picks its path when it is
built (`use_jit()`), so a test can build it both ways (set `ENABLED` before construction) and
compare the numbers bit for bit. One exception: the sensor models' kernels (sitl/sensors.py,
the IMUs and the AHRS of a call) are a compiled twin of the Python model, which stays their
pure path (tests/test_jit_sensors.py compares the two sample by sample).

Cores: the functions a kernel calls are marked `@core` (numba's register_jitable): CPython calls
the plain function, numba compiles it into the kernel (small ones get inlined; a large one stays
a call, ~10 ns). So a kernel can be split where its maths splits and stay one source.

Buffers: a kernel's state lives in one flat buffer described by a `layout` (named offsets and
the total size). `new_buffer(layout, compiled)` gives a float64 numpy array for numba and a list
of Python floats for CPython (list indexing is ~4x cheaper than numpy scalar indexing there).
Kernels index it as `buf[L.name + i]`; numba folds the namedtuple offsets into constants. Shell
code sets fields by name with `fill(buf, L, name=value)` (size-checked) and reads them with
`read(buf, off, n)`.

Stale kernels: numba's disk cache keys a kernel on its own file only, so a kernel whose callee
lives in another file would keep running the old callee after that file changes. Here the cache
directory is named by a hash of every file in `KERNEL_SOURCES`, so any change to any of them
starts a fresh cache; `tests/test_jit.py` checks that every compiled kernel and every kernel
it calls is defined in one of those files.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import math
import os
import sys
import types
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent.parent
# Every file that defines a kernel or a scalar core a kernel calls (tests/test_jit.py checks).
KERNEL_SOURCES = (
    "hexftc/model/jit.py",
    "hexftc/model/rotation.py",
    "hexftc/control/estimation.py",
    "hexftc/control/allocation/wls.py",
    "hexftc/control/allocation/barrier.py",
    "hexftc/control/allocation/paper.py",
    "hexftc/control/allocation/newton.py",
    "hexftc/control/attitude.py",
    "hexftc/control/position.py",
    "hexftc/control/imu_vote.py",
    "hexftc/control/navigation.py",
    "hexftc/control/fastpath.py",
    "hexftc/control/tracerow.py",
    "sitl/plant.py",
    "sitl/wind.py",
    "sitl/sensors.py",
)


def sources_digest() -> str:
    """sha256 (first 16 hex digits) over the contents of KERNEL_SOURCES."""
    h = hashlib.sha256()
    for rel in KERNEL_SOURCES:
        h.update(rel.encode())
        try:
            h.update((_ROOT / rel).read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Where compiled kernels are cached: one directory per KERNEL_SOURCES digest."""
    base = os.environ.get("HEXFTC_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "hexftc",
    )
    return Path(base) / f"numba-{sources_digest()}"


def _numba_found() -> bool:
    """numba importable and not switched off (HEXFTC_JIT=0), without importing it (~0.4 s):
    a process that only reads traces (launch, figures) never loads it."""
    if os.environ.get("HEXFTC_JIT", "1").strip() == "0":
        return False
    import importlib.util

    return importlib.util.find_spec("numba") is not None


AVAILABLE = _numba_found()  # numba is a core dependency; without it everything runs pure Python
ENABLED = AVAILABLE
_numba = None  # the module, imported by the first kernel, core or twin a process defines
_PENDING_CORES: list = []  # cores defined before that: registered with it


# numba's first kernel (its target's refresh: numba.np.arraymath's BLAS check) imports
# scipy.linalg only for the BLAS and LAPACK entry points of its linear algebra, the
# extension modules scipy.linalg.cython_blas and cython_lapack. The package's __init__ costs
# ~0.25 s of CPU a process (its array-API layer imports numpy.f2py, docstrings are parsed);
# the two modules alone ~6 ms. So they are loaded alone, before numba, unless scipy.linalg is
# already there; a later `import scipy.linalg` finds them in sys.modules and gets them as its
# attributes too (`_CapsuleAttributes`), as its own import would have set them.
SCIPY_CAPSULES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def _preload_scipy_capsules() -> None:
    if "scipy.linalg" in sys.modules:
        return
    import importlib.machinery
    import importlib.util

    spec = importlib.util.find_spec("scipy")
    if spec is None or spec.origin is None:
        return  # no scipy: numba says so at its first linear algebra call
    linalg = Path(spec.origin).parent / "linalg"
    for name in SCIPY_CAPSULES:
        leaf = name.rpartition(".")[2]
        paths = [linalg / (leaf + s) for s in importlib.machinery.EXTENSION_SUFFIXES]
        path = next((p for p in paths if p.is_file()), None)
        if name in sys.modules or path is None:
            continue
        mod_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(mod_spec)
        sys.modules[name] = module
        try:
            mod_spec.loader.exec_module(module)
        except Exception:  # noqa: BLE001 - numba imports the package the usual way then
            del sys.modules[name]
    if any(name in sys.modules for name in SCIPY_CAPSULES):
        sys.meta_path.insert(0, _CapsuleAttributes())


class _CapsuleAttributes:
    """A meta path finder for scipy.linalg only, once: its usual spec, with a loader that
    sets the preloaded capsule modules as the package's attributes after its __init__."""

    def find_spec(self, name, path=None, target=None):  # noqa: ARG002
        if name != "scipy.linalg":
            return None
        import importlib.util

        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _SetAttributesLoader(spec.loader)
        return spec


# A kernel loaded from numba's cache is machine code, its wrapper and its environment: it needs
# the runtime (NRT: the allocator's symbols its code links to), not the lowering and typing
# registries numba's target refresh installs before every cache load (~0.18 s of CPU a process:
# numba.np.arraymath, numba.cpython.unicode, ... imported and registered). A compile after a
# cache miss refreshes both contexts itself (numba's CompilerBase), so only the loads skip it.
def _lean_cache_loads() -> None:
    from numba.core import caching
    from numba.core.runtime import rtsys

    cache = getattr(caching, "Cache", None)
    needed = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if cache is None or not all(hasattr(cache, n) for n in needed):
        return  # another numba: its own loads, unchanged
    if getattr(cache.load_overload, "_hexftc_lean", False):
        return

    def load_overload(self, sig, target_context):
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)

    load_overload._hexftc_lean = True
    cache.load_overload = load_overload


class _SetAttributesLoader:
    def __init__(self, inner) -> None:
        self.inner = inner

    def __getattr__(self, attr):  # everything else (resources, get_code, ...): the usual loader
        return getattr(self.inner, attr)

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module) -> None:
        self.inner.exec_module(module)
        for name in SCIPY_CAPSULES:
            if name in sys.modules:
                setattr(module, name.rpartition(".")[2], sys.modules[name])


def _load_numba():
    global _numba
    if _numba is None:
        _preload_scipy_capsules()
        import numba

        if os.environ.get("HEXFTC_NUMBA_REFRESH") != "1":  # 1: numba's own cache loads
            _lean_cache_loads()

        try:
            _dir = cache_dir()
            _dir.mkdir(parents=True, exist_ok=True)
            numba.config.CACHE_DIR = str(_dir)
        except OSError:  # read-only home: numba's default (__pycache__ beside the sources)
            pass
        from numba.extending import register_jitable

        for fn in _PENDING_CORES:
            register_jitable(fn)
        _PENDING_CORES.clear()
        _numba = numba
    return _numba


def njit(fn):
    """`fn` compiled with numba (nopython, cached, no fastmath), or None without numba."""
    if not AVAILABLE:
        return None
    return _load_numba().njit(cache=True, nogil=True)(fn)


def kernel(fn):
    """(compiled, pure) pair of one kernel source: compiled is None without numba."""
    return njit(fn), fn


def core(fn):
    """Mark `fn` as a scalar core that kernels call: returns `fn` itself (CPython calls it as it
    is), and with numba registers it so that a call from a compiled kernel compiles it too
    (numba.extending.register_jitable). One source for both paths, no dispatcher on the pure
    path. The file defining it must be in KERNEL_SOURCES."""
    if AVAILABLE:  # registered when numba is loaded (the first kernel), or now if it is
        if _numba is None:
            _PENDING_CORES.append(fn)
        else:
            from numba.extending import register_jitable

            register_jitable(fn)
    fn.hexftc_core = True
    return fn


def twins(namespace: dict, compiled, inline=()) -> dict:
    """Compiled twins of functions of one module, the same source as the plain ones.

    namespace: the module's globals(); compiled, inline: names of its functions. Each twin is a
    copy of a function (same code object) whose globals resolve these names to the other twins,
    so a compiled kernel calls compiled cores, while the module's own names stay the plain
    functions CPython runs (HEXFTC_JIT=0, or a component built with ENABLED off). `compiled`
    twins are compiled on their own (cached, as `njit`); `inline` twins are inlined into their
    callers at numba IR level (small cores in hot loops: numba does not inline across compiled
    functions, and inlining overloads instead compiles several times slower). A function from
    another module (e.g. `rotation.rot_from_quat`) keeps its own globals: it must call nothing.
    Returns {name: dispatcher} for `compiled` ({} without numba).
    """
    if not AVAILABLE:
        return {}
    nb = _load_numba()
    ns = dict(namespace)
    for name in (*inline, *compiled):
        fn = namespace[name]
        g = ns if fn.__globals__ is namespace else fn.__globals__
        twin = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
        twin.__qualname__, twin.__doc__ = fn.__qualname__, fn.__doc__
        ns[name] = nb.njit(inline="always")(twin) if name in inline else njit(twin)
    return {name: ns[name] for name in compiled}


def use_jit() -> bool:
    """Whether a component built now should take the compiled path."""
    return ENABLED and AVAILABLE


def describe() -> str:
    """One line for benchmarks, logs and run provenance."""
    if not AVAILABLE:
        return "pure Python (numba not installed or HEXFTC_JIT=0)"
    return f"numba {_numba_version()} ({'on' if ENABLED else 'off'})"


@functools.cache  # once per process (~2 ms: the package metadata is parsed)
def _numba_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:  # the installed distribution's version: describing numba does not import it
        return version("numba")
    except PackageNotFoundError:  # importable without package metadata
        return _load_numba().__version__


# -- buffer layouts ------------------------------------------------------------------------------
def layout(name: str, **sizes: int):
    """Named offsets into one flat buffer: layout("X", a=1, U=6) -> X(a=0, U=1, size=7).

    A namedtuple, so numba reads its fields as compile-time constants and CPython as attributes.
    """
    offsets, off = {}, 0
    for field, n in sizes.items():
        if not isinstance(n, int) or n < 0:
            raise ValueError(f"layout {name}.{field}: size {n!r} must be an integer >= 0")
        offsets[field] = off
        off += n
    cls = collections.namedtuple(name, [*offsets, "size"])
    return cls(**offsets, size=off)


def slices(lay) -> dict:
    """{field: slice} of a layout (shell code that reads a row by name: `v[S["lam"]]`)."""
    names = lay._fields
    return {f: slice(getattr(lay, f), getattr(lay, names[i + 1])) for i, f in enumerate(names[:-1])}


def new_buffer(lay, compiled: bool, dtype=float):
    """A zeroed buffer of lay.size: numpy (float64 or int64) for numba, a list for CPython."""
    if compiled:
        import numpy as np

        return np.zeros(lay.size, dtype=np.float64 if dtype is float else np.int64)
    return [dtype(0)] * lay.size


def fill(buf, lay, **fields) -> None:
    """Set fields of a float buffer by name (shell code, not kernels): fill(b, L, K=2, U=(0, 1)).

    Each value a number or a sequence of exactly the field's size; stored as Python floats.
    """
    names = lay._fields
    for name, value in fields.items():
        off = getattr(lay, name)
        size = getattr(lay, names[names.index(name) + 1]) - off  # "size" follows the last
        vals = list(value) if hasattr(value, "__len__") else [value]
        if len(vals) != size:
            raise ValueError(f"{type(lay).__name__}.{name}: {len(vals)} values for size {size}")
        for i, v in enumerate(vals):
            buf[off + i] = float(v)


def read(buf, off: int, n: int) -> list:
    """buf[off : off + n] as a new list of Python numbers (list or numpy buffer)."""
    return buf[off : off + n] if type(buf) is list else buf[off : off + n].tolist()


# -- helpers shared by the kernels ---------------------------------------------------------------
# CPython's sum() of floats is a plain left-to-right sum up to 3.11 and Neumaier-compensated from
# 3.12; `sumprod` computes sum(map(mul, a, b)) the way this interpreter does, bit for bit.
PY_SUM_NEUMAIER = sys.version_info >= (3, 12)


@core
def sumprod_at(a, ia, b, ib, n, neumaier):
    """sum(a[ia + i] * b[ib + i] for i < n) as CPython's sum() computes it (neumaier: the 3.12+
    algorithm): offsets into flat buffers, for kernels."""
    s = 0.0
    c = 0.0
    for i in range(n):
        x = a[ia + i] * b[ib + i]
        if neumaier and i > 0:
            t = s + x
            if abs(s) >= abs(x):
                c += (s - t) + x
            else:
                c += (x - t) + s
            s = t
        else:
            s += x
    if neumaier and c != 0.0 and math.isfinite(c):
        s += c
    return s


_ONES = (1.0,) * 64  # sum_at's factors: x * 1.0 is x, bit for bit


@core
def sum_at(a, ia, n, neumaier):
    """sum(a[ia : ia + n]) as CPython's sum() of floats computes it (n <= 64): `sumprod_at`
    with factors 1.0."""
    return sumprod_at(a, ia, _ONES, 0, n, neumaier)


def sumprod_py(a, b, n, neumaier):
    """sum(map(mul, a[:n], b[:n])) as CPython computes it (neumaier: the 3.12+ algorithm)."""
    return sumprod_at(a, 0, b, 0, n, neumaier)


@core
def clip01_py(x):
    """x clipped to [0, 1]."""
    return 0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x)


_STANDALONE = {"sumprod": sumprod_py, "clip01": clip01_py}  # compiled on their own, for tests


def _fma_intrinsic():
    """fma(a, b, c) = a * b + c rounded once (llvm.fma.f64, exact in IEEE double whether or not
    the CPU has an FMA unit), for compiled kernels that reproduce a BLAS kernel's rounding;
    None without numba (CPython 3.11 has no math.fma: pure-path code must not call it)."""
    if not AVAILABLE:
        return None
    _load_numba()
    from llvmlite import ir
    from numba.core import types as nt
    from numba.extending import intrinsic

    @intrinsic
    def fma(typingctx, a, b, c):
        sig = nt.float64(nt.float64, nt.float64, nt.float64)

        def codegen(context, builder, signature, args):
            d = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)

        return sig, codegen

    return fma


def __getattr__(name: str):
    """`sumprod` and `clip01` compiled (or the plain ones without numba), and `fma` (numba's
    intrinsic, or None), made when first asked for, so importing this module does not import
    numba."""
    if name == "fma":
        value = _fma_intrinsic()
    elif name in _STANDALONE:
        fn = _STANDALONE[name]
        value = njit(fn) or fn
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value
