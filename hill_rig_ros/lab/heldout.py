"""Held-out evidence of a candidate's fit: leave one group out.

A group is one load (its concentric and quick-release observations) or one isometric
length (``Observation.group``). For each group the fit is redone without it and the group
is predicted:

- ``loo_refit``: real refits and real simulations (what the verdict uses, ``evidence``);
- ``loo_linear``: the Gauss-Newton model of the full fit re-solved without the group's
  rows (no simulation; for screened-only candidates, ``assembled`` puts their parameter
  set together from the screen and the base fit).

A parameter that only the left-out group determines is frozen (at the full fit in
``loo_linear``, at the parameter file in ``loo_refit``) and the group listed as
``unpredictable``: nothing else says where that parameter is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy import optimize

from .identify import FitProblem, FitResult
from .mechanisms import MECHANISMS, ModelSpec, ParameterSpec, get_value
from .screening import Candidate, mechanism_free
from .simulate import Prediction, Predictor

__all__ = ["LooResult", "trial_groups", "loo_linear", "loo_refit", "assembled", "MIN_INFORMATION"]


@dataclass
class LooResult:
    """Leave-one-group-out of one candidate: per group the refitted z and the cost."""
    score_chi2: float                       # held-out sum of squares / N (linear model)
    by_group: dict[str, float]              # group -> held-out cost per residual
    steps: dict[str, np.ndarray]            # group -> refitted normalised parameters
    n: int
    predictions: dict[str, dict[int, Prediction]] = field(default_factory=dict)  # loo_refit
    simulated_chi2: float = float("nan")
    unpredictable: dict[str, list[str]] = field(default_factory=dict)  # group -> parameters frozen at the file
    refit: bool = False                     # True: real refits and simulations (loo_refit)
    n_by_group: dict[str, int] = field(default_factory=dict)
    score_groups: list[str] = field(default_factory=list)

    def score_over(self, groups: Sequence[str]) -> float:
        """Held-out cost per residual over ``groups`` (residual-weighted)."""
        if not self.n_by_group:
            return self.score_chi2
        n = sum(self.n_by_group[g] for g in groups)
        return sum(self.by_group[g] * self.n_by_group[g] for g in groups) / max(n, 1)



def trial_groups(predictor: Predictor, trials: Sequence[int]) -> dict[str, list[int]]:
    """The observations (indices) of each leave-one-out group among ``trials``."""
    out: dict[str, list[int]] = {}
    for i in trials:
        out.setdefault(predictor.trials[i].group, []).append(i)
    return out



#: information (noise units per unit of normalised range^2) above which the remaining
#: groups determine a parameter on their own: the 1 % prior of ``loo_linear``'s ridge
MIN_INFORMATION = 1e4


def _determined(info_rest: np.ndarray, info_all: np.ndarray, freeze_below: float) -> np.ndarray:
    """Parameters a fold may refit: the remaining groups carry at least ``freeze_below``
    of their information, or determine them well on their own (``MIN_INFORMATION``: a
    light-load quick release may carry 99 % of a damping's information while the other
    loads still pin it to 1 % of its range), or they have no visible effect at all."""
    return (info_rest >= freeze_below * info_all) | (info_rest >= MIN_INFORMATION) | (info_all < 1.0)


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
    groups = trial_groups(pr, prob.fit_trials)
    p = J.shape[1]
    H_all, g_all = J.T @ J, J.T @ r
    total, n_tot = 0.0, 0
    by_group, steps, n_by = {}, {}, {}
    d_all = np.maximum(np.diag(H_all), 1e-300)
    to_noise = prob.noise_row_scale()
    for g, members in groups.items():
        held = prob.rows(members)
        Hg = H_all - J[held].T @ J[held]
        b = g_all - J[held].T @ r[held]
        # parameters the left-out group alone determines (it carries > 95 % of their
        # information) stay at the full fit in this fold: the remaining data say nothing
        # about them, and a prediction with them moved is arbitrary
        # (a parameter without visible effect, |J_j|^2 < 1 over its whole range, is never
        # frozen: it cannot change a prediction either way)
        act = _determined(np.diag(Hg), d_all, freeze_below)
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
        rg = (r[held] + J[held] @ dz) * to_noise[held]     # noise units, comparable between candidates
        by_group[g] = float(rg @ rg) / max(rg.size, 1)
        n_by[g] = rg.size
        steps[g] = np.clip(z + dz, 0.0, 1.0)
        total += float(rg @ rg)
        n_tot += rg.size
    return LooResult(total / max(n_tot, 1), by_group, steps, n_tot, n_by_group=n_by)



def _prior_z(prob: FitProblem, prior_spec: ModelSpec | None) -> np.ndarray:
    """The prior knowledge in the problem's coordinates: the parameter file's values
    (mechanism parameters at their "off" value or the fit's start where they have none)."""
    off = {mp.spec.name: mp.off for m in MECHANISMS.values() for mp in m.parameters}
    vals = {}
    for p in prob.free:
        if p.name in off:
            # no knowledge of a mechanism is its absence ("off"), or the fit's start
            v = off[p.name] if off[p.name] is not None else get_value(prob.spec0, p.path)
        elif prior_spec is not None:
            v = get_value(prior_spec, p.path)
        else:
            v = get_value(prob.spec0, p.path)
        vals[p.name] = p.clip(v)
    return prob.z_of(vals)



def loo_refit(fitres: FitResult, prior_spec: ModelSpec | None, n_iter: int = 2, ridge: float = 1e2,
              freeze_below: float = 0.05, progress=None) -> LooResult:
    """Leave-one-group-out with real refits and real simulations (issue 8, section 4).

    For every group g, all free parameters (with the nuisances) are refitted on the
    remaining groups and the group is predicted by simulation:

    1. warm start: the Gauss-Newton step of the full fit's linear model on the remaining
       rows (``loo_linear``), except that parameters the remaining rows do not determine
       (< ``freeze_below`` of their information) go to the parameter file's value - no
       parameter keeps a value fitted with the group it predicts;
    2. ``n_iter`` chord (simplified Gauss-Newton) iterations with real residuals: the
       step solves the full fit's Jacobian restricted to the remaining rows against the
       *simulated* remaining residuals (Levenberg term ``ridge`` per unit z^2, bounds);
       a step that does not lower the remaining cost is not taken;
    3. the group's trials are simulated at the refitted parameters; their per-trial
       nuisances (transducer offset, F_max factor with its prior) are profiled on the
       trial itself, as for any trial.

    Every fold's iterate is simulated over all conditions in one batch (the held-out
    prediction of each iterate comes for free). Returns the held-out cost per residual
    (data rows), per group, the fold parameters and the held-out predictions; groups
    with frozen parameters are listed in ``unpredictable``.
    """
    prob, z, r, J = fitres.problem, fitres.z, fitres.residual, fitres.jac
    pr = prob.predictor
    groups = trial_groups(pr, prob.fit_trials)
    names = list(groups)
    zp = _prior_z(prob, prior_spec)
    lin = loo_linear(prob, z, r, J, ridge=1e4, freeze_below=freeze_below)
    H_all = np.maximum(np.diag(J.T @ J), 1e-300)
    rows_R, rows_H, act, zk = {}, {}, {}, {}
    for g in names:
        held = groups[g]
        rest = [i for i in prob.fit_trials if i not in set(held)]
        rows_H[g] = prob.rows(held)
        rows_R[g] = prob.rows(rest)
        JR = J[rows_R[g]]
        act[g] = _determined(np.diag(JR.T @ JR), H_all, freeze_below)
        z0 = lin.steps[g].copy()
        z0[~act[g]] = zp[~act[g]]
        zk[g] = z0
    cost_R = {g: float("inf") for g in names}
    held_preds: dict[str, dict[int, Prediction]] = {}
    held_r: dict[str, np.ndarray] = {}
    cur_rR: dict[str, np.ndarray] = {}  # each group's remaining residuals at its best iterate
    for it in range(n_iter + 1):
        if it > 0:
            trial = {}
            for g in names:
                a = act[g]
                if not a.any():
                    continue
                JR = J[rows_R[g]][:, a]
                rR = cur_rR[g]
                A = np.vstack([JR, math.sqrt(ridge) * np.eye(int(a.sum()))])
                b = np.concatenate([-rR, np.zeros(int(a.sum()))])
                sol = optimize.lsq_linear(A, b, bounds=(-zk[g][a], 1.0 - zk[g][a]), method="bvls")
                zn = zk[g].copy()
                zn[a] = np.clip(zn[a] + sol.x, 0.0, 1.0)
                trial[g] = zn
            cand_z = trial
        else:
            cand_z = dict(zk)
        if not cand_z:
            break
        order = list(cand_z)
        preds = prob.predict_at([cand_z[g] for g in order])
        if progress is not None:
            progress.tick()
        for g, pg in zip(order, preds):
            rr = prob.residual_from(pg)
            rR, rH = rr[rows_R[g]], rr[rows_H[g]]
            c = float(rR @ rR)
            if c < cost_R[g]:
                cost_R[g] = c
                zk[g] = cand_z[g]
                cur_rR[g] = rR
                held_r[g] = rH
                held_preds[g] = {ci: pg[ci] for ci in pr.conditions_for(groups[g])}
    total, n_tot = 0.0, 0
    by_group, n_by = {}, {}
    for g in names:
        members = groups[g]
        # data rows of the held-out residual (without the prior rows of the F_max factors)
        parts, off = [], 0
        for i in members:
            n_i = prob.trials[i].residual_index.size
            # in noise units, comparable between candidates whatever their fits' weights
            parts.append(held_r[g][off:off + n_i] * (prob.units[i] / prob.trials[i].sigma))
            off += n_i + prob._n_prior_rows(i)
        rg = np.concatenate(parts) if parts else np.zeros(0)
        by_group[g] = float(rg @ rg) / max(rg.size, 1)
        n_by[g] = rg.size
        total += float(rg @ rg)
        n_tot += rg.size
    out = LooResult(total / max(n_tot, 1), by_group, zk, n_tot, n_by_group=n_by)
    out.predictions = held_preds
    out.simulated_chi2 = out.score_chi2
    out.unpredictable = {g: [prob.free[j].name for j in np.flatnonzero(~act[g])] for g in names if (~act[g]).any()}
    out.refit = True
    return out



def assembled(cand: Candidate, none_fit: FitResult, base_free: Sequence[ParameterSpec]):
    """Problem, z, r and J over (own + all base free parameters) for a screened-only
    candidate: its own and coupled columns from the screen Jacobian, the other base
    columns from the refined base fit (same rows, same normalised coordinates), so that
    its leave-one-out refits the same parameter set as a refined candidate's."""
    scr = cand.screen
    mech = MECHANISMS[cand.name]
    free = mechanism_free(mech, base_free, coupled_only=False)
    prob = FitProblem(scr.problem.predictor, scr.spec, free, label=f"assembled {cand.name}",
                      nuisance=scr.problem.nuisance, sensitivity=scr.problem.sensitivity)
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

