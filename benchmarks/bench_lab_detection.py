#!/usr/bin/env python3
"""Model lab: confusion matrix, false alarms, `unexplained` recall and detection limits
on data its own model did not make (issue 8, section 5).

Every run draws a truth with ``hill_rig_ros.lab.truth.draw_truth`` (all 13 tuned
parameters +-10 %, l_SEE,0 +-1 %, l_CE,opt +-2 %, extra moving mass 0-20 g, delay
0-10 ms, transducer offsets, trial-to-trial F_max variability, sensor noise beyond
quantisation not in the metadata), hides a mechanism of the library, nothing, or an effect
outside the library (fatigue; two mechanisms at once), simulates the reduced protocol
through the instrument models, hands the lab only the files (and the unperturbed
config/table2.yaml) and records the verdict.

    python3 benchmarks/bench_lab_detection.py confusion --seeds 5   # every class, 5 draws each
    python3 benchmarks/bench_lab_detection.py confusion --seeds 4 --first-seed 1   # draws 1-4 only
    python3 benchmarks/bench_lab_detection.py null --seeds 20       # false alarms on null data
    python3 benchmarks/bench_lab_detection.py null --coloured       # ... with AR(1) force noise and mains hum
    python3 benchmarks/bench_lab_detection.py sweep --seeds 3       # detection limits under nuisances
    python3 benchmarks/bench_lab_detection.py all

Classes: ``none``, every mechanism (magnitude from its draw range) and ``unexplained``
(out-of-library: ``fatigue`` and ``two_mechanisms`` alternately). "Correct" means the
verdict equals the expected cause (``Truth.expected_cause``); for force-dependent serial
damping ``serial_damping_constant`` counts as correct where the fit cannot tell R_SE from 1
(reported separately). Sweep magnitudes are fractions (0.1, 0.3, 1) of the low end of each
mechanism's draw range; the limit is the smallest one named in every seed. Prints
figures only; timing depends on the machine's load (stated in the header).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.api import analyze  # noqa: E402
from hill_rig_ros.lab.mechanisms import MECHANISMS, NONE, mechanism_names  # noqa: E402
from hill_rig_ros.lab.truth import OUT_OF_LIBRARY, draw_truth, write_truth_dataset  # noqa: E402
from hill_rig_ros.model import load_config  # noqa: E402

UNEXPLAINED = "unexplained"
FRACTIONS = (0.1, 0.3, 1.0)


def one(workdir, seed, mechanism=None, magnitude=None, out_of_library=None, effort="fast", protocol="reduced",
        coloured=False):
    rng = np.random.default_rng(70_000 + seed)
    truth = draw_truth(load_config(), rng, mechanism, magnitude=magnitude, out_of_library=out_of_library)
    if coloured:
        # force noise no white-noise estimator sees (on top of the draw): AR(1) and mains hum
        c = np.random.default_rng(90_000 + seed)
        truth.force_noise_ar1_sd_N = float(c.uniform(0.01, 0.02))
        truth.force_noise_ar1_phi = float(c.uniform(0.8, 0.95))
        truth.mains_hum_N = float(c.uniform(0.005, 0.03))
    d = os.path.join(workdir, f"{mechanism}_{out_of_library}_{seed}_{coloured}_{abs(hash(str(magnitude))) % 10**8}")
    write_truth_dataset(d, truth, protocol, seed=seed, overwrite=True)
    t0 = time.perf_counter()
    res = analyze(d, effort=effort)
    return truth, res, time.perf_counter() - t0


def correct(expected, named):
    return named == expected or (expected == "serial_damping_force_dependent" and named == "serial_damping_constant")


def confusion(seeds, effort, workdir, only=None, first=0):
    classes = list(mechanism_names()) + [UNEXPLAINED]
    if only:
        unknown = set(only) - set(classes)
        if unknown:
            raise SystemExit(f"--classes: unknown {sorted(unknown)}; known: {', '.join(classes)}")
        classes = [c for c in classes if c in only]
    M = {a: {} for a in classes}
    times, rows = [], []
    for cls in classes:
        for s in range(first, first + seeds):
            if cls == UNEXPLAINED:
                truth, res, wall = one(workdir, s, out_of_library=OUT_OF_LIBRARY[s % len(OUT_OF_LIBRARY)], effort=effort)
            else:
                truth, res, wall = one(workdir, s, None if cls == NONE else cls, effort=effort)
            named = res["cause"]
            M[cls][named] = M[cls].get(named, 0) + 1
            times.append(wall)
            rows.append((cls, named))
            ef = res["explained_fraction"]
            g = res["goodness_of_fit"]["best_candidate"]
            chi = " ".join(f"{ch} {c['chi2_per_residual']:.3g}/{c['bound']:.3g}" for ch, c in g.items())
            print(f"  {cls:31s} seed {s} ({truth.out_of_library or ''}) -> {named:31s} best {res['best_candidate']:31s} "
                  f"ef {'n/a' if ef is None else f'{ef:.2f}'} chi2/N {chi} ({wall:.0f} s)", flush=True)
    print("\nconfusion matrix (rows: hidden class, columns: verdict; counts)")
    named_all = sorted({n for r in M.values() for n in r}, key=lambda n: (classes + [n]).index(n))
    short = {n: n.replace("serial_damping_", "sd_").replace("_dependent", "_dep").replace("activation_length", "act_len")[:13]
             for n in named_all}
    print(" " * 32 + " ".join(f"{short[n]:>13s}" for n in named_all))
    for a in classes:
        print(f"{a:32s}" + " ".join(f"{M[a].get(b, 0):13d}" for b in named_all))
    ok = sum(correct(a, b) for a, b in rows)
    exact = sum(a == b for a, b in rows)
    null = [b for a, b in rows if a == NONE]
    ool = [b for a, b in rows if a == UNEXPLAINED]
    wrong_cause = sum(1 for a, b in rows if b not in (a, UNEXPLAINED) and not correct(a, b))
    print(f"correct {ok}/{len(rows)} = {100 * ok / len(rows):.0f} % (exact names {exact}); "
          f"false alarms on null {sum(b != NONE for b in null)}/{len(null)}; "
          f"unexplained recall {sum(b == UNEXPLAINED for b in ool)}/{len(ool)}; "
          f"confident wrong causes {wrong_cause}/{len(rows)}")
    print(f"analysis wall time median {np.median(times):.0f} s, max {np.max(times):.0f} s")


def null(seeds, effort, workdir, coloured=False):
    named = []
    for s in range(seeds):
        truth, res, wall = one(workdir, 100 + s, effort=effort, coloured=coloured)
        named.append(res["cause"])
        extra = (f", AR(1) {truth.force_noise_ar1_sd_N * 1e3:.0f} mN phi {truth.force_noise_ar1_phi:.2f}, "
                 f"hum {truth.mains_hum_N * 1e3:.0f} mN") if coloured else ""
        chi = " ".join(f"{ch} {c['chi2_per_residual']:.3g}" for ch, c in res["goodness_of_fit"]["base"].items())
        print(f"  null seed {100 + s}{extra}: {res['cause']} (best {res['best_candidate']}, base chi2/N {chi}, "
              f"{wall:.0f} s)", flush=True)
    fa = sum(n != NONE for n in named)
    print(f"false alarms on null data{' with coloured force noise and hum' if coloured else ''}: "
          f"{fa}/{seeds} = {100 * fa / seeds:.0f} % (target <= 5 %)")


def sweep(seeds, effort, workdir):
    print("detection sweep under the nuisances (reduced protocol)")
    for name, mech in MECHANISMS.items():
        p0 = mech.parameters[0]
        if p0.off is None:
            print(f"  {name}: no continuous off value, not swept")
            continue
        limit = None
        for frac in FRACTIONS:
            mag = {p0.spec.name: frac * p0.draw[0]}
            if name == "serial_damping_force_dependent":
                mag["R_SE"] = 0.01
            named = [one(workdir, 200 + s, name, magnitude=mag, effort=effort)[1]["cause"] for s in range(seeds)]
            ok = sum(correct(name, n) for n in named)
            print(f"  {name:31s} {p0.spec.name} = {mag[p0.spec.name]:.4g} {p0.spec.unit}: {ok}/{seeds} "
                  f"(named: {', '.join(sorted(set(named)))})", flush=True)
            if ok == seeds and limit is None:
                limit = mag[p0.spec.name]
        print(f"  -> detection limit {name}: {limit if limit is not None else '> ' + str(p0.draw[0])} {p0.spec.unit}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("confusion", "sweep", "null", "all"))
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--effort", default="fast", choices=("fast", "thorough"))
    ap.add_argument("--coloured", action="store_true",
                    help="null: add AR(1) force noise (10-20 mN, phi 0.8-0.95) and 5-30 mN of 50 Hz hum")
    ap.add_argument("--classes", default=None, help="comma-separated subset of the confusion classes "
                                                    "(to split a run over processes)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="confusion: the first draw (seeds FIRST..FIRST+SEEDS-1; to split a run over sessions)")
    a = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}; effort {a.effort}; truths from lab.truth.draw_truth")
    with tempfile.TemporaryDirectory(prefix="bench_lab_") as wd:
        t0 = time.perf_counter()
        if a.what in ("confusion", "all"):
            confusion(a.seeds or 5, a.effort, wd, a.classes.split(",") if a.classes else None, first=a.first_seed)
        if a.what in ("null", "all"):
            null(a.seeds or 20, a.effort, wd, coloured=a.coloured)
        if a.what in ("sweep", "all"):
            sweep(a.seeds or 3, a.effort, wd)
        print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
