"""The rig as a device, without ROS: the state machine of a trial on 1 ms device ticks
(Günther, Schmitt & Wank 2007, Sect. 2.1; issue 7).

:class:`Device` owns the core (``model.Rig``, one 1 ms step per tick) and the
instruments (``instruments.InstrumentSet``, scalar path): pending start, tick offsets
(``k_device`` vs the trial's ``k``), the plan's stimulation edges and release on their
exact tick, the event timeline, phase tracking, the state JSON (format hill-rig-state/1)
and the counters of the diagnostics. Its rows of the sample record follow the
contract's ``sample_columns`` (msg_defs/interfaces.yaml). What it produces goes to an
:class:`~hill_rig_ros.device_api.Outputs` object (the ROS node publishes it); commands
(:class:`~hill_rig_ros.device_api.DeviceLike`) arrive as method calls from any thread
and take effect at the next tick. The ticks are paced by
:class:`~hill_rig_ros.device_pacer.Pacer` in a thread of their own. Nothing here imports
rclpy.
"""
from __future__ import annotations

import array
import dataclasses
import math
import threading
from typing import Callable

from .contract import contract
from .device_api import Outputs, Setup
from .device_pacer import Pacer
from .instruments import InstrumentSet
from .model import Mode, Rig
from .protocol import extensions_dict, noise_seed_for, parameter_file_ref, plan_dict

__all__ = ["Device", "ROW_COLUMNS", "STATE_ROW_COLUMNS"]

STATE_EVERY = 100        # heartbeat of the state, device ticks
MAX_EVENTS = 200
#: The columns of a row the device writes per sample, and the true states it appends
#: with ``publish_states``: the contract's sample_columns and state_columns.
ROW_COLUMNS = ("k_device", "trial", "k", "time_s", "stim", "encoder_counts", "force_N",
               "force_raw", "phase", "lifted_off")
STATE_ROW_COLUMNS = ("q", "l_ce_m", "l_m_m", "v_m_m_per_s", "f_mtc_N", "height_m")


class Device:
    """One virtual rig on device ticks (see module docstring); a
    :class:`~hill_rig_ros.device_api.DeviceLike`.

    ``columns``: the sample record's columns (the contract's sample columns, plus the
    true model states when ``publish_states``). Commands (:meth:`start_trial`,
    :meth:`reset`, :meth:`trigger`, :meth:`set_stim`, :meth:`replace_rig`) are
    thread-safe and act at the next tick. ``realtime_factor``, ``rt_priority`` and
    ``pause_between_trials`` go to the :class:`~hill_rig_ros.device_pacer.Pacer`."""

    def __init__(self, config, setup: Setup, rig: Rig, outputs: Outputs, *, seed: int = 0,
                 realtime_factor: float = 1.0, publish_states: bool = False,
                 batch_size: int = 50, pause_between_trials: bool = True,
                 rt_priority: int = 0):
        c = contract()
        if c.sample_columns != ROW_COLUMNS or c.state_columns != STATE_ROW_COLUMNS:
            raise ValueError(f"{c.source}: sample_columns {list(c.sample_columns)} and "
                             f"state_columns {list(c.state_columns)}; the device writes "
                             f"{list(ROW_COLUMNS)} and {list(STATE_ROW_COLUMNS)}")
        self.config = config
        self.setup = setup
        self.rig = rig
        self.out = outputs
        self.columns = c.sample_columns + (c.state_columns if publish_states else ())
        self.phase_code = dict(c.phase_codes)
        self.seed = int(seed)
        self.realtime_factor = float(realtime_factor)
        self.publish_states = bool(publish_states)
        self.batch_size = int(batch_size)
        self.params_ref = parameter_file_ref(config)  # name and content hash, no path
        self.instruments = InstrumentSet.from_parameters(config.instruments, rig.mode,
                                                         noise_seed_for(self.seed, 0))
        self.lock = threading.Condition(threading.RLock())
        self.k_device = 0
        self.stim = 0.0
        self.trial = 0
        self.status = "idle"
        self.plan = None
        self._next_plan = None
        self._plan_stim = None
        self._release_k = None
        self._k0 = 0              # rig.k at trial start (0: start_trial resets)
        self.k_device0 = None     # device tick of the current / last trial's sample 0
        self.events: list[dict] = []
        self.events_dropped = 0
        self.noise_seed = None
        self.protocol_trial = None          # index in its protocol of the current / last trial
        self._next_protocol_trial = None
        self.pending_start = False
        self._last_phase = rig.phase
        self._last_lifted = rig.lifted_off
        self._batch = array.array("d")
        self._batch_rows = 0
        self.counters = dict.fromkeys(("ticks", "stim_rejected", "stim_clamped",
                                       "commands_rejected", "params_rejected",
                                       "samples_published", "batches_published",
                                       "loop_errors"), 0)
        self.pacer = Pacer(self, realtime_factor=realtime_factor, rt_priority=rt_priority,
                           pause_while_idle=pause_between_trials, log=outputs.on_log)

    @property
    def epoch_ns(self) -> int:
        """Device clock epoch (ns): tick k_device is stamped epoch_ns + k_device * 1 ms."""
        return self.pacer.epoch_ns

    # ------------------------------------------------------------------ commands --
    @property
    def busy(self) -> int | None:
        """The trial number that runs or is about to start, else None."""
        with self.lock:
            if self.status == "running" or self.pending_start:
                return self.trial + (1 if self.pending_start else 0)
            return None

    def count(self, key: str) -> None:
        with self.lock:
            self.counters[key] += 1

    def set_stim(self, v: float, clamp: bool) -> str | None:
        """Apply live STIM ``v`` from the next tick; returns the reason text when it was
        rejected or clamped (counted), else None."""
        with self.lock:
            if not math.isfinite(v):
                self.counters["stim_rejected"] += 1
                return f"stimulation {v!r} rejected: not finite (kept {self.stim:g})"
            note = None
            if not 0.0 <= v <= 1.0:
                if not clamp:
                    self.counters["stim_rejected"] += 1
                    return f"stimulation {v!r} rejected: out of [0, 1] (kept {self.stim:g})"
                self.counters["stim_clamped"] += 1
                c = min(max(v, 0.0), 1.0)
                note = f"stimulation {v!r} out of [0, 1]: clamped to {c:g}"
                v = c
            if v != self.stim:
                self._event("stim", level=v)
            self.stim = float(v)
            return note

    def trigger(self, hold: bool) -> tuple[bool, str]:
        """Hold (electromagnet on) or release the load; (success, message)."""
        with self.lock:
            rig = self.rig
            try:
                if hold:
                    if rig.mode is Mode.ISOMETRIC:
                        msg = "isometric mode: the MTC is always clamped"
                    elif rig.held:
                        msg = "already held"
                    else:
                        rig.hold()
                        msg = f"held at height {rig.sample.height_m:.6f} m"
                else:
                    rig.release()
                    msg = f"released at trial time {rig.t_s:.3f} s"
                ok = True
            except ValueError as exc:
                ok, msg = False, str(exc)
                self.counters["commands_rejected"] += 1
            self._check_phase()
            return ok, msg

    def reset(self) -> str:
        """Back to the start state; aborts a running trial. Returns the answer text."""
        with self.lock:
            aborted = self.status == "running" or self.pending_start
            self.pending_start = False
            if self.status == "running":
                self._finish_trial("aborted")
            elif self.status == "starting":
                self.status = "idle"
            self.rig.reset()
            self._k0 = 0
            self.stim = 0.0
            self._last_phase, self._last_lifted = self.rig.phase, self.rig.lifted_off
            self.publish_state()
            return (("trial aborted; " if aborted else "") + "reset to the start state "
                    f"({self.rig.mode.value}, l_m = {self.rig.length_m:.6f} m)")

    def start_trial(self, plan, protocol_trial: int | None = None) -> tuple[bool, str]:
        """Run ``plan`` (a TrialPlan on the tick grid) from the next tick.

        ``protocol_trial``: the trial's index in its protocol (1, 2, ...); its noise seed
        is ``noise_seed_for(seed, protocol_trial)``, so a trial re-run or recorded after
        a resume gets the noise of an uninterrupted run. None: the command carries no
        index; the device logs that and seeds by its own trial id instead (the n-th
        trial since the device started), the rule a fresh rig running a protocol from
        its first trial agrees with."""
        if protocol_trial is not None and (isinstance(protocol_trial, bool)
                                           or not isinstance(protocol_trial, int)
                                           or protocol_trial < 1):
            raise ValueError(f"protocol_trial = {protocol_trial!r}; allowed: an integer "
                             ">= 1 or None")
        with self.lock:
            if self.status == "running" or self.pending_start:
                ok = False
                msg = (f"trial {self.trial + (1 if self.pending_start else 0)} "
                       "is running; call ~/reset to abort it first")
            elif plan.release_s is not None and self.rig.mode is not Mode.QUICK_RELEASE:
                ok = False
                msg = (f"plan.release_s = {plan.release_s:g} s: a timed release needs "
                       f"quick_release mode, the rig is in {self.rig.mode.value} mode "
                       "(set plan.release_s = -1)")
            else:
                self._next_plan = plan
                self._next_protocol_trial = protocol_trial
                self.pending_start = True
                self.status = "starting"
                ok = True
                msg = f"trial {self.trial + 1} starts at the next tick: {plan.n_samples} samples"
                self.lock.notify_all()
            if not ok:
                self.counters["commands_rejected"] += 1
        if ok and protocol_trial is None:
            n = self.trial + 1
            self.out.on_log("info", f"trial {n} carries no protocol trial index "
                            f"(plan.protocol_trial = 0): its noise seed comes from the rig's "
                            f"trial id, {noise_seed_for(self.seed, n)}; a re-run of it gets "
                            "other noise")
        return ok, msg

    def replace_rig(self, setup: Setup, rig: Rig) -> None:
        """Run ``rig`` (built from ``setup``) from the next tick; a trial ends as idle."""
        with self.lock:
            self.setup, self.rig = setup, rig
            self.instruments = InstrumentSet.from_parameters(self.config.instruments,
                                                             rig.mode, self.noise_seed)
            self.stim = 0.0
            self.status = "idle" if self.status == "running" else self.status
            self._last_phase, self._last_lifted = rig.phase, rig.lifted_off
            self.publish_state()

    # ------------------------------------------------------------------ the loop --
    def start(self) -> None:
        self.pacer.start()

    def stop(self) -> None:
        self.pacer.stop()

    def idle(self) -> bool:
        """No trial runs or is about to start (the pacer may stop the clock)."""
        return self.status != "running" and not self.pending_start

    def tick_failed(self, exc: Exception) -> None:
        """A tick raised: abort the trial, reset the rig, keep ticking (lock held)."""
        self.counters["loop_errors"] += 1
        self.out.on_log("error", f"device loop error at k_device {self.k_device}: "
                        f"{exc!r}; trial aborted, rig reset")
        if self.status == "running":
            self._finish_trial("aborted")
        self.rig.reset()
        self.k_device += 1

    def tick(self) -> None:
        """One device tick (the pacer calls it with the lock held): plan events at sample
        k, the readings of sample k with the STIM applied from t_k, then the core
        advances 1 ms with it."""
        rig = self.rig
        K = self.k_device
        if self.pending_start:
            self._begin_trial()
        running = self.status == "running"
        k = rig.k - self._k0
        if running:
            plan_stim = self._plan_stim
            if k < len(plan_stim) and (k == 0 or plan_stim[k] != plan_stim[k - 1]):
                self.stim = float(plan_stim[k])  # plan edge: overrides live STIM until next
            if k == self._release_k:
                try:
                    rig.release()
                except ValueError as exc:  # e.g. released live before: nothing held
                    self._event("release_refused", reason=str(exc))
        self._check_phase()
        s = rig.sample
        stim = self.stim
        r = self.instruments.read(s.height_m, s.f_mtc_N)
        self.out.on_tick(K, r, stim)
        if running:
            nan = math.nan
            self._batch.extend((K, self.trial, k, k / 1000.0, stim, r.encoder_counts,
                                nan if r.force_N is None else r.force_N,
                                nan if r.force_raw is None else r.force_raw,
                                self.phase_code[s.phase.value], 1.0 if s.lifted_off else 0.0))
            if self.publish_states:
                self._batch.extend((s.q, s.l_ce_m, s.l_m_m, s.v_m_m_per_s, s.f_mtc_N, s.height_m))
            self._batch_rows += 1
            last = k == self.plan.n_samples - 1
            if self._batch_rows >= self.batch_size or last:
                self._flush_batch()
            if last:
                self._finish_trial("done")
        if K % STATE_EVERY == 0:
            self.publish_state()
        rig.step(stim)
        self.k_device = K + 1
        self.counters["ticks"] += 1

    def _begin_trial(self) -> None:
        self.pending_start = False
        plan = self._next_plan
        self.rig.reset()
        self._k0 = 0
        self.k_device0 = self.k_device
        self.trial += 1
        self.plan = plan
        self._plan_stim = plan.stim_array()
        self._release_k = plan.release_tick if self.rig.mode is Mode.QUICK_RELEASE else None
        self.protocol_trial = self._next_protocol_trial
        self.noise_seed = noise_seed_for(self.seed, self.trial if self.protocol_trial is None
                                         else self.protocol_trial)
        self.instruments.reseed(self.noise_seed)
        self.stim = 0.0
        self.events = []
        self.events_dropped = 0
        self.status = "running"
        self._last_phase, self._last_lifted = self.rig.phase, self.rig.lifted_off
        self._event("start")
        self.publish_state()

    def _finish_trial(self, status: str) -> None:
        if self._batch_rows:
            self._flush_batch()
        self.status = status
        self.stim = 0.0
        self._event(status)
        self.publish_state()
        self.out.on_trial_end()

    def _flush_batch(self) -> None:
        self.out.on_batch(self._batch, self._batch_rows)
        self.counters["samples_published"] += self._batch_rows
        self.counters["batches_published"] += 1
        self._batch = array.array("d")
        self._batch_rows = 0

    def _event(self, what: str, **info) -> None:
        if self.status != "running" and what not in ("done", "aborted"):
            return  # events are a trial's timeline
        if len(self.events) >= MAX_EVENTS:
            self.events_dropped += 1
            return
        self.events.append({"k": self.rig.k - self._k0, "event": what, **info})

    def _check_phase(self) -> None:
        rig = self.rig
        ph, lifted = rig.phase, rig.lifted_off
        if ph is not self._last_phase:
            what = {"held": "hold",
                    "free": "release" if self._last_phase.value == "held" else "free",
                    "resting": "landing" if self._last_phase.value == "free" else "rest"
                    }.get(ph.value, ph.value)
            self._event(what, phase=ph.value)
        if lifted and not self._last_lifted:
            self._event("lift_off", lift_off_time_s=rig.lift_off_time_s)
        changed = ph is not self._last_phase or lifted != self._last_lifted
        self._last_phase, self._last_lifted = ph, lifted
        if changed:
            self.publish_state()

    # ------------------------------------------------------------------- outputs --
    def publish_state(self) -> None:
        with self.lock:
            self.out.on_state(self.state())

    def state(self) -> dict:
        """The state JSON object (format hill-rig-state/1)."""
        with self.lock:
            rig = self.rig
            plan = self.plan
            lift_k = next((e["k"] for e in self.events if e["event"] == "lift_off"), None)
            return {
                "format": "hill-rig-state/1",
                "status": self.status,
                "trial": self.trial,
                "k": rig.k - self._k0,
                "k_device": self.k_device,
                "k_device0": self.k_device0,
                "epoch_ns": self.epoch_ns,
                "stamp_s": (self.epoch_ns + self.k_device * 1_000_000) * 1e-9,
                "mode": rig.mode.value,
                "load_kg": rig.load_kg,
                "length_m": rig.length_m,
                "variant": rig.variant.value,
                "extensions": extensions_dict(rig.extensions),
                "phase": rig.phase.value,
                "held": rig.held,
                "lifted_off": rig.lifted_off,
                "stim": self.stim,
                "plan": None if plan is None else plan_dict(plan),
                "protocol_trial": self.protocol_trial,
                "release_time_s": rig.release_time_s,
                "lift_off_time_s": rig.lift_off_time_s,
                "lift_off_k": lift_k,
                "events": list(self.events),
                "events_dropped": self.events_dropped,
                "realtime_factor": self.realtime_factor,
                "columns": list(self.columns),
                "config": {"params_file": self.params_ref["parameter_file"],
                           "params_sha256": self.params_ref["parameter_file_sha256"],
                           "seed": self.seed,
                           "noise_seed": self.noise_seed, "l_m0_m": self.config.rig.l_m0_m,
                           "g_m_per_s2": self.config.rig.g_m_per_s2,
                           "instruments": dataclasses.asdict(self.config.instruments)},
            }

    def diagnostics(self, window: bool = False, extra: Callable[[], dict] | None = None) -> dict:
        """Loop statistics (the values of the /diagnostics status). ``window``: add the
        lateness statistics since the previous call with window=True: ticks_window,
        late_ticks_window, lateness_max_window_s and that window's histogram
        lateness_hist_window_us (JSON {microseconds: ticks}, 1 us bins, the last bin
        holds everything >= 20 ms), so a benchmark can leave out start-up. The lock is
        held only to copy the counts."""
        pacer = self.pacer
        with self.lock:
            snap = pacer.lateness.snapshot(window)
            counters = dict(self.counters)
            k_device, trial, status = self.k_device, self.trial, self.status
            wall = pacer.run_time_s()
            gc_info = dict(pacer.gc)
        lat = pacer.lateness.summarise(snap, window)
        out = {k: lat.pop(k) for k in ("ticks_window", "late_ticks_window",
                                       "lateness_max_window_s", "lateness_hist_window_us")
               if k in lat}
        out.update({
            "ticks": counters["ticks"],
            "k_device": k_device,
            **lat,
            "achieved_rate_hz": counters["ticks"] / wall if wall > 0 else math.nan,
            "realtime_factor": self.realtime_factor,
            **{k: counters[k] for k in ("stim_rejected", "stim_clamped", "commands_rejected",
                                        "params_rejected", "samples_published",
                                        "batches_published", "loop_errors")},
            "gc_collections": gc_info["collections"],
            "gc_pause_max_s": gc_info["pause_max_s"],
            "trial": trial,
            "status": status,
        })
        if extra is not None:
            out.update(extra())
        return out
