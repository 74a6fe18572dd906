"""Optional compiled path (numba) for the hot kernels; the pure-Python code is the reference.

`ENABLED` is True when numba imports and the environment does not set HEXFTC_JIT=0. Objects read
it when they are built, so a test can build the same component with either path (set
`model.jit.ENABLED` before construction) and compare the numbers. `njit(fn)` returns the numba
dispatcher (compiled on first call, cached on disk) or None when the compiled path is off; kernels
take their constants as arguments (no closures) so that the on-disk cache can be reused.
"""

from __future__ import annotations

import math
import os
import sys

try:  # numba is an optional dependency (`pip install hexftc[fast]`; in `dev`)
    if os.environ.get("HEXFTC_JIT", "1").strip() == "0":
        raise ImportError("HEXFTC_JIT=0")
    import numba as _numba
except ImportError:  # pragma: no cover - depends on the environment
    _numba = None

AVAILABLE = _numba is not None
ENABLED = AVAILABLE


def njit(fn):
    """Compile `fn` with numba (nopython, cached, IEEE maths: no fastmath) or return None."""
    if _numba is None:
        return None
    return _numba.njit(cache=True, nogil=True)(fn)


def use_jit() -> bool:
    """Whether a component built now should take the compiled path."""
    return ENABLED and AVAILABLE


def describe() -> str:
    """One line for benchmarks and logs."""
    if not AVAILABLE:
        return "pure Python (numba not installed or HEXFTC_JIT=0)"
    return f"numba {_numba.__version__} ({'on' if ENABLED else 'off'})"


# -- helpers shared by the kernels ---------------------------------------------------------------
# CPython's sum() of floats is a plain left-to-right sum up to 3.11 and Neumaier-compensated from
# 3.12; the kernels copy whichever the pure path's `sum(map(mul, a, b))` does, bit for bit.
# (numba's cache keys a kernel on its own file only: after editing these, clear __pycache__.)
PY_SUM_NEUMAIER = sys.version_info >= (3, 12)


def sumprod_py(a, b, n, neumaier):
    """sum(map(mul, a[:n], b[:n])) as CPython computes it (neumaier: the 3.12+ algorithm)."""
    s = 0.0
    c = 0.0
    for i in range(n):
        x = a[i] * b[i]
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


def clip01_py(x):
    """x clipped to [0, 1] (the pure paths' conditional expression)."""
    return 0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x)


sumprod = njit(sumprod_py) or sumprod_py
clip01 = njit(clip01_py) or clip01_py
