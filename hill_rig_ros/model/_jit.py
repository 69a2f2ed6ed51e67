"""Optional numba compilation of the scalar model kernels.

The kernels are plain scalar Python (math module, float64 arrays), so they run
unchanged without numba. Set HILL_RIG_NO_NUMBA=1 to force the pure-Python path
(debugging, coverage). numba's on-disk cache (``cache=True``) makes later start-ups
fast, but it only notices edits of a function's own file, not of the kernels it
calls; so the cache is dropped whenever any source file of this package changes.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

ENABLED = False
if os.environ.get("HILL_RIG_NO_NUMBA", "") not in ("1", "true", "yes"):
    try:
        import numba as _numba
        ENABLED = True
    except ImportError:  # pragma: no cover - numba is a declared dependency
        ENABLED = False


def _drop_stale_cache() -> None:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for f in sorted(here.glob("*.py")):
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    stamp_text = digest.hexdigest()
    cache = here / "__pycache__"
    stamp = cache / "numba-sources.sha256"
    try:
        if stamp.is_file() and stamp.read_text() == stamp_text:
            return
        if cache.is_dir():
            for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(stamp_text)
    except OSError:  # read-only install: numba falls back to its own cache location
        pass


if ENABLED:
    _drop_stale_cache()


def jit(fn):
    """numba.njit(cache=True) when available, else the function itself."""
    if ENABLED:
        return _numba.njit(cache=True, fastmath=False, nogil=True)(fn)
    return fn
