"""Identification: fit a model jointly to all trials of a dataset.

The objective compares what was measured with the model's noise-free measurement, each
residual divided by its instrument's noise SD (docs/model-lab.md):

- concentric / quick release: encoder position (m) against the model's load height,
  from the instant the load may move (stimulation onset / release) to the end of the
  analysis window; SD = encoder step / sqrt(12) (quantisation);
- isometric: transducer force (N) against the model's MTC tension, SD = amplifier noise
  (+) ADC step / sqrt(12).

A residual in these units is ~N(0, 1) when the model is right, so the cost
sum(r^2)/N is ~1 "within noise". Loads, lengths and timing come from the trial files;
the initial state of every trial follows from the core's passive equilibrium at the
start length (no per-trial free parameters).

Free parameters are optimised in normalised coordinates z in [0, 1] over their
physiological bounds (log scale where marked), by ``scipy.optimize.least_squares``
(trust-region reflective) with a forward-difference Jacobian whose columns are simulated
in parallel. Uncertainty: Gauss-Newton covariance s^2 (J^T J)^-1 with s^2 = SSR/(N - p).
Identifiability: a parameter is flagged when the data do not constrain it (its 1-SD
interval spans more than ``sd_limit`` of its bound range in z, or it has no visible
effect), and the SEE linear-part check names combinations that act only above the
60 N transition.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import optimize

from ._blas import single_threaded_blas
from .data import LabTrial
from .mechanisms import (
    DEFAULT_FREE, SEE_LINEAR_PART, ModelSpec, ParameterSpec, get_value, parameter_spec, set_values,
)
from .simulate import Prediction, Predictor

__all__ = ["FitProblem", "FitResult", "ParameterEstimate", "fit", "print_progress"]

FD_STEP = 2e-4  # forward-difference step in normalised coordinates (z in [0, 1])


def print_progress(msg: str) -> None:
    """Default progress sink for long fits: one line on stderr."""
    print(msg, file=sys.stderr, flush=True)


@dataclass
class ParameterEstimate:
    """An estimate with its SD (SI units) and identifiability verdict."""
    name: str
    value: float
    sd: float
    unit: str
    identifiable: bool
    reason: str = ""
    at_bound: bool = False

    def as_dict(self) -> dict:
        return {"value": self.value, "sd": None if not math.isfinite(self.sd) else self.sd,
                "unit": self.unit, "identifiable": self.identifiable,
                **({"reason": self.reason} if self.reason else {})}


class FitProblem:
    """Residuals and Jacobian of one model structure over a set of trials.

    ``spec0`` fixes everything that is not free (variant, extensions, the other
    parameters); ``free`` are the fitted parameters (ParameterSpecs). ``fit_trials``
    are the indices of the trials whose residuals enter the objective (default all).
    """

    def __init__(self, predictor: Predictor, spec0: ModelSpec, free: Sequence[ParameterSpec],
                 fit_trials: Sequence[int] | None = None, progress: Callable[[str], None] | None = None,
                 label: str = "fit"):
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
        self.n_fun = 0
        self.n_jac = 0
        self._t0 = time.perf_counter()
        self._cache: tuple[bytes, np.ndarray, dict] | None = None
        self.last_jac_predictions: list[dict[int, Prediction]] | None = None
        # residual layout
        self.offsets = {}
        n = 0
        for i in self.fit_trials:
            k = self.trials[i].residual_index.size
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
        return set_values(self.spec0, {p.path: vals[p.name] for p in self.free})

    # ---- residuals --------------------------------------------------------------------
    def trial_residual(self, i: int, pred: Prediction) -> np.ndarray:
        t = self.trials[i]
        idx = t.residual_index
        if not pred.ok:
            return np.full(idx.size, 1e4)
        model = pred.measured(t.mode)
        m = model[np.minimum(idx, model.size - 1)]
        return (m - t.measured[idx]) / t.sigma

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

    def predict_at(self, zs: Sequence[np.ndarray], conditions: Sequence[int] | None = None
                   ) -> list[dict[int, Prediction]]:
        """Predictions at several points; a point the core rejects (e.g. nu_SEE < 1, a
        relation between two parameters that the box bounds cannot exclude) is a failed
        prediction, which the optimiser backs off from."""
        conds = self.conditions if conditions is None else list(conditions)
        specs, bad = [], {}
        for k, z in enumerate(zs):
            try:
                specs.append(self.spec_at(z))
            except ValueError as exc:
                bad[k] = f"parameters rejected: {exc}"
        preds = self.predictor.predict_many(specs, conds) if specs else []
        out, it = [], iter(preds)
        for k in range(len(zs)):
            if k in bad:
                out.append({c: v for c, v in self._failed(bad[k]).items() if c in conds})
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
            self.progress(f"[{self.label}] eval {self.n_fun:3d}  cost/N = {float(r @ r) / max(r.size, 1):.6g}"
                          f"  ({time.perf_counter() - self._t0:.1f} s)")
        return r

    def jacobian(self, z: np.ndarray, columns: Sequence[int] | None = None) -> np.ndarray:
        """Forward differences in z (backward at the upper bound), columns simulated in parallel."""
        z = np.asarray(z, float)
        cols = list(range(len(self.free))) if columns is None else list(columns)
        r0 = self.residual_from(self.predictions(z))
        points, steps = [], []
        for j in cols:
            h = FD_STEP if z[j] + FD_STEP <= 1.0 else -FD_STEP
            zz = z.copy()
            zz[j] += h
            points.append(zz)
            steps.append(h)
        preds = self.predict_at(points)
        self.last_jac_predictions = preds
        J = np.empty((r0.size, len(cols)))
        for c, (p, h) in enumerate(zip(preds, steps)):
            J[:, c] = (self.residual_from(p) - r0) / h
        self.n_jac += 1
        return J

    # ---- rows of a subset of trials ----------------------------------------------------
    def rows(self, trials: Sequence[int]) -> np.ndarray:
        return np.concatenate([np.arange(*self.offsets[i]) for i in trials]) if trials else np.zeros(0, int)


@dataclass
class FitResult:
    """Outcome of ``fit``: values (SI), covariance in SI, residuals and diagnostics."""
    problem: FitProblem
    z: np.ndarray
    values: dict[str, float]
    spec: ModelSpec
    residual: np.ndarray
    jac: np.ndarray
    cov: np.ndarray
    estimates: dict[str, ParameterEstimate]
    cost_per_sample: float
    n_fun: int
    n_jac: int
    seconds: float
    message: str
    predictions: dict[int, Prediction] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def sds(self) -> dict[str, float]:
        return {k: e.sd for k, e in self.estimates.items()}


def _covariance(J: np.ndarray, r: np.ndarray, n_par: int) -> tuple[np.ndarray, float]:
    n = r.size
    s2 = float(r @ r) / max(n - n_par, 1)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    if s.size == 0:
        return np.zeros((0, 0)), s2
    keep = s > s[0] * 1e-10
    inv = np.zeros_like(s)
    inv[keep] = 1.0 / s[keep] ** 2
    cov = (Vt.T * inv) @ Vt * s2
    # directions the data do not see at all: infinite variance
    for k in np.flatnonzero(~keep):
        v = Vt[k]
        cov += np.outer(v, v) * 1e12
    return cov, s2


def assess(problem: FitProblem, z: np.ndarray, J: np.ndarray, r: np.ndarray, preds: dict[int, Prediction],
           sd_limit: float = 0.1) -> tuple[np.ndarray, dict[str, ParameterEstimate], list[str]]:
    """Covariance (SI units) and identifiability verdict of each free parameter."""
    cov_z, s2 = _covariance(J, r, len(problem.free))
    D = problem.dvalue_dz(z)
    cov = cov_z * np.outer(D, D)
    values = problem.values_of(z)
    col_norm = np.linalg.norm(J, axis=0)
    warnings: list[str] = []
    est: dict[str, ParameterEstimate] = {}
    max_force = max((float(np.nanmax(p.force_N)) for p in preds.values() if p.ok and p.force_N.size),
                    default=float("nan"))
    free_names = {p.name for p in problem.free}
    see_free = [n for n in SEE_LINEAR_PART if n in free_names]
    see_flag = ""
    if len(see_free) == 3 or ("dF_SEE0_N" in see_free and len(see_free) >= 2):
        dF0 = get_value(problem.spec_at(z), "muscle.dF_SEE0_N")
        if not (max_force >= dF0):
            see_flag = (f"SEE linear part not reached: {', '.join(see_free)} are free, but below the "
                        f"{dF0:g} N transition only two combinations of them act (largest model force "
                        f"{max_force:.1f} N)")
            warnings.append(see_flag)
    for j, p in enumerate(problem.free):
        v = values[p.name]
        sd_z = math.sqrt(max(cov_z[j, j], 0.0))
        sd = math.sqrt(max(cov[j, j], 0.0)) if cov_z[j, j] < 1e11 else float("inf")
        reasons = []
        # moving the parameter over its whole range changes the cost by < 1 (noise units)
        if col_norm[j] < 1.0:
            reasons.append("no visible effect on the data")
        elif sd_z > sd_limit:
            reasons.append(f"1-SD interval spans {100 * sd_z:.0f} % of its range (correlated with others)")
        if see_flag and p.name in see_free:
            reasons.append(see_flag)
        at_bound = bool(z[j] <= 1e-6 or z[j] >= 1 - 1e-6)
        est[p.name] = ParameterEstimate(p.name, v, sd, p.unit, identifiable=not reasons,
                                        reason="; ".join(reasons), at_bound=at_bound)
    return cov, est, warnings


def fit(problem: FitProblem, z0: np.ndarray | None = None, max_nfev: int = 60,
        ftol: float = 1e-9, xtol: float = 1e-9, assess_result: bool = True) -> FitResult:
    """Least-squares fit of ``problem`` from ``z0`` (default: the spec's values):
    ``scipy.optimize.least_squares``, trust-region reflective on the box [0, 1]^p with
    the exact (SVD) trust-region solver and the parallel finite-difference Jacobian, at
    most ``max_nfev`` residual evaluations. (A plain projected Levenberg-Marquardt and
    the LSMR solver were tried: both needed up to twice the simulations on the
    ill-conditioned base fits.)"""
    t0 = time.perf_counter()
    z0 = problem.start_z() if z0 is None else np.clip(np.asarray(z0, float), 0.0, 1.0)
    n0 = (problem.n_fun, problem.n_jac)
    if len(problem.free) == 0:
        preds = problem.predictions(z0)
        r = problem.residual_from(preds)
        return FitResult(problem, z0, {}, problem.spec_at(z0), r, np.zeros((r.size, 0)), np.zeros((0, 0)), {},
                         float(r @ r) / max(r.size, 1), 1, 0, time.perf_counter() - t0, "nothing free", preds)
    # keep the start strictly inside so that the first step can go both ways
    z0 = np.clip(z0, 1e-9, 1 - 1e-9)
    with single_threaded_blas():
        sol = optimize.least_squares(problem.residual, z0, jac=problem.jacobian, bounds=(0.0, 1.0),
                                     method="trf", x_scale=1.0, ftol=ftol, xtol=xtol, gtol=1e-12,
                                     max_nfev=max_nfev)
    z, message = sol.x, str(sol.message)
    preds = problem.predictions(z)
    r = problem.residual_from(preds)
    J = sol.jac if sol.jac is not None and sol.jac.shape == (r.size, len(problem.free)) \
        else problem.jacobian(z)
    if assess_result:
        cov, est, warns = assess(problem, z, J, r, preds)
    else:
        cov, est, warns = np.full((len(z), len(z)), np.nan), {}, []
    return FitResult(problem, z, problem.values_of(z), problem.spec_at(z), r, np.asarray(J), cov, est,
                     float(r @ r) / max(r.size, 1), problem.n_fun - n0[0], problem.n_jac - n0[1],
                     time.perf_counter() - t0, message, preds, warns)


def free_specs(names: Sequence[str] | None) -> list[ParameterSpec]:
    """ParameterSpecs of a free set (default ``DEFAULT_FREE``)."""
    return [parameter_spec(n) for n in (DEFAULT_FREE if names is None else names)]


__all__.append("free_specs")
__all__.append("assess")
