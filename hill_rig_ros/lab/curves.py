"""The model lab on measured curves (``hill-rig-curve/1``, e.g. the paper's Figs. 5-7).

A curve is not a recording: it has no stimulation column, its time axis may be aligned
to lift-off, the quick-release path has no time axis at all, and its error is unknown.
So each curve is compared with the model's *same observable*:

- ``velocity_time`` (Fig. 6): the model's load velocity (shortening positive) against the
  time since the model's *own* lift-off, at the curve's abscissae;
- ``force_time`` (Fig. 7): the model's MTC force at the curve's times, over the
  stimulation (onset to end; the relaxation after it is a feature only, as in the lab's
  trial windows: it is eccentric, where no candidate claims to be right, Sect. 3.2.1);
- ``force_velocity`` (Fig. 5): **velocity at given force** along the path from the release
  up to the velocity maximum (no time axis needed): for each measured point (F_i, v_i)
  before the measured velocity maximum (from 5 % of it on: the first, nearly vertical
  stretch at almost constant force is ill-posed) the model's velocity where its own path passes
  F_i (its path from the release to its velocity maximum, force made monotone; above the
  model's start force its velocity is 0, below its force at the maximum its maximum).

Residuals are divided by the noise SD: the known SD of the error model, or, for
``"estimate"``, the digitizing error estimated from the curves themselves
(``noise_difference``: Gasser-Sroka-Jennen pseudo-residuals of neighbouring points,
robust), one SD per figure (the median of its curves' estimates: one plot scale, one
digitizer); ``noise_local_fit``, the cross-validated residual of a local quadratic fit,
is the second, independent estimator, kept per curve as a check. Features follow the
paper wherever they apply: peak velocity and its time, the mean velocity 100-160 ms after
lift-off, eigenoscillation frequency and damping (concentric); start force, peak velocity
and the force there (quick release); passive force, plateau, peak, rise and fall times
(isometric).

``LabCurve`` is an observation of the lab's fit (docs/model-lab.md): ``condition`` (what
to simulate), ``group`` (leave-one-out: one load, or one isometric length), ``channel``
(one per figure), ``sigma``, ``residual_index`` and ``model_minus_data(prediction)``.
``analyze_curves`` runs the lab's fit, ranking and verdict on a curve dataset.

Layout: ``curves_observation`` (``LabCurve``, loading, the model's same observable),
``curves_features`` (the noise estimators and the features), and this module (the lab on
a curve dataset; it re-exports the public names of the others).
"""
from __future__ import annotations

import math
import os
from typing import Sequence

import numpy as np

# the parts (re-exported: ``hill_rig_ros.lab.curves`` is the public path)
from .curves_features import FEATURE_UNITS, curve_features, noise_difference, noise_local_fit, summarize_sigmas
from .curves_observation import (CURVE_SIM_S, OBSERVABLES_LAB, LabCurve, load_curves, model_curve,
                                 model_observable)

__all__ = ["LabCurve", "load_curves", "noise_difference", "noise_local_fit", "model_observable",
           "curve_features", "FEATURE_UNITS", "CURVE_SIM_S"]


# ---------------------------------------------------------------------------------
# the lab on a curve dataset

def dataset_curves(dataset_dir) -> list[LabCurve]:
    """The LabCurves of a dataset directory (its ``hill-rig-curve/*`` pairs)."""
    from ..io.curve import read_curves
    return load_curves(read_curves(dataset_dir))


def dataset_has_curves(dataset_dir) -> bool:
    """True when the directory holds at least one ``hill-rig-curve/*`` pair."""
    from ..io.curve import read_curves
    from pathlib import Path as _Path
    return _Path(dataset_dir).is_dir() and bool(read_curves(dataset_dir))


def _rmse(d: np.ndarray | None) -> float | None:
    if d is None or d.size == 0 or not np.all(np.isfinite(d)):
        return None
    return float(np.sqrt(np.mean(d * d)))


def _held_out_errors(curves, pr, lr) -> dict[str, float | None]:
    """Per curve: RMS error (curve units) of the prediction at its group's leave-one-out
    parameters (the lab's ``loo_refit`` simulations)."""
    out = {}
    for i, c in enumerate(curves):
        p = (lr.predictions.get(c.group) or {}).get(pr.trial_condition[i]) if lr is not None else None
        out[c.name] = _rmse(c.model_minus_data(p)) if p is not None and p.ok else None
    return out


#: "fast" effort on curves: 21 curves, 21 conditions (the paper's protocol trials are cheaper to
#: fit: repeated conditions, exact encoder noise); about 2 minutes on 2 busy cores
CURVES_FAST = dict(base_nfev=16, screen_nfev=4, refine_nfev=8, top=2, n_draws=2, loo_iter=1)


def analyze_curves(dataset_dir, params=None, *, effort="fast", workers: int | None = None, nuisance="off",
                   tolerance: float = 0.5, free: Sequence[str] | None = None, penalty: float | None = None,
                   json_path=None, report_dir=None, progress=None, windows=None, noise_from_data: bool = True,
                   keep: bool = False) -> dict:
    """The model lab on the measured curves of a dataset (docs/measured-data.md).

    Every curve is an observation of the lab's fit (``LabCurve``: its condition, its own
    noise channel with the digitizing error estimated from the curve, ``model_minus_data``);
    the lab's own stages run unchanged on them: the base fit (standard Hill model with the
    nuisances), the screen/refine ranking of the mechanism library with leave-one-group-out
    refits (groups: one load — its concentric and quick-release curves — or one isometric
    length), and the verdict (a cause only when it fits within the noise and explains the
    held-out misfit; else ``unexplained``). The held-out gain is stated per curve: RMS error of
    the leave-one-out predictions of the base model and of the best candidate.

    Nuisances are off by default: each curve is one trial of its condition, so the per-trial
    F_max factor would be set by its prior alone; a transducer offset and a delay after the
    recorded stimulation have nothing to act on (no raw transducer reading; concentric curves
    are aligned at lift-off); ``nuisance=None`` is "off" too, ``identify.NuisanceOptions()``
    fits the lab's default set (measured: in sample 25 500 vs 40 800 per point, held out
    worse in every figure: the extra mass and tau_q went to their bounds).

    Returns a dict in the spirit of RESULT.json (``hill-rig-lab-result/1`` keys where they
    apply, plus ``curves``); ``_specs`` holds the fitted base and best-candidate models.
    """
    import json as _json
    import time as _time
    from pathlib import Path as _Path
    from ..model import load_config
    from . import api
    from .identify import FitProblem, fit, free_specs
    if not hasattr(FitProblem, "raw_residual"):  # the lab before its observation interface
        raise ImportError("the model lab's fit does not take observations (model_minus_data) yet")
    from .mechanisms import BASE_PARAMETERS, DEFAULT_FREE, MECHANISMS, NONE, base_spec, mechanism_names
    from .select import judge, loo_refit, rank, refine
    from .simulate import Predictor
    t0 = _time.perf_counter()
    opts = dict(api.THOROUGH)
    if effort == "fast":
        opts.update(CURVES_FAST)
    elif isinstance(effort, dict):
        opts.update(effort)
    elif effort != "thorough":
        raise ValueError(f"effort = {effort!r}; allowed: 'thorough', 'fast' or a mapping")
    config = load_config(params)
    curves = dataset_curves(dataset_dir)
    if not curves:
        raise ValueError(f"dataset {dataset_dir}: no measured curves (hill-rig-curve/1) found")
    # a mixed dataset: its trials are observations of the same fit (groups by load/length merge)
    from ..io import read_dataset
    trials = []
    if read_dataset(dataset_dir):
        from .data import load_dataset
        trials = load_dataset(dataset_dir, windows, noise_from_data=noise_from_data)
    observations = list(curves) + list(trials)
    free_names = list(DEFAULT_FREE if free is None else free)
    for n in free_names:
        if n not in BASE_PARAMETERS:
            raise ValueError(f"free parameter {n!r} is unknown; allowed: {', '.join(BASE_PARAMETERS)}")
    # None (the lab's command line without --no-nuisance) means the curves' default: off
    nopts = api._nuisance_options("off" if nuisance is None else nuisance)
    base_free = free_specs(free_names) + [p for p in nopts.free_specs(config) if p.name not in free_names]
    file_spec = base_spec(config)
    say = progress if callable(progress) else (lambda m: None)
    from ._blas import single_threaded_blas
    with single_threaded_blas(), Predictor(observations, workers=workers) as pr:
        prob = FitProblem(pr, file_spec, base_free, label="base fit (curves)", nuisance=nopts)
        say(f"lab on curves: {len(curves)} curves, {len(trials)} trials, {len(base_free)} parameters")
        base = fit(prob, max_nfev=opts["base_nfev"])
        rk = rank(pr, base, file_spec, base_free, top=opts["top"], screen_nfev=opts["screen_nfev"],
                  refine_nfev=opts["refine_nfev"], penalty=penalty, loo_iter=opts["loo_iter"])
        vd = judge(rk, tolerance)
        base_c = rk.candidates[NONE]
        best = vd.best_candidate if vd.best_candidate in MECHANISMS else None
        best_c = rk.candidates[best] if best else None
        if best_c is not None and best_c.fine is None:
            best_c.fine = refine(pr, best_c, base_free, max_nfev=opts["refine_nfev"])
            best_c.loo = loo_refit(best_c.fine, file_spec, n_iter=opts["loo_iter"])
            best_c.stage = "refined"
        held_base = _held_out_errors(curves, pr, base_c.loo)
        held_best = _held_out_errors(curves, pr, best_c.loo) if best_c else {}
        # every candidate with real leave-one-out refits (the paper's mechanism among them when
        # it was refined): held-out RMS per figure
        held_by_candidate = {name: _held_out_errors(curves, pr, c.loo) for name, c in rk.candidates.items()
                             if c.loo is not None and getattr(c.loo, "refit", False)}
        base_fit = base_c.fine or base
        n_sims = pr.n_simulations
    ranking = [{"cause": name, "score": api._num(c.score), "stage": c.stage, "n_parameters": c.n_params,
                "held_out_cost_per_sample": api._num(c.loo.score_over(c.loo.score_groups) if c.loo else None),
                "in_sample_cost_per_sample": api._num(c.best_fit.cost_per_sample if c.best_fit else None),
                "parameters": ({p.spec.name: api._num(c.best_fit.values.get(p.spec.name))
                                for p in MECHANISMS[name].parameters} if name in MECHANISMS and c.best_fit else {})}
               for name, c in ((n, rk.candidates[n]) for n in rk.order)]
    per_curve = {}
    for c in curves:
        b, e = held_base.get(c.name), held_best.get(c.name)
        per_curve[c.name] = {"observable": c.observable, "label": c.label,
                             "unit": "N" if c.observable == "force_time" else "m/s",
                             "noise_sd": c.sigma, "noise_sd_check": c.sigma_check,
                             "held_out_rmse_base": b, "held_out_rmse_best": e,
                             "gain": (b / e) if b and e else None}
    # what the starting point (the parameter file with force-dependent serial damping: for
    # config/table2.yaml the paper's final model), the fitted base model and the best candidate
    # get wrong, per curve in numbers (the measured story's statements)
    from ..measured_story import evaluate, paper_model_discrepancies
    from ..model import Extensions, Variant
    from .mechanisms import ModelSpec
    data_f = {c.name: curve_features(c) for c in curves}
    stated = {}
    for key, spec in (("parameter_file_serial_damping_force_dependent",
                       ModelSpec(config, Variant.SERIAL_DAMPING_FORCE_DEPENDENT, Extensions())),
                      ("base_fit", base_fit.spec), ("best_fit", best_c.fine.spec if best_c else None)):
        if spec is not None:
            rows, lines = paper_model_discrepancies(curves, data_f, evaluate(curves, spec))
            stated[key] = {"findings": lines, "discrepancies": rows}
    last = vd.notes[-1] if vd.notes else ""
    findings = [last if last.startswith(vd.cause) else f"verdict: {vd.cause}"]
    held_rms = {}
    for name, errs in held_by_candidate.items():
        held_rms[name] = {}
        for obs in OBSERVABLES_LAB:
            v = [errs[c.name] for c in curves if c.observable == obs and errs.get(c.name) is not None]
            held_rms[name][obs] = float(np.sqrt(np.mean(np.square(v)))) if v else None
    words = {"velocity_time": ("concentric velocity", 1e3, "mm/s"),
             "force_velocity": ("quick-release velocity at force", 1e3, "mm/s"),
             "force_time": ("isometric force", 1.0, "N")}
    for obs in OBSERVABLES_LAB:
        word, scale, unit = words[obs]
        parts = [f"{scale * v[obs]:.3g} {unit} ({'standard Hill model' if n == NONE else n})"
                 for n, v in held_rms.items() if v.get(obs) is not None]
        if parts:
            findings.append(f"held-out RMS error, {word} (each group predicted from the others' fit): "
                            + ", ".join(parts))
    for key, who in (("parameter_file_serial_damping_force_dependent",
                      "parameter file + force-dependent serial damping"), ("base_fit", "fitted standard Hill model")):
        if key in stated:
            findings += [f"{who}, {ln}" for ln in stated[key]["findings"]]
    def pooled(errs, obs):
        v = [errs[c.name] for c in curves if c.observable in obs and errs.get(c.name) is not None]
        return float(np.sqrt(np.mean(np.square(v)))) if v else None
    vel = ("velocity_time", "force_velocity")
    gain = None if best_c is None else {
        "held_out": "leave-one-group-out refits (one load: its concentric and quick-release curves; or one "
                    "isometric length), best candidate " + str(best),
        "velocity_rmse_base_m_per_s": pooled(held_base, vel), "velocity_rmse_extended_m_per_s": pooled(held_best, vel),
        "force_rmse_base_N": pooled(held_base, ("force_time",)),
        "force_rmse_extended_N": pooled(held_best, ("force_time",)),
        "velocity_noise_m_per_s": None, "force_noise_N": None, "feature_errors": {},
        "per_trial": {n: {"base": c["held_out_rmse_base"], "extended": c["held_out_rmse_best"], "unit": c["unit"]}
                      for n, c in per_curve.items()}}
    result = {
        "format": api.RESULT_FORMAT, "dataset": str(dataset_dir), "parameter_file": str(config.source),
        "n_trials": len(trials), "n_curves": len(curves),
        "cause": vd.cause, "unexplained": vd.cause == "unexplained", "best_candidate": vd.best_candidate,
        "explained_fraction": api._num(vd.explained_fraction),
        "explained_fraction_in_sample": api._num(vd.explained_fraction_in_sample),
        "best_scored": rk.winner, "ranking": ranking,
        "margin": float(rk.margin) if math.isfinite(rk.margin) else 0.0,
        "margin_groups_fraction": api._num(rk.margin_groups),
        "penalty_per_parameter": api._num(rk.penalty_per_param),
        "goodness_of_fit": api._clean(vd.goodness),
        "findings": findings, "notes": rk.all_notes + vd.notes,
        "gain": gain,
        "stated": stated,
        "curves": per_curve,
        "held_out_rms_by_figure": held_rms,
        "base_fit": {"cost_per_sample": api._num(base_fit.cost_per_sample),
                     "parameters": {n: e.as_dict() for n, e in base_fit.estimates.items()}},
        "best_fit": (None if best_c is None else
                     {"mechanism": best, "cost_per_sample": api._num(best_c.fine.cost_per_sample),
                      "parameters": {n: e.as_dict() for n, e in best_c.fine.estimates.items()}}),
        "causes_known": list(mechanism_names()) + ["unexplained"],
        "timing": {"seconds": round(_time.perf_counter() - t0, 2), "simulations": n_sims},
    }
    result = api._clean(result)   # the lab's one JSON cleaner (RESULT.json of trial datasets)
    if json_path is not None:
        p = _Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(_json.dumps(result, indent=2) + "\n")
        os.replace(tmp, p)
    result["_specs"] = {"base_fit": base_fit.spec, "extended_fit": best_c.fine.spec if best_c else None}
    if report_dir is not None:
        _curve_report(report_dir, result, curves)
    if keep:
        result["_internals"] = {"curves": curves, "trials": trials, "ranking": rk, "verdict": vd}
    return result


def _curve_report(report_dir, result: dict, curves) -> None:
    """report.md and Fig. 5/6/7-like overlays: measured curves, fitted base, best candidate."""
    from pathlib import Path as _Path
    from ..measured_story import evaluate, figures
    d = _Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    models, labels = {}, {}
    for key, label in (("base_fit", "fitted standard Hill model"),
                       ("extended_fit", f"fitted + {result.get('best_candidate')}")):
        spec = result["_specs"].get(key)
        if spec is not None:
            models[key], labels[key] = evaluate(curves, spec), label
    paths = figures(d, curves, models, labels, fig11=False)
    lines = [f"# Model lab on {result['n_curves']} measured curves ({result['n_trials']} trials)", "",
             f"verdict: **{result['cause']}** (best candidate {result['best_candidate']}, explained fraction "
             f"{result['explained_fraction']})", ""]
    lines += [f"- {x}" for x in result["findings"]] + [""] + [f"- note: {x}" for x in result["notes"]]
    lines += ["", "| curve | noise SD | held-out RMS, standard Hill | held-out RMS, best candidate | unit |",
              "|---|---|---|---|---|"]
    for n, c in result["curves"].items():
        f = lambda v: "n/a" if v is None else f"{v:.3g}"   # noqa: E731
        lines.append(f"| {n} | {f(c['noise_sd'])} | {f(c['held_out_rmse_base'])} | {f(c['held_out_rmse_best'])} "
                     f"| {c['unit']} |")
    lines += [""] + [f"![{p.stem}]({p.name})" for p in paths]
    (d / "report.md").write_text("\n".join(lines) + "\n")
