"""The paper's experiment, told by the lab: the measured piglet curves (second half of
`hill-rig main`; docs/measured-data.md).

1. Import the digitized experimental curves of Günther, Schmitt & Wank (2007), Figs. 5,
   6 and 7, into a dataset of ``hill-rig-curve/1`` curves (``hill-rig import``).
2. The paper's final model — Table 2 with force-dependent serial damping — against every
   curve, in numbers: peak velocity and its time per load, the quick-release start force
   and velocity maximum, the isometric passive force, plateau, rise and fall times, and
   the RMS error of the curve itself. The standard Hill model at Table 2 (no extra
   damping) alongside, and the other Fig. 11 variants for the 100 g curve.
3. The model lab on the curves (``lab.curves.analyze_curves``): the best-fit standard Hill
   model, what it still gets wrong, the cause it names or ``unexplained``, with the held-out
   gain, against the paper's own conclusion (Sect. 3.2.3: force-dependent serial damping
   removes the eigenoscillation and fits all loads).
4. Figures like Figs. 5, 6, 7 and 11 overlaying the measured curves, Table 2, the fitted
   base and the extended model; ``MEASURED.json`` and ``report.md``.

Outputs under OUT (default results/story/measured): dataset/, figures/, MEASURED.json,
report.md, and the lab's RESULT.json.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .model import Extensions, Variant, load_config

__all__ = ["find_digitized", "run_measured_story", "paper_model_discrepancies", "MEASURED_FORMAT"]

MEASURED_FORMAT = "hill-rig-measured-story/1"
DIGITIZED_NAME = "guenther2007_measured_digitized"

#: The models of the paper evaluated at Table 2 (Fig. 11's cases).
PAPER_MODELS = {
    "table2_fdsd": ("Table 2 + force-dependent serial damping (the paper's final model)",
                    Variant.SERIAL_DAMPING_FORCE_DEPENDENT),
    "table2_none": ("Table 2, standard Hill model (no extra damping)", Variant.NONE),
    "table2_parallel": ("Table 2 + parallel damping 6 N s/m", Variant.PARALLEL_DAMPING),
    "table2_external": ("Table 2 + external damping 6 N s/m", Variant.EXTERNAL_DAMPING),
}

#: features compared per observable, with the unit and a tolerance below which a
#: discrepancy is not stated (absolute, in the unit; or relative where marked)
_STATE = {
    "velocity_time": [("peak_velocity_m_per_s", "m/s", 0.05, True), ("peak_time_s", "s", 0.004, False),
                      ("late_velocity_m_per_s", "m/s", 0.1, True),
                      ("oscillation_frequency_hz", "Hz", 1.5, False), ("damping_ratio", "1", 0.05, False)],
    "force_velocity": [("start_force_N", "N", 0.5, False), ("peak_velocity_m_per_s", "m/s", 0.05, True),
                       ("force_at_peak_velocity_N", "N", 0.5, False)],
    "force_time": [("passive_force_N", "N", 0.3, False), ("plateau_force_N", "N", 0.05, True),
                   ("peak_force_N", "N", 0.05, True), ("rise_time_s", "s", 0.02, False),
                   ("fall_time_s", "s", 0.02, False)],
}


def _say(msg: str) -> None:
    print(f"[hill-rig main] {msg}", flush=True)


def find_digitized(path: str | os.PathLike | None = None) -> Path:
    """The digitized set: ``path``, else $HILL_RIG_MEASURED_DIR, else test/data/ of the
    source tree, of the checkout whose .venv runs this, or of the working directory."""
    if path is not None:  # an explicit path is used or refused, never replaced
        if (Path(path) / "concentric").is_dir():
            return Path(path)
        raise FileNotFoundError(f"{path}: the digitized measured set was not found there "
                                f"(expected concentric/, isometric/, quickrelease/)")
    cands = []
    if os.environ.get("HILL_RIG_MEASURED_DIR"):
        cands.append(Path(os.environ["HILL_RIG_MEASURED_DIR"]))
    here = Path(__file__).resolve()
    cands.append(here.parents[1] / "test" / "data" / DIGITIZED_NAME)
    # the installed copy: the checkout whose .venv runs it (scripts/bootstrap's default), or the cwd
    cands.append(Path(sys.prefix).parent / "test" / "data" / DIGITIZED_NAME)
    cands.append(Path.cwd() / "test" / "data" / DIGITIZED_NAME)
    for c in cands:
        if (c / "concentric").is_dir():
            return c
    raise FileNotFoundError("the digitized measured set was not found (looked in: "
                            + ", ".join(map(str, cands)) + "); pass its directory")


# ---------------------------------------------------------------------------------
# a model against the curves

def evaluate(curves, spec) -> dict:
    """Per curve: the prediction, the model's features, RMS error (curve units) and cost
    per point in digitizing-noise units."""
    from .lab.curves import curve_features, model_curve
    from .lab.simulate import _simulate
    out = {}
    for c in curves:
        p = _simulate(spec, c.record_condition)   # the whole record: the relaxation is a feature
        if not p.ok:
            out[c.name] = {"ok": False, "error": p.error}
            continue
        d = c.model_minus_data(p)
        out[c.name] = {"ok": True, "prediction": p,
                       "features": curve_features(c, *model_curve(c, p), dense=True),
                       "rmse": float(np.sqrt(np.mean(d * d))), "cost_per_point": float(np.mean((d / c.sigma) ** 2))}
    return out


def _fmt(v: float, unit: str) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if unit == "m/s":
        return f"{v * 1e3:.1f} mm/s"
    if unit == "s":
        return f"{v * 1e3:.0f} ms"
    if unit == "Hz":
        return f"{v:.1f} Hz"
    if unit == "N":
        return f"{v:.2f} N"
    return f"{v:.3g}"


def paper_model_discrepancies(curves, data_f: dict, model_eval: dict) -> tuple[list[dict], list[str]]:
    """Rows (curve, feature, data, model, difference) and one sentence per curve naming
    each discrepancy beyond the feature's tolerance, in numbers."""
    rows, lines = [], []
    for c in curves:
        me = model_eval.get(c.name)
        if not me or not me["ok"]:
            lines.append(f"{c.label}: the model fails ({me.get('error') if me else 'no prediction'})")
            continue
        parts = []
        for feat, unit, tol, rel in _STATE[c.observable]:
            dv, mv = data_f[c.name].get(feat, float("nan")), me["features"].get(feat, float("nan"))
            row = {"curve": c.name, "label": c.label, "feature": feat, "unit": unit,
                   "data": _num(dv), "model": _num(mv),
                   "difference": _num(mv - dv) if math.isfinite(dv) and math.isfinite(mv) else None}
            rows.append(row)
            if not (math.isfinite(dv) and math.isfinite(mv)):
                if math.isfinite(mv) != math.isfinite(dv) and feat == "oscillation_frequency_hz":
                    parts.append("an eigenoscillation of " + _fmt(mv, unit) + " the data do not show" if
                                 math.isfinite(mv) else "no eigenoscillation where the data show " + _fmt(dv, unit))
                continue
            big = abs(mv - dv) > (tol * abs(dv) if rel else tol)
            if big:
                pct = f" ({100 * (mv - dv) / dv:+.0f} %)" if dv else ""
                parts.append(f"{feat.replace('_m_per_s', '').replace('_s', '').replace('_N', '').replace('_hz', '').replace('_', ' ')} "
                             f"{_fmt(mv, unit)} vs {_fmt(dv, unit)} measured{pct}")
        unit = "N" if c.observable == "force_time" else "mm/s"
        scale = 1.0 if unit == "N" else 1e3
        head = f"{c.label}: RMS error {me['rmse'] * scale:.3g} {unit}"
        lines.append(head + ("; " + "; ".join(parts) if parts else "; features within tolerance"))
    return rows, lines


def _num(x):
    return None if x is None or not isinstance(x, (int, float)) or not math.isfinite(x) else float(x)


# ---------------------------------------------------------------------------------
# figures

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_STYLES = {"data": dict(color="k", marker="x", ms=3, lw=0.8, ls="--"),
           "table2_fdsd": dict(color="tab:blue", lw=1.4),
           "table2_none": dict(color="tab:gray", lw=1.0, ls="--"),
           "table2_parallel": dict(color="tab:purple", lw=1.0, ls=":"),
           "table2_external": dict(color="tab:brown", lw=1.0, ls="-."),
           "base_fit": dict(color="tab:orange", lw=1.2),
           "extended_fit": dict(color="tab:green", lw=1.2)}


def _figure(path: Path, curves, models: dict, observable: str, title: str, labels: dict) -> Path:
    from .lab.curves import model_curve
    plt = _plt()
    sel = [c for c in curves if c.observable == observable]
    n = len(sel)
    cols = min(4, n)
    rows = int(math.ceil(n / cols))
    size = (7.0, 4.5) if n == 1 else (3.6 * cols, 2.8 * rows)
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False)
    for ax, c in zip(axes.flat, sel):
        ax.plot(c.x, c.y, label="measured (digitized)", **_STYLES["data"])
        for key, ev in models.items():
            e = ev.get(c.name)
            if e and e["ok"]:
                ax.plot(*model_curve(c, e["prediction"]), label=labels[key], **_STYLES[key])
        ax.set_title(c.label, fontsize=9)
        ax.grid(alpha=0.3)
        if observable == "velocity_time":
            ax.set_xlabel("time since lift-off (s)", fontsize=8)
            ax.set_ylabel("shortening velocity (m/s)", fontsize=8)
        elif observable == "force_velocity":
            ax.set_xlabel("shortening velocity (m/s)", fontsize=8)
            ax.set_ylabel("MTC force (N)", fontsize=8)
        else:
            ax.set_xlabel("time (s)", fontsize=8)
            ax.set_ylabel("MTC force (N)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7 if n == 1 else 5.5)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figures(out_dir: Path, curves, models: dict, labels: dict, fig11: bool = True) -> list[Path]:
    """Figs. 5, 6, 7 and 11-like overlays (PNG)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    main = {k: v for k, v in models.items() if k in ("table2_fdsd", "base_fit", "extended_fit")}
    sel = list(curves)
    paths = []
    for name, obs, title in (("fig6_concentric_velocity.png", "velocity_time",
                              "Concentric (Fig. 6): velocity since lift-off, measured vs models"),
                             ("fig5_quick_release.png", "force_velocity",
                              "Quick release (Fig. 5): force along the velocity path"),
                             ("fig7_isometric_force.png", "force_time",
                              "Isometric (Fig. 7): force vs time, stimulation 0.1 s to ~1.1 s")):
        if any(c.observable == obs for c in sel):
            paths.append(_figure(out_dir / name, sel, main, obs, title, labels))
    c100 = [c for c in curves if c.name == "c0100g_concentric"]
    if c100 and fig11 and "table2_fdsd" in models:
        variants = {"table2_fdsd": models["table2_fdsd"],
                    **{k: v for k, v in models.items() if k != "table2_fdsd"}}
        paths.append(_figure(out_dir / "fig11_damping_variants_100g.png", c100, variants, "velocity_time",
                             "Fig. 11: 100 g with the damping variants", labels))
    return paths


# ---------------------------------------------------------------------------------
# the story

def run_measured_story(out: str | os.PathLike, *, source: str | os.PathLike | None = None,
                       params: str | None = None, effort: str = "fast", workers: int | None = None,
                       lab: bool = True) -> dict:
    """Import the digitized set, evaluate the paper's models, run the lab on the curves,
    draw the figures; returns MEASURED.json as a dict (also written under ``out``)."""
    from .io.curve import read_items
    from .io.importer import import_dataset
    from .lab.curves import curve_features, load_curves
    from .lab.mechanisms import ModelSpec
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    src = find_digitized(source)
    dataset = out / "dataset"
    import_dataset([src], dataset, source_format="guenther2007-digitized", overwrite=True)
    curves = load_curves(read_items(dataset)[1])
    _say(f"measured 1/3 imported {len(curves)} digitized curves of Figs. 5-7 from {src} -> {dataset}")
    config = load_config(params)
    data_f = {c.name: curve_features(c) for c in curves}
    models = {}
    labels = {"data": "measured"}
    for key, (label, variant) in PAPER_MODELS.items():
        models[key] = evaluate(curves, ModelSpec(config, variant, Extensions()))
        labels[key] = label
    rows, lines = paper_model_discrepancies(curves, data_f, models["table2_fdsd"])
    rows_none, lines_none = paper_model_discrepancies(curves, data_f, models["table2_none"])
    _say("measured 2/3 what Table 2 + force-dependent serial damping gets wrong on the real experiment:")
    for ln in lines:
        print("  " + ln, flush=True)
    lab_result = None
    if lab:
        _say(f"measured 3/3 the model lab on the curves (effort {effort})")
        try:
            from .lab.curves import analyze_curves
        except ImportError as exc:   # the lab without the observation interface
            _say(f"    model lab on curves unavailable ({exc})")
        else:
            lab_result = analyze_curves(dataset, params=params, effort=effort, workers=workers,
                                        json_path=out / "RESULT.json")
            for key in ("base_fit", "extended_fit"):
                spec = lab_result.get("_specs", {}).get(key)
                if spec is not None:
                    models[key] = evaluate(curves, spec)
            labels["base_fit"] = "fitted standard Hill model"
            labels["extended_fit"] = f"fitted + {lab_result.get('cause')}"
    figs = figures(out / "figures", curves, models, labels)
    from .lab.curves import summarize_sigmas
    result = {
        "format": MEASURED_FORMAT,
        "source": str(src),
        "n_curves": len(curves),
        "noise": summarize_sigmas(curves),
        "data_features": {n: {k: _num(v) for k, v in f.items()} for n, f in data_f.items()},
        "paper_model": {"model": PAPER_MODELS["table2_fdsd"][0], "findings": lines, "discrepancies": rows,
                        "cost_per_point": {n: _num(e.get("cost_per_point")) for n, e in models["table2_fdsd"].items()}},
        "standard_hill_at_table2": {"findings": lines_none, "discrepancies": rows_none},
        "lab": None if lab_result is None else {k: v for k, v in lab_result.items() if not k.startswith("_")},
        "figures": [str(p) for p in figs],
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if lab_result is not None and "base_fit" in models:
        result["fitted_base_model"] = dict(zip(("discrepancies", "findings"),
                                               paper_model_discrepancies(curves, data_f, models["base_fit"])))
    if "extended_fit" in models:
        result["fitted_extended_model"] = dict(zip(("discrepancies", "findings"),
                                                   paper_model_discrepancies(curves, data_f, models["extended_fit"])))
    (out / "MEASURED.json").write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
    _write_report(out / "report.md", result)
    _say(f"measured story: {out / 'MEASURED.json'}, {out / 'report.md'}, figures in {out / 'figures'} "
         f"({result['seconds']:.1f} s)")
    return result


def _write_report(path: Path, r: dict) -> None:
    L = ["# The measured experiment (Günther, Schmitt & Wank 2007, Figs. 5-7, digitized)", "",
         f"{r['n_curves']} curves from `{r['source']}`. Digitizing error per curve estimated from the curve "
         "itself (robust neighbour differences; second estimator: cross-validated local quadratic fit).", "",
         "## What Table 2 with force-dependent serial damping gets wrong", ""]
    L += [f"- {ln}" for ln in r["paper_model"]["findings"]]
    L += ["", "## The standard Hill model at Table 2 (no extra damping)", ""]
    L += [f"- {ln}" for ln in r["standard_hill_at_table2"]["findings"]]
    if r.get("lab"):
        lab = r["lab"]
        L += ["", "## The model lab on the curves", "",
              f"- verdict: **{lab.get('cause')}**", *[f"- {x}" for x in lab.get("findings", [])]]
        if r.get("fitted_base_model"):
            L += ["", "### What the best-fit standard Hill model still gets wrong", ""]
            L += [f"- {ln}" for ln in r["fitted_base_model"]["findings"]]
    L += ["", "## Figures", ""] + [f"![{Path(p).stem}](figures/{Path(p).name})" for p in r["figures"]]
    L += ["", "## Digitizing error", "", "Per curve by two independent estimators; the fit uses one SD per figure "
          "(the median of its curves).", "",
          "| curve | this curve (neighbour differences) | second estimator (local quadratic) | used (figure) | unit |",
          "|---|---|---|---|---|"]
    L += [f"| {n['curve']} | {n['sigma_curve']:.3g} | {n['sigma_check']:.3g} | {n['sigma']:.3g} | {n['unit']} |"
          for n in r["noise"]]
    path.write_text("\n".join(L) + "\n")


def main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - thin wrapper
    import argparse
    ap = argparse.ArgumentParser(prog="python -m hill_rig_ros.measured_story", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/story/measured")
    ap.add_argument("--source", default=None, help="directory of the digitized set")
    ap.add_argument("--params", default=None)
    ap.add_argument("--effort", default="fast", choices=["fast", "thorough"])
    ap.add_argument("--no-lab", action="store_true")
    a = ap.parse_args(argv)
    run_measured_story(a.out, source=a.source, params=a.params, effort=a.effort, lab=not a.no_lab)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
