"""Timing of a paced loop, without ROS: sleeping to absolute deadlines and the
statistics of how late each tick woke (the rig's device loop and the bare loop of
benchmarks/bench_ros_realtime.py use the same two pieces)."""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import json
import math
import threading
import time

import numpy as np

__all__ = ["HIST_US", "LATE_S", "SWITCH_INTERVAL_S", "LatenessStats", "sleep_until_ns"]

LATE_S = 1e-3            # a tick later than this is a "late tick"
HIST_US = 20000          # lateness histogram: 1 us bins up to 20 ms, then overflow
# GIL hand-over bound in real time: a thread that wants the GIL asks its holder to drop
# it after this long (CPython's default is 5 ms, five ticks).
SWITCH_INTERVAL_S = 1e-4


# -- absolute-deadline sleep ------------------------------------------------------------

class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


try:
    _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    _clock_nanosleep = _libc.clock_nanosleep
    _clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                 ctypes.c_void_p]
except (OSError, AttributeError):  # pragma: no cover - non-glibc platforms
    _clock_nanosleep = None
_CLOCK_MONOTONIC, _TIMER_ABSTIME = 1, 1


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until CLOCK_MONOTONIC reaches ``deadline_ns`` (time.monotonic_ns() scale).

    clock_nanosleep(TIMER_ABSTIME) through ctypes releases the GIL and does not drift."""
    if _clock_nanosleep is None:  # pragma: no cover
        d = deadline_ns - time.monotonic_ns()
        if d > 0:
            time.sleep(d * 1e-9)
        return
    ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
    while True:
        rc = _clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None)
        if rc != errno.EINTR:
            return


class LatenessStats:
    """Histogram of tick lateness (wake-up time minus deadline), 1 us bins to 20 ms.

    The loop thread calls :meth:`add` (a few list operations); readers call
    :meth:`summary` under the device lock, which only copies the counts; percentiles are
    computed by the caller outside the lock (numpy), so the 1 Hz diagnostics never hold
    up a tick."""

    def __init__(self):
        self.hist = np.zeros(HIST_US + 1, dtype=np.int64)
        self.n = 0
        self.late = 0
        self.max_s = 0.0
        self.win_max_s = 0.0
        self._win_prev = np.zeros(HIST_US + 1, dtype=np.int64)
        self._win_lock = threading.Lock()

    def add(self, late_ns: int) -> None:
        us = late_ns // 1000
        self.hist[us if us < HIST_US else HIST_US] += 1
        self.n += 1
        s = late_ns * 1e-9
        if s > LATE_S:
            self.late += 1
        if s > self.max_s:
            self.max_s = s
        if s > self.win_max_s:
            self.win_max_s = s

    def snapshot(self, window: bool) -> tuple:
        """(counts, late ticks, max, window max) now; ``window`` starts a new window.
        Call under the lock that serialises :meth:`add`."""
        snap = (self.hist.copy(), self.late, self.max_s, self.win_max_s)
        if window:
            self.win_max_s = 0.0
        return snap

    def summarise(self, snap: tuple, window: bool) -> dict:
        """Percentiles (and the window's histogram) of a :meth:`snapshot`."""
        hist, late, mx, win_max = snap
        n = int(hist.sum())
        cum = np.cumsum(hist)

        def pct(p: float) -> float:
            return math.nan if n == 0 else int(np.searchsorted(cum, p * n)) * 1e-6
        out = {"late_ticks": late, "lateness_p50_s": pct(0.50), "lateness_p99_s": pct(0.99),
               "lateness_max_s": mx if n else math.nan}
        if window:
            with self._win_lock:
                win = hist - self._win_prev
                self._win_prev = hist
            nz = np.flatnonzero(win)
            out.update({
                "ticks_window": int(win.sum()),
                "late_ticks_window": int(win[1000:].sum()),
                "lateness_max_window_s": win_max,
                "lateness_hist_window_us": json.dumps(
                    {int(i): int(win[i]) for i in nz}, separators=(",", ":"))})
        return out
