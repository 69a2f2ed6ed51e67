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

import dataclasses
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

__all__ = ["FitProblem", "FitResult", "ParameterEstimate", "NuisanceOptions", "fit", "print_progress"]

FD_STEP = 2e-4  # forward-difference step in normalised coordinates (z in [0, 1])


def print_progress(msg: str) -> None:
    """Progress sink printing one line per stage on stderr (``api.analyze(progress=...)``;
    ``progress="bar"`` draws a bar instead)."""
    print(msg, file=sys.stderr, flush=True)


@dataclass(frozen=True)
class NuisanceOptions:
    """Which nuisances are fitted with every model (docs/model-lab.md, "Nuisances").

    ``extra_mass``: a moving mass added to every recorded load (0-20 g); ``delay``: an
    electromechanical delay after the recorded stimulation (0-10 ms); ``lengths``:
    l_SEE,0 and l_CE,opt within +-3 % / +-5 % of the parameter file; ``force_offsets``:
    one transducer offset per isometric trial (profiled out, no prior); ``fmax_variability``:
    one F_max factor per trial (Gaussian prior of SD ``fmax_sd`` relative: the data
    determine it where a condition is repeated), profiled out linearly for isometric and
    concentric trials and simulated exactly for quick releases (``FitProblem.fmax_centre``).
    ``encoder_scale``: one scale of every recorded height (0.97-1.03; measured without it:
    a reel 0.2 % off its nominal 100 mm turned null data into "unexplained").
    """
    extra_mass: bool = True
    delay: bool = True
    lengths: bool = True
    force_offsets: bool = True
    fmax_variability: bool = True
    fmax_sd: float = 0.03
    encoder_scale: bool = True

    def __post_init__(self):
        if not (0.0 < self.fmax_sd <= 0.5):
            raise ValueError(f"nuisance fmax_sd = {self.fmax_sd!r}; allowed: 0 < fmax_sd <= 0.5 (relative)")

    @classmethod
    def off(cls) -> "NuisanceOptions":
        return cls(extra_mass=False, delay=False, lengths=False, force_offsets=False, fmax_variability=False,
                   encoder_scale=False)

    def free_specs(self, config) -> list[ParameterSpec]:
        """The nuisances that are ordinary free parameters (mass, delay, encoder scale, lengths)."""
        from .mechanisms import NUISANCE_PARAMETERS, length_nuisance_specs
        out = []
        if self.extra_mass:
            out.append(NUISANCE_PARAMETERS["extra_moving_mass_kg"])
        if self.delay:
            out.append(NUISANCE_PARAMETERS["delay_s"])
        if self.encoder_scale:
            out.append(NUISANCE_PARAMETERS["encoder_scale"])
        if self.lengths:
            out += length_nuisance_specs(config)
        return out

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: relative F_max step for the per-trial F_max sensitivity
FMAX_STEP = 1e-3
#: a simulated per-trial F_max factor stays within 1 +- this (10 SD of the default prior)
FMAX_RANGE = 0.3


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
                 fit_trials: Sequence[int] | None = None, progress=None,
                 label: str = "fit", nuisance: NuisanceOptions | None = None,
                 sensitivity: dict[int, np.ndarray] | None = None):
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
        # per-trial F_max sensitivity (noise units per relative F_max change), computed
        # at the start point on first use, or shared from another problem
        self._sens = sensitivity
        # F_max factor per quick-release trial at which it is simulated (its "centre"): a
        # light load released from the held force moves so far that a 1 % F_max change is
        # far outside the linear profile (measured: 200 g, chi^2/N 15 000 linearised vs 1
        # simulated), so the profile only corrects around a simulated factor, and the
        # centres move to the profiled factors at every Jacobian (``jacobian``). They
        # travel with the spec (Nuisance.fmax_factors): a problem started from a fit's spec
        # starts from its centres.
        at = dict(spec0.nuisance.fmax_factors)
        self.fmax_centre: dict[int, float] = {
            i: float(at.get(predictor.trial_condition[i], 1.0))
            for i in range(len(self.trials)) if self._centred(i)}
        self.n_fun = 0
        self.n_jac = 0
        self._t0 = time.perf_counter()
        self._cache: tuple[bytes, np.ndarray, dict] | None = None
        self.last_jac_predictions: list[dict[int, Prediction]] | None = None
        # residual layout
        self.offsets = {}
        n = 0
        for i in self.fit_trials:
            k = self.trials[i].residual_index.size + self._n_prior_rows(i)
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

    # ---- residuals --------------------------------------------------------------------
    def _has_offset(self, i: int) -> bool:
        return self.nuisance.force_offsets and self.trials[i].channel == "force"

    def _has_fmax(self, i: int) -> bool:
        return self.nuisance.fmax_variability and hasattr(self.trials[i], "condition")

    def _centred(self, i: int) -> bool:
        return self._has_fmax(i) and self.trials[i].mode == "quick_release"

    def _n_prior_rows(self, i: int) -> int:
        return 1 if self._has_fmax(i) else 0

    def raw_residual(self, i: int, pred: Prediction) -> np.ndarray:
        """(model - data) / sigma at the trial's residual samples, no nuisances."""
        t = self.trials[i]
        if not pred.ok:
            return np.full(t.residual_index.size, 1e4)
        r = t.model_minus_data(pred) / t.sigma
        # a point the model does not reach (e.g. a curve beyond a late lift-off) is a miss
        return np.where(np.isfinite(r), r, 1e4)

    @property
    def sensitivity(self) -> dict[int, np.ndarray]:
        """Per trial: d(raw residual)/d(relative F_max), at the problem's start point."""
        if self._sens is None:
            self._sens = {}
            if self.nuisance.fmax_variability:
                z0 = self.start_z()
                s0 = self.spec_at(z0)
                fm = get_value(s0, "muscle.F_max_N")
                s1 = set_values(s0, {"muscle.F_max_N": fm * (1.0 + FMAX_STEP)})
                p0, p1 = self.predictor.predict_many([s0, s1], self.conditions)
                self._sens = self._fmax_sensitivities(p0, p1, self.fit_trials)
        return self._sens

    def _fmax_sensitivities(self, p0: dict[int, Prediction], p1: dict[int, Prediction],
                            trials) -> dict[int, np.ndarray]:
        """Per trial: d(raw residual)/d(relative F_max) from predictions at F_max and at
        F_max (1 + FMAX_STEP) (trials whose predictions failed are left out)."""
        out = {}
        for i in trials:
            c = self.predictor.trial_condition[i]
            if p0[c].ok and p1[c].ok:
                out[i] = (self.raw_residual(i, p1[c]) - self.raw_residual(i, p0[c])) / FMAX_STEP
        return out

    def profile(self, i: int, e: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """Trial residual with its per-trial nuisances profiled out.

        Design columns: a constant (transducer offset, isometric, no prior) and the F_max
        sensitivity g (relative change x of the F_max factor from the factor c at which the
        trial was simulated, 1 unless ``fmax_centre``; prior SD fmax_sd on c (1 + x) - 1).
        Minimises |e + A x|^2 + sum_k w_k (a_k x_k + b_k)^2 over x and returns
        [e + A x*, sqrt(w) (a x* + b)] (a residual vector whose sum of squares is that
        minimum) and x* in SI terms."""
        cols, w, a, b, names = [], [], [], [], []
        if self._has_offset(i):
            cols.append(np.ones(e.size))
            w.append(0.0), a.append(0.0), b.append(0.0)
            names.append("offset")
        g = self.sensitivity.get(i) if self._has_fmax(i) else None
        c = self.fmax_centre.get(i, 1.0)
        if self._has_fmax(i):
            cols.append(np.zeros(e.size) if g is None else g)
            w.append(1.0 / self.nuisance.fmax_sd ** 2), a.append(c), b.append(c - 1.0)
            names.append("fmax")
        if not cols:
            return e, {}
        A = np.column_stack(cols)
        w, a, b = np.array(w), np.array(a), np.array(b)
        H = A.T @ A + np.diag(w * a * a) + 1e-12 * np.eye(len(cols))
        x = -np.linalg.solve(H, A.T @ e + w * a * b)
        out = e + A @ x
        info = {}
        if "offset" in names:
            # data - model = offset: x (noise units) times sigma
            info["offset_N"] = float(x[names.index("offset")] * self.trials[i].sigma)
        if "fmax" in names:
            k = names.index("fmax")
            info["fmax_factor"] = float(c * (1.0 + x[k]))
            out = np.concatenate([out, [math.sqrt(w[k]) * (a[k] * x[k] + b[k])]])
        return out, info

    def trial_residual(self, i: int, pred: Prediction) -> np.ndarray:
        """The trial's residual in noise units, per-trial nuisances profiled out."""
        e = self.raw_residual(i, pred)
        if not pred.ok:
            return np.concatenate([e, np.full(self._n_prior_rows(i), 1e4)])
        return self.profile(i, e)[0]

    def trial_nuisances(self, preds: dict[int, Prediction]) -> dict[str, dict[str, float]]:
        """Per trial name: the profiled per-trial nuisances at ``preds``."""
        out = {}
        for i in self.fit_trials:
            p = preds[self.predictor.trial_condition[i]]
            if p.ok:
                info = self.profile(i, self.raw_residual(i, p))[1]
                if info:
                    out[self.trials[i].name] = info
        return out

    def corrected_prediction(self, i: int, pred: Prediction) -> Prediction:
        """``pred`` with trial i's profiled per-trial nuisances added to its measured signal
        (transducer offset, F_max factor times the F_max sensitivity), interpolated over the
        record from the residual samples: what the model predicts for that trial."""
        if not pred.ok or i not in self.offsets:
            return pred
        t = self.trials[i]
        e = self.raw_residual(i, pred)
        prof, _ = self.profile(i, e)
        corr = (prof[:e.size] - e) * t.sigma          # channel units at the residual samples
        if not np.any(corr):
            return pred
        idx = t.residual_index
        k = np.arange(pred.time_s.size)
        full = np.interp(k, idx, corr)
        if t.mode != "isometric":
            full[k < idx[0]] = 0.0                     # the load rests before its window
            # the factor moves the lift-off too: let the smoother locate it (lift-off None);
            # the linear correction of a later lift-off dips below the support, where no
            # load goes (a -1 count blip there broke the smoother's onset search)
            return dataclasses.replace(pred, height_m=np.maximum(pred.height_m + full, 0.0),
                                       lift_off_time_s=None if t.mode == "concentric" else pred.lift_off_time_s)
        return dataclasses.replace(pred, force_N=pred.force_N + full)

    def data_residual_rows(self, trials: Sequence[int] | None = None) -> np.ndarray:
        """Indices (into residual_from's vector) of the data rows (not the prior rows)."""
        trials = self.fit_trials if trials is None else trials
        parts = []
        for i in trials:
            a, _ = self.offsets[i]
            parts.append(np.arange(a, a + self.trials[i].residual_index.size))
        return np.concatenate(parts) if parts else np.zeros(0, int)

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
            self.progress.tick()
        return r

    def jacobian(self, z: np.ndarray, columns: Sequence[int] | None = None) -> np.ndarray:
        """Forward differences in z (backward at the upper bound), columns simulated in parallel."""
        z = np.asarray(z, float)
        cols = list(range(len(self.free))) if columns is None else list(columns)
        self.recentre(z)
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
        if self.progress is not None:
            self.progress.tick()
        return J

    def recentre(self, z: np.ndarray) -> None:
        """Move each quick release's simulated F_max factor to its profiled factor at z and
        its F_max sensitivity to the new factor (one simulation of each such trial
        more per call; deterministic, so the fit's path and result are too)."""
        if not self.fmax_centre:
            return
        preds = self.predictions(z)
        tc = self.predictor.trial_condition
        moved = {}
        for i, c in self.fmax_centre.items():
            p = preds.get(tc[i])
            if p is None or not p.ok:
                continue
            f = self.profile(i, self.raw_residual(i, p))[1].get("fmax_factor", c)
            f = min(max(f, 1.0 - FMAX_RANGE), 1.0 + FMAX_RANGE)
            if abs(f - c) > 1e-9:
                moved[i] = f
        if not moved:
            return
        self.fmax_centre.update(moved)
        self._cache = None
        try:
            spec = self.spec_at(z)
        except ValueError:
            return
        conds = sorted({tc[i] for i in moved})
        up = dict(spec.nuisance.fmax_factors)
        for ci in conds:
            up[ci] = up.get(ci, 1.0) * (1.0 + FMAX_STEP)
        bumped = dataclasses.replace(spec, nuisance=dataclasses.replace(spec.nuisance, fmax_factors=tuple(
            sorted(up.items()))))
        p0, p1 = self.predictor.predict_many([spec, bumped], conds)
        # a copy: problems that shared the start's sensitivities keep theirs
        self._sens = {**self.sensitivity, **self._fmax_sensitivities(p0, p1, moved)}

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
    trial_nuisances: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def n_data(self) -> int:
        """Number of data residuals (without the per-trial prior rows)."""
        return int(self.problem.data_residual_rows().size)

    def channel_residuals(self, trials: Sequence[int] | None = None) -> list[tuple[str, np.ndarray, float]]:
        """(channel, profiled residual in channel units, sigma) per trial of the fit."""
        prob = self.problem
        out = []
        for i in (prob.fit_trials if trials is None else trials):
            a, _ = prob.offsets[i]
            t = prob.trials[i]
            n = t.residual_index.size
            out.append((t.channel, self.residual[a:a + n] * t.sigma, t.sigma))
        return out

    def goodness(self, tolerance: float = 0.5):
        """Per channel: chi^2 per residual against the noise SD, autocorrelation, bound
        (``noise.channel_fit``)."""
        from .noise import channel_fit
        return channel_fit(self.channel_residuals(), tolerance)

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


def autocorrelation_inflation(problem: FitProblem, r: np.ndarray) -> float:
    """N / N_eff of the data residuals (>= 1): the variance inflation for residuals that
    are not independent (``noise.effective_n`` per trial)."""
    from .noise import effective_n
    n, ne = 0, 0.0
    for i in problem.fit_trials:
        a, _ = problem.offsets[i]
        rr = r[a:a + problem.trials[i].residual_index.size]
        n += rr.size
        ne += effective_n(rr)
    return max(n / ne, 1.0) if ne > 0 else 1.0


def assess(problem: FitProblem, z: np.ndarray, J: np.ndarray, r: np.ndarray, preds: dict[int, Prediction],
           sd_limit: float = 0.1) -> tuple[np.ndarray, dict[str, ParameterEstimate], list[str]]:
    """Covariance (SI units) and identifiability verdict of each free parameter.

    Gauss-Newton s^2 (J'J)^-1 inflated by N / N_eff for autocorrelated residuals."""
    cov_z, s2 = _covariance(J, r, len(problem.free))
    cov_z = cov_z * autocorrelation_inflation(problem, r)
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
                     time.perf_counter() - t0, message, preds, warns, problem.trial_nuisances(preds))


def free_specs(names: Sequence[str] | None) -> list[ParameterSpec]:
    """ParameterSpecs of a free set (default ``DEFAULT_FREE``)."""
    return [parameter_spec(n) for n in (DEFAULT_FREE if names is None else names)]


__all__.append("free_specs")
__all__.append("assess")
