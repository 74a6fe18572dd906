"""Optional compiled path (numba) for the hot kernels; the pure-Python code is the reference.

`ENABLED` is True when numba imports and the environment does not set HEXFTC_JIT=0. Objects read
it when they are built, so a test can build the same component with either path (set
`hexftc.jit.ENABLED` before construction) and compare the numbers. `njit(fn)` returns the numba
dispatcher (compiled on first call, cached on disk) or None when the compiled path is off; kernels
take their constants as arguments (no closures) so that the on-disk cache can be reused.
"""

from __future__ import annotations

import os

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
