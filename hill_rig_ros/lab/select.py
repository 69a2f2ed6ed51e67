"""Naming the cause: rank candidate mechanisms by out-of-sample evidence.

Coarse to fine (docs/model-lab.md):

1. **Screen.** Every mechanism of the library is fitted with its own parameters plus
   the key base parameters (``SCREEN_BASE``: F_max, A_rel0, B_rel0, tau_q, the SEE
   shape) and its ``coupled`` ones, briefly from each of two starts (the base fit, the
   parameter file), each with the best of a few starting values of its own parameters.
2. **Refine.** The ``top`` best-screened mechanisms and ``none`` are refitted with all
   free base parameters plus their own, warm-started from the screen.
3. **Leave one group out.** For each candidate and each group (one load: its
   concentric and quick-release trials; or one isometric length), the fit is re-solved
   without that group on its Gauss-Newton model (the Jacobian is at hand; a prior of 1 %
   of each parameter's range keeps parameters that only the left-out group determines
   near the full fit) and the group's residuals are predicted. The score is the held-out
   cost per residual (chi^2/N in noise units: ~1 when the model predicts within noise)
   plus a BIC-like penalty ln(N)/N per mechanism parameter. Lower is better. Every
   candidate refits the same set (its own + all free base parameters). For the gain,
   the held-out trials of the cause and of ``none`` are then *simulated* at the
   leave-one-out parameters.

The cause is the lowest score; ``none`` wins ties within the penalty, and also when the
best-scored mechanism improves the in-sample fit over ``none`` by less than the BIC
penalty (k ln N in chi^2 units: out-of-sample evidence can be carried by one group that is
hard to predict for any model). When the winner reduces to a simpler mechanism
(force-dependent serial damping whose R_SE cannot be told from 1), the simpler one is
named.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy import optimize

from .identify import FitProblem, FitResult, fit
from .mechanisms import MECHANISMS, NONE, SCREEN_BASE, ModelSpec, ParameterSpec, get_value, parameter_spec
from .simulate import Prediction, Predictor

__all__ = ["Candidate", "Ranking", "screen", "refine", "loo", "rank", "LooResult"]


@dataclass
class LooResult:
    """Leave-one-group-out of one candidate: per group the refitted z and the cost."""
    score_chi2: float                       # held-out sum of squares / N (linear model)
    by_group: dict[str, float]              # group -> held-out cost per residual
    steps: dict[str, np.ndarray]            # group -> refitted normalised parameters
    n: int
    predictions: dict[str, dict[int, Prediction]] = field(default_factory=dict)  # simulate_loo
    simulated_chi2: float = float("nan")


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
        free_names = {p.name for p in base_free}
        wanted = [n for n in SCREEN_BASE if n in free_names] + list(mech.coupled)
        base = [parameter_spec(n) for n in dict.fromkeys(wanted) if n not in mech.ignores]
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
        # starting values: the mechanism's own, and "switched off" where it can be
        combos = list(itertools.product(*[p.start for p in mech.parameters]))
        if all(p.off is not None for p in mech.parameters):
            combos.append(tuple(p.off for p in mech.parameters))
        # two start families, each fitted briefly: the base fit (right when the effect is
        # small) and the parameter file (right when the base fit has bent its parameters
        # to mimic a large effect, e.g. tau_q = 5 ms against parallel damping)
        best_res = None
        for s_base in starts:
            best = None
            for combo in combos:
                s = mech.apply(s_base, dict(zip(mech.parameter_names, combo)))
                prob = FitProblem(predictor, s, free, label=f"screen {name}")
                r = prob.residual(prob.start_z())
                c = float(r @ r)
                if best is None or c < best[0]:
                    best = (c, s)
            prob = FitProblem(predictor, best[1], free, progress=progress, label=f"screen {name}")
            res = fit(prob, max_nfev=max_nfev, assess_result=False)
            if best_res is None or res.cost_per_sample < best_res.cost_per_sample:
                best_res = res
        out[name] = Candidate(name, len(mech.parameters), screen=best_res)
    return out


def _base_part(spec: ModelSpec, mech) -> ModelSpec:
    """The base model at the base parameters of ``spec`` (mechanism switched off)."""
    from .mechanisms import ModelSpec as _MS, set_values
    from ..model import Extensions, Variant
    s = _MS(spec.config, Variant.NONE, Extensions())
    offs = {p.spec.path: p.off for p in mech.parameters if p.off is not None and not p.spec.path.startswith("extensions.")}
    return set_values(s, offs) if offs else s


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


def loo_linear(prob: FitProblem, z: np.ndarray, r: np.ndarray, J: np.ndarray,
               ridge: float = 1e4, freeze_below: float = 0.05) -> LooResult:
    """Leave-one-group-out on the Gauss-Newton model of a fit (no simulation).

    For each group the fit is re-solved without the group's rows as a bounded linear
    least-squares problem in the step dz (normal equations of the remaining rows,
    compressed to p x p), and the held-out residuals are predicted as r_g + J_g dz.
    Because every fold re-minimises the same linear model, the score does not depend on
    how far the full fit's optimiser got (a fit stopped early would otherwise gain from
    completing its convergence on the other groups: measured on null data, 0.95 vs 1.08
    for the same model at two convergence levels).

    Parameters that the left-out group alone determines (the remaining rows carry less
    than ``freeze_below`` of their information, diag of J^T J) are held at the full fit
    in that fold, and ``ridge`` (noise units per unit of z squared: a Gaussian prior
    centred on the full fit with SD 1 % of a parameter's range) keeps weakly determined
    combinations from wandering. Why: when the only long isometric length is left out,
    nothing else sees the descending limb; moving its parameters there is arbitrary, and
    that arbitrariness, different for every candidate, swamped the differences between
    them (measured on null data: held-out cost 164 vs 1.3 for that group without any
    prior; 4.06 vs 1.98 for two fits of the same model with the ridge alone).
    """
    pr = prob.predictor
    groups = _groups(pr, prob.fit_trials)
    p = J.shape[1]
    H_all, g_all = J.T @ J, J.T @ r
    total, n_tot = 0.0, 0
    by_group, steps = {}, {}
    d_all = np.maximum(np.diag(H_all), 1e-300)
    for g, members in groups.items():
        held = prob.rows(members)
        Hg = H_all - J[held].T @ J[held]
        b = g_all - J[held].T @ r[held]
        # parameters the left-out group alone determines (it carries > 95 % of their
        # information) stay at the full fit in this fold: the remaining data say nothing
        # about them, and a prediction with them moved is arbitrary
        act = np.diag(Hg) >= freeze_below * d_all
        dz = np.zeros(p)
        if act.any():
            H = Hg[np.ix_(act, act)] + ridge * np.eye(int(act.sum()))
            try:
                R = np.linalg.cholesky(H).T
            except np.linalg.LinAlgError:
                w, V = np.linalg.eigh(H)
                R = (V * np.sqrt(np.maximum(w, 1e-12))).T
            rhs = -np.linalg.solve(R.T, b[act])   # ||R dz - rhs||^2 = ||J_-g dz + r_-g||^2 + ridge |dz|^2 + c
            sol = optimize.lsq_linear(R, rhs, bounds=(-z[act], 1.0 - z[act]), method="bvls")
            dz[act] = sol.x
        rg = r[held] + J[held] @ dz
        by_group[g] = float(rg @ rg) / max(rg.size, 1)
        steps[g] = np.clip(z + dz, 0.0, 1.0)
        total += float(rg @ rg)
        n_tot += rg.size
    return LooResult(total / max(n_tot, 1), by_group, steps, n_tot)


def loo(fitres: FitResult, ridge: float = 1e4) -> LooResult:
    """``loo_linear`` of a fit result."""
    return loo_linear(fitres.problem, fitres.z, fitres.residual, fitres.jac, ridge)


def simulate_loo(prob: FitProblem, lr: LooResult) -> LooResult:
    """Simulate every group's held-out trials at its leave-one-out parameters (for the
    gain: real predictions, not the linear model). Fills ``lr.predictions`` and
    ``lr.simulated_chi2``."""
    pr = prob.predictor
    groups = _groups(pr, prob.fit_trials)
    total, n = 0.0, 0
    for g, members in groups.items():
        preds = prob.predict_at([lr.steps[g]], pr.conditions_for(members))[0]
        rg = np.concatenate([prob.trial_residual(i, preds[pr.trial_condition[i]]) for i in members])
        lr.predictions[g] = preds
        total += float(rg @ rg)
        n += rg.size
    lr.simulated_chi2 = total / max(n, 1)
    return lr


def _assembled(cand: Candidate, none_fit: FitResult, base_free: Sequence[ParameterSpec]):
    """Problem, z, r and J over (own + all base free parameters) for a screened-only
    candidate: its own and coupled columns from the screen Jacobian, the other base
    columns from the refined base fit (same rows, same normalised coordinates), so that
    its leave-one-out refits the same parameter set as a refined candidate's."""
    scr = cand.screen
    mech = MECHANISMS[cand.name]
    free = _mech_free(mech, base_free, coupled_only=False)
    prob = FitProblem(scr.problem.predictor, scr.spec, free, label=f"assembled {cand.name}")
    z = prob.start_z()
    scr_cols = {p.name: j for j, p in enumerate(scr.problem.free)}
    base_cols = {p.name: j for j, p in enumerate(none_fit.problem.free)}
    J = np.empty((scr.residual.size, len(free)))
    for j, p in enumerate(free):
        if p.name in scr_cols:
            J[:, j] = scr.jac[:, scr_cols[p.name]]
        else:
            J[:, j] = none_fit.jac[:, base_cols[p.name]]
    return prob, z, scr.residual, J


def mech_params(name: str) -> int:
    return len(MECHANISMS[name].parameters) if name in MECHANISMS else 0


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
    # fairness: a nested mechanism (at "off" it is the base model) that ended with a lower
    # in-sample cost than none found a better point of the base model itself (the fits
    # stop at a tolerance); restart none from there, so that no candidate can win by
    # convergence luck (measured on null data: 0.9378 vs 0.9390 per residual, enough
    # to flip a ranking through the held-out score)
    base_c = cands[NONE]
    for name in chosen[1:]:
        c = cands[name]
        mech = MECHANISMS[name]
        if mech.nested and c.fine.cost_per_sample < base_c.fine.cost_per_sample * (1 - 1e-9):
            start = _base_part(c.fine.spec, mech)
            restart = Candidate(NONE, 0, screen=base_c.screen)
            restart.fine = None
            restart.screen = base_c.screen
            prob = FitProblem(predictor, start, list(base_free), progress=progress, label="refine none (restart)")
            fr = fit(prob, max_nfev=refine_nfev)
            if fr.cost_per_sample < base_c.fine.cost_per_sample:
                base_c.fine = fr
                base_c.loo = loo(fr)
                base_c.score = base_c.loo.score_chi2
                notes.append(f"none restarted from the base-model part of the {name} fit "
                             f"(in-sample cost {fr.cost_per_sample:.6g} per residual)")
    none_fit = cands[NONE].fine
    for c in screened[top:]:
        # screened out: same parameter set as the refined ones (see _assembled)
        prob, z, r, J = _assembled(c, none_fit, base_free)
        c.loo = loo_linear(prob, z, r, J)
        c.score = c.loo.score_chi2 + pen * c.n_params
        c.stage = "screen"
    order = sorted(cands, key=lambda k: (cands[k].score, cands[k].n_params))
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
    # significance: out-of-sample evidence alone can be carried by one hard-to-predict
    # group (measured on null data: the light-load quick release, which the undamped
    # model drives near the eccentric pole, gave 2.2 vs 1.4 held-out cost per residual for
    # base and Coulomb friction at 5e-5 N); the cause must also improve the in-sample fit
    # over none by more than the BIC penalty, ln(N) per parameter in chi^2 units
    if mech is not None and cause != NONE:
        n_res = cands[NONE].best_fit.residual.size
        gain_chi2 = (cands[NONE].best_fit.cost_per_sample - cands[winner].best_fit.cost_per_sample) * n_res
        need = mech_params(winner) * math.log(n_res)
        if gain_chi2 < need:
            notes.append(f"{winner} scored best out of sample but improves the in-sample fit over none by "
                         f"only {gain_chi2:.3g} (chi^2 units) < {need:.3g} = k ln N: none")
            cause = NONE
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
