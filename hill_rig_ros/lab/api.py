"""The model lab's Python API: ``analyze(dataset_dir, params=None, ...) -> dict``.

The whole chain of docs/model-lab.md on one dataset directory:

1. identify: fit the base model (Variant.NONE, no extensions) jointly to all trials;
2. diagnose: the paper's features, data against the fitted base model, in numbers and
   words;
3. name the cause: screen every mechanism of the library, refine the best and ``none``,
   rank by leave-one-group-out prediction error with a penalty per parameter;
4. extend and measure: the winner's refit, its parameters with SDs, and the gain on
   held-out trials (base against extended).

The returned dict is RESULT.json (schema in docs/model-lab.md); ``json_path`` writes it,
``report_dir`` writes the Markdown report with its figures.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from ..model import load_config
from . import diagnose as D
from ._blas import single_threaded_blas
from .data import LabTrial, Windows, load_dataset
from .identify import FitProblem, FitResult, fit, free_specs
from .mechanisms import BASE_PARAMETERS, DEFAULT_FREE, MECHANISMS, NONE, base_spec, mechanism_names
from .select import Candidate, LooResult, loo, rank, refine, simulate_loo
from .simulate import Predictor

__all__ = ["analyze", "LabOptions", "RESULT_FORMAT", "FAST", "THOROUGH"]

RESULT_FORMAT = "hill-rig-lab-result/1"


class LabOptions(dict):
    """Effort settings of a lab run (plain dict with defaults; see ``analyze``)."""


#: Defaults: the paper protocol in ~2 minutes on 2 cores.
THOROUGH = dict(base_nfev=30, screen_nfev=12, refine_nfev=25, top=3, n_draws=4)
#: Reduced effort for tests and quick looks.
FAST = dict(base_nfev=20, screen_nfev=8, refine_nfev=12, top=2, n_draws=2)


def _num(x):
    return None if x is None or not isinstance(x, (int, float)) or not math.isfinite(x) else float(x)


def _rmse(parts: Sequence[np.ndarray]) -> float | None:
    parts = [p for p in parts if p.size]
    if not parts:
        return None
    a = np.concatenate(parts)
    return float(math.sqrt(float(np.mean(a * a))))


def _heldout_errors(trials: Sequence[LabTrial], pr: Predictor, lr: LooResult) -> dict:
    """Velocity (m/s) and force (N) errors of held-out predictions, per trial."""
    vel, force = {}, {}
    for g, preds in lr.predictions.items():
        for i, t in enumerate(trials):
            if t.group != g:
                continue
            p = preds.get(pr.trial_condition[i])
            if p is None or not p.ok:
                continue
            idx = t.residual_index
            if t.mode == "isometric":
                force[t.name] = p.force_N[np.minimum(idx, p.force_N.size - 1)] - t.force_N[idx]
            else:
                v = p.velocity_m_per_s
                vel[t.name] = v[np.minimum(idx, v.size - 1)] - t.velocity_m_per_s[idx]
    return {"velocity": vel, "force": force}


def _feature_errors(trials, pr, lr: LooResult, data_f) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for g, preds in lr.predictions.items():
        for i, t in enumerate(trials):
            if t.group != g:
                continue
            p = preds.get(pr.trial_condition[i])
            if p is None or not p.ok:
                continue
            mf = D.model_features(t, p, smooth=False)
            for name, dv in data_f[t.name].values.items():
                mv = mf.values.get(name, float("nan"))
                if math.isfinite(dv) and math.isfinite(mv):
                    out.setdefault(name, []).append(abs(mv - dv))
    return out


def _gain(trials, pr, base: Candidate, ext: Candidate, data_f) -> dict:
    eb = _heldout_errors(trials, pr, base.loo)
    ee = _heldout_errors(trials, pr, ext.loo)
    fb = _feature_errors(trials, pr, base.loo, data_f)
    fe = _feature_errors(trials, pr, ext.loo, data_f)
    vnoise = [t.sigma_velocity_m_per_s for t in trials if t.mode != "isometric"
              and math.isfinite(t.sigma_velocity_m_per_s)]
    fnoise = [t.sigma_force_N for t in trials if t.mode == "isometric"]
    feats = {}
    for name in sorted(set(fb) | set(fe)):
        feats[name] = {"base": _num(float(np.mean(fb[name]))) if fb.get(name) else None,
                       "extended": _num(float(np.mean(fe[name]))) if fe.get(name) else None,
                       "unit": D.FEATURE_UNITS[name]}
    per_trial = {}
    for t in trials:
        b = eb["force" if t.mode == "isometric" else "velocity"].get(t.name)
        e = ee["force" if t.mode == "isometric" else "velocity"].get(t.name)
        if b is not None and e is not None:
            per_trial[t.name] = {"base": _rmse([b]), "extended": _rmse([e]),
                                 "unit": "N" if t.mode == "isometric" else "m/s"}
    return {
        "held_out": "leave-one-group-out (one load or one isometric length at a time)",
        "velocity_rmse_base_m_per_s": _rmse(list(eb["velocity"].values())),
        "velocity_rmse_extended_m_per_s": _rmse(list(ee["velocity"].values())),
        "force_rmse_base_N": _rmse(list(eb["force"].values())),
        "force_rmse_extended_N": _rmse(list(ee["force"].values())),
        "velocity_noise_m_per_s": _num(float(np.median(vnoise))) if vnoise else None,
        "force_noise_N": _num(float(np.median(fnoise))) if fnoise else None,
        "feature_errors": feats,
        "per_trial": per_trial,
    }


def _parameters(fr: FitResult, mech_name: str | None) -> dict:
    out = {name: e.as_dict() for name, e in fr.estimates.items()}
    # derived: d_SE,max of Eq. 23 (what the paper reports, 60 Ns/m), delta method
    if mech_name == "serial_damping_force_dependent" and "D_SE" in fr.values:
        m = fr.spec.config.muscle
        names = [p.name for p in fr.problem.free]
        val = m.d_SE_max_N_s_per_m
        grad = np.zeros(len(names))
        for j, n in enumerate(names):
            if n == "D_SE":
                grad[j] = val / m.D_SE if m.D_SE > 0 else 0.0
            elif n == "F_max_N":
                grad[j] = val / m.F_max_N
            elif n == "A_rel0":
                grad[j] = val / m.A_rel0
            elif n == "B_rel0_per_s":
                grad[j] = -val / m.B_rel0_per_s
        var = float(grad @ fr.cov @ grad) if fr.cov.size else float("nan")
        out["d_SE_max_N_s_per_m"] = {"value": val, "sd": _num(math.sqrt(var)) if var >= 0 else None,
                                     "unit": "N s/m", "identifiable": bool(out["D_SE"]["identifiable"]),
                                     "derived": "D_SE F_max A_rel0 / (l_CE,opt B_rel0), Eq. 23"}
    return out


def analyze(dataset_dir: str | Path, params: str | Path | None = None, **kwargs) -> dict:
    """Run the whole lab on a dataset directory; returns RESULT.json as a dict.

    Parameters
    ----------
    dataset_dir : recording-format dataset (the lab never reads its "simulation" blocks)
    params : parameter file with the known quantities and the starting values (default
        config/table2.yaml); never taken from the trials
    free : base parameters to fit (default ``mechanisms.DEFAULT_FREE``); a name outside
        the lab's catalogue is a ValueError
    windows : analysis windows (``data.Windows``)
    effort : "thorough" (default), "fast", or a mapping overriding base_nfev, screen_nfev,
        refine_nfev, top, n_draws
    workers : simulation threads (default: CPU count, at most 4)
    progress : callable receiving one line per step (e.g. ``identify.print_progress``)
    json_path / report_dir : where to write RESULT.json / the Markdown report
    penalty : score penalty per mechanism parameter (default ln(N)/N, BIC-like)
    keep : also return the internal objects under the key "_internals" (not JSON)
    """
    with single_threaded_blas():
        return _analyze(dataset_dir, params, **kwargs)


def _analyze(dataset_dir: str | Path, params: str | Path | None = None, *, free: Sequence[str] | None = None,
            windows: Windows | None = None, effort: str | Mapping = "thorough", workers: int | None = None,
            progress: Callable[[str], None] | None = None, json_path: str | Path | None = None,
            report_dir: str | Path | None = None, penalty: float | None = None,
            keep: bool = False) -> dict:
    t_start = time.perf_counter()
    opts = dict(THOROUGH)
    if isinstance(effort, str):
        if effort not in ("thorough", "fast"):
            raise ValueError(f"effort = {effort!r}; allowed: 'thorough', 'fast' or a mapping")
        if effort == "fast":
            opts.update(FAST)
    else:
        unknown = set(effort) - set(THOROUGH)
        if unknown:
            raise ValueError(f"effort has unknown key(s) {sorted(unknown)}; allowed: {sorted(THOROUGH)}")
        opts.update(effort)
    say = progress or (lambda msg: None)
    config = load_config(params)
    free_names = list(DEFAULT_FREE if free is None else free)
    for n in free_names:
        if n not in BASE_PARAMETERS:
            raise ValueError(f"free parameter {n!r} is unknown; allowed: {', '.join(BASE_PARAMETERS)}")
    base_free = free_specs(free_names)
    trials = load_dataset(dataset_dir, windows)
    say(f"lab: {len(trials)} trials from {dataset_dir}")
    file_spec = base_spec(config)
    with Predictor(trials, workers=workers) as pr:
        say(f"lab: {len(pr.conditions)} distinct conditions, {pr.workers} simulation threads")
        # 1. identify the base model
        prob = FitProblem(pr, file_spec, base_free, progress=progress, label="base fit")
        base = fit(prob, max_nfev=opts["base_nfev"])
        say(f"lab: base fit cost/N = {base.cost_per_sample:.4g} ({base.seconds:.1f} s)")
        # 3. rank the candidates (before 2, whose model-side SDs reuse the refined base)
        rk = rank(pr, base, file_spec, base_free, top=opts["top"], screen_nfev=opts["screen_nfev"],
                  refine_nfev=opts["refine_nfev"], penalty=penalty, progress=progress)
        base_c = rk.candidates[NONE]
        base_final = base_c.fine or base
        cause = rk.cause
        ext_c = None
        if cause != NONE:
            ext_c = rk.candidates[cause]
            if ext_c.fine is None:  # e.g. reduced to a mechanism that was screened out
                ext_c.fine = refine(pr, ext_c, base_free, max_nfev=opts["refine_nfev"], progress=progress)
                ext_c.loo = loo(ext_c.fine)
                ext_c.stage = "refined"
        say(f"lab: cause = {cause} (ranking {', '.join(rk.order[:4])})")
        # 2. diagnose: data vs base model (and the extended model), features with SDs
        disc, data_f, model_f = D.compare(trials, base_final, ext_c.fine if ext_c else None,
                                          n_draws=opts["n_draws"])
        text = D.findings(trials, disc, data_f, model_f)
        # the paper's Fig. 11 question: what does the extended model do without the mechanism?
        ablated_preds, ablation = None, []
        if ext_c is not None:
            from .select import _base_part
            ab_spec = _base_part(ext_c.fine.spec, MECHANISMS[cause])
            ablated_preds = pr.predict(ab_spec)
            ab_f = {t.name: D.model_features(t, ablated_preds[pr.trial_condition[i]])
                    for i, t in enumerate(trials) if t.mode != "isometric" and ablated_preds[pr.trial_condition[i]].ok}
            ablation = D.ablation_findings(trials, data_f, ab_f, MECHANISMS[cause].words)
        # 4. gain on held-out trials: simulate the leave-one-out refits of both models
        gain = None
        if ext_c is not None:
            simulate_loo(base_c.fine.problem, base_c.loo)
            simulate_loo(ext_c.fine.problem, ext_c.loo)
            gain = _gain(trials, pr, base_c, ext_c, data_f)
        final = ext_c.fine if ext_c is not None else base_final
        n_sims = pr.n_simulations
        n_timeouts = pr.n_timeouts
    ranking = []
    for name in rk.order:
        c = rk.candidates[name]
        fr = c.best_fit
        mech = MECHANISMS.get(name)
        ranking.append({
            "cause": name, "score": _num(c.score), "stage": c.stage, "n_parameters": c.n_params,
            "held_out_cost_per_sample": _num(c.loo.score_chi2 if c.loo else None),
            "in_sample_cost_per_sample": _num(fr.cost_per_sample if fr else None),
            "parameters": ({p.spec.name: _num(fr.values.get(p.spec.name)) for p in mech.parameters}
                           if mech and fr else {}),
        })
    result = {
        "format": RESULT_FORMAT,
        "dataset": str(dataset_dir),
        "parameter_file": str(config.source),
        "n_trials": len(trials),
        "cause": cause,
        "best_scored": rk.winner,
        "ranking": ranking,
        "margin": _num(rk.margin),
        "margin_groups_fraction": _num(rk.margin_groups),
        "margin_relative": _num(rk.margin / max(rk.candidates[rk.winner].score, 1e-300)),
        "penalty_per_parameter": _num(rk.penalty_per_param),
        "gain": gain,
        "discrepancies": [d.as_dict() for d in disc],
        "findings": ablation + text,
        "ablation": (None if ext_c is None else
                     {"mechanism": cause, "what": "the extended model with the mechanism switched off, "
                                                  "all other parameters kept (Fig. 11)",
                      "findings": ablation}),
        "parameters": _parameters(final, cause if cause != NONE else None),
        "base_fit": {"cost_per_sample": _num(base_final.cost_per_sample),
                     "parameters": {n: e.as_dict() for n, e in base_final.estimates.items()}},
        "extended_fit": (None if ext_c is None else
                         {"mechanism": cause, "cost_per_sample": _num(ext_c.fine.cost_per_sample)}),
        "warnings": list(dict.fromkeys(base.warnings + base_final.warnings + (final.warnings if final else [])
                                       + ([f"{n_timeouts} simulations stalled in the core and were stopped "
                                           f"(counted as failed predictions)"] if n_timeouts else []))),
        "notes": rk.notes,
        "causes_known": list(mechanism_names()),
        "timing": {"seconds": round(time.perf_counter() - t_start, 2), "simulations": n_sims,
                   "simulations_stopped": n_timeouts},
    }
    if json_path is not None:
        p = Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(result, indent=2) + "\n")
    if report_dir is not None:
        from .report import write_report
        write_report(report_dir, result, trials, pr, base_final, final if ext_c else None, rk, data_f,
                     ablated=ablated_preds)
    if keep:
        result["_internals"] = {"trials": trials, "ranking": rk, "base": base_final,
                                "extended": final if ext_c else None, "predictor": pr, "data_features": data_f}
    return result
