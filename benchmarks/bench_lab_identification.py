#!/usr/bin/env python3
"""Model lab: identification on noise-free synthetic data (issue 4, §8).

Simulates a protocol with the Table 2 truth (optionally with a mechanism), without
amplifier noise (the encoder's and the ADC's quantisation remain: they are part of the
measurement), starts the fit 5 % off the truth in alternating directions and reports,
per free parameter, the relative error, the SD and the identifiability flag. Target:
every parameter flagged identifiable within 1 % of the truth; the others flagged.

    python3 benchmarks/bench_lab_identification.py                     # paper protocol, base model
    python3 benchmarks/bench_lab_identification.py --protocol reduced
    python3 benchmarks/bench_lab_identification.py --mechanism serial_damping_force_dependent
    python3 benchmarks/bench_lab_identification.py --see-linear        # also free dF_SEE0_N (flagged)
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.data import load_dataset  # noqa: E402
from hill_rig_ros.lab.dataset import hidden_spec, make_dataset  # noqa: E402
from hill_rig_ros.lab.identify import FitProblem, fit, free_specs  # noqa: E402
from hill_rig_ros.lab.mechanisms import DEFAULT_FREE, MECHANISMS, get_value, set_values  # noqa: E402
from hill_rig_ros.lab.simulate import Predictor  # noqa: E402
from hill_rig_ros.model import load_config  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--protocol", default="paper", choices=("paper", "reduced"))
    ap.add_argument("--mechanism", default="none")
    ap.add_argument("--see-linear", action="store_true", help="free dF_SEE0_N too")
    ap.add_argument("--nfev", type=int, default=60)
    a = ap.parse_args(argv)
    cfg = load_config()
    mech = None if a.mechanism == "none" else a.mechanism
    mag = {"D_SE": 0.3, "R_SE": 0.01} if mech == "serial_damping_force_dependent" else None
    truth, _ = hidden_spec(cfg, mech, mag)
    names = list(DEFAULT_FREE) + (["dF_SEE0_N"] if a.see_linear else [])
    free = free_specs(names)
    if mech:
        free = [p.spec for p in MECHANISMS[mech].parameters] + free
    print(f"load average {os.getloadavg()}; protocol {a.protocol}; truth {a.mechanism}; {len(free)} free")
    with tempfile.TemporaryDirectory(prefix="bench_lab_ident_") as d:
        make_dataset(d, mech, mag, protocol=a.protocol, seed=3, instruments={"transducer_noise_sd_N": 0.0})
        trials = load_dataset(d)
        true_vals = {p.name: get_value(truth, p.path) for p in free}
        start = {p.path: true_vals[p.name] * (1.05 if i % 2 else 0.95) for i, p in enumerate(free)}
        start_spec = set_values(truth, start)
        t0 = time.perf_counter()
        with Predictor(trials) as pr:
            res = fit(FitProblem(pr, start_spec, free), max_nfev=a.nfev)
            n_sims = pr.n_simulations
    dt = time.perf_counter() - t0
    print(f"fit: {dt:.1f} s, {res.n_fun} residual evaluations, {res.n_jac} Jacobians, {n_sims} simulations; "
          f"cost/N = {res.cost_per_sample:.4g} ({res.message})")
    worst = 0.0
    print(f"{'parameter':16s} {'truth':>12s} {'estimate':>12s} {'rel. error':>11s} {'SD/value':>9s}  identifiable")
    for p in free:
        e = res.estimates[p.name]
        tv = true_vals[p.name]
        rel = (e.value - tv) / tv if tv else e.value
        if e.identifiable:
            worst = max(worst, abs(rel))
        print(f"{p.name:16s} {tv:12.6g} {e.value:12.6g} {100 * rel:10.4f}% {e.sd / abs(e.value) if e.value else float('nan'):9.2g}  "
              f"{'yes' if e.identifiable else 'NO: ' + e.reason}")
    print(f"largest relative error of an identifiable parameter: {100 * worst:.4f} % (target <= 1 %)")
    for w in res.warnings:
        print(f"warning: {w}")


if __name__ == "__main__":
    main()
