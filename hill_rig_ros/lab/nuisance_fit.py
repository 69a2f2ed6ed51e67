"""Per-trial nuisances of a fit: which are on (``NuisanceOptions``), and their bookkeeping
for one fit problem (``TrialNuisances``: the F_max sensitivities, the analytic profile of
the transducer offset and the F_max factor, the quick releases' simulated factors).

docs/model-lab.md, "Nuisances": per-trial nuisances are profiled analytically; for each
trial the residual e and the design A (constant, F_max sensitivity) give
x* = -(A'A + Lambda)^-1 A'e, and the residual [e + A x*, Lambda^(1/2) x*] enters the least
squares, so the optimiser sees the minimum over the nuisances.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .mechanisms import ParameterSpec, get_value, set_values
from .simulate import Prediction

__all__ = ["NuisanceOptions", "TrialNuisances", "FMAX_STEP", "FMAX_RANGE"]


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


class TrialNuisances:
    """The per-trial nuisances of one ``identify.FitProblem`` (``problem``): which trial has
    an offset or an F_max factor, the F_max sensitivities, the profile, and the factor at
    which each quick release is simulated (``fmax_centre``)."""

    def __init__(self, problem, sensitivity: dict[int, np.ndarray] | None = None):
        self.problem = problem
        self.options: NuisanceOptions = problem.nuisance
        # per-trial F_max sensitivity (noise units per relative F_max change, whatever the
        # problem's weights), computed at the start point on first use, or shared from
        # another problem
        self._sens = sensitivity
        # per trial: (sensitivity, (size, centre, unit, sigma), its profile's design)
        self._designs: dict[int, tuple] = {}
        # F_max factor per quick-release trial at which it is simulated (its "centre"): a
        # light load released from the held force moves so far that a 1 % F_max change is
        # far outside the linear profile (measured: 200 g, chi^2/N 15 000 linearised vs 1
        # simulated), so the profile only corrects around a simulated factor, and the
        # centres move to the profiled factors at every Jacobian (``recentre``). They
        # travel with the spec (Nuisance.fmax_factors): a problem started from a fit's spec
        # starts from its centres.
        pr = problem.predictor
        at = dict(problem.spec0.nuisance.fmax_factors)
        self.fmax_centre: dict[int, float] = {
            i: float(at.get(pr.trial_condition[i], 1.0))
            for i in range(len(problem.trials)) if self.centred(i)}

    def has_offset(self, i: int) -> bool:
        return self.options.force_offsets and self.problem.trials[i].channel == "force"

    def has_fmax(self, i: int) -> bool:
        return self.options.fmax_variability and hasattr(self.problem.trials[i], "condition")

    def centred(self, i: int) -> bool:
        return self.has_fmax(i) and self.problem.trials[i].mode == "quick_release"

    def n_prior_rows(self, i: int) -> int:
        return 1 if self.has_fmax(i) else 0

    @property
    def sensitivity(self) -> dict[int, np.ndarray]:
        """Per trial: d(raw residual)/d(relative F_max), at the problem's start point."""
        if self._sens is None:
            self._sens = {}
            if self.options.fmax_variability:
                z0 = self.problem.start_z()
                s0 = self.problem.spec_at(z0)
                fm = get_value(s0, "muscle.F_max_N")
                s1 = set_values(s0, {"muscle.F_max_N": fm * (1.0 + FMAX_STEP)})
                p0, p1 = self.problem.predictor.predict_many([s0, s1], self.problem.conditions, lean=True)
                self._sens = self._fmax_sensitivities(p0, p1, self.problem.fit_trials)
        return self._sens

    def _fmax_sensitivities(self, p0: dict[int, Prediction], p1: dict[int, Prediction],
                            trials) -> dict[int, np.ndarray]:
        """Per trial: d(residual in noise units)/d(relative F_max) from predictions at F_max
        and at F_max (1 + FMAX_STEP) (trials whose predictions failed are left out)."""
        out = {}
        prob = self.problem
        for i in trials:
            c = prob.predictor.trial_condition[i]
            if p0[c].ok and p1[c].ok:
                to_noise = prob.units[i] / prob.trials[i].sigma
                out[i] = (prob.raw_residual(i, p1[c]) - prob.raw_residual(i, p0[c])) / FMAX_STEP * to_noise
        return out

    def profile(self, i: int, e: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """Trial residual with its per-trial nuisances profiled out.

        Design columns: a constant (transducer offset, isometric, no prior) and the F_max
        sensitivity g (relative change x of the F_max factor from the factor c at which the
        trial was simulated, 1 unless ``fmax_centre``; prior SD fmax_sd on c (1 + x) - 1).
        Minimises |e + A x|^2 + sum_k w_k (a_k x_k + b_k)^2 over x and returns
        [e + A x*, sqrt(w) (a x* + b)] (a residual vector whose sum of squares is that
        minimum) and x* in SI terms."""
        g = self.sensitivity.get(i) if self.has_fmax(i) else None
        c = self.fmax_centre.get(i, 1.0)
        unit = self.problem.units[i]
        # the design depends on the trial, its sensitivity, centre, noise and unit, not on
        # e: it is built once per those (a fit profiles every trial of every column alike)
        key = (e.size, c, unit, self.problem.trials[i].sigma)
        hit = self._designs.get(i)
        if hit is not None and hit[0] is g and hit[1] == key:
            A, H, w, a, b, names = hit[2]
        else:
            cols, w, a, b, names = [], [], [], [], []
            if self.has_offset(i):
                cols.append(np.ones(e.size))
                w.append(0.0), a.append(0.0), b.append(0.0)
                names.append("offset")
            if self.has_fmax(i):
                # the sensitivity in this problem's residual units
                cols.append(np.zeros(e.size) if g is None else g * (self.problem.trials[i].sigma / unit))
                w.append(1.0 / self.options.fmax_sd ** 2), a.append(c), b.append(c - 1.0)
                names.append("fmax")
            if not cols:
                A = H = None
            else:
                A = np.column_stack(cols)
                w, a, b = np.array(w), np.array(a), np.array(b)
                H = A.T @ A + np.diag(w * a * a) + 1e-12 * np.eye(len(cols))
            self._designs[i] = (g, key, (A, H, w, a, b, names))
        if A is None:
            return e, {}
        x = -np.linalg.solve(H, A.T @ e + w * a * b)
        out = e + A @ x
        info = {}
        if "offset" in names:
            # data - model = offset: x (residual units) times the unit
            info["offset_N"] = float(x[names.index("offset")] * self.problem.units[i])
        if "fmax" in names:
            k = names.index("fmax")
            info["fmax_factor"] = float(c * (1.0 + x[k]))
            out = np.concatenate([out, [math.sqrt(w[k]) * (a[k] * x[k] + b[k])]])
        return out, info

    def trial_nuisances(self, preds: dict[int, Prediction]) -> dict[str, dict[str, float]]:
        """Per trial name: the profiled per-trial nuisances at ``preds``."""
        out = {}
        for i in self.problem.fit_trials:
            p = preds[self.problem.predictor.trial_condition[i]]
            if p.ok:
                info = self.profile(i, self.problem.raw_residual(i, p))[1]
                if info:
                    out[self.problem.trials[i].name] = info
        return out

    def corrected_prediction(self, i: int, pred: Prediction) -> Prediction:
        """``pred`` with trial i's profiled per-trial nuisances added to its measured signal
        (transducer offset, F_max factor times the F_max sensitivity), interpolated over the
        record from the residual samples: what the model predicts for that trial."""
        if not pred.ok or i not in self.problem.offsets:
            return pred
        t = self.problem.trials[i]
        e = self.problem.raw_residual(i, pred)
        prof, _ = self.profile(i, e)
        corr = (prof[:e.size] - e) * self.problem.units[i]   # channel units at the residual samples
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

    def recentre(self, z: np.ndarray) -> None:
        """Move each quick release's simulated F_max factor to its profiled factor at z and
        its F_max sensitivity to the new factor (one simulation of each such trial
        more per call; deterministic, so the fit's path and result are too)."""
        if not self.fmax_centre:
            return
        preds = self.problem.predictions(z)
        tc = self.problem.predictor.trial_condition
        moved = {}
        for i, c in self.fmax_centre.items():
            p = preds.get(tc[i])
            if p is None or not p.ok:
                continue
            f = self.profile(i, self.problem.raw_residual(i, p))[1].get("fmax_factor", c)
            f = min(max(f, 1.0 - FMAX_RANGE), 1.0 + FMAX_RANGE)
            if abs(f - c) > 1e-9:
                moved[i] = f
        if not moved:
            return
        self.fmax_centre.update(moved)
        self.problem._cache = None
        try:
            spec = self.problem.spec_at(z)
        except ValueError:
            return
        conds = sorted({tc[i] for i in moved})
        up = dict(spec.nuisance.fmax_factors)
        for ci in conds:
            up[ci] = up.get(ci, 1.0) * (1.0 + FMAX_STEP)
        bumped = dataclasses.replace(spec, nuisance=dataclasses.replace(spec.nuisance, fmax_factors=tuple(
            sorted(up.items()))))
        p0, p1 = self.problem.predictor.predict_many([spec, bumped], conds, lean=True)
        # a copy: problems that shared the start's sensitivities keep theirs
        self._sens = {**self.sensitivity, **self._fmax_sensitivities(p0, p1, moved)}
