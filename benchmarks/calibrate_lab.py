"""Calibrate the model lab's verdict thresholds on stored results (docs/verdict.md).

Reads per-case RESULT.json files (their ``evidence`` block; with ``--recompute`` the
statistics are computed again from ``evidence_raw.npz`` beside them, without refitting),
the truths beside the calibration set (``case_XXX.truth.json``) or a ``truth.json`` beside
a RESULT.json (own cases: ``{"expected": "none", "class": "none"}``), and

1. sets the thresholds on half a (one case of each class: the first by name; own cases
   alternate) and checks them on half b, and the other way round;
2. sets the shipped thresholds on the whole set and prints their confusion matrix (in
   sample, so only a consistency check: the halves are the test);
3. with ``--write FILE`` writes the thresholds with their provenance (cases, rules,
   the calibration statistics they came from).

The rules (fixed before looking at any case, one per threshold; never a value for a case):

- ``gain_min`` = GAIN_MARGIN x the largest mean held-out gain of any candidate on the
  recordings without a library mechanism (``none``, fatigue, own nulls: ``NO_MECHANISM``),
  at least GAIN_FLOOR; ``gain_min_curves`` the same on the curve sets without one (the
  curve controls of the base model), for datasets of curves only (``verdict.data_kind``);
- ``floor[figure]`` = FLOOR_MARGIN x the largest in-sample chi^2 of that figure among the
  fits of the true class's model (the base on ``none``; the mechanism where it was refitted
  and fits better than the base model, ``_fits_better_than_base``);
- ``trend_p_max`` = min(P_CAP, P_MARGIN x the smallest order-trend p among those right-model
  fits, fatigue excluded): no right model's F_max factors would have been called a drift;
- ``structure_p_max`` = the same rule on the load/length tests (Bonferroni) of the base
  fits of the ``none`` cases;
- ``sign_p_max`` = 0.05, a fixed test level (not calibrated).

    python3 benchmarks/calibrate_lab.py RESULTS_DIR [...] --truths CALIB_DIR [--write config/lab_thresholds.yaml]
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hill_rig_ros.lab.verdict import (CURVES, THRESHOLD_NAMES, THRESHOLDS_FORMAT, Thresholds, data_kind,  # noqa: E402
                                      decide)

GAIN_MARGIN = 2.0
GAIN_FLOOR = 0.02
FLOOR_MARGIN = 1.5
P_MARGIN = 0.1
P_CAP = 0.01
SIGN_P = 0.05
#: the classes whose best mean held-out gain makes up the null of ``gain_min``: the cases
#: without a library mechanism (the rule fixed before any case was run). ``--gain-null none``
#: gives the variant "the none class only" (fatigue is no null in the strict sense: a library
#: mechanism may explain part of its misfit, and its ``none`` is blocked by the F_max trend);
#: benchmarks/README.md shows both; the first rule ships, since changing it after one case
#: (case_001) would be tuning
NO_MECHANISM = ("none", "fatigue")


@dataclass
class Case:
    name: str
    klass: str          # the class drawn (a mechanism, none, fatigue)
    expected: str       # the right answer of the lab
    own: bool           # made by this project's generator
    evidence: dict
    path: Path


def load_cases(dirs, truths: Path | None, recompute: bool) -> list[Case]:
    out = []
    for d in dirs:
        for res in sorted(Path(d).rglob("RESULT.json")):
            doc = json.loads(res.read_text())
            name = res.parent.name
            tfile = truths / f"{name}.truth.json" if truths is not None else None
            own = False
            if tfile is None or not tfile.is_file():
                tfile = res.parent / "truth.json"
                own = True
            if not tfile.is_file():
                raise SystemExit(f"{res}: no truth ({name}.truth.json in --truths, or truth.json beside it)")
            truth = json.loads(tfile.read_text())
            ev = doc.get("evidence")
            raw = res.parent / "evidence_raw.npz"
            if recompute and raw.is_file():
                from hill_rig_ros.lab.evidence import compute, load_raw
                ev = compute(load_raw(raw))
            if ev is None:
                raise SystemExit(f"{res}: no 'evidence' block (a result of an older lab?)")
            out.append(Case(f"own/{name}" if own else name, truth["class"], truth["expected"], own, ev, res))
    return out


def _right_fit(c: Case) -> str | None:
    """The candidate that is the true class's model, where it was refitted."""
    if c.klass == "none":
        return c.evidence["base"]
    if c.klass == "fatigue":
        return None
    e = c.evidence["candidates"].get(c.klass)
    if e is None or e.get("held_out") is None:
        return None
    return c.klass if _fits_better_than_base(e) else None


def _fits_better_than_base(e: dict) -> bool:
    """The true class's fit is a fit of a right model only where it fits the data better
    than the base model does (geometric mean over the figures of its in-sample chi^2
    relative to the base's below 1): every library mechanism contains the base model or
    comes close to it, so a right-model fit that ends worse than the base stopped where
    the search left it, and says what the search leaves, not what a right model leaves
    (measured: length-dependent activation fitted at chi^2/N 4e3-7e5 where the base model
    had 22-3e3 on the same data)."""
    rel = [v for v in (e.get("in_sample_relative_to_base") or {}).values() if v is not None and v > 0]
    return bool(rel) and float(np.mean(np.log(rel))) < 0.0


def statistics(cases: list[Case], null_classes=NO_MECHANISM) -> dict:
    """The calibration statistics each rule uses, with the case each value came from."""
    gains, curve_gains, floors, trend, struct, missing = [], [], {}, [], [], []
    for c in cases:
        ev = c.evidence
        if c.klass in null_classes:
            g = [ev["candidates"][n]["held_out"]["mean_gain"] for n in ev.get("order", [])]
            (curve_gains if data_kind(ev) == CURVES else gains).append((max(g) if g else 0.0, c.name))
        rf = _right_fit(c)
        if rf is None:
            if c.klass != "fatigue":
                missing.append(c.name)
            continue
        for fig, v in ev["candidates"][rf]["in_sample_chi2"].items():
            floors.setdefault(fig, []).append((v, c.name))
        ns = ev["nuisance_structure"].get(rf, {})
        if ns.get("order_trend_p") is not None:
            trend.append((ns["order_trend_p"], c.name))
        if c.klass == "none" and ns.get("min_p_adjusted") is not None:
            tests = {k: t for k, t in ns["tests"].items() if "recording order" not in k and t.get("p") is not None}
            if tests:
                m = max(int(ns.get("n_tests") or 1), 1)
                struct.append((min(1.0, min(t["p"] for t in tests.values()) * m), c.name))
    return {"null_gains": gains, "null_gains_curves": curve_gains, "floors": floors, "trend_p": trend, "structure_p": struct,
            "right_model_not_refitted_or_worse_than_base": missing}


def calibrate(cases: list[Case], label: str, null_classes=NO_MECHANISM) -> Thresholds:
    st = statistics(cases, null_classes)
    names = [c.name for c in cases]

    def th(value, unit, rule, on):
        return {"value": float(value), "unit": unit, "rule": rule, "calibrated_on": sorted(set(on)) or ["(none)"]}

    doc = {"format": THRESHOLDS_FORMAT, "thresholds": {}}
    t = doc["thresholds"]
    for key, nulls, kind in (("gain_min", st["null_gains"], "recordings of trials"),
                             ("gain_min_curves", st["null_gains_curves"], "curve sets")):
        if key == "gain_min_curves" and not nulls:
            continue  # no curve null here: curves fall back on gain_min (verdict.Thresholds)
        g = max((v for v, _ in nulls), default=0.0)
        t[key] = th(GAIN_MARGIN * max(g, GAIN_FLOOR), "ln(held-out cost ratio), mean over groups",
                    f"{GAIN_MARGIN} x max(largest mean held-out gain on the {'/'.join(null_classes)} {kind} "
                    f"({g:.4g}), {GAIN_FLOOR})", [n for _, n in nulls])
    t["sign_p_max"] = th(SIGN_P, "1", "fixed test level of the one-sided sign test over groups", ["statistical"])
    pt = min((v for v, _ in st["trend_p"]), default=1.0)
    t["trend_p_max"] = th(min(P_CAP, P_MARGIN * pt), "1",
                          f"min({P_CAP}, {P_MARGIN} x the smallest order-trend p of a right-model fit ({pt:.3g}))",
                          [n for _, n in st["trend_p"]])
    ps = min((v for v, _ in st["structure_p"]), default=1.0)
    t["structure_p_max"] = th(min(P_CAP, P_MARGIN * ps), "1",
                              f"min({P_CAP}, {P_MARGIN} x the smallest Bonferroni p of a load/length test on a "
                              f"none-case base fit ({ps:.3g}))", [n for _, n in st["structure_p"]])
    t["floor"] = {}
    for fig, vals in sorted(st["floors"].items()):
        m = max(v for v, _ in vals)
        t["floor"][fig] = th(FLOOR_MARGIN * m, "chi^2 per residual (noise units), in sample",
                             f"{FLOOR_MARGIN} x the largest in-sample chi^2 of a right-model fit ({m:.4g})",
                             [n for _, n in vals])
    doc["provenance"] = {"label": label, "cases": names, "statistics": _jsonable(st)}
    return Thresholds.from_dict(doc, f"calibration {label}")


def _jsonable(st):
    return json.loads(json.dumps(st))


def evaluate(cases: list[Case], th: Thresholds) -> list[tuple[Case, str]]:
    return [(c, decide(c.evidence, th).cause) for c in cases]


def confusion(rows: list[tuple[Case, str]], title: str) -> dict:
    classes = sorted({c.expected for c, _ in rows})
    answers = sorted({a for _, a in rows} | set(classes))
    print(f"\n{title}")
    w = max(len(x) for x in classes + answers) + 1
    print("expected \\ lab".ljust(w + 4) + " ".join(a[:12].rjust(12) for a in answers))
    for k in classes:
        cnt = [sum(1 for c, a in rows if c.expected == k and a == ans) for ans in answers]
        print(k.ljust(w + 4) + " ".join(str(x).rjust(12) for x in cnt))
    right = sum(1 for c, a in rows if a == c.expected)
    wrong_named = sum(1 for c, a in rows if a not in ("none", "unexplained") and a != c.expected)
    null = [(c, a) for c, a in rows if c.expected == "none"]
    fa = sum(1 for _, a in null if a != "none")
    ool = [(c, a) for c, a in rows if c.klass == "fatigue"]
    rec = sum(1 for _, a in ool if a == "unexplained")
    print(f"right {right}/{len(rows)}; mechanism named that is not the truth: {wrong_named}; "
          f"false alarms on null {fa}/{len(null)}; out-of-library recall {rec}/{len(ool)}")
    for c, a in rows:
        if a != c.expected:
            print(f"  {c.name}: expected {c.expected}, lab {a}")
    return {"right": right, "n": len(rows), "wrong_named": wrong_named, "false_alarms": fa, "n_null": len(null),
            "ool_recall": rec, "n_ool": len(ool)}


def halves(cases: list[Case]) -> tuple[list[Case], list[Case]]:
    """Half a: the first case (by name) of each class of the set and every other own case;
    half b: the rest."""
    a, b = [], []
    by: dict[str, list[Case]] = {}
    for c in cases:
        by.setdefault(("own " if c.own else "") + c.klass, []).append(c)
    for k, cs in sorted(by.items()):
        cs = sorted(cs, key=lambda c: c.name)
        for i, c in enumerate(cs):
            (a if i % 2 == 0 else b).append(c)
    return a, b


def write_thresholds(th: Thresholds, path: Path, extra: dict) -> None:
    import os
    import tempfile
    import yaml
    d = th.as_dict()
    doc = {"format": THRESHOLDS_FORMAT,
           "thresholds": {k: {kk: vv for kk, vv in v.items() if kk != "name"}
                          for k, v in d.items() if k not in ("floor", "source", "provenance")},
           "provenance": {**d["provenance"], **extra}}
    doc["thresholds"]["floor"] = {f: {kk: vv for kk, vv in v.items() if kk != "name"} for f, v in d["floor"].items()}
    text = ("# Verdict thresholds of the model lab, written by benchmarks/calibrate_lab.py (docs/verdict.md).\n"
            "# Do not edit values by hand: re-run the calibration.\n" + yaml.safe_dump(doc, sort_keys=False))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    Thresholds.load(path)     # what was written reads back


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="directories searched for RESULT.json")
    ap.add_argument("--truths", type=Path, default=None, help="directory with case_XXX.truth.json")
    ap.add_argument("--recompute", action="store_true", help="statistics from evidence_raw.npz (no refit)")
    ap.add_argument("--write", type=Path, default=None, help="write the whole-set thresholds here")
    ap.add_argument("--gain-null", default=",".join(NO_MECHANISM),
                    help=f"classes whose best held-out gain is the null of gain_min (default {','.join(NO_MECHANISM)})")
    args = ap.parse_args(argv)
    cases = load_cases(args.results, args.truths, args.recompute)
    null = tuple(k.strip() for k in args.gain_null.split(",") if k.strip())
    print(f"{len(cases)} cases: " + ", ".join(f"{c.name} ({c.klass})" for c in cases))
    a, b = halves(cases)
    out = {}
    for tr, te, lab in ((a, b, "a"), (b, a, "b")):
        th = calibrate(tr, f"half {lab}", null)
        print(f"\nthresholds set on half {lab} ({', '.join(c.name for c in tr)}):")
        _print_thresholds(th)
        other = "b" if lab == "a" else "a"
        out[f"{lab}->{other}"] = confusion(evaluate(te, th), f"half {lab}'s thresholds on half {other}")
    th = calibrate(cases, "whole set", null)
    print("\nthresholds set on the whole set:")
    _print_thresholds(th)
    out["whole (in sample)"] = confusion(evaluate(cases, th), "whole-set thresholds on the whole set (in sample)")
    if args.write is not None:
        try:
            commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            commit = "unknown"
        efforts = sorted({_effort_of(c) for c in cases})
        write_thresholds(th, args.write, {"effort": efforts,
            "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "commit": commit,
            "command": "python3 benchmarks/calibrate_lab.py " + " ".join(map(str, argv or sys.argv[1:])),
            "halves": {"a": [c.name for c in a], "b": [c.name for c in b]}, "checks": out})
        print(f"\nwrote {args.write}")
    return 0


def _effort_of(c: Case) -> str:
    """The effort a case was analysed at (bench_lab_calibration's fit_groups.json), or "unknown"."""
    try:
        return str(json.loads((c.path.parent / "fit_groups.json").read_text()).get("effort", "unknown"))
    except (OSError, ValueError):
        return "unknown"


def _print_thresholds(th: Thresholds) -> None:
    for k in THRESHOLD_NAMES:
        t = getattr(th, k)
        if t is not None:
            print(f"  {k:16s} {t.value:.4g}   ({t.rule})")
    for f, t in sorted(th.floor.items()):
        print(f"  floor {f:24s} {t.value:.4g}   ({t.rule})")


if __name__ == "__main__":
    sys.exit(main())
