#!/usr/bin/env python3
"""Model lab, an experiment for the verdict: after the lab names (or ranks best) a
mechanism M, would a *second* mechanism K added to M's fit still gain on held-out data?

The verdict has no such test (docs/verdict.md, "Known limits"): where a figure's floor is
wide, a fit of one mechanism can pass for data with two. This script runs the lab on a
dataset, takes its best candidate's fit, switches each other mechanism K on top of it
(only where that keeps M: K or M must not change the model variant), fits M + K from there
(``--nfev`` evaluations), refits it leave-one-group-out like every candidate, and prints
K's fitted values, the in-sample chi^2/N of M + K against M's and the statistics of the
per-group held-out gain of M + K over M (``evidence.gain_statistics``: mean, sign test,
mean without the best group). Its sign test counts every group with a positive gain (no tie
width, where the evidence block ties a group within sqrt(2 / N_eff) of 0), so its p is at
most the one the verdict would compute. Nothing here changes a verdict.

    python3 benchmarks/bench_lab_second_mechanism.py DATASET [--add coulomb_friction,series_compliance]
"""
from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.api import analyze  # noqa: E402
from hill_rig_ros.lab.evidence import gain_statistics  # noqa: E402
from hill_rig_ros.lab.heldout import loo_refit  # noqa: E402
from hill_rig_ros.lab.identify import FitProblem  # noqa: E402
from hill_rig_ros.lab.mechanisms import MECHANISMS, Variant, base_spec  # noqa: E402
from hill_rig_ros.lab.solve import fit  # noqa: E402
from hill_rig_ros.model import load_config  # noqa: E402


def composable(m, k) -> bool:
    """K can be switched on over M without replacing M's variant (and is not M itself)."""
    return k is not m and (k.variant is Variant.NONE or m.variant is Variant.NONE)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--add", default=None, help="comma-separated mechanisms to add (default: every composable one)")
    ap.add_argument("--nfev", type=int, default=30, help="evaluations of each M + K fit (default 30, fast's polish)")
    ap.add_argument("--effort", default="fast")
    a = ap.parse_args(argv)
    res = analyze(a.dataset, effort=a.effort, keep=True)
    internals = res["_internals"]
    rk = internals["ranking"]
    name = res["cause"] if res["cause"] in MECHANISMS else res["best_candidate"]
    if name not in MECHANISMS:
        print(f"{a.dataset}: cause {res['cause']}, best candidate {res['best_candidate']}: no mechanism to add to")
        return 0
    m = MECHANISMS[name]
    c = rk.candidates[name]
    mf = c.fine
    print(f"{a.dataset}: cause {res['cause']}, M = {name} (in-sample chi^2/N {mf.cost_per_sample:.4g})")
    adds = a.add.split(",") if a.add else [k for k in MECHANISMS if composable(m, MECHANISMS[k])]
    file_spec = base_spec(load_config())
    for k in adds:
        km = MECHANISMS[k]
        if not composable(m, km):
            print(f"  + {k}: would replace {name}'s variant, skipped")
            continue
        spec = km.apply(mf.spec, {p.spec.name: p.start[0] for p in km.parameters})
        have = {p.name for p in mf.problem.free}
        free = list(mf.problem.free) + [p.spec for p in km.parameters if p.spec.name not in have]
        prob = FitProblem(internals["predictor"], spec, free, label=f"{name} + {k}", nuisance=mf.problem.nuisance)
        fr = fit(prob, max_nfev=a.nfev)
        loo = loo_refit(fr, file_spec, n_iter=2)
        gains = {g: math.log(c.loo.by_group[g] / loo.by_group[g]) for g in c.loo.by_group if g in loo.by_group}
        st = gain_statistics(gains, {g: 0.0 for g in gains})
        vals = ", ".join(f"{p.spec.name} {fr.values[p.spec.name]:.4g} {p.spec.unit}" for p in km.parameters)
        print(f"  + {k}: {vals}; chi^2/N {fr.cost_per_sample:.4g} (M {mf.cost_per_sample:.4g}); held-out gain over M "
              f"{st['mean_gain']:.3g}, sign test p {st['sign_p']:.2g}, without its best group "
              f"{st['mean_gain_without_largest']:.3g} ({len(gains)} groups)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
