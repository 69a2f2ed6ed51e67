"""Model predictions of the measured signals, through the core's batch simulator.

Trials of the same condition (mode, load, length, timing, transducer) have the same
model prediction; the paper's protocol repeats every load twice, so each distinct
condition is simulated once per parameter set. The model's "measurement" is what the
instruments would read without noise: the load height (m, + up) for the encoder, the
MTC tension (N) for the transducer in isometric mode, with the transducer compliance
recorded in the trial's metadata (it is part of the rig mechanics).

Simulations run in a thread pool: the core's compiled trial loop releases the GIL
(numba ``nogil``), so two cores give close to twice the throughput.
"""
from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..model import Mode, TrialPlan, simulate_trial
from .data import LabTrial
from .mechanisms import ModelSpec

__all__ = ["Condition", "Prediction", "Predictor", "conditions_of"]


@dataclass(frozen=True)
class Condition:
    """What determines a trial's model prediction (SI units)."""
    mode: str
    load_kg: float | None
    length_m: float
    stim_on_s: float
    stim_duration_s: float
    stim_level: float
    release_s: float | None
    duration_s: float
    transducer_compliance_m_per_N: float | None

    @classmethod
    def of(cls, t: LabTrial) -> "Condition":
        return cls(t.mode, None if t.load_kg is None else round(float(t.load_kg), 9),
                   round(t.length_m, 9), round(t.stim_on_s, 6), round(t.stim_duration_s, 6),
                   round(t.stim_level, 9), None if t.release_s is None else round(t.release_s, 6),
                   round(t.sim_duration_s, 6), t.transducer_compliance_m_per_N)

    @property
    def plan(self) -> TrialPlan:
        return TrialPlan(self.stim_on_s, self.stim_duration_s,
                         self.release_s if self.mode == "quick_release" else None,
                         self.duration_s, self.stim_level)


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
    """Distinct conditions and, per trial, the index of its condition."""
    conds: list[Condition] = []
    index: dict[Condition, int] = {}
    of_trial = []
    for t in trials:
        c = Condition.of(t)
        if c not in index:
            index[c] = len(conds)
            conds.append(c)
        of_trial.append(index[c])
    return conds, of_trial


#: (spec, condition, message) of simulations that failed unexpectedly (core errors)
FAILURES: list = []


def _simulate(spec: ModelSpec, cond: Condition) -> Prediction:
    cfg = spec.config
    if cond.mode == "isometric" and cond.transducer_compliance_m_per_N is not None and \
            cfg.instruments.transducer_compliance_m_per_N != cond.transducer_compliance_m_per_N:
        cfg = dataclasses.replace(cfg, instruments=dataclasses.replace(
            cfg.instruments, transducer_compliance_m_per_N=cond.transducer_compliance_m_per_N))
    try:
        r = simulate_trial(cfg, Mode(cond.mode), cond.plan, load_kg=cond.load_kg, length_m=cond.length_m,
                           variant=spec.variant, extensions=spec.extensions)
    except Exception as exc:  # noqa: BLE001 - any failure of one parameter set is a failed prediction
        # ValueError: parameters the core rejects; TypeError: complex K_PEE when
        # L_PEE0 > 1 + dW_des (not validated by the core); anything else is a core bug,
        # kept in FAILURES for the report instead of killing a long fit
        if not isinstance(exc, (ValueError, ArithmeticError)) and len(FAILURES) < 20:
            FAILURES.append((spec, cond, f"{type(exc).__name__}: {exc}"))
        n = int(round(cond.duration_s * 1000.0))
        z = np.full(n, np.nan)
        return Prediction(False, np.arange(n) * 1e-3, z, z, None, f"{type(exc).__name__}: {exc}")
    h, f = r.height_m, r.f_mtc_N
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(f))):
        return Prediction(False, r.time_s, h, f, None, "non-finite model output")
    v = None
    if cond.mode != "isometric" and spec.extensions.series_compliance_m_per_N == 0.0:
        v = -np.asarray(r.v_m_m_per_s, float)
    return Prediction(True, r.time_s, h, f, r.lift_off_time_s, load_velocity_m_per_s=v)


class Predictor:
    """Predicts the conditions of a dataset for parameter sets, in parallel.

    ``workers`` threads (default: the CPU count, at most 4). ``n_simulations`` counts
    the core calls made, for the benchmarks.
    """

    def __init__(self, trials: Sequence[LabTrial], workers: int | None = None):
        self.trials = list(trials)
        self.conditions, self.trial_condition = conditions_of(self.trials)
        self.workers = max(1, min(4, workers if workers is not None else (os.cpu_count() or 1)))
        self._pool = ThreadPoolExecutor(self.workers) if self.workers > 1 else None
        self.n_simulations = 0

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def conditions_for(self, trial_indices: Sequence[int] | None) -> list[int]:
        if trial_indices is None:
            return list(range(len(self.conditions)))
        return sorted({self.trial_condition[i] for i in trial_indices})

    def predict_many(self, specs: Sequence[ModelSpec], conditions: Sequence[int] | None = None
                     ) -> list[dict[int, Prediction]]:
        """For each spec, {condition index: Prediction} over ``conditions`` (default all)."""
        conds = list(range(len(self.conditions))) if conditions is None else list(conditions)
        tasks = [(si, ci) for si in range(len(specs)) for ci in conds]
        # longest first: isometric trials are the slow ones
        tasks.sort(key=lambda t: -self.conditions[t[1]].duration_s)
        fn = lambda t: _simulate(specs[t[0]], self.conditions[t[1]])  # noqa: E731
        if self._pool is not None and len(tasks) > 1:
            results = list(self._pool.map(fn, tasks))
        else:
            results = [fn(t) for t in tasks]
        self.n_simulations += len(tasks)
        out: list[dict[int, Prediction]] = [dict() for _ in specs]
        for (si, ci), p in zip(tasks, results):
            out[si][ci] = p
        return out

    def predict(self, spec: ModelSpec, conditions: Sequence[int] | None = None) -> dict[int, Prediction]:
        return self.predict_many([spec], conditions)[0]

    def trial_prediction(self, preds: dict[int, Prediction], trial_index: int) -> Prediction:
        return preds[self.trial_condition[trial_index]]


def failed_penalty(n: int) -> np.ndarray:
    """Residuals for a failed simulation: large, finite, so the optimiser backs off."""
    return np.full(n, 1e4)


__all__.append("failed_penalty")
