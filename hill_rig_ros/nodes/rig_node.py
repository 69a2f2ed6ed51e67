"""The rig node: the piglet rig of Günther, Schmitt & Wank (2007, Sect. 2.1, Figs. 1, 3) as
a 1 kHz ROS 2 device (node name ``rig``).

A dedicated device-loop thread advances the core (``hill_rig_ros.model.Rig.step``) by
exactly one 1 ms sample per tick and reads the instruments' scalar path
(``hill_rig_ros.instruments.InstrumentSet.read``); nothing numerical happens here. Every
sample is stamped with the device clock, epoch + k_device * 1 ms, so late delivery is
jitter, never a gap or a duplicate in the data.

Clock (parameter ``realtime_factor``): > 0 paces the loop against CLOCK_MONOTONIC with
absolute deadlines (clock_nanosleep TIMER_ABSTIME; rclpy timers jitter by milliseconds),
1.0 = wall clock, stamps from the wall clock at start; 0 runs as fast as possible,
stamps start at 0 and /clock is published, and the device clock stands still between
trials (``pause_between_trials``) so rests cost nothing.

Timed trial plan: ``~/start_trial`` resets the rig and runs the plan of the ``plan.*``
parameters on device ticks (stimulation edges and the release happen on the exact tick,
whatever the message latency); live commands (``~/stimulation``, ``~/trigger``) are
applied at the next tick. Lossless record: ``~/samples`` carries ``batch_size`` samples
per message with reliable QoS (msg_defs/interfaces.yaml, docs/ros-interface.md).
"""
from __future__ import annotations

import array
import ctypes
import ctypes.util
import dataclasses
import errno
import gc
import json
import math
import os
import sys
import threading
import time
from typing import Any, Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node

from ..instruments import InstrumentSet
from ..model import Extensions, Mode, Rig, load_config
from ..protocol import make_plan, noise_seed_for, plan_dict
from .interfaces import contract
from .runner import spin_node

NODE = "rig"
_MODEL_KEYS = ("mode", "load_kg", "length_m", "variant", "coulomb_friction_N",
               "series_compliance_m_per_N", "activation")
_PLAN_KEYS = ("plan.stim_on_s", "plan.stim_duration_s", "plan.stim_level", "plan.release_s",
              "plan.duration_s")
_INSTRUMENT_KEYS = ("transducer_noise_sd_N", "transducer_resolution_N", "transducer_range_N",
                    "transducer_compliance_m_per_N", "encoder_counts_per_rev",
                    "reel_circumference_m")
_PTYPES = {"string": ParameterType.PARAMETER_STRING, "double": ParameterType.PARAMETER_DOUBLE,
           "integer": ParameterType.PARAMETER_INTEGER, "bool": ParameterType.PARAMETER_BOOL}
_LATE_S = 1e-3          # a tick later than this is a "late tick"
_HIST_US = 20000        # lateness histogram: 1 us bins up to 20 ms, then overflow
_STATE_EVERY = 100      # heartbeat of ~/state, device ticks
_GATE_EVERY = 100       # ticks between subscriber-count checks (fast mode)
_MAX_EVENTS = 200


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

    clock_nanosleep(TIMER_ABSTIME) through ctypes releases the GIL and does not drift;
    it is what NOTES.md measured at p50 ~50 us lateness."""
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


# -- parameters -------------------------------------------------------------------------

def _descriptor(name: str, spec: Mapping[str, Any]) -> ParameterDescriptor:
    """A ParameterDescriptor from a contract entry (type, unit, range, values, read_only)."""
    d = ParameterDescriptor(name=name, type=_PTYPES[spec["type"]])
    text = spec.get("desc", "")
    unit = spec.get("unit")
    if unit:
        text = f"{text} [{unit}]" if text else f"[{unit}]"
    d.description = text
    if "values" in spec:
        d.additional_constraints = "one of: " + ", ".join(spec["values"])
    rng = spec.get("range")
    if rng is not None and spec["type"] == "double":
        d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]),
                                                     to_value=float(rng[1]), step=0.0)]
    elif rng is not None and spec["type"] == "integer":
        d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=0)]
    d.read_only = bool(spec.get("read_only", False))
    return d


@dataclasses.dataclass(frozen=True)
class _Setup:
    """What the node's model parameters ask for (typed snapshot)."""
    mode: str
    load_kg: float
    length_m: float
    variant: str
    coulomb_friction_N: float
    series_compliance_m_per_N: float
    activation: str

    def build(self, config) -> Rig:
        """The core Rig for this set-up (the core validates, ValueError otherwise)."""
        ext = Extensions(coulomb_friction_N=self.coulomb_friction_N,
                         series_compliance_m_per_N=self.series_compliance_m_per_N,
                         activation=self.activation)
        return Rig(config, self.mode,
                   load_kg=None if self.mode == Mode.ISOMETRIC.value else self.load_kg,
                   length_m=None if self.length_m == 0.0 else self.length_m,
                   variant=self.variant, extensions=ext)


class RigNode(Node):
    """The virtual rig (see module docstring). ``qos`` maps contract profile names
    (sensor_data, batch, latched, command, clock, diagnostics) to QoSProfiles that
    replace the contract's defaults; ``start=False`` leaves the device loop stopped
    (call ``start()``)."""

    def __init__(self, *, node_name: str = NODE, qos: Mapping[str, Any] | None = None,
                 start: bool = True, **kwargs):
        super().__init__(node_name, **kwargs)
        self._c = contract()
        self._pspec = self._c.parameters(NODE)
        self._qos = qos

        # -- parameters (declared from the contract; instrument defaults from the file)
        params_file = self._declare("params_file")
        base = load_config(params_file or None)
        for key in self._pspec:
            if key != "params_file":
                default = getattr(base.instruments, key) if key in _INSTRUMENT_KEYS else None
                self._declare(key, default)
        inst = dataclasses.replace(base.instruments, **{k: self._p(k) for k in _INSTRUMENT_KEYS})
        self.config = dataclasses.replace(base, instruments=inst)
        self.params_file = str(self.config.source)
        self.realtime_factor = float(self._p("realtime_factor"))
        self.batch_size = int(self._p("batch_size"))
        self.publish_states = bool(self._p("publish_states"))
        self.clock_period = int(self._p("clock_period_ticks"))
        self.pause_between_trials = bool(self._p("pause_between_trials"))
        self.columns = self._c.sample_columns + (self._c.state_columns if self.publish_states else ())
        self._phase_code = {p: c for p, c in self._c.phase_codes.items()}

        # -- model (validated at start-up: a bad override stops the node with its reason)
        setup = self._setup_from({})
        reason = self._check_values({k: self._p(k) for k in self._pspec})
        if reason:
            raise ValueError(reason)
        self._rig = setup.build(self.config)
        self._rig.step(0.0)  # warm-up: compile / load the JIT kernels before the loop runs
        self._rig.reset()
        self._setup = setup
        self._instr = InstrumentSet.from_parameters(self.config.instruments, self._rig.mode,
                                                    noise_seed_for(self._p("seed"), 0))
        self._pending_rig: tuple[_Setup, Rig] | None = None

        # -- device state (guarded by _lock; the loop thread ticks under it)
        self._lock = threading.Condition(threading.RLock())
        self._k_device = 0
        self._stim = 0.0
        self._trial = 0
        self._status = "idle"
        self._plan = None
        self._plan_stim = None
        self._release_k = None
        self._k0 = 0              # rig.k at trial start (0: start_trial resets)
        self._k_device0 = None    # device tick of the current / last trial's sample 0
        self._events: list[dict] = []
        self._events_dropped = 0
        self._noise_seed = None
        self._pending_start = False
        self._last_phase = self._rig.phase
        self._last_lifted = self._rig.lifted_off
        self._batch = array.array("d")
        self._batch_rows = 0
        self._stop = False
        self._epoch_ns = 0
        # statistics
        self._hist = [0] * (_HIST_US + 1)
        self._late_max_s = 0.0
        self._late_ticks = 0
        self._paced_ticks = 0
        self._win_hist = list(self._hist)   # cumulative histogram at the last /diagnostics
        self._win_max_s = 0.0
        self._win_late = 0
        self._ticks = 0
        self._stim_rejected = 0
        self._stim_clamped = 0
        self._commands_rejected = 0
        self._params_rejected = 0
        self._samples_published = 0
        self._batches_published = 0
        self._loop_errors = 0
        self._wall_t0 = None
        self._busy_wall_s = 0.0

        # -- endpoints, all from the contract
        c = self._c
        self.pub_force = c.create_publisher(self, NODE, "force", qos)
        self.pub_force_raw = c.create_publisher(self, NODE, "force_raw", qos)
        self.pub_encoder = c.create_publisher(self, NODE, "encoder", qos)
        self.pub_counts = c.create_publisher(self, NODE, "encoder_counts", qos)
        self.pub_stim = c.create_publisher(self, NODE, "stimulation_applied", qos)
        self.pub_samples = c.create_publisher(self, NODE, "samples", qos)
        self.pub_state = c.create_publisher(self, NODE, "state", qos)
        self.pub_diag = c.create_publisher(self, NODE, "diagnostics", qos)
        self.pub_clock = (c.create_publisher(self, NODE, "clock", qos)
                          if self.realtime_factor == 0.0 else None)
        self._live_pubs = (self.pub_force, self.pub_force_raw, self.pub_encoder,
                           self.pub_counts, self.pub_stim)
        self._live = [True] * len(self._live_pubs)
        self.sub_stim = c.create_subscription(self, NODE, "stimulation", self._on_stimulation, qos)
        self.srv_trigger = c.create_service(self, NODE, "trigger", self._on_trigger)
        self.srv_reset = c.create_service(self, NODE, "reset", self._on_reset)
        self.srv_start = c.create_service(self, NODE, "start_trial", self._on_start_trial)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)

        self._msgs = self._make_messages()
        self._thread = threading.Thread(target=self._run, name="rig-device-loop", daemon=True)
        with self._lock:
            self._publish_state()
        if start:
            self.start()

    # ------------------------------------------------------------------ parameters --
    def _declare(self, key: str, default: Any = None) -> Any:
        spec = self._pspec[key]
        value = spec["default"] if default is None else default
        if spec["type"] == "double":
            value = float(value)
        elif spec["type"] == "integer":
            value = int(value)
        return self.declare_parameter(key, value, _descriptor(key, spec)).value

    def _p(self, key: str) -> Any:
        return self.get_parameter(key).value

    def _setup_from(self, changes: Mapping[str, Any]) -> _Setup:
        return _Setup(**{k: changes.get(k, self._p(k)) for k in _MODEL_KEYS})

    def _check_values(self, values: Mapping[str, Any]) -> str | None:
        """Checks beyond the descriptors' ranges; returns a refusal reason or None."""
        for key, value in values.items():
            allowed = self._pspec.get(key, {}).get("values")
            if allowed and value not in allowed:
                return f"{key} = {value!r} refused: allowed values are {', '.join(allowed)}"
        if "load_kg" in values and not values["load_kg"] > 0.0:
            return f"load_kg = {values['load_kg']!r} kg refused: the load mass must be > 0 kg"
        return None

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a parameter change; the old values stay unless all are valid."""
        changes = {p.name: p.value for p in params}
        reason = self._check_values(changes)
        model_change = [k for k in _MODEL_KEYS if k in changes and changes[k] != self._p(k)]
        if reason is None and model_change:
            with self._lock:
                running = self._status == "running" or self._pending_start
                trial = self._trial + (1 if self._pending_start else 0)
            if running:
                reason = (f"{model_change[0]} cannot change while trial {trial} is running "
                          "(call ~/reset to abort it)")
        if reason is None and model_change:
            setup = self._setup_from(changes)
            try:
                self._pending_rig = (setup, setup.build(self.config))
            except ValueError as exc:
                reason = f"{', '.join(model_change)} refused: {exc}"
        if reason is None and any(k in changes for k in _PLAN_KEYS):
            try:
                self._plan_from(changes)
            except ValueError as exc:
                reason = f"plan refused: {exc}"
        if reason is not None:
            self._pending_rig = None
            with self._lock:
                self._params_rejected += 1
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params) -> None:
        pending, self._pending_rig = self._pending_rig, None
        with self._lock:
            if pending is not None:
                self._setup, self._rig = pending
                self._instr = InstrumentSet.from_parameters(self.config.instruments,
                                                            self._rig.mode, self._noise_seed)
                self._stim = 0.0
                self._status = "idle" if self._status == "running" else self._status
                self._last_phase, self._last_lifted = self._rig.phase, self._rig.lifted_off
            self._publish_state()

    def _plan_from(self, changes: Mapping[str, Any] = {}):
        g = lambda k: changes.get(k, self._p(k))  # noqa: E731
        release = g("plan.release_s")
        return make_plan(g("plan.stim_on_s"), g("plan.stim_duration_s"), g("plan.duration_s"),
                         None if release < 0 else release, g("plan.stim_level"))

    # -------------------------------------------------------------------- commands --
    def _on_stimulation(self, msg) -> None:
        v = msg.data
        policy = self._p("stim_out_of_range")
        with self._lock:
            if not math.isfinite(v):
                self._stim_rejected += 1
                self.get_logger().warning(f"stimulation {v!r} rejected: not finite (kept "
                                          f"{self._stim:g})", throttle_duration_sec=1.0)
                return
            if not 0.0 <= v <= 1.0:
                if policy == "clamp":
                    self._stim_clamped += 1
                    c = min(max(v, 0.0), 1.0)
                    self.get_logger().warning(f"stimulation {v!r} out of [0, 1]: clamped to "
                                              f"{c:g}", throttle_duration_sec=1.0)
                    v = c
                else:
                    self._stim_rejected += 1
                    self.get_logger().warning(f"stimulation {v!r} rejected: out of [0, 1] (kept "
                                              f"{self._stim:g})", throttle_duration_sec=1.0)
                    return
            if v != self._stim:
                self._event("stim", level=v)
            self._stim = float(v)

    def _on_trigger(self, request, response):
        with self._lock:
            rig = self._rig
            try:
                if request.data:
                    if rig.mode is Mode.ISOMETRIC:
                        response.message = "isometric mode: the MTC is always clamped"
                    elif rig.held:
                        response.message = "already held"
                    else:
                        rig.hold()
                        response.message = f"held at height {rig.sample.height_m:.6f} m"
                else:
                    rig.release()
                    response.message = f"released at trial time {rig.t_s:.3f} s"
                response.success = True
            except ValueError as exc:
                response.success = False
                response.message = str(exc)
                self._commands_rejected += 1
            self._check_phase()
        if not response.success:
            self.get_logger().warning(f"trigger {request.data}: {response.message}")
        return response

    def _on_reset(self, request, response):
        with self._lock:
            aborted = self._status == "running" or self._pending_start
            self._pending_start = False
            if self._status == "running":
                self._finish_trial("aborted")
            elif self._status == "starting":
                self._status = "idle"
            self._rig.reset()
            self._k0 = 0
            self._stim = 0.0
            self._last_phase, self._last_lifted = self._rig.phase, self._rig.lifted_off
            self._publish_state()
        response.success = True
        response.message = ("trial aborted; " if aborted else "") + \
            f"reset to the start state ({self._rig.mode.value}, l_m = {self._rig.length_m:.6f} m)"
        return response

    def _on_start_trial(self, request, response):
        with self._lock:
            if self._status == "running" or self._pending_start:
                response.success = False
                response.message = (f"trial {self._trial + (1 if self._pending_start else 0)} "
                                    "is running; call ~/reset to abort it first")
            else:
                try:
                    plan = self._plan_from()
                    if plan.release_s is not None and self._rig.mode is not Mode.QUICK_RELEASE:
                        raise ValueError(f"plan.release_s = {plan.release_s:g} s: a timed release "
                                         f"needs quick_release mode, the rig is in "
                                         f"{self._rig.mode.value} mode (set plan.release_s = -1)")
                except ValueError as exc:
                    response.success = False
                    response.message = str(exc)
                else:
                    self._next_plan = plan
                    self._pending_start = True
                    self._status = "starting"
                    response.success = True
                    response.message = (f"trial {self._trial + 1} starts at the next tick: "
                                        f"{plan.n_samples} samples")
                    self._lock.notify_all()
            if not response.success:
                self._commands_rejected += 1
        if not response.success:
            self.get_logger().warning(f"start_trial refused: {response.message}")
        return response

    # ------------------------------------------------------------------ device loop --
    def start(self) -> None:
        if not self._thread.is_alive():
            self._thread.start()

    def stop(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()

    def _run(self) -> None:
        rtf = self.realtime_factor
        if rtf > 0.0:
            self._epoch_ns = (time.time_ns() // 1_000_000) * 1_000_000
        else:
            self._epoch_ns = 0
        period_ns = 0 if rtf == 0.0 else int(round(1_000_000 / rtf))
        prio = int(self._p("rt_priority"))
        if period_ns and prio > 0:
            # SCHED_FIFO for this thread only: the wake-up at each deadline then does not
            # queue behind ordinary processes (a paced loop sleeps most of the time, so it
            # cannot starve the machine). Needs CAP_SYS_NICE / root / an rtprio limit.
            try:
                os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO,
                                      os.sched_param(prio))
                self.get_logger().info(f"device loop runs SCHED_FIFO priority {prio}")
            except (PermissionError, OSError, AttributeError) as exc:
                self.get_logger().warning(f"rt_priority {prio} not granted ({exc}); "
                                          "the device loop runs with normal scheduling")
        # A full collection of the interpreter's ~1e5 objects (numba, numpy, rclpy) takes
        # ~60 ms; freezing them leaves the collector only what the loop allocates.
        gc.freeze()
        t0 = time.monotonic_ns()
        self._wall_t0 = t0
        n = 0  # paced ticks since t0
        hist = self._hist
        while True:
            if period_ns:
                deadline = t0 + n * period_ns
                now = time.monotonic_ns()
                if now < deadline:
                    sleep_until_ns(deadline)
                    now = time.monotonic_ns()
                late_s = (now - deadline) * 1e-9
                hist[min(int(late_s * 1e6), _HIST_US)] += 1
                if late_s > _LATE_S:
                    self._late_ticks += 1
                if late_s > self._late_max_s:
                    self._late_max_s = late_s
                if late_s > self._win_max_s:
                    self._win_max_s = late_s
                self._paced_ticks += 1
                n += 1
            with self._lock:
                if not period_ns and self.pause_between_trials:
                    while (self._status != "running" and not self._pending_start
                           and not self._stop):
                        w0 = time.monotonic_ns()
                        self._lock.wait()
                        self._wall_t0 += time.monotonic_ns() - w0  # pauses are not run time
                if self._stop:
                    break
                try:
                    self._tick()
                except Exception as exc:  # never die: abort the trial, keep ticking
                    if not self.context.ok():
                        break  # shutting down (e.g. Ctrl-C): publishers are gone
                    self._loop_errors += 1
                    self.get_logger().error(f"device loop error at k_device "
                                            f"{self._k_device}: {exc!r}; trial aborted, rig reset",
                                            throttle_duration_sec=1.0)
                    if self._status == "running":
                        self._finish_trial("aborted")
                    self._rig.reset()
                    self._k_device += 1
            if not period_ns and (self._k_device & 63) == 0:
                time.sleep(0)  # let the executor thread take the GIL (services, params)

    def _stamp(self, msg_stamp, k_device: int) -> None:
        ns = self._epoch_ns + k_device * 1_000_000
        msg_stamp.sec = ns // 1_000_000_000
        msg_stamp.nanosec = ns % 1_000_000_000

    def _tick(self) -> None:
        """One device tick (under _lock): trial plan events at sample k, publish sample k
        with the STIM applied from t_k, then advance the core by 1 ms with that STIM."""
        rig = self._rig
        K = self._k_device
        if self._pending_start:
            self._begin_trial()
        running = self._status == "running"
        k = rig.k - self._k0
        if running:
            plan_stim = self._plan_stim
            if k < len(plan_stim) and (k == 0 or plan_stim[k] != plan_stim[k - 1]):
                self._stim = float(plan_stim[k])  # plan edge: overrides live STIM until next
            if k == self._release_k:
                try:
                    rig.release()
                except ValueError as exc:  # e.g. released live before: nothing held
                    self._event("release_refused", reason=str(exc))
        self._check_phase()
        s = rig.sample
        stim = self._stim
        r = self._instr.read(s.height_m, s.f_mtc_N)

        # live per-sample topics
        if self.pub_clock is not None and K % self.clock_period == 0:
            self._stamp(self._msgs["clock"].clock, K)
            self.pub_clock.publish(self._msgs["clock"])
        if self.realtime_factor == 0.0 and K % _GATE_EVERY == 0:
            self._live = [p.get_subscription_count() > 0 for p in self._live_pubs]
        live = self._live
        m = self._msgs
        if r.force_N is not None:
            if live[0]:
                self._stamp(m["force"].header.stamp, K)
                m["force"].wrench.force.x = r.force_N
                self.pub_force.publish(m["force"])
            if live[1]:
                m["force_raw"].data = r.force_raw
                self.pub_force_raw.publish(m["force_raw"])
        if live[2]:
            self._stamp(m["encoder"].header.stamp, K)
            m["encoder"].position = [r.position_m]
            self.pub_encoder.publish(m["encoder"])
        if live[3]:
            m["counts"].data = r.encoder_counts
            self.pub_counts.publish(m["counts"])
        if live[4]:
            m["stim"].data = stim
            self.pub_stim.publish(m["stim"])

        if running:
            nan = math.nan
            row = (K, self._trial, k, k / 1000.0, stim, r.encoder_counts,  # t_k = k / 1000 Hz
                   nan if r.force_N is None else r.force_N,
                   nan if r.force_raw is None else r.force_raw,
                   self._phase_code[s.phase.value], 1.0 if s.lifted_off else 0.0)
            self._batch.extend(row)
            if self.publish_states:
                self._batch.extend((s.q, s.l_ce_m, s.l_m_m, s.v_m_m_per_s, s.f_mtc_N, s.height_m))
            self._batch_rows += 1
            last = k == self._plan.n_samples - 1
            if self._batch_rows >= self.batch_size or last:
                self._flush_batch()
            if last:
                self._finish_trial("done")
        if K % _STATE_EVERY == 0:
            self._publish_state()
        rig.step(stim)
        self._k_device = K + 1
        self._ticks += 1

    def _begin_trial(self) -> None:
        self._pending_start = False
        plan = self._next_plan
        self._rig.reset()
        self._k0 = 0
        self._k_device0 = self._k_device
        self._trial += 1
        self._plan = plan
        self._plan_stim = plan.stim_array()
        self._release_k = plan.release_tick if self._rig.mode is Mode.QUICK_RELEASE else None
        self._noise_seed = noise_seed_for(self._p("seed"), self._trial)
        self._instr.reseed(self._noise_seed)
        self._stim = 0.0
        self._events = []
        self._events_dropped = 0
        self._status = "running"
        self._last_phase, self._last_lifted = self._rig.phase, self._rig.lifted_off
        self._event("start")
        self._publish_state()

    def _finish_trial(self, status: str) -> None:
        if self._batch_rows:
            self._flush_batch()
        self._status = status
        self._stim = 0.0
        self._event(status)
        self._publish_state()
        self._publish_diagnostics()

    def _flush_batch(self) -> None:
        msg = self._msgs["samples"]
        msg.layout.dim[0].size = self._batch_rows
        msg.layout.dim[0].stride = len(self._batch)
        msg.data = self._batch
        self.pub_samples.publish(msg)
        self._samples_published += self._batch_rows
        self._batches_published += 1
        self._batch = array.array("d")
        self._batch_rows = 0

    def _event(self, what: str, **info) -> None:
        if self._status != "running" and what not in ("done", "aborted"):
            return  # events are a trial's timeline
        if len(self._events) >= _MAX_EVENTS:
            self._events_dropped += 1
            return
        self._events.append({"k": self._rig.k - self._k0, "event": what, **info})

    def _check_phase(self) -> None:
        rig = self._rig
        ph, lifted = rig.phase, rig.lifted_off
        if ph is not self._last_phase:
            what = {"held": "hold", "free": "release" if self._last_phase.value == "held" else "free",
                    "resting": "landing" if self._last_phase.value == "free" else "rest"}.get(
                ph.value, ph.value)
            self._event(what, phase=ph.value)
        if lifted and not self._last_lifted:
            self._event("lift_off", lift_off_time_s=rig.lift_off_time_s)
        changed = ph is not self._last_phase or lifted != self._last_lifted
        self._last_phase, self._last_lifted = ph, lifted
        if changed:
            self._publish_state()

    # ---------------------------------------------------------------------- outputs --
    def _make_messages(self) -> dict:
        T = self._c.msg_type
        m = {"force": T("geometry_msgs/msg/WrenchStamped")(),
             "force_raw": T("std_msgs/msg/Int32")(),
             "encoder": T("sensor_msgs/msg/JointState")(),
             "counts": T("std_msgs/msg/Int32")(),
             "stim": T("std_msgs/msg/Float64")(),
             "clock": T("rosgraph_msgs/msg/Clock")(),
             "samples": T("std_msgs/msg/Float64MultiArray")()}
        m["force"].header.frame_id = "force_transducer"
        m["encoder"].header.frame_id = "reel"
        m["encoder"].name = ["load"]
        Dim = T("std_msgs/msg/MultiArrayDimension")
        m["samples"].layout.dim = [Dim(label="sample", size=0, stride=0),
                                   Dim(label=",".join(self.columns), size=len(self.columns),
                                       stride=len(self.columns))]
        return m

    def state(self) -> dict:
        """The rig/state JSON object (format hill-rig-state/1)."""
        with self._lock:
            return self._state_locked()

    def _state_locked(self) -> dict:
        rig = self._rig
        plan = self._plan if self._plan is not None else None
        rel = rig.release_time_s
        inst = self.config.instruments
        lift_k = None
        for e in self._events:
            if e["event"] == "lift_off":
                lift_k = e["k"]
                break
        return {
            "format": "hill-rig-state/1",
            "status": self._status,
            "trial": self._trial,
            "k": rig.k - self._k0,
            "k_device": self._k_device,
            "k_device0": self._k_device0,
            "epoch_ns": self._epoch_ns,
            "stamp_s": (self._epoch_ns + self._k_device * 1_000_000) * 1e-9,
            "mode": rig.mode.value,
            "load_kg": rig.load_kg,
            "length_m": rig.length_m,
            "variant": rig.variant.value,
            "extensions": {"coulomb_friction_N": rig.extensions.coulomb_friction_N,
                           "series_compliance_m_per_N": rig.extensions.series_compliance_m_per_N,
                           "activation": rig.extensions.activation.value},
            "phase": rig.phase.value,
            "held": rig.held,
            "lifted_off": rig.lifted_off,
            "stim": self._stim,
            "plan": None if plan is None else plan_dict(plan),
            "release_time_s": rel,
            "lift_off_time_s": rig.lift_off_time_s,
            "lift_off_k": lift_k,
            "events": list(self._events),
            "events_dropped": self._events_dropped,
            "realtime_factor": self.realtime_factor,
            "columns": list(self.columns),
            "config": {"params_file": self.params_file, "seed": self._p("seed"),
                       "noise_seed": self._noise_seed, "l_m0_m": self.config.rig.l_m0_m,
                       "g_m_per_s2": self.config.rig.g_m_per_s2,
                       "instruments": dataclasses.asdict(inst)},
        }

    def _publish_state(self) -> None:
        msg = self._c.msg_type("std_msgs/msg/String")(data=json.dumps(self.state()))
        self.pub_state.publish(msg)

    def diagnostics(self, window: bool = False) -> dict:
        """Loop statistics (also the values of the /diagnostics status). ``window``: add
        the lateness statistics since the previous call with window=True (the 1 Hz
        /diagnostics): ticks_window, late_ticks_window, lateness_max_window_s and the
        window's histogram lateness_hist_window_us (JSON {microseconds: ticks}, 1 us bins,
        the last bin holds everything >= 20 ms), so a benchmark can leave out start-up."""
        with self._lock:
            n = self._paced_ticks
            hist = list(self._hist)
            wall = (time.monotonic_ns() - self._wall_t0) * 1e-9 if self._wall_t0 else 0.0

            def pct(p: float) -> float:
                if n == 0:
                    return math.nan
                target, acc = p * n, 0
                for us, c in enumerate(hist):
                    acc += c
                    if acc >= target:
                        return us * 1e-6
                return _HIST_US * 1e-6
            extra = {}
            if window:
                prev = self._win_hist
                win = {us: c - p for us, (c, p) in enumerate(zip(hist, prev)) if c != p}
                extra = {"ticks_window": sum(win.values()),
                         "late_ticks_window": sum(c for us, c in win.items() if us >= 1000),
                         "lateness_max_window_s": self._win_max_s,
                         "lateness_hist_window_us": json.dumps(win, separators=(",", ":"))}
                self._win_hist = hist
                self._win_max_s = 0.0
            return {**extra, 
                "ticks": self._ticks,
                "k_device": self._k_device,
                "late_ticks": self._late_ticks,
                "lateness_p50_s": pct(0.50),
                "lateness_p99_s": pct(0.99),
                "lateness_max_s": self._late_max_s if n else math.nan,
                "achieved_rate_hz": self._ticks / wall if wall > 0 else math.nan,
                "realtime_factor": self.realtime_factor,
                "stim_rejected": self._stim_rejected,
                "stim_clamped": self._stim_clamped,
                "commands_rejected": self._commands_rejected,
                "params_rejected": self._params_rejected,
                "samples_published": self._samples_published,
                "batches_published": self._batches_published,
                "loop_errors": self._loop_errors,
                "trial": self._trial,
                "status": self._status,
            }

    def _publish_diagnostics(self) -> None:
        T = self._c.msg_type
        d = self.diagnostics(window=True)
        st = T("diagnostic_msgs/msg/DiagnosticStatus")()
        st.name = "rig: device loop"
        st.hardware_id = "hill_rig_ros virtual rig"
        problems = []
        if d["late_ticks"]:
            problems.append(f"{d['late_ticks']} late ticks")
        if d["loop_errors"]:
            problems.append(f"{d['loop_errors']} loop errors")
        rejected = d["stim_rejected"] + d["commands_rejected"] + d["params_rejected"]
        if rejected:
            problems.append(f"{rejected} rejected inputs")
        st.level = st.WARN if problems else st.OK
        if d["loop_errors"]:
            st.level = st.ERROR
        st.message = "; ".join(problems) or "ok"
        KV = T("diagnostic_msgs/msg/KeyValue")
        st.values = [KV(key=k, value=repr(v) if isinstance(v, float) else str(v))
                     for k, v in d.items()]
        msg = T("diagnostic_msgs/msg/DiagnosticArray")()
        self._stamp(msg.header.stamp, self._k_device)
        msg.status = [st]
        self.pub_diag.publish(msg)


def _executor_priority(node: RigNode) -> None:
    """With rt_priority > 1 in real time, the executor thread runs SCHED_FIFO one below
    the device loop: it must not be preempted by ordinary processes while it holds the GIL."""
    prio = int(node.get_parameter("rt_priority").value)
    if prio > 1 and node.realtime_factor > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio - 1))
        except (PermissionError, OSError):
            pass


def main(args=None) -> int:
    """``rig_node`` / ``ros2 run hill_rig_ros rig_node [--ros-args -p mode:=isometric ...]``."""
    return spin_node("rig_node", RigNode, args=args, before_spin=_executor_priority)


if __name__ == "__main__":
    sys.exit(main())
