"""Identification: the fit problem of one model structure over a dataset's observations.

The objective compares what was measured with the model's noise-free measurement, each
residual divided by its instrument's noise SD (docs/model-lab.md):

- concentric / quick release: encoder position (m) against the model's load height,
  from the instant the load may move (stimulation onset / release) to the end of the
  analysis window; SD = encoder step / sqrt(12) (quantisation);
- isometric: transducer force (N) against the model's MTC tension, SD = amplifier noise
  (+) ADC step / sqrt(12);
- a measured curve: its observable against the model's, SD its digitizing error.

A residual in these units is ~N(0, 1) when the model is right, so the cost
sum(r^2)/N is ~1 "within noise". Loads, lengths and timing come from the observations;
the initial state of every trial follows from the core's passive equilibrium at the
start length (no per-trial free parameters).

Free parameters are optimised in normalised coordinates z in [0, 1] over their
physiological bounds (log scale where marked). The ideas are in three rooms: this module
(the problem: coordinates, residuals, the parallel forward-difference Jacobian),
``nuisance_fit`` (which nuisances, and the per-trial ones profiled out) and ``solve`` (the
least-squares fit, covariance and identifiability); their public names are re-exported here.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Mapping, Sequence

import numpy as np

from .data import LabTrial
from .error_model import ErrorModel, estimate
from .mechanisms import DEFAULT_FREE, ModelSpec, ParameterSpec, get_value, parameter_spec, set_values
from .nuisance_fit import FMAX_RANGE, FMAX_STEP, NuisanceOptions, TrialNuisances
from .simulate import Prediction, Predictor
from .solve import FitResult, ParameterEstimate, assess, autocorrelation_inflation, fit

__all__ = ["FitProblem", "FitResult", "ParameterEstimate", "NuisanceOptions", "fit", "assess", "free_specs",
           "autocorrelation_inflation", "print_progress", "reweighted_fit", "FD_STEP", "FMAX_STEP", "FMAX_RANGE"]

FD_STEP = 2e-4  # forward-difference step in normalised coordinates (z in [0, 1])


def print_progress(msg: str) -> None:
    """Progress sink printing one line per stage on stderr (``api.analyze(progress=...)``;
    ``progress="bar"`` draws a bar instead)."""
    print(msg, file=sys.stderr, flush=True)


class FitProblem:
    """Residuals and Jacobian of one model structure over a set of trials.

    ``spec0`` fixes everything that is not free (variant, extensions, the other
    parameters); ``free`` are the fitted parameters (ParameterSpecs). ``fit_trials``
    are the indices of the trials whose residuals enter the objective (default all).
    """

    def __init__(self, predictor: Predictor, spec0: ModelSpec, free: Sequence[ParameterSpec],
                 fit_trials: Sequence[int] | None = None, progress=None,
                 label: str = "fit", nuisance: NuisanceOptions | None = None,
                 sensitivity: dict[int, np.ndarray] | None = None, error_model: ErrorModel | None = None):
        self.predictor = predictor
        self.trials: list[LabTrial] = predictor.trials
        self.spec0 = spec0
        self.free = list(free)
        names = [p.name for p in self.free]
        if len(set(names)) != len(names):
            raise ValueError(f"free parameters repeat a name: {names}")
        self.fit_trials = list(range(len(self.trials))) if fit_trials is None else list(fit_trials)
        self.conditions = predictor.conditions_for(self.fit_trials)
        self.progress = progress
        self.label = label
        self.nuisance = nuisance if nuisance is not None else NuisanceOptions.off()
        # the weights of the first pass: given, else the run's (the base fit's), else the
        # instrument noise alone; ``solve.fit`` re-estimates them with the parameters
        em = error_model if error_model is not None else getattr(predictor, "error_model", None)
        self.error_model: ErrorModel = ErrorModel()
        self.units: dict[int, float] = {}
        self._cache: tuple[bytes, np.ndarray, dict] | None = None
        self.set_error_model(em if em is not None else ErrorModel())
        self.nuisances = TrialNuisances(self, sensitivity)
        self.n_fun = 0
        self.n_jac = 0
        self._t0 = time.perf_counter()
        # residual layout
        self.offsets = {}
        n = 0
        for i in self.fit_trials:
            k = self.trials[i].residual_index.size + self.nuisances.n_prior_rows(i)
            self.offsets[i] = (n, n + k)
            n += k
        self.n_residuals = n
        for p in self.free:
            v = get_value(spec0, p.path)
            if not (p.lower <= v <= p.upper):
                raise ValueError(f"start value {p.name} = {v!r} is outside the lab's bounds "
                                 f"[{p.lower:g}, {p.upper:g}] ({p.unit})")

    # ---- coordinates ----------------------------------------------------------------
    def z_of(self, values: Mapping[str, float]) -> np.ndarray:
        z = np.empty(len(self.free))
        for j, p in enumerate(self.free):
            v = values[p.name]
            if p.log:
                z[j] = (math.log(v) - math.log(p.lower)) / (math.log(p.upper) - math.log(p.lower))
            else:
                z[j] = (v - p.lower) / (p.upper - p.lower)
        return np.clip(z, 0.0, 1.0)

    def values_of(self, z: np.ndarray) -> dict[str, float]:
        out = {}
        for j, p in enumerate(self.free):
            zz = float(min(max(z[j], 0.0), 1.0))
            if p.log:
                out[p.name] = math.exp(math.log(p.lower) + zz * (math.log(p.upper) - math.log(p.lower)))
            else:
                out[p.name] = p.lower + zz * (p.upper - p.lower)
        return out

    def dvalue_dz(self, z: np.ndarray) -> np.ndarray:
        v = self.values_of(z)
        d = np.empty(len(self.free))
        for j, p in enumerate(self.free):
            d[j] = v[p.name] * (math.log(p.upper) - math.log(p.lower)) if p.log else (p.upper - p.lower)
        return d

    def start_z(self) -> np.ndarray:
        return self.z_of({p.name: get_value(self.spec0, p.path) for p in self.free})

    def spec_at(self, z: np.ndarray) -> ModelSpec:
        """The model at normalised parameters z (ValueError where the core rejects it)."""
        vals = self.values_of(z)
        spec = set_values(self.spec0, {p.path: vals[p.name] for p in self.free})
        if self.fmax_centre or spec.nuisance.fmax_factors:
            tc = self.predictor.trial_condition
            factors = tuple(sorted((tc[i], c) for i, c in self.fmax_centre.items() if c != 1.0))
            spec = dataclasses.replace(spec, nuisance=dataclasses.replace(spec.nuisance, fmax_factors=factors))
        return spec

    # ---- the error model -----------------------------------------------------------------
    def set_error_model(self, em: ErrorModel) -> None:
        """Weigh the residuals by ``em``: each observation's unit becomes its noise SD over
        the square root of its figure's weight (the cached residual follows)."""
        self.error_model = dataclasses.replace(em)    # its own copy: fit() records its passes on it
        self.units = {i: self.trials[i].sigma / em.factor(self.trials[i].figure) for i in range(len(self.trials))}
        if self._cache is not None:
            key, _, preds = self._cache
            self._cache = (key, self.residual_from(preds), preds)

    def estimate_error_model(self, r: np.ndarray) -> ErrorModel:
        """The error model of the residual vector ``r`` (this problem's units)."""
        return estimate(self.trials, self.data_residuals(r))

    def noise_row_scale(self) -> np.ndarray:
        """Per row of the residual vector the factor to noise units: unit / sigma on the
        data rows, 1 on the prior rows."""
        out = np.ones(self.n_residuals)
        for i in self.fit_trials:
            a, _ = self.offsets[i]
            out[a:a + self.trials[i].residual_index.size] = self.units[i] / self.trials[i].sigma
        return out

    def noise_cost(self, r: np.ndarray) -> float:
        """sum(r^2) / N of ``r`` with its data rows in noise units (model - data) / sigma,
        whatever the weights: chi^2 per residual, comparable between fits."""
        rows = self.data_residual_rows()
        total = float(r @ r) - float(r[rows] @ r[rows])           # the prior rows
        total += sum(float(v @ v) for v in self.data_residuals(r).values())
        return total / max(r.size, 1)

    # ---- the per-trial nuisances (nuisance_fit.TrialNuisances) ---------------------------
    @property
    def fmax_centre(self) -> dict[int, float]:
        return self.nuisances.fmax_centre

    @property
    def sensitivity(self) -> dict[int, np.ndarray]:
        return self.nuisances.sensitivity

    def profile(self, i: int, e: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        return self.nuisances.profile(i, e)

    def trial_nuisances(self, preds: dict[int, Prediction]) -> dict[str, dict[str, float]]:
        return self.nuisances.trial_nuisances(preds)

    def corrected_prediction(self, i: int, pred: Prediction) -> Prediction:
        return self.nuisances.corrected_prediction(i, pred)

    def recentre(self, z: np.ndarray) -> None:
        self.nuisances.recentre(z)

    def _n_prior_rows(self, i: int) -> int:
        return self.nuisances.n_prior_rows(i)

    # ---- residuals --------------------------------------------------------------------
    def raw_residual(self, i: int, pred: Prediction) -> np.ndarray:
        """(model - data) / unit at the trial's residual samples, no nuisances; the unit is
        the noise SD over the square root of the figure's weight (``error_model``)."""
        t = self.trials[i]
        if not pred.ok:
            return np.full(t.residual_index.size, 1e4)
        r = t.model_minus_data(pred) / self.units[i]
        # a point the model does not reach (e.g. a curve beyond a late lift-off) is a miss
        return np.where(np.isfinite(r), r, 1e4)

    def trial_residual(self, i: int, pred: Prediction) -> np.ndarray:
        """The trial's residual in noise units, per-trial nuisances profiled out."""
        e = self.raw_residual(i, pred)
        if not pred.ok:
            return np.concatenate([e, np.full(self.nuisances.n_prior_rows(i), 1e4)])
        return self.nuisances.profile(i, e)[0]

    def data_residual_rows(self, trials: Sequence[int] | None = None) -> np.ndarray:
        """Indices (into residual_from's vector) of the data rows (not the prior rows)."""
        trials = self.fit_trials if trials is None else trials
        parts = []
        for i in trials:
            a, _ = self.offsets[i]
            parts.append(np.arange(a, a + self.trials[i].residual_index.size))
        return np.concatenate(parts) if parts else np.zeros(0, int)

    def data_residuals(self, r: np.ndarray, unit: str = "noise") -> dict[int, np.ndarray]:
        """Per fitted trial its data rows of the residual vector ``r`` (without the prior
        rows), unweighted: in noise units (``unit="noise"``, r / sigma) or in channel units
        (``"channel"``: model minus data, m or N or m/s)."""
        out = {}
        for i in self.fit_trials:
            a, _ = self.offsets[i]
            rr = np.asarray(r[a:a + self.trials[i].residual_index.size], float) * self.units[i]
            out[i] = rr if unit == "channel" else rr / self.trials[i].sigma
        return out

    def residual_from(self, preds: dict[int, Prediction], trials: Sequence[int] | None = None) -> np.ndarray:
        trials = self.fit_trials if trials is None else trials
        parts = [self.trial_residual(i, preds[self.predictor.trial_condition[i]]) for i in trials]
        return np.concatenate(parts) if parts else np.zeros(0)

    def _failed(self, msg: str) -> dict[int, Prediction]:
        out = {}
        for c in self.conditions:
            n = int(round(self.predictor.conditions[c].duration_s * 1000.0))
            nan = np.full(n, np.nan)
            out[c] = Prediction(False, np.arange(n) * 1e-3, nan, nan, None, msg)
        return out

    def predict_at(self, zs: Sequence[np.ndarray], conditions: Sequence[int] | None = None,
                   each=None, lean: bool = False) -> list:
        """Predictions at several points (or ``each`` of them, and ``lean``: see
        ``Predictor.predict_many``); a point the core rejects (e.g. nu_SEE < 1, a relation
        between two parameters that the box bounds cannot exclude) is a failed prediction,
        which the optimiser backs off from."""
        conds = self.conditions if conditions is None else list(conditions)
        specs, bad = [], {}
        for k, z in enumerate(zs):
            try:
                specs.append(self.spec_at(z))
            except ValueError as exc:
                bad[k] = f"parameters rejected: {exc}"
        preds = self.predictor.predict_many(specs, conds, each=each, lean=lean) if specs else []
        out, it = [], iter(preds)
        for k in range(len(zs)):
            if k in bad:
                failed = {c: v for c, v in self._failed(bad[k]).items() if c in conds}
                out.append(failed if each is None else each(failed))
            else:
                out.append(next(it))
        return out

    def predictions(self, z: np.ndarray) -> dict[int, Prediction]:
        key = np.asarray(z, float).tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[2]
        preds = self.predict_at([z])[0]
        r = self.residual_from(preds)
        self._cache = (key, r, preds)
        return preds

    def residual(self, z: np.ndarray) -> np.ndarray:
        self.predictions(z)
        r = self._cache[1]
        self.n_fun += 1
        if self.progress is not None:
            self.progress.tick()
        return r

    def jacobian(self, z: np.ndarray, columns: Sequence[int] | None = None) -> np.ndarray:
        """Forward differences in z (backward at the upper bound), columns simulated in parallel."""
        z = np.asarray(z, float)
        cols = list(range(len(self.free))) if columns is None else list(columns)
        self.nuisances.recentre(z)
        r0 = self.residual_from(self.predictions(z))
        points, steps = [], []
        for j in cols:
            h = FD_STEP if z[j] + FD_STEP <= 1.0 else -FD_STEP
            zz = z.copy()
            zz[j] += h
            points.append(zz)
            steps.append(h)
        # each column's residual as soon as its predictions are in, from the samples the
        # residual reads (the workers simulate the next columns meanwhile)
        res = self.predict_at(points, each=self.residual_from, lean=True)
        J = np.empty((r0.size, len(cols)))
        for c, (r, h) in enumerate(zip(res, steps)):
            J[:, c] = (r - r0) / h
        self.n_jac += 1
        if self.progress is not None:
            self.progress.tick()
        return J

    # ---- rows of a subset of trials ----------------------------------------------------
    def rows(self, trials: Sequence[int]) -> np.ndarray:
        return np.concatenate([np.arange(*self.offsets[i]) for i in trials]) if trials else np.zeros(0, int)


def free_specs(names: Sequence[str] | None) -> list[ParameterSpec]:
    """ParameterSpecs of a free set (default ``DEFAULT_FREE``)."""
    return [parameter_spec(n) for n in (DEFAULT_FREE if names is None else names)]


def reweighted_fit(pr: Predictor, start: ModelSpec, free: Sequence[ParameterSpec], nopts: NuisanceOptions,
                   nfev: int, progress=None) -> tuple[FitResult, dict[int, np.ndarray]]:
    """The base fit with its error model: the weights of the start's residuals, then the
    fit, which re-estimates them with the parameters (``solve.fit``). Sets
    ``pr.error_model`` to the weights of the final fit, with which every later problem
    over ``pr`` starts. Returns the fit and the start's model minus data per observation
    index (channel units, per-trial nuisances profiled)."""
    pr.error_model = None
    prob = FitProblem(pr, start, free, progress=progress, label="base fit", nuisance=nopts, error_model=ErrorModel())
    r0 = prob.residual_from(prob.predictions(prob.start_z()))
    start_errors = prob.data_residuals(r0, "channel")
    prob.set_error_model(prob.estimate_error_model(r0))
    fr = fit(prob, max_nfev=nfev)
    pr.error_model = prob.error_model
    return fr, start_errors
