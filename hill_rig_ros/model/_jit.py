"""Optional numba compilation of the scalar model kernels.

The kernels are plain scalar Python (math module, float64 arrays), so they run
unchanged without numba. Set HILL_RIG_NO_NUMBA=1 to force the pure-Python path
(debugging, coverage); numba's on-disk cache makes later start-ups fast.
"""
from __future__ import annotations

import os

ENABLED = False
if os.environ.get("HILL_RIG_NO_NUMBA", "") not in ("1", "true", "yes"):
    try:
        import numba as _numba
        ENABLED = True
    except ImportError:  # pragma: no cover - numba is a declared dependency
        ENABLED = False


def jit(fn):
    """numba.njit(cache=True) when available, else the function itself."""
    if ENABLED:
        return _numba.njit(cache=True, fastmath=False, nogil=True)(fn)
    return fn
