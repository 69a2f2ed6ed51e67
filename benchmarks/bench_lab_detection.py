#!/usr/bin/env python3
"""Model lab: confusion matrix, detection limits and false-alarm rate (issue 4, §8).

Every run hides a mechanism in a simulated dataset (reduced protocol, through the
instrument models, seeded), perturbs seven base parameters of the truth by up to
``--perturb`` (default 5 %) so that the lab's parameter file is not the truth, hands the
lab only the files and records the cause it names.

    python3 benchmarks/bench_lab_detection.py confusion --seeds 5      # draws from the draw ranges
    python3 benchmarks/bench_lab_detection.py sweep --seeds 5          # 4 magnitudes x seeds
    python3 benchmarks/bench_lab_detection.py null --seeds 20          # false alarms on null data
    python3 benchmarks/bench_lab_detection.py all                      # everything (~30 min on 2 cores)

Sweep magnitudes are fractions (0.003, 0.01, 0.03, 0.1) of the low end of each mechanism's
draw range (its first parameter; force-dependent serial damping keeps R_SE = 0.01).
activation_length_dependent has no continuous "off" (Hatze's dynamics replace Eq. 1), so
it is in the confusion matrix but not in the sweep. The detection limit of a mechanism is
the smallest swept magnitude named correctly in every seed. Effort "fast" is what the
tests use; --effort thorough for the default.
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
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402
from hill_rig_ros.lab.mechanisms import MECHANISMS, NONE, mechanism_names  # noqa: E402
from hill_rig_ros.model import load_config  # noqa: E402

PERTURBED = ("F_max_N", "A_rel0", "B_rel0_per_s", "tau_q_s", "dU_SEE_nll", "dW_asc", "nu_PEE")
FRACTIONS = (0.003, 0.01, 0.03, 0.1)


def base_draw(rng, perturb):
    m = load_config().muscle
    return {n: getattr(m, n) * rng.uniform(1 - perturb, 1 + perturb) for n in PERTURBED} if perturb else None


def one(mechanism, magnitude, seed, perturb, effort, workdir):
    rng = np.random.default_rng(50_000 + seed)
    base = base_draw(rng, perturb)
    d = os.path.join(workdir, f"{mechanism}_{seed}_{abs(hash(str(magnitude))) % 10**8}")
    make_dataset(d, None if mechanism == NONE else mechanism, magnitude, protocol="reduced", seed=seed,
                 base_overrides=base, overwrite=True)
    t0, c0 = time.perf_counter(), time.process_time()
    res = analyze(d, effort=effort)
    return res, time.perf_counter() - t0, time.process_time() - c0


def confusion(seeds, perturb, effort, workdir):
    names = list(mechanism_names())
    M = {a: {b: 0 for b in names} for a in names}
    times = []
    for name in names:
        for s in range(seeds):
            mag = None if name == NONE else MECHANISMS[name].draw(np.random.default_rng(10_000 + s))
            res, wall, cpu = one(name, mag, s, perturb, effort, workdir)
            M[name][res["cause"]] += 1
            times.append(wall)
            g = res["gain"]
            gtxt = "" if not g else (f" v-RMSE {g['velocity_rmse_base_m_per_s']:.3g}->"
                                     f"{g['velocity_rmse_extended_m_per_s']:.3g} m/s")
            print(f"  hidden {name:31s} seed {s} {mag or ''} -> {res['cause']:31s} "
                  f"({wall:.1f} s){gtxt}", flush=True)
    print("\nconfusion matrix (rows: hidden, columns: named)")
    short = {n: n.replace("serial_damping_", "sd_").replace("_dependent", "_dep")[:14] for n in names}
    print(" " * 32 + " ".join(f"{short[n]:>14s}" for n in names))
    for a in names:
        print(f"{a:32s}" + " ".join(f"{M[a][b]:14d}" for b in names))
    correct = sum(M[a][a] for a in names)
    total = sum(sum(r.values()) for r in M.values())
    print(f"correct {correct}/{total}; analysis time median {np.median(times):.1f} s, max {np.max(times):.1f} s")


def sweep(seeds, perturb, effort, workdir):
    print("detection sweep (reduced protocol)")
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
            named = []
            for s in range(seeds):
                res, wall, _ = one(name, mag, s, perturb, effort, workdir)
                named.append(res["cause"])
            ok = sum(n == name for n in named)
            print(f"  {name:31s} {p0.spec.name} = {mag[p0.spec.name]:.4g} {p0.spec.unit}: {ok}/{seeds} correct "
                  f"(named: {', '.join(sorted(set(named)))})", flush=True)
            if ok == seeds and limit is None:
                limit = mag[p0.spec.name]
        print(f"  -> detection limit {name}: {limit if limit is not None else '> ' + str(p0.draw[0])} {p0.spec.unit}")


def null(seeds, perturb, effort, workdir):
    named = []
    for s in range(seeds):
        res, wall, _ = one(NONE, None, 100 + s, perturb, effort, workdir)
        named.append(res["cause"])
        print(f"  null seed {100 + s}: {res['cause']} (margin {res['margin']:.3g}, {wall:.1f} s)", flush=True)
    fa = sum(n != NONE for n in named)
    print(f"false alarms on null data: {fa}/{seeds} = {100 * fa / seeds:.0f} % (target <= 5 %)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("confusion", "sweep", "null", "all"))
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--perturb", type=float, default=0.05)
    ap.add_argument("--effort", default="fast", choices=("fast", "thorough"))
    a = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}; effort {a.effort}; base perturbation ±{100 * a.perturb:.0f} %")
    with tempfile.TemporaryDirectory(prefix="bench_lab_") as wd:
        t0 = time.perf_counter()
        if a.what in ("confusion", "all"):
            confusion(a.seeds or 5, a.perturb, a.effort, wd)
        if a.what in ("sweep", "all"):
            sweep(a.seeds or 5, a.perturb, a.effort, wd)
        if a.what in ("null", "all"):
            null(a.seeds or 20, a.perturb, a.effort, wd)
        print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
