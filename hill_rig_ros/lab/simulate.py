"""Model predictions of the measured signals, through the core's batch simulator.

Trials of the same condition (mode, load, length, timing, transducer) have the same
model prediction; the paper's protocol repeats every load twice, so each distinct
condition is simulated once per parameter set. The model's "measurement" is what the
instruments would read without noise: the load height (m, + up) for the encoder, the
MTC tension (N) for the transducer in isometric mode, with the transducer compliance
recorded in the trial's metadata (it is part of the rig mechanics).

Simulations run in worker processes (one job = one parameter set over its conditions).
The answer must not depend on how busy the machine is, so no wall-clock limit ever
changes a prediction: the deterministic guard is the core's own step limit (an
integration that would crawl raises after a fixed number of steps and is a failed
prediction, whatever the load). Wall-clock deadlines only protect against a hung
worker: a job that overruns is re-run, condition by condition, and a simulation that
overruns again is computed in this process without a deadline - the same result, later.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..model import Mode, simulate_trial
from .data import Condition, LabTrial
from .mechanisms import ModelSpec

__all__ = ["Condition", "Prediction", "Predictor", "conditions_of", "simulate_condition"]


@dataclass
class Prediction:
    """Noise-free model measurement of one condition (arrays per 1 ms sample)."""
    ok: bool
    time_s: np.ndarray
    height_m: np.ndarray
    force_N: np.ndarray
    lift_off_time_s: float | None = None
    error: str = ""
    load_velocity_m_per_s: np.ndarray | None = None

    @property
    def velocity_m_per_s(self) -> np.ndarray:
        """Load velocity (m/s, + up): the core's -dl_m/dt where the path has no series
        compliance (then the load moves with the MTC end), else central differences of
        the height."""
        if self.load_velocity_m_per_s is not None:
            return self.load_velocity_m_per_s
        return np.gradient(self.height_m, self.time_s) if self.height_m.size > 1 else np.zeros(1)

    def measured(self, mode: str) -> np.ndarray:
        return self.force_N if mode == "isometric" else self.height_m


def conditions_of(trials: Sequence[LabTrial]) -> tuple[list[Condition], list[int]]:
    """Distinct conditions and, per trial, the index of its condition. A repeated quick
    release is a condition of its own (``Condition.repeat``): its F_max factor is simulated
    per trial (``identify.FitProblem.fmax_centre``)."""
    conds: list[Condition] = []
    index: dict[Condition, int] = {}
    of_trial = []
    for t in trials:
        c = t.condition
        if c.mode == "quick_release":
            while c in index:
                c = dataclasses.replace(c, repeat=c.repeat + 1)
        if c not in index:
            index[c] = len(conds)
            conds.append(c)
        of_trial.append(index[c])
    return conds, of_trial


def _samples_read(observations, of_observation: Sequence[int], n_conditions: int) -> list[np.ndarray | None]:
    """Per condition, the samples of its prediction that its observations read
    (``prediction_samples``; the union over the observations of the condition), or None
    when one of them reads the whole prediction."""
    out: list = [np.zeros(0, dtype=np.int64) for _ in range(n_conditions)]
    for o, ci in zip(observations, of_observation):
        idx = o.prediction_samples
        out[ci] = None if idx is None or out[ci] is None else np.union1d(out[ci], idx).astype(np.int64)
    return out


def simulate_condition(spec: ModelSpec, cond: Condition, index: int | None = None,
                       samples: np.ndarray | None = None) -> Prediction:
    """One condition (the Predictor's condition ``index``) through the core, with the lab's
    nuisances applied: the extra moving mass is added to the load; the condition's F_max
    factor (``Nuisance.fmax_factors``) scales F_max; the electromechanical delay moves the
    stimulation (onset and end) later by the delay, in every mode. The recorded events stay
    where they were: a quick release is a mechanical event at its recorded time, and a
    light load that the passive force lifts before the stimulation moves from t = 0
    whatever the delay (a shifted copy of the prediction would move that too). A delay
    between ticks gives the onset interval its duty fraction (``TrialPlan.stim_array``),
    so the prediction is continuous in the delay for the optimiser's finite differences.
    ``samples``: only these samples are read (``simulate_trial``; NaN elsewhere)."""
    nui = spec.nuisance
    if nui.delay_s > 0.0:
        cond = dataclasses.replace(cond, stim_on_s=cond.stim_on_s + nui.delay_s)
    cfg = spec.config
    if cond.mode == "isometric" and cond.transducer_compliance_m_per_N is not None and \
            cfg.instruments.transducer_compliance_m_per_N != cond.transducer_compliance_m_per_N:
        cfg = dataclasses.replace(cfg, instruments=dataclasses.replace(
            cfg.instruments, transducer_compliance_m_per_N=cond.transducer_compliance_m_per_N))
    factor = dict(nui.fmax_factors).get(index, 1.0) if nui.fmax_factors else 1.0
    if factor != 1.0:
        cfg = dataclasses.replace(cfg, muscle=dataclasses.replace(cfg.muscle, F_max_N=cfg.muscle.F_max_N * factor))
    load = cond.load_kg
    if load is not None and nui.extra_moving_mass_kg:
        load = load + nui.extra_moving_mass_kg
    try:
        r = simulate_trial(cfg, Mode(cond.mode), cond.plan, load_kg=load, length_m=cond.length_m,
                           variant=spec.variant, extensions=spec.extensions, samples=samples)
    except Exception as exc:  # noqa: BLE001 - any failure of one parameter set is a failed prediction
        # ValueError / ConfigError: parameters the core rejects (e.g. L_PEE0 >= 1 + dW_des);
        # RuntimeError: an integration the core stopped after its step limit (stiff corner);
        # anything else is a core bug, reported in Prediction.error instead of killing a long fit
        n = int(round(cond.duration_s * 1000.0))
        z = np.full(n, np.nan)
        return Prediction(False, np.arange(n) * 1e-3, z, z, None, f"{type(exc).__name__}: {exc}")
    h, f = r.height_m, r.f_mtc_N
    read = slice(None) if samples is None else np.minimum(samples, h.size - 1)
    if not (np.all(np.isfinite(h[read])) and np.all(np.isfinite(f[read]))):
        return Prediction(False, r.time_s, h, f, None, "non-finite model output")
    v = None
    if cond.mode != "isometric" and spec.extensions.series_compliance_m_per_N == 0.0:
        v = -np.asarray(r.v_m_m_per_s, float)
    if cond.mode != "isometric" and nui.encoder_scale != 1.0:
        # what the encoder reads of the true motion (the mechanics stay the true ones)
        h = h * nui.encoder_scale
        v = None if v is None else v * nui.encoder_scale
    return Prediction(True, r.time_s, h, f, r.lift_off_time_s, load_velocity_m_per_s=v)


#: stall deadlines of a worker job (s): job + per simulation; they never change a result
PER_SIM_TIMEOUT_S = 5.0
JOB_TIMEOUT_S = 10.0

#: conditions per worker job (trades IPC overhead against the cost of a stalled job)
JOB_SIZE = 8


#: how often an idle worker looks whether the process that started it is still there (s)
PARENT_CHECK_S = 1.0


def lean_reply(pred: Prediction, mode: str, samples: np.ndarray | None):
    """What a worker sends back for a Jacobian column: ``pred`` itself when ``samples`` is
    None (the observation reads the whole prediction), else only the values of its
    measured channel (``Prediction.measured``) at ``samples``, clipped to the record as
    the observations read it (the parent knows the samples): an eighth of the bytes of an
    isometric trial's four traces. The worker simulates only those samples
    (``simulate_condition``'s ``samples``)."""
    if samples is None or not pred.ok:
        return pred
    m = pred.measured(mode)
    return m.size, m[np.minimum(samples, m.size - 1)], pred.lift_off_time_s


def from_lean_reply(item, mode: str, samples: np.ndarray | None) -> Prediction:
    """The Prediction of a ``lean_reply`` (same ``mode`` and ``samples``): the measured
    channel's values at the sent samples, NaN at every other sample and in every other
    trace (nothing but the observations' ``model_minus_data`` may read it)."""
    if isinstance(item, Prediction):
        return item
    n, values, lift_off = item
    nan = np.full(n, np.nan)
    measured = nan.copy()
    measured[np.minimum(samples, n - 1)] = values
    iso = mode == "isometric"
    return Prediction(True, np.arange(n) / 1000.0, nan if iso else measured, measured if iso else nan, lift_off)


def _worker_main(conn, conditions, samples) -> None:
    """Worker process: simulate (job id, spec, condition indices) jobs until told to stop,
    or until the process that started it has gone (killed, crashed): its pipe need not
    close then, since every process forked later (another worker, a child of the lab's
    host) holds a copy of the other end, so the worker watches its parent id instead."""
    parent = os.getppid()
    while True:
        while not conn.poll(PARENT_CHECK_S):
            if os.getppid() != parent:
                return
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        job, spec, cis, is_lean = msg
        if is_lean:
            out = [(ci, lean_reply(simulate_condition(spec, conditions[ci], ci, samples[ci]),
                                   conditions[ci].mode, samples[ci])) for ci in cis]
        else:
            out = [(ci, simulate_condition(spec, conditions[ci], ci)) for ci in cis]
        conn.send((job, out))


class _Worker:
    def __init__(self, ctx, conditions, samples):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, conditions, samples), daemon=True)
        self.proc.start()
        child.close()
        self.job = None          # (job id, spec, condition indices, deadline)

    def kill(self) -> None:
        try:
            self.proc.kill()
            self.proc.join(1.0)
        except Exception:  # noqa: BLE001
            pass
        self.conn.close()

    def stop(self) -> None:
        try:
            self.conn.send(None)
            self.proc.join(2.0)
        except Exception:  # noqa: BLE001
            pass
        if self.proc.is_alive():
            self.kill()


class Predictor:
    """Predicts the conditions of a dataset for parameter sets, in parallel worker processes.

    ``workers`` processes (default: the CPU count, at most 4; 0 = simulate in this
    process, no time limit). Each job is one parameter set over a list of conditions.
    A job that takes longer than ``job_timeout_s`` + ``per_sim_timeout_s`` per
    simulation has its worker killed and restarted; its conditions are then re-run one
    by one, and a single simulation that again exceeds ``per_sim_timeout_s`` is
    computed in this process without a deadline (a wall-clock limit must never change a
    result; the core's step limit is the deterministic guard against crawling
    integrations). ``n_simulations`` counts the core calls, ``n_timeouts`` the
    simulations moved to this process after a stall (a timing figure, not a result).
    """

    def __init__(self, trials: Sequence[LabTrial], workers: int | None = None,
                 per_sim_timeout_s: float | None = None, job_timeout_s: float | None = None):
        self.trials = list(trials)
        self.conditions, self.trial_condition = conditions_of(self.trials)
        self.samples = _samples_read(self.trials, self.trial_condition, len(self.conditions))
        n = workers if workers is not None else (os.cpu_count() or 1)
        self.workers = max(0, min(4, int(n)))
        self.per_sim_timeout_s = float(PER_SIM_TIMEOUT_S if per_sim_timeout_s is None else per_sim_timeout_s)
        self.job_timeout_s = float(JOB_TIMEOUT_S if job_timeout_s is None else job_timeout_s)
        self.n_simulations = 0
        self.n_timeouts = 0
        # the run's error model (error_model.ErrorModel), set by the base fit (search): the
        # weights every fit problem over these observations uses unless it is given its own
        self.error_model = None
        self._pool: list[_Worker] = []
        if self.workers > 0:
            import multiprocessing as mp
            self._ctx = mp.get_context("fork")
            self._warm_up()
            self._pool = [_Worker(self._ctx, self.conditions, self.samples) for _ in range(self.workers)]

    def _warm_up(self) -> None:
        # compile / load the core's kernels once here, so that forked workers inherit them
        from ..model import load_config
        try:
            cfg = load_config()
        except Exception:  # noqa: BLE001 - no default parameter file: workers load themselves
            return
        from .mechanisms import base_spec
        seen = set()
        for c in self.conditions:
            if c.mode in seen:
                continue
            seen.add(c.mode)
            short = Condition(c.mode, c.load_kg, c.length_m, 0.0, 0.01, 1.0,
                              0.005 if c.mode == "quick_release" else None, 0.01, c.transducer_compliance_m_per_N)
            simulate_condition(base_spec(cfg), short)

    def close(self) -> None:
        for w in self._pool:
            w.stop()
        self._pool = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - safety net
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    def conditions_for(self, trial_indices: Sequence[int] | None) -> list[int]:
        if trial_indices is None:
            return list(range(len(self.conditions)))
        return sorted({self.trial_condition[i] for i in trial_indices})

    def _run_jobs(self, jobs: list[tuple[ModelSpec, list[int]]], per_sim: bool, lean: bool = False,
                  job_done: Callable[[int, dict[int, Prediction]], None] | None = None
                  ) -> list[dict[int, Prediction]]:
        """Run (spec, condition indices) jobs on the worker processes with deadlines.

        Two jobs are queued per worker so that it never waits for the parent; the
        deadline runs for the job at the head of a worker's queue from the moment the
        previous one came back. ``job_done(j, predictions)`` is called once per job when
        all its predictions are in (``lean`` ones restored by ``from_lean_reply``).
        """
        from collections import deque
        from multiprocessing.connection import wait
        results: list[dict[int, Prediction]] = [dict() for _ in jobs]
        pending = deque(range(len(jobs)))
        retry: list[tuple[int, int]] = []      # (job, condition) to re-run alone
        queues = {id(w): deque() for w in self._pool}

        def budget(j):
            n = len(jobs[j][1])
            return self.per_sim_timeout_s * n if per_sim else self.job_timeout_s + self.per_sim_timeout_s * n

        deadline: dict[int, float] = {}
        while True:
            for w in self._pool:
                q = queues.setdefault(id(w), deque())
                while len(q) < 2 and pending:
                    j = pending.popleft()
                    w.conn.send((j, jobs[j][0], jobs[j][1], lean))
                    if not q:
                        deadline[id(w)] = time.monotonic() + budget(j)
                    q.append(j)
            busy = [w for w in self._pool if queues[id(w)]]
            if not busy:
                break
            timeout = max(0.0, min(deadline[id(w)] for w in busy) - time.monotonic())
            ready = wait([w.conn for w in busy], timeout=timeout)
            for w in busy:
                q = queues[id(w)]
                failed = False
                if w.conn in ready:
                    try:
                        j, out = w.conn.recv()
                        for ci, p in out:
                            results[j][ci] = from_lean_reply(p, self.conditions[ci].mode, self.samples[ci])
                        q.popleft()
                        if job_done is not None:
                            job_done(j, results[j])
                        if q:
                            deadline[id(w)] = time.monotonic() + budget(q[0])
                        continue
                    except (EOFError, OSError):
                        failed = True
                if failed or time.monotonic() >= deadline[id(w)]:
                    head = q.popleft()
                    pending.extendleft(reversed(q))     # the queued rest goes to other workers
                    idx = self._pool.index(w)
                    w.kill()
                    nw = _Worker(self._ctx, self.conditions, self.samples)
                    self._pool[idx] = nw
                    queues.pop(id(w), None)
                    deadline.pop(id(w), None)
                    queues[id(nw)] = deque()
                    if per_sim or len(jobs[head][1]) == 1:
                        for ci in jobs[head][1]:
                            if ci not in results[head]:
                                # same result as the worker would have given: computed here,
                                # without a deadline (the core's step limit bounds it)
                                self.n_timeouts += 1
                                results[head][ci] = simulate_condition(jobs[head][0], self.conditions[ci], ci)
                        if job_done is not None:
                            job_done(head, results[head])
                    else:
                        retry.extend((head, ci) for ci in jobs[head][1])
        if retry:
            single = [(jobs[j][0], [ci]) for j, ci in retry]
            for (j, ci), res in zip(retry, self._run_jobs(single, per_sim=True, lean=lean)):
                results[j][ci] = res[ci]
            if job_done is not None:
                for j in dict.fromkeys(j for j, _ in retry):
                    job_done(j, results[j])
        return results

    def predict_many(self, specs: Sequence[ModelSpec], conditions: Sequence[int] | None = None,
                     each: Callable[[dict[int, Prediction]], object] | None = None, lean: bool = False) -> list:
        """For each spec, {condition index: Prediction} over ``conditions`` (default all),
        or ``each`` of it: called as soon as a spec's predictions are all in, while the
        workers simulate the others (the parent's work on one spec overlaps theirs on the
        next). ``lean``: the predictions are read by the observations' ``model_minus_data``
        alone (a Jacobian's columns), so the workers send only the samples it reads
        (``lean_reply``); the values there are the same."""
        conds = list(range(len(self.conditions))) if conditions is None else list(conditions)
        self.n_simulations += len(specs) * len(conds)
        done = each if each is not None else (lambda preds: preds)
        if not self._pool:
            return [done({ci: simulate_condition(sp, self.conditions[ci], ci) for ci in conds}) for sp in specs]
        # jobs of at most JOB_SIZE conditions (a stalled job costs at most its budget),
        # at least one per worker; longest conditions first (isometric trials are slow)
        order = sorted(conds, key=lambda ci: -self.conditions[ci].duration_s)
        parts = max(math.ceil(len(order) / JOB_SIZE), 1 if len(specs) >= len(self._pool) else len(self._pool))
        parts = min(parts, len(order))
        jobs, owner = [], []
        for si, sp in enumerate(specs):
            for k in range(parts):
                cis = order[k::parts]
                if cis:
                    jobs.append((sp, cis))
                    owner.append(si)
        out: list = [dict() for _ in specs]
        missing = [len(conds)] * len(specs)

        def job_done(j: int, preds: dict[int, Prediction]) -> None:
            si = owner[j]
            out[si].update(preds)
            missing[si] -= len(preds)
            if missing[si] == 0:
                out[si] = done(out[si])

        self._run_jobs(jobs, per_sim=False, lean=lean, job_done=job_done)
        return out

    def predict(self, spec: ModelSpec, conditions: Sequence[int] | None = None) -> dict[int, Prediction]:
        return self.predict_many([spec], conditions)[0]
