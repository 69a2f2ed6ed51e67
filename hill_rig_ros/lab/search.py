"""The lab's search for the cause, stage by stage, on any observations.

``search`` runs, in this order and at every effort (the effort's budget decides how much
each stage does, never the verdict it is heading for):

1. base fit: the standard Hill model with the nuisances, from the parameter file;
2. screen, refine and held-out refits (``ranking.rank``): every mechanism briefly, the
   best ``top`` and ``none`` fully, each scored by leave-one-group-out refits;
3. polish (``polish_nfev``): ``none``, the best candidate and the refined mechanism with
   the lowest in-sample cost fitted further from where the refinement stopped, so that
   no answer depends on an optimiser's budget running out;
4. extend (``extend_top``): the mechanisms not yet refined are refined and scored too,
   and the ones just refined polished; then every smaller mechanism nested in a larger
   one and the larger start from each other's fit (``_reduce_nested``);
5. restarts (``restarts``): the base model fitted again from every one of ``restarts``
   starts drawn around the parameter file (``RESTART_SPREAD``); the best fit replaces
   ``none``'s if it is better;
6. the verdict, once, on the final ranking: the held-out evidence (``evidence``) judged by
   the calibrated thresholds (``verdict.decide``); unless it is ``none``, the best
   candidate's refined fit with its held-out refits, for the findings and the gain
   (refined here if no stage refined it, e.g. a reduction to a screened-out mechanism).

Which stages run, and how much each fits, follows from the budget alone: nothing before
the verdict looks at a verdict or at whether a fit is within noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .evidence import collect, compute
from .heldout import loo_refit
from .identify import FitProblem, FitResult, NuisanceOptions, fit, reweighted_fit
from .mechanisms import MECHANISMS, NONE, ModelSpec, get_value, set_values
from .progress import Progress
from .ranking import Ranking, extend, rank, redecide
from .screening import Candidate, refine
from .simulate import Predictor
from .verdict import Decision, Thresholds, decide

__all__ = ["Search", "search", "RESTART_SPREAD", "RESTART_SEED", "fit_start"]

#: Restarts of the base fit: every muscle parameter of the file times a factor drawn
#: uniformly from 1 -+ RESTART_SPREAD (clipped to the lab's bounds), the spread by which a
#: specimen may differ from the file (issue 8: +-10 %); a fixed seed, so the answer depends
#: on nothing but the data.
RESTART_SPREAD = 0.10
RESTART_SEED = 20071


@dataclass
class Search:
    """What the search found: the ranking, the evidence (RESULT.json ``evidence``), the
    verdict, the first base fit, and the best candidate (the named mechanism, the best
    partial one when the verdict is ``unexplained``, None when it is ``none``), refined."""
    ranking: Ranking
    evidence: dict
    verdict: Decision
    first_base: FitResult
    best: str | None

    @property
    def base_fit(self) -> FitResult:
        return self.ranking.candidates[NONE].fine or self.first_base

    @property
    def best_candidate(self) -> Candidate | None:
        return None if self.best is None else self.ranking.candidates[self.best]


def fit_start(file_spec: ModelSpec, base_free) -> ModelSpec:
    """Where every base fit starts: the parameter file, with the extra mass and the delay
    mid-range (at their lower bound, 0, the delay traded off against tau_q and stayed
    there: measured, 0 fitted for a 4 ms truth)."""
    start = {p.path: 0.5 * (p.lower + p.upper) for p in base_free
             if p.name in ("extra_moving_mass_kg", "delay_s")}
    return set_values(file_spec, start) if start else file_spec


def search(pr: Predictor, file_spec: ModelSpec, base_free, nopts: NuisanceOptions, opts: dict,
           penalty: float | None, prog: Progress, thresholds: Thresholds, dataset_dir=None) -> Search:
    """Stages 1-6 of the module docstring on the observations of ``pr``; ``dataset_dir``:
    where the recording order (``created_utc``) of the trials is read for the evidence."""
    start = fit_start(file_spec, base_free)
    obs = pr.trials
    prog.stage("base fit", expected_ticks=opts["base_nfev"] + 2,
               detail=f"{len(obs)} observations, {len(pr.conditions)} conditions, {len(base_free)} parameters")
    # the base fit with its error model; its weights start every later fit (error_model.py)
    base, _ = reweighted_fit(pr, start, base_free, nopts, opts["base_nfev"], prog)
    rk = rank(pr, base, file_spec, base_free, top=opts["top"], screen_nfev=opts["screen_nfev"],
              refine_nfev=opts["refine_nfev"], penalty=penalty, progress=prog, loo_iter=opts["loo_iter"],
              screen_starts=opts["screen_starts"], fresh_start=start)
    if opts["polish_nfev"] > 0:
        rk = _polish(rk, file_spec, opts, prog)
    if opts["extend_top"] > 0:
        rk, more = extend(pr, rk, base_free, file_spec, n_more=opts["extend_top"], refine_nfev=opts["refine_nfev"],
                          loo_iter=opts["loo_iter"], fresh_start=start, progress=prog)
        if more and opts["polish_nfev"] > 0:
            rk = _polish(rk, file_spec, opts, prog, only=more)
    if opts["polish_nfev"] > 0:
        rk = _reduce_nested(rk, file_spec, opts, prog)
    if opts["restarts"] > 0:
        rk = _restart_base(rk, pr, start, base_free, nopts, file_spec, opts, prog)
    prog.stage("verdict")
    ev = compute(collect(rk, obs, dataset_dir))
    vd = decide(ev, thresholds)
    # the best candidate's fit for the findings and the gain (none: nothing to extend)
    # (a named mechanism that is the reduction of the best candidate is itself the best)
    best = vd.cause if vd.cause in MECHANISMS else (
        vd.best_candidate if vd.best_candidate in MECHANISMS and vd.cause != NONE else None)
    if best is not None:
        c = rk.candidates[best]
        if c.fine is None:      # e.g. reduced to a mechanism that was screened out
            c.fine = refine(pr, c, base_free, max_nfev=opts["refine_nfev"], progress=prog)
            c.loo = loo_refit(c.fine, file_spec, n_iter=opts["loo_iter"])
            c.stage = "refined"
    prog.message(f"lab: cause = {vd.cause} (best candidate {vd.best_candidate}; ranking {', '.join(rk.order[:4])})")
    return Search(rk, ev, vd, base, best)


def _ranked_best(rk: Ranking) -> str:
    """The best-scored candidate other than ``none`` (``none`` when there is none)."""
    return next((k for k in rk.order if k != NONE), NONE)


def _polish(rk, file_spec, opts, prog, only=None):
    """Fit ``none``, the best-scored mechanism and the refined mechanism with the lowest
    in-sample cost further from where the refinement stopped (``polish_nfev`` more
    evaluations; honest folds and the ranking again; ``only``: just the best of these
    mechanisms): the answer must not depend on the optimiser's budget running out
    (measured: in-library cases at chi^2/N 1.7-2.0 after the fast budget; parallel damping
    refined to chi^2/N 14 while a held-out score preferred serial damping at zero).
    Returns the (re-decided) ranking."""
    refined = [c for c in rk.candidates.values() if c.stage == "refined" and c.name != NONE and c.fine is not None
               and (only is None or c.name in only)]
    in_sample = min(refined, key=lambda c: c.fine.cost_per_sample).name if refined else _ranked_best(rk)
    names = (NONE, _ranked_best(rk), in_sample) if only is None else (in_sample,)
    prog.stage("polish", expected_ticks=len(set(names)) * (opts["polish_nfev"] + 2))
    changed = False
    for name in dict.fromkeys(names):
        c = rk.candidates.get(name)
        if c is None or c.fine is None:
            continue
        fr = fit(c.fine.problem, z0=c.fine.z, max_nfev=opts["polish_nfev"])
        if fr.cost_per_sample < c.fine.cost_per_sample:
            _adopt(rk, c, fr, file_spec, opts)
            changed = True
    if not changed:
        return rk
    return _decide_again(rk, f"{' and '.join(dict.fromkeys(names))} were fitted further "
                             f"({opts['polish_nfev']} more evaluations)")


def _reduce_nested(rk, file_spec, opts, prog):
    """Each refined mechanism that contains a smaller one (``Mechanism.reduces_to``: force-
    dependent serial damping is constant serial damping at R_SE = 1) and the smaller one
    start from each other's fit: the smaller from the larger's at the reduced value
    (``reduces_to``'s mapping), then the larger from the smaller's (``embeds``), each fitted
    for ``polish_nfev`` evaluations and taken where that ends lower than its own fit. A
    nested model's optimum is no worse than the other's fit carried into it, so a fit above
    that is the optimiser's, not the model's, and the verdict's test of the larger over the
    smaller (``verdict.NESTS``) would rest on it (measured, constant serial damping at
    d_SE 8.3 N s/m: refined to chi^2/N 560 from the base fit's compensating parameters,
    force-dependent damping 1.18 at R_SE 0.947, named; from the latter's fit constant damping
    reached 1.08 at d_SE 8.33). Every pair is fitted in both directions whatever its starts
    cost (the effort follows the budget). Returns the (re-decided) ranking."""
    def refined(name):
        c = rk.candidates.get(name)
        return c is not None and c.stage == "refined" and c.fine is not None

    pairs = [(name, m.reduces_to[0], m.reduces_to[2], m.embeds) for name, m in MECHANISMS.items()
             if m.reduces_to is not None and refined(name) and refined(m.reduces_to[0])]
    if not pairs:
        return rk
    steps = sum(1 + (emb is not None) for *_, emb in pairs)
    prog.stage("nested starts", expected_ticks=steps * (opts["polish_nfev"] + 2))
    taken = []
    for larger, smaller, down, up in pairs:
        for frm, to, mapping in ((larger, smaller, down), (smaller, larger, up)):
            if mapping is None:
                continue
            src, c = rk.candidates[frm].fine, rk.candidates[to]
            mech = MECHANISMS[to]
            values = dict(mapping(src.spec, src.values))
            for p in mech.parameters:       # the carried value inside the lab's bounds
                values[p.spec.name] = p.spec.clip(values[p.spec.name])
            prob = FitProblem(c.fine.problem.predictor, mech.apply(src.spec, values), c.fine.problem.free,
                              progress=prog, label=f"{to} from {frm}", nuisance=c.fine.problem.nuisance)
            fr = fit(prob, max_nfev=opts["polish_nfev"])
            if fr.cost_per_sample < c.fine.cost_per_sample:
                _adopt(rk, c, fr, file_spec, opts)
                taken.append(f"{to} from the {frm} fit (in-sample cost {fr.cost_per_sample:.4g} per residual)")
    if not taken:
        return rk
    return _decide_again(rk, "refitted: " + "; ".join(taken))


def _decide_again(rk, why: str):
    """The ranking decided again after a candidate took a better fit; ``why`` joins its
    notes."""
    rk = redecide(rk)
    rk.notes.append(why)
    return rk


def _adopt(rk, c: Candidate, fr: FitResult, file_spec, opts) -> None:
    """Candidate ``c`` takes the better fit ``fr``: honest folds from it, and its score
    over the groups it was scored on before."""
    groups = c.loo.score_groups if c.loo is not None else []
    c.fine = fr
    c.loo = loo_refit(fr, file_spec, n_iter=opts["loo_iter"])
    c.loo.score_groups = [g for g in c.loo.by_group if not groups or g in groups]
    c.score = c.loo.score_over(c.loo.score_groups) + rk.penalty_per_param * c.n_params


def _restart_base(rk, pr, start_spec, base_free, nopts, file_spec, opts, prog):
    """The base model fitted again from each of ``restarts`` starts drawn around the file
    (``RESTART_SPREAD``, fixed seed); the best of them replaces ``none``'s fit if it is
    better, and the ranking is decided again. Every start is fitted, whatever the fits
    reach (a stop at "within noise" would make the effort depend on the data's kind).
    Measured on null data: a base fit from the file stopped at chi^2/N 9.4 (its PEE and
    descending limb bent: F_PEE 1.78 of the file for a truth at 1.02); 4 of 5 random starts
    reached chi^2/N 0.97-1.2."""
    n = int(opts["restarts"])
    c = rk.candidates[NONE]
    if c.fine is None:
        return rk
    rng = np.random.default_rng(RESTART_SEED)
    prog.stage("restarts", expected_ticks=n * (opts["restart_nfev"] + 2))
    best = None
    for k in range(n):
        start = {}
        for p in base_free:
            if p.path.startswith("muscle."):
                v = float(get_value(start_spec, p.path)) * rng.uniform(1.0 - RESTART_SPREAD, 1.0 + RESTART_SPREAD)
                start[p.path] = p.clip(v)
        prob = FitProblem(pr, set_values(start_spec, start), base_free, progress=prog,
                          label=f"base fit (restart {k + 1})", nuisance=nopts)
        try:
            fr = fit(prob, max_nfev=opts["restart_nfev"])
        except ValueError:       # a start the core rejects (e.g. L_PEE0 >= 1 + dW_des)
            continue
        if fr.cost_per_sample < (best or c.fine).cost_per_sample:
            best = fr
    if best is None:
        return rk
    _adopt(rk, c, best, file_spec, opts)
    return _decide_again(rk, f"none was fitted again from {n} start(s) around the parameter file "
                             f"(+-{100 * RESTART_SPREAD:.0f} %): chi^2/N {best.cost_per_sample:.3g}")
