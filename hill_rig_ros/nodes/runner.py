"""How a node process starts, runs and stops: the one copy of the ``main(args=None)``
boilerplate (init, spin, KeyboardInterrupt / ExternalShutdownException, clean shutdown)
and of the background spin loop.

- :func:`run_main` wraps any body that needs an initialised rclpy (a node that spins, or
  a client that works a protocol); :func:`spin_node` is the common case "make one node,
  spin it until Ctrl-C".
- :class:`Spinner` spins an executor in a background thread with bounded ``spin_once``
  calls, so a caller (a facade, a test) can block on its own conditions meanwhile.
"""
from __future__ import annotations

import sys
import threading
from typing import Callable

import rclpy
from rclpy.executors import (ExternalShutdownException, ShutdownException,
                              SingleThreadedExecutor)

__all__ = ["Closer", "Spinner", "run_main", "spin_node"]

INTERRUPTED = 130  # exit code of a process ended by SIGINT (128 + 2)


class Closer:
    """What a :func:`run_main` body created and wants closed at the end, newest first:
    nodes are destroyed (``destroy_node``), anything else is ``close()``d."""

    def __init__(self):
        self._items: list = []

    def own(self, thing):
        self._items.append(thing)
        return thing

    def close_all(self) -> None:
        while self._items:
            thing = self._items.pop()
            if hasattr(thing, "destroy_node"):
                thing.destroy_node()
            else:
                thing.close()


def run_main(prog: str, body: Callable[[Closer], int | None], *, args=None,
             errors: tuple[type[BaseException], ...] = (ValueError,),
             interrupted_rc: int = 0, on_interrupt: Callable[[], None] | None = None) -> int:
    """Initialise rclpy with ``args``, run ``body(closer)`` and return its exit code
    (None = 0).

    Ctrl-C (KeyboardInterrupt) and a shutdown from outside (ExternalShutdownException)
    end the run normally: ``on_interrupt()`` is called (while rclpy is still up) and
    ``interrupted_rc`` returned. An exception of ``errors`` (bad start-up parameters,
    a refused protocol, ...) is printed as ``prog: message`` on stderr and gives exit
    code 2. Whatever the body registered with ``closer.own`` is closed, then rclpy is
    shut down, in every case."""
    rclpy.init(args=args)
    closer = Closer()
    try:
        rc = body(closer)
        return 0 if rc is None else int(rc)
    except (KeyboardInterrupt, ExternalShutdownException):
        if on_interrupt is not None:
            on_interrupt()
        return interrupted_rc
    except errors as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C while rclpy calls were under way (e.g. during start-up): rclpy's signal
        # handler shut the context down and the call failed; that is an interrupt
        if on_interrupt is not None:
            on_interrupt()
        return interrupted_rc
    finally:
        closer.close_all()
        rclpy.try_shutdown()


def spin_node(prog: str, make_node: Callable[[], object], *, args=None,
              before_spin: Callable[[object], None] | None = None,
              errors: tuple[type[BaseException], ...] = (ValueError,)) -> int:
    """``main(args)`` of a node that spins until Ctrl-C: ``make_node()`` (a ValueError
    from it, e.g. a refused start-up parameter, exits with code 2 and its reason),
    ``before_spin(node)``, then a SingleThreadedExecutor spins it."""
    def body(closer: Closer) -> None:
        node = closer.own(make_node())
        if before_spin is not None:
            before_spin(node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    return run_main(prog, body, args=args, errors=errors)


class Spinner:
    """Spins ``executor`` in a daemon thread with ``spin_once(timeout_sec=period_s)``
    until :meth:`stop` (or the context shuts down). Use as a context manager or call
    start/stop; stop joins the thread (bounded by ``join_timeout_s``)."""

    def __init__(self, executor, *, period_s: float = 0.05, name: str = "ros-spinner",
                 join_timeout_s: float = 5.0):
        self.executor = executor
        self.period_s = float(period_s)
        self.join_timeout_s = float(join_timeout_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        ctx = self.executor.context
        while not self._stop.is_set() and ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=self.period_s)
            except (ExternalShutdownException, ShutdownException):
                break
            except Exception:
                if self._stop.is_set() or not ctx.ok():
                    break  # the context went down under us: a normal end
                raise

    def start(self) -> "Spinner":
        if not self._thread.is_alive():
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=self.join_timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def __enter__(self) -> "Spinner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
