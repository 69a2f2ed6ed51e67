"""The verdict from held-out evidence and calibrated thresholds (docs/verdict.md).

``decide(evidence, thresholds)`` works on RESULT.json's ``evidence`` block alone (plain
numbers, ``evidence.compute``), so that the same rule applies to a fresh run and,
afterwards, to stored results with other thresholds (``benchmarks/calibrate_lab.py``).

Three answers:

- a **mechanism** when its held-out gain over the base model is *significant* (mean gain
  over the held-out groups >= ``gain_min``, calibrated on cases without a library
  mechanism) and *robust* (the one-sided sign test over the groups has p <=
  ``sign_p_max`` and the mean gain without its best group is still >= ``gain_min``: a gain
  that one group carries is no evidence), and its fit leaves no more than a right model
  leaves on data of that kind in every figure (in-sample chi^2 <= ``floor[figure]``,
  calibrated on fits of the true class's model), and its per-trial F_max factors show no
  trend over the recording order (p > ``trend_p_max``);
- **none** when no candidate has such a gain, the base model leaves no more than the floor
  in every figure, and no nuisance of the base fit is at a bound, far outside its prior,
  or structured (a trend over recording order; a dependence on load or length with
  Bonferroni-adjusted p <= ``structure_p_max``): a nuisance that absorbed an effect cannot
  carry ``none``;
- of two candidates with such evidence where one contains the other (``NESTS``: force-
  dependent serial damping is constant serial damping at R_SE = 1), the larger is named
  only when its held-out gain over the smaller one passes the same test (per group ln of
  the smaller's held-out cost over the larger's: mean >= ``gain_min``, sign test, without
  its best group); otherwise the smaller: a parameter the held-out data do not ask for is
  not named (its in-sample SD understates its uncertainty where the model differs from
  the data, measured: R_SE 0.960 +- 0.010 fitted on constant serial damping made by
  another implementation, held-out gains 5.99 against 5.88);
- otherwise **unexplained**, with the best partial candidate (the largest mean gain).

The gain threshold is the data kind's: ``gain_min_curves`` for a dataset of measured
curves only (``data_kind``), ``gain_min`` for one with trials. Their nulls differ: a curve
set has a few held-out groups of a few hundred correlated points each, a recording dozens
of 1 kHz trials, and one value would be set by the kind whose nulls reach further.

A threshold is a named value with where it was calibrated (``Thresholds.load``:
config/lab_thresholds.yaml); nothing here is a number chosen for a case.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from .evidence import gain_statistics
from .mechanisms import MECHANISMS

__all__ = ["Threshold", "Thresholds", "Decision", "decide", "THRESHOLDS_FORMAT", "UNEXPLAINED", "NESTS",
           "SIGN_MIN_GROUPS", "sign_level", "THRESHOLD_NAMES", "default_thresholds_path", "data_kind", "CURVES", "TRIALS"]

THRESHOLDS_FORMAT = "hill-rig-lab-thresholds/1"
UNEXPLAINED = "unexplained"
_SCALARS = ("gain_min", "sign_p_max", "trend_p_max", "structure_p_max")
#: optional: without it, curves use ``gain_min`` (thresholds files written before it)
_OPTIONAL = ("gain_min_curves",)
#: every scalar threshold, in the order the report and the calibration print them
#: (each gain threshold, then the test levels)
THRESHOLD_NAMES = _SCALARS[:1] + _OPTIONAL + _SCALARS[1:]
CURVES, TRIALS = "curves", "trials"


def data_kind(ev: Mapping) -> str:
    """``CURVES`` when every figure of the evidence is a measured curve's observable
    ("curve <observable>"), else ``TRIALS`` (trials, or trials with curves)."""
    figs = list(ev.get("figures") or {})
    return CURVES if figs and all(str(f).startswith("curve ") for f in figs) else TRIALS

#: larger mechanism -> the smaller one it contains (``Mechanism.reduces_to``)
NESTS = {name: m.reduces_to[0] for name, m in MECHANISMS.items() if m.reduces_to is not None}


@dataclass(frozen=True)
class Threshold:
    """A named threshold, its value and its provenance."""
    name: str
    value: float
    unit: str
    rule: str               # how the value follows from the calibration statistics
    calibrated_on: tuple[str, ...]   # the cases (or "statistical" for a fixed test level)

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "unit": self.unit, "rule": self.rule,
                "calibrated_on": list(self.calibrated_on)}


@dataclass(frozen=True)
class Thresholds:
    gain_min: Threshold
    sign_p_max: Threshold
    trend_p_max: Threshold
    structure_p_max: Threshold
    floor: Mapping[str, Threshold]          # per figure: in-sample chi^2 (noise units)
    source: str = ""
    provenance: Mapping = field(default_factory=dict)
    gain_min_curves: Threshold | None = None  # gain_min of datasets of curves only

    def for_kind(self, kind: str) -> "Thresholds":
        """These thresholds as ``decide`` applies them to data of ``kind``: for ``CURVES``,
        ``gain_min`` is ``gain_min_curves`` where there is one."""
        if kind == CURVES and self.gain_min_curves is not None:
            return dataclasses.replace(self, gain_min=self.gain_min_curves)
        return self

    def as_dict(self) -> dict:
        """RESULT.json ``thresholds``: each threshold's name, value, rule and cases."""
        out = {k: getattr(self, k).as_dict() for k in _SCALARS}
        for k in _OPTIONAL:
            if getattr(self, k) is not None:
                out[k] = getattr(self, k).as_dict()
        out["floor"] = {k: v.as_dict() for k, v in sorted(self.floor.items())}
        out["source"] = self.source
        out["provenance"] = dict(self.provenance)
        return out

    @classmethod
    def from_dict(cls, doc, source: str = "<dict>") -> "Thresholds":
        """Validated thresholds; ValueError naming the file, the field and the value."""
        def bad(where: str, msg: str):
            return ValueError(f"{source}: {where}: {msg}")

        if not isinstance(doc, Mapping):
            raise bad("top level", f"expected a mapping, got {type(doc).__name__}")
        if doc.get("format") != THRESHOLDS_FORMAT:
            raise bad("format", f"{doc.get('format')!r}; expected {THRESHOLDS_FORMAT!r}")
        th = doc.get("thresholds")
        if not isinstance(th, Mapping):
            raise bad("thresholds", "missing or not a mapping")
        unknown = set(th) - set(_SCALARS) - set(_OPTIONAL) - {"floor"}
        if unknown:
            raise bad("thresholds", f"unknown key(s) {sorted(unknown)}; "
                                    f"allowed: {sorted(_SCALARS + _OPTIONAL) + ['floor']}")

        def one(key: str, d, where: str) -> Threshold:
            if not isinstance(d, Mapping):
                raise bad(where, "missing or not a mapping")
            for k in ("value", "unit", "rule", "calibrated_on"):
                if k not in d:
                    raise bad(where, f"missing {k!r}")
            v = d["value"]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise bad(f"{where}.value", f"{v!r} is not a finite number")
            if float(v) <= 0.0:
                raise bad(f"{where}.value", f"{v!r}; allowed: > 0")
            if key.endswith("_p_max") and float(v) > 1.0:
                raise bad(f"{where}.value", f"{v!r}; allowed: 0 < p <= 1")
            cal = d["calibrated_on"]
            if isinstance(cal, str):
                cal = [cal]
            if not isinstance(cal, (list, tuple)) or not cal or not all(isinstance(c, str) and c for c in cal):
                raise bad(f"{where}.calibrated_on", f"{d['calibrated_on']!r}; expected a non-empty list of case "
                                                    f"names (or 'statistical')")
            return Threshold(key, float(v), str(d["unit"]), str(d["rule"]), tuple(cal))

        scal = {k: one(k, th.get(k), f"thresholds.{k}") for k in _SCALARS}
        scal.update({k: one(k, th[k], f"thresholds.{k}") for k in _OPTIONAL if k in th})
        fl = th.get("floor")
        if not isinstance(fl, Mapping) or not fl:
            raise bad("thresholds.floor", "missing, empty or not a mapping of figure -> threshold")
        floor = {str(fig): one(f"floor[{fig}]", d, f"thresholds.floor.{fig}") for fig, d in fl.items()}
        prov = doc.get("provenance", {})
        if not isinstance(prov, Mapping):
            raise bad("provenance", "not a mapping")
        return cls(**scal, floor=floor, source=source, provenance=dict(prov))

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Thresholds":
        """The thresholds file (default: config/lab_thresholds.yaml, ``default_thresholds_path``)."""
        from ..resources import load_yaml
        p = Path(path) if path is not None else default_thresholds_path()
        return cls.from_dict(load_yaml(p, what="thresholds file"), str(p))


def default_thresholds_path() -> Path:
    from ..resources import share_file
    return share_file("config/lab_thresholds.yaml")


@dataclass
class Decision:
    cause: str                      # a mechanism, "none" or "unexplained"
    best_candidate: str             # the best partial candidate (largest mean held-out gain), or the base
    reasons: list[str]
    warnings: list[str]
    checks: dict                    # per candidate: significant, robust, within_floor, trend

    def as_dict(self) -> dict:
        return {"cause": self.cause, "best_candidate": self.best_candidate, "reasons": list(self.reasons),
                "warnings": list(self.warnings), "checks": self.checks}


def _floor_check(chi2: Mapping[str, float], th: Thresholds) -> tuple[bool, list[str]]:
    why = []
    for fig, v in sorted(chi2.items()):
        f = th.floor.get(fig)
        if f is None:
            why.append(f"{fig}: no calibrated floor")
        elif v is None or not v <= f.value:
            why.append(f"{fig} chi^2/N {v:.3g} > floor {f.value:.3g}")
    return not why, why


def _nuisance_flags(ns: Mapping | None, th: Thresholds) -> dict:
    """What a fit's nuisances say: an order trend, a load/length structure, bounds, prior."""
    if not ns:
        return {"trend": False, "structure": [], "at_bound": [], "outside_prior": [], "text": []}
    text = []
    p = ns.get("order_trend_p")
    trend = p is not None and p <= th.trend_p_max.value
    if trend:
        t = ns["tests"]["fmax_factors ~ recording order"]
        text.append(f"per-trial F_max factors {t.get('direction')} over the recording order within modes "
                    f"(z = {t['z']:.2f}, p = {p:.2g} <= {th.trend_p_max.value:g}): a drift that no library "
                    f"mechanism describes")
    m = max(int(ns.get("n_tests") or 1), 1)
    struct = []
    for name, t in sorted(ns.get("tests", {}).items()):
        if "recording order" in name or t.get("p") is None:
            continue
        if min(1.0, t["p"] * m) <= th.structure_p_max.value:
            struct.append(name)
            text.append(f"{name}: rank correlation {t['rho']:.2f} (Bonferroni p = {min(1.0, t['p'] * m):.2g})")
    for b in ns.get("at_bound", []):
        text.append(f"nuisance {b['nuisance']} = {b['value']:.4g} at its bound {b['bound']:.4g}")
    if ns.get("outside_prior"):
        worst = max(ns["outside_prior"], key=lambda x: x["sds_from_prior"])
        text.append(f"{len(ns['outside_prior'])} per-trial F_max factor(s) beyond 4 prior SDs of 1 (largest: "
                    f"{worst['trial']} at {worst['fmax_factor']:.3f})")
    return {"trend": trend, "structure": struct, "at_bound": list(ns.get("at_bound", [])),
            "outside_prior": list(ns.get("outside_prior", [])), "text": text}


def decide(ev: Mapping, th: Thresholds, reductions: Mapping[str, str] | None = None) -> Decision:
    """The verdict from an ``evidence`` block (module docstring). ``reductions``: candidate
    -> simpler mechanism to name when its extra parameter cannot be told from its reduced
    value (default ``ev['reductions']``)."""
    base = ev["base"]
    th = th.for_kind(data_kind(ev))
    reductions = dict(ev.get("reductions", {}) if reductions is None else reductions)
    cands = ev["candidates"]
    ns = ev.get("nuisance_structure", {})
    checks, reasons, warnings = {}, [], []
    for name in ev.get("order", []):
        h = cands[name]["held_out"]
        sig, rob = _gain_test(h, th)
        wo = h.get("mean_gain_without_largest")
        ok, why = _floor_check(cands[name]["in_sample_chi2"], th)
        fl = _nuisance_flags(ns.get(name), th)
        checks[name] = {"mean_gain": h["mean_gain"], "gain_min": th.gain_min.value, "significant": sig,
                        "sign_p": h["sign_p"],
                        "sign_level": sign_level(h, th) if h.get("mean_gain") is not None else None,
                        "mean_gain_without_largest": wo, "robust": rob, "within_floor": ok,
                        "beyond_floor": why, "order_trend": fl["trend"]}
    ok_b, why_b = _floor_check(cands[base]["in_sample_chi2"], th)
    fl_b = _nuisance_flags(ns.get(base), th)
    checks[base] = {"within_floor": ok_b, "beyond_floor": why_b, "order_trend": fl_b["trend"],
                    "structure": fl_b["structure"], "at_bound": [b["nuisance"] for b in fl_b["at_bound"]],
                    "outside_prior": len(fl_b["outside_prior"])}
    # what the base fit's nuisances say is a warning whatever the answer
    warnings += [f"base fit: {t}" for t in fl_b["text"]]
    order = list(ev.get("order", []))
    best = order[0] if order else base
    with_evidence = [n for n in order if checks[n]["significant"] and checks[n]["robust"]]
    for n in order:
        c = checks[n]
        if c["significant"] and not c["robust"]:
            warnings.append(f"{n}: held-out gain {c['mean_gain']:.3g} >= {th.gain_min.value:.3g} but not robust "
                            f"(sign test p = {c['sign_p']:.2g}, without its best group "
                            f"{c['mean_gain_without_largest'] if c['mean_gain_without_largest'] is not None else float('nan'):.3g})")
    if with_evidence:
        name = with_evidence[0]
        smaller = NESTS.get(name)
        if smaller in with_evidence:
            over = _gain_over(cands, name, smaller)
            passed = all(_gain_test(over, th))
            checks[name]["gain_over_" + smaller] = {k: over.get(k) for k in
                                                    ("mean_gain", "sign_p", "mean_gain_without_largest")}
            if not passed:
                reasons.append(f"{name} contains {smaller}, and its held-out gain over it "
                               f"({over.get('mean_gain', float('nan')):.3g}, sign test p = "
                               f"{over.get('sign_p', float('nan')):.2g}) does not pass the test: {smaller}")
                name = smaller
        best = name
        c = checks[name]
        fl = _nuisance_flags(ns.get(name), th)
        warnings += [f"{name} fit: {t}" for t in fl["text"]]
        if c["within_floor"] and not fl["trend"]:
            cause = reductions.get(name, name)
            reasons.append(f"{name}: mean held-out gain {c['mean_gain']:.3g} >= {th.gain_min.value:.3g} over "
                           f"{cands[name]['held_out']['n_groups']} groups, sign test p = {c['sign_p']:.2g}, "
                           f"without its best group {c['mean_gain_without_largest']:.3g}; within the floor in "
                           f"every figure")
            if cause != name:
                reasons.append(f"{name} reduces to {cause} (its extra parameter cannot be told from its "
                               f"reduced value): {cause} named")
        else:
            cause = UNEXPLAINED
            why = list(c["beyond_floor"])
            if fl["trend"]:
                why.append("its F_max factors drift over the recording order")
            reasons.append(f"{name} has a significant, robust held-out gain ({c['mean_gain']:.3g}) but "
                           f"{'; '.join(why)}: unexplained")
    else:
        blocked = fl_b["trend"] or fl_b["structure"] or fl_b["at_bound"] or fl_b["outside_prior"]
        if ok_b and not blocked:
            cause = base
            reasons.append("no candidate has a significant, robust held-out gain; the base model is within the "
                           "floor in every figure and no nuisance absorbed an effect")
        else:
            cause = UNEXPLAINED
            why = list(why_b)
            if blocked:
                why.append("a nuisance of the base fit is structured, at a bound or outside its prior")
            reasons.append("no candidate has a significant, robust held-out gain, but " + "; ".join(why)
                           + ": unexplained")
    return Decision(cause, best, reasons, list(dict.fromkeys(warnings)), checks)


#: the fewest counted groups a sign test may rest on (every one better: p = 1/16)
SIGN_MIN_GROUPS = 4


def sign_level(h: Mapping, th: Thresholds) -> float:
    """The sign test's level for these statistics: ``sign_p_max``, except where the groups
    the test decides on are too few to reach it (one-sided, n groups all better give
    p = 2^-n; 4 < 1/0.05 = 20 < 2^5): there, from SIGN_MIN_GROUPS groups on, the smallest p
    they can give (every one better). Fewer groups than that give no robust gain (level 0).
    n is the test's own: the better and the worse groups; ties drop out of a sign test, as
    they do of ``sign_p`` (counting them set 0.05 against the p = 1/16 of 4 better, 0 worse
    and 4 tied loads, which no outcome of those 4 could reach)."""
    n = int(h.get("sign_better", 0)) + int(h.get("sign_worse", 0))
    alpha = th.sign_p_max.value
    if 0.5 ** n <= alpha:
        return alpha
    return 0.5 ** n if n >= SIGN_MIN_GROUPS else 0.0


def _gain_test(h: Mapping, th: Thresholds) -> tuple[bool, bool]:
    """Whether held-out gain statistics (``evidence.gain_statistics``) are significant
    (mean gain >= ``gain_min``) and robust (sign test p <= ``sign_level`` and the mean gain
    without the best group >= ``gain_min``); neither without a mean gain."""
    g = h.get("mean_gain")
    if g is None:
        return False, False
    wo = h.get("mean_gain_without_largest")
    return (g >= th.gain_min.value,
            h["sign_p"] <= sign_level(h, th) and wo is not None and wo >= th.gain_min.value)


def _gain_over(cands: Mapping, larger: str, smaller: str) -> dict:
    """Held-out gain statistics of ``larger`` over ``smaller`` (``evidence.gain_statistics``
    of ln(C_smaller / C_larger) per group both were scored on; the larger's tie widths)."""
    a = cands[larger]["held_out"].get("groups") or {}
    b = cands[smaller]["held_out"].get("groups") or {}
    gains, ties = {}, {}
    for g in a:
        if g in b and a[g].get("cost") and b[g].get("cost"):
            gains[g] = math.log(b[g]["cost"] / a[g]["cost"])
            ties[g] = a[g].get("tie", 0.0)
    return gain_statistics(gains, ties)
