"""Run LAPACK single-threaded while the lab works.

Why: the lab's fits call LAPACK (the SVD of scipy's trust-region solver) on tall
Jacobians (thousands of rows, ~15 columns) hundreds of times, while the simulations
occupy every core in threads. OpenBLAS's worker threads then spin against the
simulation threads: measured on 2 busy cores, a 4000 x 15 SVD took 250 ms with 2 BLAS
threads and 1.7 ms with one. Limiting OpenBLAS to one thread for the duration of a lab
run (and restoring it after) removes that. This is what ``threadpoolctl`` does; the
lab does it with ctypes on the OpenBLAS libraries already loaded by numpy and scipy,
so it needs no extra dependency. Where no OpenBLAS is found it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes

__all__ = ["single_threaded_blas"]

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
            "openblas_get_num_threads64_", "openblas_get_num_threads")


def _loaded_openblas() -> list[str]:
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line}
    except OSError:  # pragma: no cover - not Linux
        return []
    return sorted(p for p in paths if ".so" in p)


def _handles():
    out = []
    for path in _loaded_openblas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:  # pragma: no cover
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            getter.restype = ctypes.c_int
            out.append((setter, getter))
    return out


@contextlib.contextmanager
def single_threaded_blas():
    """Context manager: OpenBLAS at one thread inside, the previous count restored after."""
    libs = _handles()
    saved = []
    for setter, getter in libs:
        try:
            saved.append((setter, int(getter())))
            setter(ctypes.c_int(1))
        except Exception:  # pragma: no cover - foreign ABI
            continue
    try:
        yield len(saved)
    finally:
        for setter, n in saved:
            try:
                setter(ctypes.c_int(n))
            except Exception:  # pragma: no cover
                pass
