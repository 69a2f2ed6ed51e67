"""A :class:`~hill_rig_ros.device.Device` in a process of its own (real time; issue 11).

Why: in one process the device thread shares the GIL and its CPU time with everything
the ROS side does (publishing five messages per tick, the executor, services), and on a
loaded machine that made ticks wake up to 5-10x later than a bare deadline loop. Here
the child process runs only the device loop (core stepper, instruments, trial state
machine) and hands its outputs over without waiting for anyone:

- every tick's live reading goes into a shared-memory ring (``/dev/shm``, 2**16 ticks =
  65 s of backlog) and one byte into a non-blocking pipe wakes the parent's reader, which
  publishes the 1 kHz topics; a full pipe only means the reader is awake already, so the
  device never blocks and never drops a sample;
- the rarer outputs (sample batches, state, trial end, log lines) go through a
  multiprocessing queue (its feeder thread pickles them, not the device thread);
- commands are calls over a pipe, served by a thread of the child that takes the
  device lock like the in-process callers do.

:class:`DeviceProcess` has the Device's command and query interface, so the rig node
drives either. Nothing here imports rclpy.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import tempfile
import threading
from typing import Any, Callable

import numpy as np

from .instruments import Reading

__all__ = ["DeviceProcess", "RING_TICKS"]

RING_TICKS = 1 << 16
_HEADER = 8            # int64: [0] ticks written, [1] epoch_ns, [2] child ready
_COLS = 6              # k_device, force_N, force_raw, position_m, encoder_counts, stim
_CALL_TIMEOUT_S = 10.0


def _map(path: str):
    size = (_HEADER + RING_TICKS * _COLS) * 8
    mm = np.memmap(path, dtype=np.uint8, mode="r+", shape=(size,))
    header = mm[:_HEADER * 8].view(np.int64)
    ring = mm[_HEADER * 8:].view(np.float64).reshape(RING_TICKS, _COLS)
    return mm, header, ring


class _ChildOutputs:
    """Outputs of the device in the child: ticks into the ring, the rest into the queue."""

    def __init__(self, path: str, notify_fd: int, queue):
        self._mm, self.header, self.ring = _map(path)
        self._fd = notify_fd
        self._q = queue
        self._n = 0
        self.device = None

    def on_tick(self, k_device: int, r: Reading, stim: float) -> None:
        n = self._n
        row = self.ring[n & (RING_TICKS - 1)]
        row[0] = k_device
        row[1] = math.nan if r.force_N is None else r.force_N
        row[2] = math.nan if r.force_raw is None else r.force_raw
        row[3] = r.position_m
        row[4] = r.encoder_counts
        row[5] = stim
        if n == 0:
            self.header[1] = self.device.epoch_ns
        self._n = n + 1
        self.header[0] = n + 1  # after the row: the reader never sees a half-written one
        try:
            os.write(self._fd, b"\0")
        except BlockingIOError:
            pass  # the pipe is full: the reader has wake-ups pending anyway

    def on_batch(self, rows, n_rows: int) -> None:
        self._q.put(("batch", rows, n_rows))

    def on_state(self, state: dict) -> None:
        self._q.put(("state", state))

    def on_trial_end(self) -> None:
        self._q.put(("trial_end",))

    def on_log(self, level: str, text: str) -> None:
        self._q.put(("log", level, text))


def _child(conn, notify_w, queue, path: str, config, setup, kwargs: dict) -> None:
    """The device process: build the rig, run the device loop, serve calls on ``conn``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    from .device import Device
    os.set_blocking(notify_w.fileno(), False)
    out = _ChildOutputs(path, notify_w.fileno(), queue)
    rig = setup.build(config)
    rig.step(0.0)  # warm-up: JIT kernels
    rig.reset()
    dev = Device(config, setup, rig, out, **kwargs)
    out.device = dev
    prio = int(kwargs.get("rt_priority", 0))
    if prio > 1:
        # this thread and the queue's feeder (started later, from here or the loop) run
        # SCHED_FIFO one below the loop: a helper holding the GIL must not be preempted
        # by ordinary processes while the loop waits for it (priority inversion)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio - 1))
        except (PermissionError, OSError):
            pass  # the loop itself reports whether FIFO was granted
    out.header[2] = 1
    conn.send(("ready", None))
    try:
        while True:
            try:
                name, args = conn.recv()
            except (EOFError, OSError):
                break  # the parent is gone
            try:
                if name == "stop":
                    dev.stop()
                    conn.send(("ok", None))
                    break
                if name == "replace_setup":
                    (new,) = args
                    rig = new.build(config)
                    rig.step(0.0)
                    rig.reset()
                    result = dev.replace_rig(new, rig)
                elif name == "getattr":
                    result = getattr(dev, args[0])
                elif name == "setattr":
                    with dev.lock:
                        setattr(dev, args[0], args[1])
                    result = None
                else:
                    result = getattr(dev, name)(*args)
                conn.send(("ok", result))
            except Exception as exc:  # the caller gets it raised
                conn.send(("error", exc))
    finally:
        dev.stop()
        queue.close()
        queue.join_thread()


class DeviceProcess:
    """The Device interface over a device process (see module docstring).

    ``outputs`` receives what the device produces, called from two reader threads of
    this process: ``on_tick`` (in tick order, from the ring) and the rest in order."""

    def __init__(self, config, setup, outputs, **kwargs):
        self.realtime_factor = float(kwargs.get("realtime_factor", 1.0))
        self._out = outputs
        fd, self._path = tempfile.mkstemp(prefix="hill_rig_ros-device-",
                                          dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        os.ftruncate(fd, (_HEADER + RING_TICKS * _COLS) * 8)
        os.close(fd)
        self._mm, self._header, self._ring = _map(self._path)
        # forkserver: children fork from a fresh interpreter with the device modules
        # loaded (no copy of rclpy's threads, no re-import of __main__; after the first,
        # a device process starts in ~0.1 s)
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["hill_rig_ros.device"])
        self._conn, child_conn = ctx.Pipe()
        self._notify_r, notify_w = ctx.Pipe(duplex=False)
        self._queue = ctx.Queue()
        self._proc = ctx.Process(target=_child, name="rig-device",
                                 args=(child_conn, notify_w, self._queue, self._path, config,
                                       setup, kwargs), daemon=True)
        self._call_lock = threading.Lock()
        try:
            self._proc.start()
            child_conn.close()
            notify_w.close()
            if not self._conn.poll(60.0):
                raise RuntimeError("the device process did not start within 60 s")
            self._conn.recv()
        except BaseException:  # incl. Ctrl-C during start-up: leave nothing running
            if self._proc.pid is not None and self._proc.is_alive():
                self._proc.kill()
            raise
        finally:
            os.unlink(self._path)  # both sides have it mapped; nothing left behind
        self._read = 0
        self.ring_overruns = 0
        self._closed = False
        self._threads = [threading.Thread(target=self._tick_reader, name="rig-tick-reader",
                                          daemon=True),
                         threading.Thread(target=self._queue_reader, name="rig-out-reader",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    # -- calls -------------------------------------------------------------------------
    def _call(self, name: str, *args) -> Any:
        with self._call_lock:
            if self._closed:
                raise RuntimeError("the device process has stopped")
            self._conn.send((name, args))
            if not self._conn.poll(_CALL_TIMEOUT_S):
                raise TimeoutError(f"device process: no answer to {name} within "
                                   f"{_CALL_TIMEOUT_S:g} s")
            kind, result = self._conn.recv()
        if kind == "error":
            raise result
        return result

    def start(self) -> None:
        self._call("start")

    def stop(self) -> None:
        if self._closed:
            return
        try:
            self._call("stop")
        except (RuntimeError, TimeoutError, EOFError, OSError, BrokenPipeError):
            pass
        self._closed = True
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=5.0)
        for t in self._threads:
            t.join(timeout=5.0)

    @property
    def busy(self) -> int | None:
        return self._call("getattr", "busy")

    @property
    def seed(self) -> int:
        return self._call("getattr", "seed")

    @seed.setter
    def seed(self, value: int) -> None:
        self._call("setattr", "seed", int(value))

    @property
    def epoch_ns(self) -> int:
        return int(self._header[1])

    def count(self, key: str) -> None:
        self._call("count", key)

    def set_stim(self, v: float, clamp: bool) -> str | None:
        return self._call("set_stim", v, clamp)

    def trigger(self, hold: bool) -> tuple[bool, str]:
        return self._call("trigger", hold)

    def reset(self) -> str:
        return self._call("reset")

    def start_trial(self, plan) -> tuple[bool, str]:
        return self._call("start_trial", plan)

    def replace_rig(self, setup, rig=None) -> None:
        """Run ``setup`` from the next tick (the child builds its own core Rig)."""
        self._call("replace_setup", setup)

    def publish_state(self) -> None:
        self._call("publish_state")

    def state(self) -> dict:
        return self._call("state")

    def diagnostics(self, window: bool = False, extra: Callable[[], dict] | None = None) -> dict:
        d = self._call("diagnostics", window)
        d["ring_overruns"] = self.ring_overruns
        d["publish_backlog"] = int(self._header[0]) - self._read
        if extra is not None:
            d.update(extra())
        return d

    # -- outputs -----------------------------------------------------------------------
    def _tick_reader(self) -> None:
        fd = self._notify_r.fileno()
        ring, header, out = self._ring, self._header, self._out
        nan = math.isnan
        while True:
            try:
                if not os.read(fd, 65536):
                    break  # the child closed its end: stopped
            except OSError:
                break
            end = int(header[0])
            if end - self._read > RING_TICKS:  # never expected: 65 s behind
                self.ring_overruns += end - self._read - RING_TICKS
                self._read = end - RING_TICKS
            while self._read < end:
                row = ring[self._read & (RING_TICKS - 1)].tolist()
                self._read += 1
                f = row[1]
                r = Reading(int(row[4]), row[3], None if nan(f) else f,
                            None if nan(f) else int(row[2]))
                try:
                    out.on_tick(int(row[0]), r, row[5])
                except Exception as exc:
                    if self._closed:
                        return
                    self._report(exc)

    def _queue_reader(self) -> None:
        q, out = self._queue, self._out
        while True:
            try:
                item = q.get(timeout=0.5)
            except Exception:  # queue.Empty, or closed
                if self._closed or not self._proc.is_alive():
                    if q.empty():
                        return
                continue
            try:
                kind = item[0]
                if kind == "batch":
                    out.on_batch(item[1], item[2])
                elif kind == "state":
                    out.on_state(item[1])
                elif kind == "trial_end":
                    out.on_trial_end()
                else:
                    out.on_log(item[1], item[2])
            except Exception as exc:
                if self._closed:
                    return
                self._report(exc)

    def _report(self, exc: Exception) -> None:
        """An output that failed (e.g. its publisher went down): say so, keep reading."""
        try:
            self._out.on_log("error", f"rig output failed: {exc!r}")
        except Exception:
            pass
