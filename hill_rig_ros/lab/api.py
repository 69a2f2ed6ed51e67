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
import os
import tempfile
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from ..model import load_config
from . import diagnose as D
from ._blas import single_threaded_blas
from .data import LabTrial, Windows, load_dataset
from .identify import FitProblem, FitResult, NuisanceOptions, fit, free_specs
from .mechanisms import (BASE_PARAMETERS, DEFAULT_FREE, MECHANISMS, NONE, base_spec, get_value, mechanism_names,
                         set_values)
from .progress import Progress
from .select import Candidate, LooResult, extend, judge, loo_refit, rank, redecide, refine
from .simulate import Predictor

__all__ = ["analyze", "RESULT_FORMAT", "FAST", "THOROUGH", "UNEXPLAINED", "write_json_atomic"]

RESULT_FORMAT = "hill-rig-lab-result/2"

#: The verdict when no candidate of the library explains the data within noise.
UNEXPLAINED = "unexplained"

#: Defaults (evaluation budgets of base fit, screen, refinement, polish): sized so that the
#: fits reach the noise level under the nuisances (docs/model-lab.md). The perturbed paper
#: story on 2 idle cores: 150 s thorough, 105 s fast (the main job's effort, and the one
#: the detection benchmark validates).
#: ``extend_top``: before "unexplained" every mechanism not yet refined is refined (the
#: screen's 8-12 evaluations on a few parameters are a rough look: measured, force-dependent
#: serial damping screened sixth of seven behind a bent base fit, never refined, answer
#: "unexplained"; refined, chi^2/N 1.04 and named).
THOROUGH = dict(base_nfev=80, screen_nfev=12, refine_nfev=60, top=3, n_draws=4, loo_iter=2, screen_starts=2,
                polish_nfev=100, extend_top=len(MECHANISMS), restarts=8, restart_nfev=80)
#: Reduced effort for tests and quick looks.
FAST = dict(base_nfev=60, screen_nfev=8, refine_nfev=50, top=2, n_draws=2, loo_iter=1, screen_starts=2,
            polish_nfev=80, extend_top=len(MECHANISMS), restarts=8, restart_nfev=60)

#: Restarts of the base fit before "unexplained": every muscle parameter of the file times
#: a factor drawn uniformly from 1 -+ RESTART_SPREAD (clipped to the lab's bounds), the
#: spread by which a specimen may differ from the file (issue 8: +-10 %); a fixed seed,
#: so the answer does not depend on anything but the data.
RESTART_SPREAD = 0.10
RESTART_SEED = 20071


def write_json_atomic(path: str | Path, doc: dict) -> Path:
    """Write JSON to a temp file in the same directory, fsync, rename: a reader (or a
    crash) never sees a half-written file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(doc, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return p


def _num(x):
    return None if x is None or not isinstance(x, (int, float)) or not math.isfinite(x) else float(x)


def _rmse(parts: Sequence[np.ndarray]) -> float | None:
    parts = [p for p in parts if p.size]
    if not parts:
        return None
    a = np.concatenate(parts)
    return float(math.sqrt(float(np.mean(a * a))))


def _heldout_predictions(trials: Sequence[LabTrial], pr: Predictor, lr: LooResult):
    """(trial, its successful held-out prediction) for every trial of every left-out group."""
    for g, preds in lr.predictions.items():
        for i, t in enumerate(trials):
            if t.group != g:
                continue
            p = preds.get(pr.trial_condition[i])
            if p is not None and p.ok:
                yield t, p


def _heldout_errors(trials: Sequence[LabTrial], pr: Predictor, lr: LooResult, offsets: bool = False) -> dict:
    """Velocity (m/s) and force (N) errors of held-out predictions, per trial."""
    vel, force = {}, {}
    for t, p in _heldout_predictions(trials, pr, lr):
        idx = t.residual_index
        if t.mode == "isometric":
            e = p.force_N[np.minimum(idx, p.force_N.size - 1)] - t.force_N[idx]
            # a transducer offset is a per-trial nuisance, not model error
            force[t.name] = e - float(np.mean(e)) if offsets else e
        else:
            v = p.velocity_m_per_s
            vel[t.name] = v[np.minimum(idx, v.size - 1)] - t.velocity_m_per_s[idx]
    return {"velocity": vel, "force": force}


def _feature_errors(trials, pr, lr: LooResult, data_f) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for t, p in _heldout_predictions(trials, pr, lr):
        mf = D.model_features(t, p, smooth=False)
        for name, dv in data_f[t.name].values.items():
            mv = mf.values.get(name, float("nan"))
            if math.isfinite(dv) and math.isfinite(mv):
                out.setdefault(name, []).append(abs(mv - dv))
    return out


def _gain(trials, pr, base: Candidate, ext: Candidate, data_f) -> dict:
    offsets = base.best_fit.problem.nuisance.force_offsets
    eb = _heldout_errors(trials, pr, base.loo, offsets)
    ee = _heldout_errors(trials, pr, ext.loo, offsets)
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
    nuisance : ``identify.NuisanceOptions`` (default: all nuisances fitted), or a mapping
        of its fields (e.g. {"delay": False}), or "off"
    noise_from_data : estimate each channel's noise SD from the data (default True; the
        metadata's SD is the floor either way)
    tolerance : goodness-of-fit tolerance (chi^2 per residual within 1 + tolerance, or the
        statistical bound if larger; default 0.5)
    windows : analysis windows (``data.Windows``)
    effort : "thorough" (default), "fast", or a mapping overriding base_nfev, screen_nfev,
        refine_nfev, top, n_draws, loo_iter, screen_starts, polish_nfev, extend_top,
        restarts, restart_nfev (``THOROUGH``)
    workers : simulation processes (default: CPU count, at most 4)
    progress : None (silent), "bar" (tqdm bar on stderr: stage, fraction, time left) or a
        callable receiving one line per stage (e.g. ``identify.print_progress``)
    json_path / report_dir : where to write RESULT.json / the Markdown report (both
        atomically: temp name, then rename)
    penalty : score penalty per mechanism parameter (default ln(N)/N, BIC-like)
    keep : also return the internal objects under the key "_internals" (not JSON)
    """
    from .curves import analyze_curves, dataset_has_curves  # measured curves (issue 9): lab/curves.py
    if dataset_has_curves(dataset_dir):
        return analyze_curves(dataset_dir, params, **kwargs)
    with single_threaded_blas():
        return _analyze(dataset_dir, params, **kwargs)


def _nuisance_options(nuisance) -> NuisanceOptions:
    if nuisance is None:
        return NuisanceOptions()
    if isinstance(nuisance, NuisanceOptions):
        return nuisance
    if nuisance == "off":
        return NuisanceOptions.off()
    if isinstance(nuisance, Mapping):
        import dataclasses
        known = {f.name for f in dataclasses.fields(NuisanceOptions)}
        unknown = set(nuisance) - known
        if unknown:
            raise ValueError(f"nuisance has unknown key(s) {sorted(unknown)}; allowed: {sorted(known)}")
        return NuisanceOptions(**nuisance)
    raise ValueError(f"nuisance = {nuisance!r}; allowed: None, 'off', a mapping or NuisanceOptions")


def _nuisance_report(fr: FitResult, opts: NuisanceOptions) -> dict:
    """RESULT.json "nuisance": value, SD, unit, identifiable per nuisance of the final fit."""
    from .mechanisms import LENGTH_NUISANCES, NUISANCE_PARAMETERS
    out: dict = {"options": opts.as_dict()}
    for name in list(NUISANCE_PARAMETERS) + list(LENGTH_NUISANCES):
        e = fr.estimates.get(name)
        if e is not None:
            d = e.as_dict()
            if name in LENGTH_NUISANCES:
                m = fr.problem.spec0.config.muscle
                d["bounds"] = [p.lower for p in fr.problem.free if p.name == name] + \
                    [p.upper for p in fr.problem.free if p.name == name]
            out[name] = d
    per = fr.trial_nuisances
    if opts.force_offsets:
        offs = {k: v["offset_N"] for k, v in per.items() if "offset_N" in v}
        out["force_offsets_N"] = {"per_trial": offs, "unit": "N",
                                  "sd": _num(_offset_sd(fr)), "identifiable": True}
    if opts.fmax_variability:
        fac = {k: v["fmax_factor"] for k, v in per.items() if "fmax_factor" in v}
        vals = np.array(list(fac.values())) if fac else np.zeros(0)
        out["fmax_factors"] = {"per_trial": fac, "unit": "1", "prior_sd": opts.fmax_sd,
                               "sd_across_trials": _num(float(np.std(vals))) if vals.size > 1 else None,
                               "identifiable": _repeated(fr)}
    return out


def _offset_sd(fr: FitResult) -> float:
    sds = [t.sigma / math.sqrt(max(t.residual_index.size, 1)) for t in fr.problem.trials if t.channel == "force"]
    return float(np.median(sds)) if sds else float("nan")


def _repeated(fr: FitResult) -> bool:
    """Per-trial F_max factors are determined by the data only where a condition repeats."""
    tc = fr.problem.predictor.trial_condition
    return len(set(tc)) < len(tc)


def _remaining_misfit(fr: FitResult, n_max: int = 6) -> list[str]:
    """Where the best candidate still misses: the trials with the largest chi^2 per
    residual, with the 50 ms window where the misfit is largest."""
    prob = fr.problem
    rows = []
    for i in prob.fit_trials:
        t = prob.trials[i]
        a, _ = prob.offsets[i]
        r = fr.residual[a:a + t.residual_index.size]
        if r.size == 0:
            continue
        c2 = float(r @ r) / r.size
        k = max(1, min(50, r.size))
        win = np.convolve(r * r, np.ones(k) / k, mode="valid")
        j = int(np.argmax(win))
        t0 = t.time_s[t.residual_index[j]]
        t1 = t.time_s[t.residual_index[min(j + k - 1, r.size - 1)]]
        rows.append((c2, t, t0, t1, float(np.sqrt(np.mean(r * r))) * t.sigma))
    rows.sort(key=lambda x: -x[0])
    unit = {"force": "N", "position": "m"}
    out = []
    for c2, t, t0, t1, rms in rows[:n_max]:
        if c2 <= 2.0:
            break
        rel = ""
        if t.mode == "isometric":
            rel = f"{t.length_m * 1e3:.2f} mm"
        else:
            rel = f"{t.load_kg * 1e3:.0f} g"
        out.append(f"remaining misfit: {t.mode.value} {rel} ({t.name}): chi^2/N = {c2:.3g} "
                   f"(RMS {rms:.3g} {unit.get(t.channel, '')} against noise {t.sigma:.3g}), "
                   f"largest in {t0:.3f}-{t1:.3f} s")
    return out


def _analyze(dataset_dir: str | Path, params: str | Path | None = None, *, free: Sequence[str] | None = None,
             windows: Windows | None = None, effort: str | Mapping = "thorough", workers: int | None = None,
             progress=None, json_path: str | Path | None = None, report_dir: str | Path | None = None,
             penalty: float | None = None, nuisance=None, noise_from_data: bool = True,
             tolerance: float = 0.5, keep: bool = False) -> dict:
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
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and 0 <= tolerance <= 100):
        raise ValueError(f"tolerance = {tolerance!r}; allowed: 0 <= tolerance <= 100")
    if progress == "bar":
        prog = Progress(bar=True)
    elif progress is None:
        prog = Progress()
    elif callable(progress):
        prog = Progress(lines=progress)
    else:
        raise ValueError(f"progress = {progress!r}; allowed: None, 'bar' or a callable")
    try:
        result, internals = _run(dataset_dir, params, free, windows, opts, workers, prog, penalty,
                                 _nuisance_options(nuisance), noise_from_data, float(tolerance), t_start)
        # the report first, RESULT.json last: a RESULT.json on disk marks a finished run
        if report_dir is not None:
            prog.stage("report")
            from .report import write_report
            write_report(report_dir, result, **internals["report"])
        if json_path is not None:
            write_json_atomic(json_path, result)
    finally:
        prog.close()
    if keep:
        result["_internals"] = internals
    return result


def _run(dataset_dir, params, free, windows, opts, workers, prog: Progress, penalty, nopts: NuisanceOptions,
         noise_from_data: bool, tolerance: float, t_start: float):
    config = load_config(params)
    free_names = list(DEFAULT_FREE if free is None else free)
    for n in free_names:
        if n not in BASE_PARAMETERS:
            raise ValueError(f"free parameter {n!r} is unknown; allowed: {', '.join(BASE_PARAMETERS)}")
    nui_specs = [p for p in nopts.free_specs(config) if p.name not in free_names]
    base_free = free_specs(free_names) + nui_specs
    trials = load_dataset(dataset_dir, windows, noise_from_data=noise_from_data)
    if not any(t.mode != "isometric" for t in trials):
        base_free = [p for p in base_free if p.name not in ("extra_moving_mass_kg", "encoder_scale")]
    if all(t.mode == "quick_release" for t in trials):
        base_free = [p for p in base_free if p.name != "delay_s"]
    prog.message(f"lab: {len(trials)} trials from {dataset_dir}")
    file_spec = base_spec(config)
    # the fit starts the extra mass and the delay mid-range: at their lower bound (0) the
    # delay traded off against tau_q and stayed there (measured: 0 fitted for a 4 ms truth)
    start = {p.path: 0.5 * (p.lower + p.upper) for p in base_free
             if p.name in ("extra_moving_mass_kg", "delay_s")}
    fit_start = set_values(file_spec, start) if start else file_spec
    with Predictor(trials, workers=workers) as pr:
        prog.counter = lambda: pr.n_simulations
        # 1. identify the base model (with the nuisances)
        prog.stage("base fit", expected_ticks=opts["base_nfev"] + 2,
                   detail=f"{len(trials)} trials, {len(pr.conditions)} conditions, {len(base_free)} parameters")
        prob = FitProblem(pr, fit_start, base_free, progress=prog, label="base fit", nuisance=nopts)
        base = fit(prob, max_nfev=opts["base_nfev"])
        # 3. rank the candidates (before 2, whose model-side SDs reuse the refined base)
        rk = rank(pr, base, file_spec, base_free, top=opts["top"], screen_nfev=opts["screen_nfev"],
                  refine_nfev=opts["refine_nfev"], penalty=penalty, progress=prog, loo_iter=opts["loo_iter"],
                  screen_starts=opts.get("screen_starts", 1), fresh_start=fit_start)
        vd = judge(rk, tolerance)
        if vd.cause == UNEXPLAINED and opts.get("polish_nfev", 0) > 0:
            rk, vd = _polish(rk, vd, file_spec, opts, tolerance, prog)
        if vd.cause == UNEXPLAINED and opts.get("extend_top", 0) > 0:
            # the refined candidates explain nothing: refine the next screened ones too
            rk, more = extend(pr, rk, base_free, file_spec, n_more=opts["extend_top"],
                              refine_nfev=opts["refine_nfev"], loo_iter=opts["loo_iter"],
                              fresh_start=fit_start, progress=prog)
            if more:
                vd = judge(rk, tolerance)
                if vd.cause == UNEXPLAINED and opts.get("polish_nfev", 0) > 0:
                    rk, vd = _polish(rk, vd, file_spec, opts, tolerance, prog, only=more)
        if vd.cause == UNEXPLAINED and opts.get("restarts", 0) > 0:
            rk, vd = _restart_base(rk, vd, pr, fit_start, base_free, nopts, file_spec, opts, tolerance, prog)
        base_c = rk.candidates[NONE]
        base_final = base_c.fine or base
        cause = vd.cause
        ext_name = cause if cause in MECHANISMS else None
        ext_c = None
        if ext_name is not None:
            ext_c = rk.candidates[ext_name]
            if ext_c.fine is None:  # e.g. reduced to a mechanism that was screened out
                ext_c.fine = refine(pr, ext_c, base_free, max_nfev=opts["refine_nfev"], progress=prog)
                ext_c.loo = loo_refit(ext_c.fine, file_spec, n_iter=opts["loo_iter"])
                ext_c.stage = "refined"
        prog.message(f"lab: cause = {cause} (ranking {', '.join(rk.order[:4])})")
        # 2. diagnose: data vs base model (and the extended model), features with SDs
        prog.stage("diagnose")
        disc, data_f, model_f = D.compare(trials, base_final, ext_c.fine if ext_c else None,
                                          n_draws=opts["n_draws"])
        text = D.findings(trials, disc, data_f, model_f)
        # the paper's Fig. 11 question: what does the extended model do without the mechanism?
        ablated_preds, ablation = None, []
        if ext_c is not None:
            from .select import _base_part
            ab_spec = _base_part(ext_c.fine.spec, MECHANISMS[ext_name])
            ablated_preds = pr.predict(ab_spec)
            ab_f = {t.name: D.model_features(t, ablated_preds[pr.trial_condition[i]])
                    for i, t in enumerate(trials) if t.mode != "isometric" and ablated_preds[pr.trial_condition[i]].ok}
            ablation = D.ablation_findings(trials, data_f, ab_f, MECHANISMS[ext_name].words)
        # 4. gain on held-out trials: the leave-one-out refits of both models, simulated
        gain = None
        if ext_c is not None:
            gain = _gain(trials, pr, base_c, ext_c, data_f)
        best_c = rk.candidates.get(vd.best_candidate)
        remaining = []
        if cause == UNEXPLAINED and best_c is not None and best_c.best_fit is not None:
            remaining = _remaining_misfit(best_c.best_fit)
        final = ext_c.fine if ext_c is not None else base_final
        n_sims = pr.n_simulations
        n_timeouts = pr.n_timeouts
        stage_times = prog.stage_times()
        prog.counter = None
        # the report simulates what it draws in this process (the pool is closed by then)
        report_args = dict(trials=trials, predictor=pr, base_fit=base_final,
                           ext_fit=final if ext_c else None, ranking=rk, data_f=data_f, ablated=ablated_preds)
    ranking = []
    for name in rk.order:
        c = rk.candidates[name]
        fr = c.best_fit
        mech = MECHANISMS.get(name)
        ranking.append({
            "cause": name, "score": _num(c.score), "stage": c.stage, "n_parameters": c.n_params,
            "held_out": "refits" if (c.loo is not None and c.loo.refit) else "linear",
            "held_out_cost_per_sample": _num(c.loo.score_over(c.loo.score_groups) if c.loo else None),
            "in_sample_cost_per_sample": _num(fr.cost_per_sample if fr else None),
            "parameters": ({p.spec.name: _num(fr.values.get(p.spec.name)) for p in mech.parameters}
                           if mech and fr else {}),
        })
    best_scored_mech = vd.best_candidate
    result = {
        "format": RESULT_FORMAT,
        "dataset": str(dataset_dir),
        "parameter_file": str(config.source),
        "n_trials": len(trials),
        "cause": cause,
        "unexplained": cause == UNEXPLAINED,
        "best_candidate": best_scored_mech,
        "explained_fraction": _num(vd.explained_fraction),
        "explained_fraction_in_sample": _num(vd.explained_fraction_in_sample),
        "best_scored": rk.winner,
        "ranking": ranking,
        "margin": _num(rk.margin),
        "margin_groups_fraction": _num(rk.margin_groups),
        "margin_relative": _num(rk.margin / max(rk.candidates[rk.winner].score, 1e-300)),
        "penalty_per_parameter": _num(rk.penalty_per_param),
        "goodness_of_fit": _clean(vd.goodness),
        "noise": {ch: {"sd": _num(sd), "floor": _num(fl), "unit": "N" if ch == "force" else "m",
                       "from_data": noise_from_data}
                  for ch, sd, fl in _noise_summary(trials)},
        "nuisance": _clean(_nuisance_report(final, nopts)),
        "gain": gain,
        "discrepancies": [d.as_dict() for d in disc],
        "findings": remaining + ablation + text,
        "ablation": (None if ext_c is None else
                     {"mechanism": ext_name, "what": "the extended model with the mechanism switched off, "
                                                     "all other parameters kept (Fig. 11)",
                      "findings": ablation}),
        "parameters": _parameters(final, ext_name),
        "base_fit": {"cost_per_sample": _num(base_final.cost_per_sample),
                     "parameters": {n: e.as_dict() for n, e in base_final.estimates.items()}},
        "extended_fit": (None if ext_c is None else
                         {"mechanism": ext_name, "cost_per_sample": _num(ext_c.fine.cost_per_sample)}),
        "warnings": list(dict.fromkeys(base.warnings + base_final.warnings + (final.warnings if final else []))),
        "notes": rk.all_notes + vd.notes,
        "causes_known": list(mechanism_names()) + [UNEXPLAINED],
        "timing": {"seconds": round(time.perf_counter() - t_start, 2), "simulations": n_sims,
                   "simulations_restarted_after_stall": n_timeouts, "stages": stage_times},
    }
    internals = {"trials": trials, "ranking": rk, "verdict": vd, "base": base_final,
                 "extended": final if ext_c else None, "predictor": pr, "data_features": data_f,
                 "report": report_args}
    return result, internals


def _polish(rk, vd, file_spec, opts, tolerance, prog, only=None):
    """Before answering "unexplained", fit ``none``, the best candidate and the refined
    mechanism with the lowest in-sample cost further from where the refinement stopped
    (``polish_nfev`` more evaluations; honest folds, ranking and verdict again; ``only``:
    just the best of these mechanisms): the answer must not be "unexplained" only because
    the optimiser's budget ran out (measured: in-library cases at chi^2/N 1.7-2.0 after
    the fast budget; parallel damping refined to chi^2/N 14 while a held-out score
    preferred serial damping at zero). Returns the (re-decided) ranking and verdict."""
    refined = [c for c in rk.candidates.values() if c.stage == "refined" and c.name != NONE and c.fine is not None
               and (only is None or c.name in only)]
    in_sample = min(refined, key=lambda c: c.fine.cost_per_sample).name if refined else vd.best_candidate
    names = (NONE, vd.best_candidate, in_sample) if only is None else (in_sample,)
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
        return rk, vd
    return _decide_again(rk, tolerance, f"{' and '.join(dict.fromkeys(names))} were fitted further "
                                        f"({opts['polish_nfev']} more evaluations) before the verdict")


def _decide_again(rk, tolerance, why: str):
    """Ranking and verdict decided again after a candidate took a better fit; ``why``
    leads the verdict's notes."""
    rk = redecide(rk)
    out = judge(rk, tolerance)
    out.notes.insert(0, why)
    return rk, out


def _adopt(rk, c: Candidate, fr: FitResult, file_spec, opts) -> None:
    """Candidate ``c`` takes the better fit ``fr``: honest folds from it, and its score
    over the groups it was scored on before."""
    groups = c.loo.score_groups if c.loo is not None else []
    c.fine = fr
    c.loo = loo_refit(fr, file_spec, n_iter=opts["loo_iter"])
    c.loo.score_groups = [g for g in c.loo.by_group if not groups or g in groups]
    c.score = c.loo.score_over(c.loo.score_groups) + rk.penalty_per_param * c.n_params


def _restart_base(rk, vd, pr, fit_start, base_free, nopts, file_spec, opts, tolerance, prog):
    """Before answering "unexplained": the base model fitted again from ``restarts`` starts
    drawn around the file (``RESTART_SPREAD``), until one fits within noise. A better fit
    replaces ``none``'s, and the ranking and verdict are decided again. Measured on null
    data: a base fit from the file stopped at chi^2/N 9.4 (its PEE and descending limb
    bent: F_PEE 1.78 of the file for a truth at 1.02); 4 of 5 random starts reached
    chi^2/N 0.97-1.2."""
    n = int(opts["restarts"])
    c = rk.candidates[NONE]
    if c.fine is None:
        return rk, vd
    rng = np.random.default_rng(RESTART_SEED)
    prog.stage("restarts", expected_ticks=n * (opts["restart_nfev"] + 2))
    best = None
    for k in range(n):
        start = {}
        for p in base_free:
            if p.path.startswith("muscle."):
                v = float(get_value(fit_start, p.path)) * rng.uniform(1.0 - RESTART_SPREAD, 1.0 + RESTART_SPREAD)
                start[p.path] = min(max(v, p.lower), p.upper)
        prob = FitProblem(pr, set_values(fit_start, start), base_free, progress=prog,
                          label=f"base fit (restart {k + 1})", nuisance=nopts)
        try:
            fr = fit(prob, max_nfev=opts["restart_nfev"])
        except ValueError:       # a start the core rejects (e.g. L_PEE0 >= 1 + dW_des)
            continue
        if fr.cost_per_sample < (best or c.fine).cost_per_sample:
            best = fr
            if all(g.within_noise for g in fr.goodness(tolerance).values()):
                break
    if best is None:
        return rk, vd
    _adopt(rk, c, best, file_spec, opts)
    return _decide_again(rk, tolerance, f"none was fitted again from {k + 1} start(s) around the parameter file "
                                        f"(+-{100 * RESTART_SPREAD:.0f} %): chi^2/N {best.cost_per_sample:.3g}")


def _noise_summary(trials):
    seen = {}
    for t in trials:
        seen.setdefault(t.channel, (t.sigma, t.noise_floor))
    return [(ch, sd, fl) for ch, (sd, fl) in seen.items()]


def _clean(x):
    """JSON-clean: non-finite floats -> None, numpy scalars -> float."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return _num(float(x))
    return x
