"""The lab's report: report.md with PNG figures (matplotlib, Agg backend), for any dataset.

The text comes from RESULT.json alone (verdict, goodness of fit, ranking, gain,
parameters, discrepancies); each kind of observation adds its figures
(``write_report``'s ``sections``). Trial figures, as the paper shows them:
- ``velocity_time.png``: concentric velocity against time since lift-off, one panel per
  load (Figs. 6 and 11);
- ``force_velocity.png``: quick release, MTC force against velocity after release
  (data: m (g + a) from the smoothed encoder; models: their MTC force) (Fig. 5);
- ``isometric_force.png``: isometric force against time per length (Fig. 7);
- ``residual_spectra.png``: amplitude spectra of data - model, base and extended;

each of Figs. 5-7 over the data with three models: the parameter file as it is (the
standard Hill model the fit starts from), the fitted base model and the best candidate
(the named mechanism, or the best partial one when the verdict is ``unexplained``,
labelled so), and in ``velocity_time.png`` the named model with its mechanism switched off.
- every dataset: ``ranking.png``, the candidates' scores; ``gain.png``, held-out RMSE per
  observation (base model and best candidate).

Measured curves add Fig. 5/6/7-like overlays (``curves.figures``).
"""
from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..atomic import replace_dir
from . import diagnose as D
from .data import LabTrial
from .result import write_text_atomic
from .verdict import THRESHOLD_NAMES

__all__ = ["write_report"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _grid(n: int) -> tuple[int, int]:
    cols = min(3, max(1, n))
    return int(math.ceil(n / cols)), cols


def _preds(predictor, fitres):
    if fitres is None:
        return None
    if fitres.predictions and len(fitres.predictions) == len(predictor.conditions):
        return fitres.predictions
    return predictor.predict(fitres.spec)


def _first_per(trials, mode, key="load_kg"):
    """Indices of the first trial of ``mode`` at each value of ``key`` (repeats look alike)."""
    seen, idx = set(), []
    for i, t in enumerate(trials):
        if t.mode == mode and getattr(t, key) not in seen:
            seen.add(getattr(t, key))
            idx.append(i)
    return idx


def _velocity_figure(path, trials, pr, models, pa=None, ablated_label=""):
    plt = _plt()
    idx = _first_per(trials, "concentric")  # one panel per load
    if not idx:
        return False
    rows, cols = _grid(len(idx))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.9 * rows), squeeze=False)
    for ax, i in zip(axes.flat, idx):
        t = trials[i]
        lo = D.F.lift_off_time(t.time_s, t.position_m)
        t0 = lo if lo is not None else t.stim_on_s
        m = (t.time_s >= t0 - 0.01) & (t.time_s <= t.window[1])
        ax.plot((t.time_s[m] - t0) * 1e3, t.velocity_m_per_s[m] * 1e3, "k.", ms=2, label="data")
        c = pr.trial_condition[i]
        for preds, style, lab in (*models, (pa, "-.", ablated_label)):
            if preds is None:
                continue
            p = preds[c]
            if not p.ok:
                continue
            lm = D.F.lift_off_time(p.time_s, p.height_m)
            tm = lm if lm is not None else t.stim_on_s
            mm = (p.time_s >= tm - 0.01) & (p.time_s <= t.window[1])
            ax.plot((p.time_s[mm] - tm) * 1e3, p.velocity_m_per_s[mm] * 1e3, style, lw=1.2, label=lab)
        ax.set_title(f"concentric {t.load_kg * 1e3:.0f} g", fontsize=9)
        ax.set_xlabel("time since lift-off (ms)")
        ax.set_ylabel("velocity (mm/s)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(idx):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _finish_single(plt, fig, ax, path, xlabel, ylabel, title, ncol=1):
    """Label, save and close a one-axes figure; True (it was written)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=ncol)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _fv_figure(path, trials, pr, models, g=9.81):
    plt = _plt()
    idx = _first_per(trials, "quick_release")
    if not idx:
        return False
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for i in idx:
        t = trials[i]
        k0 = int(round((t.release_s + 0.01) * t.sample_rate_hz))  # m(g+a) is valid from ~10 ms on
        k1 = int(round(t.window[1] * t.sample_rate_hz))
        f_data = t.load_kg * (g + t.acceleration_m_per_s2[k0:k1])
        line, = ax.plot(t.velocity_m_per_s[k0:k1], f_data, ".", ms=2, label=f"data {t.load_kg * 1e3:.0f} g")
        c = pr.trial_condition[i]
        ka = int(round(t.release_s * t.sample_rate_hz))
        for preds, style, _ in models:
            if preds is None or not preds[c].ok:
                continue
            p = preds[c]
            ax.plot(p.velocity_m_per_s[ka:k1], p.force_N[ka:k1], style, color=line.get_color(), lw=1)
    return _finish_single(plt, fig, ax, path, "MTC shortening velocity (m/s)", "MTC force (N)",
                          "quick release: data (dots), " + _styles_text(models))


def _iso_figure(path, trials, pr, models):
    plt = _plt()
    idx = _first_per(trials, "isometric", key="length_m")
    if not idx:
        return False
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for i in idx:
        t = trials[i]
        line, = ax.plot(t.time_s, t.force_N, lw=0.6, alpha=0.7, label=f"{t.length_m * 1e3:.1f} mm")
        c = pr.trial_condition[i]
        for preds, style, _ in models:
            if preds is None or not preds[c].ok:
                continue
            p = preds[c]
            ax.plot(p.time_s, p.force_N, style, color=line.get_color(), lw=1)
    return _finish_single(plt, fig, ax, path, "time (s)", "force (N)",
                          "isometric: data (thin), " + _styles_text(models), ncol=2)


_STYLE_WORDS = {":": "dotted", "--": "dashed", "-": "solid"}


def _styles_text(models) -> str:
    """'parameter file (dotted), base (fitted) (dashed), ...' for the models drawn."""
    return ", ".join(f"{lab} ({_STYLE_WORDS[st]})" for preds, st, lab in models if preds is not None)


def _spectra_figure(path, trials, pr, pb, pe, ext_name):
    plt = _plt()
    modes = [m for m in ("concentric", "quick_release") if any(t.mode == m for t in trials)]
    if not modes:
        return False
    fig, axes = plt.subplots(len(modes), 2, figsize=(10, 3.2 * len(modes)), sharey=True, squeeze=False)
    for row, mode in enumerate(modes):
        idx = _first_per(trials, mode)   # one line per condition
        cmap = plt.get_cmap("viridis")
        for col, (preds, title) in enumerate(((pb, "base model"), (pe, ext_name or "no extension"))):
            ax = axes[row, col]
            if preds is None:
                ax.axis("off")
                continue
            for k, i in enumerate(idx):
                t = trials[i]
                p = preds[pr.trial_condition[i]]
                if not p.ok:
                    continue
                f, a, _ = D.residual_spectrum(t, p)
                ax.semilogy(f, a * 1e3, lw=0.9, color=cmap(k / max(len(idx) - 1, 1)),
                            label=f"{t.load_kg * 1e3:.0f} g")
            ax.set_xlim(0, 60)
            ax.set_title(f"{mode.replace('_', ' ')}: velocity residual, {title}", fontsize=9)
            ax.grid(alpha=0.3)
            if row == len(modes) - 1:
                ax.set_xlabel("frequency (Hz)")
        axes[row, 0].set_ylabel("ASD (mm/s/sqrt(Hz))")
        axes[row, 0].set_ylim(bottom=1e-4)   # below: the detrended DC bin, not information
        axes[row, 0].legend(fontsize=6, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _ranking_figure(path, result):
    plt = _plt()
    names = [r["cause"] for r in result["ranking"]]
    scores = [r["score"] if r["score"] is not None else np.nan for r in result["ranking"]]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    colors = ["tab:green" if n == result["cause"] else "tab:gray" for n in names]
    ax.barh(range(len(names)), scores, color=colors)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("score: held-out cost per residual + penalty (lower is better)")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _gain_figure(path, result):
    gain = result.get("gain")
    per = {n: o for n, o in result["observations"].items()
           if o["held_out_rmse_base"] is not None and o["held_out_rmse_best"] is not None}
    if not gain or not per:
        return False
    plt = _plt()
    names = list(per)
    b = [per[n]["held_out_rmse_base"] for n in names]
    e = [per[n]["held_out_rmse_best"] for n in names]
    units = [per[n]["unit"] for n in names]
    scale = [1e3 if u == "m/s" else 1.0 for u in units]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    x = np.arange(len(names))
    ax.bar(x - 0.2, np.array(b) * scale, 0.4, label="base")
    ax.bar(x + 0.2, np.array(e) * scale, 0.4, label=gain["candidate"])
    ax.set_xticks(x, names, rotation=60, ha="right", fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("held-out RMSE (mm/s or N)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _fmt(v, digits=4):
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def candidate_label(result: dict) -> str | None:
    """How the figures name the best candidate: the named mechanism, or the best partial
    one marked as not named; None when there is none (verdict ``none``)."""
    best = result.get("best_candidate")
    if result["cause"] == "none" or best is None:
        return None
    return f"{best} (named)" if result["cause"] == best else f"{best} (best candidate, not named)"


def trial_figures(out: Path, result: dict, trials: Sequence[LabTrial], predictor, base_fit, best_fit,
                  ablated=None, file_spec=None) -> dict[str, str]:
    """The trial figures in ``out``: file name -> caption (those the trials allow).

    ``file_spec``: the parameter file as it is (``mechanisms.base_spec``), drawn as the
    model the fit starts from; ``best_fit`` the best candidate's fit (module docstring);
    ``ablated`` the predictions of the named model with its mechanism switched off."""
    pf = None if file_spec is None else predictor.predict(file_spec)
    pb = _preds(predictor, base_fit)
    label = candidate_label(result)
    pe = _preds(predictor, best_fit) if label is not None else None
    models = ((pf, ":", "parameter file"), (pb, "--", "base (fitted)"), (pe, "-", label))
    ext_name = result["cause"] if result["cause"] not in ("none", "unexplained") else None
    what = "the parameter file, the fitted base model and the best candidate"
    captions = {"velocity_time.png": f"Concentric velocity vs time since lift-off (Figs. 6, 11): data, {what}"
                                     + (", the named model with its mechanism off" if ablated is not None else ""),
                "force_velocity.png": f"Quick release force-velocity (Fig. 5): data, {what}",
                "isometric_force.png": f"Isometric force vs time (Fig. 7): data, {what}",
                "residual_spectra.png": "Residual spectra"}
    figs = {}
    if _velocity_figure(out / "velocity_time.png", trials, predictor, models, ablated,
                        f"{ext_name} switched off"):
        figs["velocity_time.png"] = captions["velocity_time.png"]
    for name, fn in (("force_velocity.png", _fv_figure), ("isometric_force.png", _iso_figure)):
        if fn(out / name, trials, predictor, models):
            figs[name] = captions[name]
    if _spectra_figure(out / "residual_spectra.png", trials, predictor, pb, pe, label):
        figs["residual_spectra.png"] = captions["residual_spectra.png"]
    return figs


#: A kind's part of the report: called with the folder being written, returns its
#: figures (file name -> caption) and Markdown lines.
Section = Callable[[Path], "tuple[dict[str, str], list[str]]"]


def write_report(report_dir, result: dict, sections: Sequence[Section] = ()) -> Path:
    """Write REPORT_DIR/report.md and its figures; returns the Markdown path.

    The folder is built under a temporary sibling name and renamed into place when
    complete (an existing REPORT_DIR is replaced only then), so a run killed midway
    leaves no report that looks complete."""
    final = Path(report_dir)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        _write_report(tmp, result, sections)
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final / "report.md"


def _write_report(out: Path, result: dict, sections: Sequence[Section]) -> Path:
    figs: dict[str, str] = {}
    kind_lines: list[str] = []
    for section in sections:
        f, lines = section(out)
        figs.update(f)
        kind_lines += lines
    if _ranking_figure(out / "ranking.png", result):
        figs["ranking.png"] = "Ranking"
    if _gain_figure(out / "gain.png", result):
        figs["gain.png"] = "Held-out gain per observation"
    L = [f"# Model lab report: {result['dataset']}", ""]
    frac = result["margin_groups_fraction"]
    frac_txt = "n/a" if frac is None else f"{100 * frac:.0f} %"
    ef = result.get("explained_fraction")
    L.append(f"**Cause: `{result['cause']}`** (best scored: `{result['best_scored']}`, best candidate "
             f"`{result.get('best_candidate')}`, removing {'n/a' if ef is None else f'{100 * ef:.0f} %'} of the "
             f"base model's held-out cost (geometric mean over the groups, discrepancy units); margin to the runner-up {_fmt(result['margin'])}, better in "
             f"{frac_txt} of the held-out groups). {result['n_trials']} trials, {result['n_curves']} curves; "
             f"parameter file `{result['parameter_file']}`; {result['timing']['seconds']} s, "
             f"{result['timing']['simulations']} simulations.")
    L.append("")
    for n in result["notes"]:
        L.append(f"- {n}")
    for w in result["warnings"]:
        L.append(f"- warning: {w}")
    L += _verdict_lines(result)
    gof = result.get("goodness_of_fit") or {}
    L += ["", "## Goodness of fit (chi^2 per residual against the data's noise SD)", "",
          "| model | channel | chi^2/N | bound | lag-1 autocorrelation | N_eff | within noise |",
          "|---|---|---|---|---|---|---|"]
    for who in ("base", "best_candidate"):
        for ch, c in (gof.get(who) or {}).items():
            L.append(f"| {who} | {ch} | {_fmt(c['chi2_per_residual'])} | {_fmt(c['bound'])} | "
                     f"{_fmt(c['lag1_autocorrelation'], 2)} | {_fmt(c['n_effective'])} | "
                     f"{'yes' if c['within_noise'] else 'no'} |")
    L += ["", "## What the base model gets wrong", ""]
    L += [f"- {s}" for s in result["findings"]] or ["- nothing beyond the noise"]
    L += ["", "## Ranking (score: held-out cost per residual + penalty; lower is better)", "",
          "| cause | score | stage | held-out cost/N | in-sample cost/N | own parameters |",
          "|---|---|---|---|---|---|"]
    for r in result["ranking"]:
        pars = ", ".join(f"{k} = {_fmt(v)}" for k, v in r["parameters"].items())
        L.append(f"| {r['cause']} | {_fmt(r['score'])} | {r['stage']} | {_fmt(r['held_out_cost_per_sample'])} | "
                 f"{_fmt(r['in_sample_cost_per_sample'])} | {pars} |")
    g = result.get("gain")
    L += ["", "## Gain on held-out observations", ""]
    if g:
        L += [f"Base model against `{g['candidate']}` ({'named' if g['named'] else 'the best partial candidate'}).",
              "", "| quantity | base | extended | noise |", "|---|---|---|---|",
              f"| velocity RMSE (m/s) | {_fmt(g['velocity_rmse_base_m_per_s'])} | "
              f"{_fmt(g['velocity_rmse_extended_m_per_s'])} | {_fmt(g['velocity_noise_m_per_s'])} |",
              f"| force RMSE (N) | {_fmt(g['force_rmse_base_N'])} | {_fmt(g['force_rmse_extended_N'])} | "
              f"{_fmt(g['force_noise_N'])} |"]
        for name, fe in g["feature_errors"].items():
            L.append(f"| mean abs error of {name} ({fe['unit']}) | {_fmt(fe['base'])} | {_fmt(fe['extended'])} | |")
    else:
        L.append("None: the base model explains the data within their noise (cause `none`).")
    by_fig = result.get("held_out_rmse_by_figure") or {}
    figures = list(dict.fromkeys(f for v in by_fig.values() for f in v))
    if figures:
        units = {o["figure"]: o["unit"] for o in result["observations"].values()}
        L += ["", "Held-out RMSE by figure, every candidate refitted fold by fold:", "",
              "| candidate | " + " | ".join(f"{f} ({units.get(f, '')})" for f in figures) + " |",
              "|---|" + "---|" * len(figures)]
        for name, v in by_fig.items():
            L.append(f"| {name} | " + " | ".join(_fmt(v.get(f)) for f in figures) + " |")
    L += ["", "## Parameters of the final model", "", "| parameter | value | SD | unit | identifiable |",
          "|---|---|---|---|---|"]
    for k, v in result["parameters"].items():
        L.append(f"| {k} | {_fmt(v['value'], 6)} | {_fmt(v['sd'], 2)} | {v['unit']} | "
                 f"{'yes' if v['identifiable'] else 'no: ' + v.get('reason', '')} |")
    L += kind_lines
    L += ["", "## Figures", ""]
    for name, caption in figs.items():
        L += [f"![{caption}]({name})", f"*{caption}*", ""]
    disc = sorted(result["discrepancies"], key=lambda d: -abs(d["z"]) if d["z"] is not None else 0.0)
    disc = [d for d in disc if d["z"] is not None][:25] + [d for d in disc if d["z"] is None]
    L += ["## Feature discrepancies (data vs base model; trials: the largest by z)", "",
          "| observation | feature | data | base model | extended | unit | z |", "|---|---|---|---|---|---|---|"]
    for d in disc:
        L.append(f"| {d['observation']} | {d['feature']} | {_fmt(d['data'])} ± {_fmt(d['data_sd'], 2)} | "
                 f"{_fmt(d['model'])} ± {_fmt(d['model_sd'], 2)} | {_fmt(d.get('model_extended'))} | {d['unit']} | "
                 f"{_fmt(d['z'], 3)} |")
    return write_text_atomic(out / "report.md", "\n".join(L) + "\n")


def _verdict_lines(result: dict) -> list[str]:
    """The verdict's reasons, the thresholds it used (with where they were calibrated) and
    the RMS error per observable of the parameter file, the fitted base and the best
    candidate (RESULT.json ``verdict``, ``thresholds``, ``figure_rmse``)."""
    L = ["", "## Verdict (held-out evidence against calibrated thresholds; docs/verdict.md)", ""]
    L += [f"- {r}" for r in (result.get("verdict") or {}).get("reasons", [])]
    th = result.get("thresholds") or {}
    rows = [th[k] for k in THRESHOLD_NAMES if k in th]
    rows += [dict(v, name=f"floor {k}") for k, v in sorted((th.get("floor") or {}).items())]
    if rows:
        L += ["", "| threshold | value | calibrated on |", "|---|---|---|"]
        L += [f"| {t['name']} | {_fmt(t['value'])} | {', '.join(t['calibrated_on'])} |" for t in rows]
    fr = result.get("figure_rmse") or {}
    if fr.get("start"):
        best = fr.get("best_fit") or {}
        L += ["", f"RMS error per observable, in sample (best candidate: {fr.get('best_model') or '-'}):", "",
              "| observable | unit | parameter file | fitted base | best candidate |", "|---|---|---|---|---|"]
        for k, v in fr["start"].items():
            b = (fr.get("base_fit") or {}).get(k, {})
            L.append(f"| {k} | {v['unit']} | {_fmt(v['rms'])} | {_fmt(b.get('rms'))} | "
                     f"{_fmt((best.get(k) or {}).get('rms'))} |")
    return L
