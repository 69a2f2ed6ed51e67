"""Naming the cause: rank candidate mechanisms by out-of-sample evidence.

Coarse to fine (docs/model-lab.md):

1. **Screen.** Every mechanism of the library is fitted with its own parameters plus
   the few base parameters it is coupled with (``Mechanism.coupled``), from the better
   of two starts (the base fit, the parameter file) and a few starting values of its
   own parameters. Cheap: a handful of Jacobian columns.
2. **Refine.** The ``top`` best-screened mechanisms and ``none`` are refitted with all
   free base parameters plus their own, warm-started from the screen.
3. **Leave one group out.** For each refined candidate and each group (one load: its
   concentric and quick-release trials; or one isometric length), the parameters are
   refitted without that group by one bounded Gauss-Newton step from the full fit
   (the Jacobian is at hand), and the left-out trials are *simulated* at the refitted
   parameters. The score is the held-out cost per residual (chi^2/N in noise units:
   ~1 when the model predicts within noise) plus a BIC-like penalty ln(N)/N per
   mechanism parameter. Lower is better.

The cause is the lowest score; ``none`` wins ties within the penalty. When the winner
reduces to a simpler mechanism (force-dependent serial damping whose R_SE cannot be told
from 1), the simpler one is named.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy import optimize

from .identify import FitProblem, FitResult, fit, free_specs
from .mechanisms import MECHANISMS, NONE, ModelSpec, ParameterSpec, get_value, parameter_spec
from .simulate import Prediction, Predictor

__all__ = ["Candidate", "Ranking", "screen", "refine", "loo", "rank", "LooResult"]


@dataclass
class LooResult:
    """Held-out predictions of one candidate: per group the refitted z and the residuals."""
    score_chi2: float                       # sum of held-out squared residuals / N
    by_group: dict[str, float]              # group -> held-out cost per residual
    predictions: dict[str, dict[int, Prediction]]  # group -> predictions of its conditions
    n: int


@dataclass
class Candidate:
    name: str
    n_params: int
    screen: FitResult | None = None
    fine: FitResult | None = None
    loo: LooResult | None = None
    score: float = float("inf")
    stage: str = "screen"
    note: str = ""

    @property
    def best_fit(self) -> FitResult | None:
        return self.fine or self.screen


@dataclass
class Ranking:
    candidates: dict[str, Candidate]
    order: list[str]
    cause: str
    winner: str                 # the best-scored name (before a reduction)
    margin: float
    margin_groups: float        # fraction of groups where the cause beats the runner-up
    penalty_per_param: float
    notes: list[str] = field(default_factory=list)


def _groups(predictor: Predictor, trials: Sequence[int]) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for i in trials:
        out.setdefault(predictor.trials[i].group, []).append(i)
    return out


def _mech_free(mech, base_free: Sequence[ParameterSpec], coupled_only: bool) -> list[ParameterSpec]:
    own = [p.spec for p in mech.parameters]
    if coupled_only:
        base = [parameter_spec(n) for n in mech.coupled if n not in mech.ignores]
    else:
        base = [p for p in base_free if p.name not in mech.ignores]
    names = {p.name for p in own}
    return own + [p for p in base if p.name not in names]


def screen(predictor: Predictor, base_fit: FitResult, file_spec: ModelSpec, base_free: Sequence[ParameterSpec],
           max_nfev: int = 12, progress: Callable[[str], None] | None = None) -> dict[str, Candidate]:
    """Stage 1: fit each mechanism's own + coupled parameters (cheap)."""
    out = {NONE: Candidate(NONE, 0, screen=base_fit, stage="screen")}
    starts = [base_fit.spec] + ([file_spec] if file_spec is not None else [])
    for name, mech in MECHANISMS.items():
        free = _mech_free(mech, base_free, coupled_only=True)
        best = None
        # starting values: the mechanism's own, and "switched off" (nested in the base
        # model, so the screen can never end worse than the base fit it starts from)
        combos = list(itertools.product(*[p.start for p in mech.parameters]))
        if all(p.off is not None for p in mech.parameters):
            combos.append(tuple(p.off for p in mech.parameters))
        for s_base in starts:
            for combo in combos:
                s = mech.apply(s_base, dict(zip(mech.parameter_names, combo)))
                prob = FitProblem(predictor, s, free, label=f"screen {name}")
                r = prob.residual(prob.start_z())
                c = float(r @ r)
                if best is None or c < best[0]:
                    best = (c, s)
        prob = FitProblem(predictor, best[1], free, progress=progress, label=f"screen {name}")
        res = fit(prob, max_nfev=max_nfev, assess_result=False)
        out[name] = Candidate(name, len(mech.parameters), screen=res)
    return out


def refine(predictor: Predictor, cand: Candidate, base_free: Sequence[ParameterSpec], max_nfev: int = 25,
           progress: Callable[[str], None] | None = None) -> FitResult:
    """Stage 2: all free base parameters plus the mechanism's own, warm start."""
    start = cand.best_fit.spec
    if cand.name == NONE:
        free = list(base_free)
    else:
        free = _mech_free(MECHANISMS[cand.name], base_free, coupled_only=False)
    for p in free:  # a screened value may sit exactly on a bound: fine; outside is not
        v = get_value(start, p.path)
        if not (p.lower <= v <= p.upper):
            raise ValueError(f"refine {cand.name}: {p.name} = {v!r} outside [{p.lower}, {p.upper}]")
    prob = FitProblem(predictor, start, free, progress=progress, label=f"refine {cand.name}")
    return fit(prob, max_nfev=max_nfev)


def loo(fitres: FitResult, ridge: float = 1.0) -> LooResult:
    """Leave-one-group-out by one bounded Gauss-Newton step, then simulation.

    ``ridge`` (noise units per unit of z) keeps the step finite in directions the
    remaining data do not constrain (e.g. isometric-only parameters when the only
    isometric length is left out).
    """
    prob = fitres.problem
    pr = prob.predictor
    z, r, J = fitres.z, fitres.residual, fitres.jac
    groups = _groups(pr, prob.fit_trials)
    total, n_tot = 0.0, 0
    by_group, preds_by_group = {}, {}
    p = J.shape[1]
    H_all, g_all = J.T @ J, J.T @ r
    for g, members in groups.items():
        held = prob.rows(members)
        # normal equations of the remaining rows, compressed to a p x p least-squares
        # problem ||R d + R^-T J'r||^2 (R'R = J'J without the held-out rows + ridge)
        H = H_all - J[held].T @ J[held] + ridge * np.eye(p)
        b = g_all - J[held].T @ r[held]
        try:
            R = np.linalg.cholesky(H).T
        except np.linalg.LinAlgError:
            w, V = np.linalg.eigh(H)
            R = (V * np.sqrt(np.maximum(w, 1e-12))).T
        rhs = -np.linalg.solve(R.T, b)
        sol = optimize.lsq_linear(R, rhs, bounds=(-z, 1.0 - z), method="bvls")
        zg = np.clip(z + sol.x, 0.0, 1.0)
        conds = pr.conditions_for(members)
        preds = pr.predict(prob.spec_at(zg), conds)
        rg = np.concatenate([prob.trial_residual(i, preds[pr.trial_condition[i]]) for i in members])
        by_group[g] = float(rg @ rg) / max(rg.size, 1)
        preds_by_group[g] = preds
        total += float(rg @ rg)
        n_tot += rg.size
    return LooResult(total / max(n_tot, 1), by_group, preds_by_group, n_tot)


def rank(predictor: Predictor, base_fit: FitResult, file_spec: ModelSpec | None,
         base_free: Sequence[ParameterSpec], top: int = 3, screen_nfev: int = 12, refine_nfev: int = 25,
         penalty: float | None = None, progress: Callable[[str], None] | None = None) -> Ranking:
    """Screen, refine the best ``top`` and ``none``, score by leave-one-group-out."""
    cands = screen(predictor, base_fit, file_spec, base_free, max_nfev=screen_nfev, progress=progress)
    n = base_fit.residual.size
    pen = (math.log(n) / n) if penalty is None else penalty
    # screen order: in-sample cost per residual (mechanisms only)
    screened = sorted((c for c in cands.values() if c.name != NONE), key=lambda c: c.screen.cost_per_sample)
    chosen = [NONE] + [c.name for c in screened[:top]]
    notes = []
    for name in chosen:
        c = cands[name]
        c.fine = refine(predictor, c, base_free, max_nfev=refine_nfev, progress=progress)
        c.loo = loo(c.fine)
        c.score = c.loo.score_chi2 + pen * c.n_params
        c.stage = "refined"
    for c in screened[top:]:
        # screened out: scored from the screen fit (its own + coupled parameters only)
        c.loo = loo(c.screen)
        c.score = c.loo.score_chi2 + pen * c.n_params
        c.stage = "screen"
    order = sorted(cands, key=lambda k: (cands[k].score, cands[k].n_params))
    # refined candidates rank before screened-out ones with a better-looking score? no:
    # a screened-out score comes from a poorer fit, so it can only be worse than its
    # refined value; keep the plain order.
    winner = order[0]
    cause = winner
    # the honest answer when the force dependence is not resolved (issue: R_SE ~ 1)
    mech = MECHANISMS.get(winner)
    if mech is not None and mech.reduces_to is not None:
        simpler, test, _ = mech.reduces_to
        fr = cands[winner].best_fit
        if test(fr.values, fr.sds):
            notes.append(f"{winner}: fitted R_SE = {fr.values.get('R_SE', float('nan')):.3g} "
                         f"± {fr.sds.get('R_SE', float('nan')):.2g} cannot be told from 1, so the "
                         f"simpler {simpler} is named")
            cause = simpler
    # a mechanism whose parameters all sit where they switch it off is no mechanism
    if mech is not None and cause == winner:
        fr = cands[winner].best_fit
        offs = [(p.spec.name, p.off) for p in mech.parameters if p.off is not None]
        if offs and all(abs(fr.values[nm] - off) <= max(2 * fr.sds.get(nm, 0.0), 1e-12) for nm, off in offs):
            notes.append(f"{winner}: fitted magnitude indistinguishable from zero, so none")
            cause = NONE
    runner = next((k for k in order if k != winner), None)
    margin = cands[runner].score - cands[winner].score if runner else float("inf")
    frac = float("nan")
    if runner and cands[runner].loo and cands[winner].loo:
        a, b = cands[winner].loo.by_group, cands[runner].loo.by_group
        common = [g for g in a if g in b]
        frac = float(np.mean([a[g] < b[g] for g in common])) if common else float("nan")
    return Ranking(cands, order, cause, winner, float(margin), frac, pen, notes)
