#!/usr/bin/env python3
"""Model lab on the paper's protocol (issue 4, §7-§8): the story end to end, timed.

The truth nobody tells the lab: Table 2 with force-dependent serial damping (D_SE = 0.3,
R_SE = 0.01, i.e. d_SE,max = 60 N s/m), simulated over the paper's 48-trial protocol
(Sect. 2.1.2) through the instrument models. The lab starts from the standard Hill model
and the parameter file (config/table2.yaml), names the cause, extends the model and
reports the held-out gain. Prints the ranking, the gain, the fitted damping parameters
and the run time (target <= 2 minutes on 2 cores).

    python3 benchmarks/bench_lab_paper.py --perturbed        # fast effort (the default, as the main job)
    python3 benchmarks/bench_lab_paper.py --perturbed --effort thorough
    python3 benchmarks/bench_lab_paper.py --mechanism none   # the null story
    python3 benchmarks/bench_lab_paper.py --report results/lab_paper   # also write the report
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.api import analyze  # noqa: E402
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--effort", default="fast", choices=("thorough", "fast"))
    ap.add_argument("--mechanism", default="serial_damping_force_dependent")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--report", default=None, help="write RESULT.json and the report here")
    ap.add_argument("--perturbed", action="store_true",
                    help="truth from lab.truth.draw_truth (parameters perturbed, nuisances, sensor noise)")
    a = ap.parse_args(argv)
    mag = {"D_SE": 0.3, "R_SE": 0.01} if a.mechanism == "serial_damping_force_dependent" else None
    print(f"load average {os.getloadavg()}; cpus {os.cpu_count()}")
    with tempfile.TemporaryDirectory(prefix="bench_lab_paper_") as d:
        t0 = time.perf_counter()
        if a.perturbed:
            import numpy as np
            from hill_rig_ros.lab.truth import draw_truth, write_truth_dataset
            from hill_rig_ros.model import load_config
            mech = None if a.mechanism == "none" else a.mechanism
            truth = draw_truth(load_config(), np.random.default_rng(a.seed), mech, magnitude=mag)
            man = write_truth_dataset(d, truth, "paper", seed=a.seed)
            man["mechanism_parameters"] = truth.mechanism_parameters
        else:
            man = make_dataset(d, a.mechanism, mag, protocol="paper", seed=a.seed)
        print(f"dataset: {len(man['trials'])} trials, hidden {man['mechanism']} {man['mechanism_parameters']} "
              f"({time.perf_counter() - t0:.1f} s to simulate and record)")
        t1, c1 = time.perf_counter(), time.process_time()
        kw = {}
        if a.report:
            kw = {"json_path": os.path.join(a.report, "RESULT.json"), "report_dir": a.report}
        import resource
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        res = analyze(d, effort=a.effort, workers=a.workers, **kw)
        wall, cpu = time.perf_counter() - t1, time.process_time() - c1
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        child = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
    print(f"\nlab: {wall:.1f} s wall; CPU {cpu:.1f} s in the parent + {child:.1f} s in the simulation workers "
          f"(on 2 idle cores about max(parent, (parent + workers) / 2) = {max(cpu, (cpu + child) / 2):.0f} s)")
    print(f"     "
          f"{res['timing']['simulations']} simulations, {res['timing']['simulations_restarted_after_stall']} "
          f"restarted after a stall (target <= 120 s)")
    for st, v in res["timing"]["stages"].items():
        print(f"  stage {st:16s} {v['seconds']:7.1f} s  {v['simulations']:7d} simulations")
    ef = res["explained_fraction"]
    print(f"cause: {res['cause']} (best candidate {res['best_candidate']}, explained fraction "
          f"{'n/a' if ef is None else f'{ef:.3f}'})   margin {res['margin']:.4g} (relative {res['margin_relative']:.3g}); "
          f"better in {100 * (res['margin_groups_fraction'] or 0):.0f} % of the held-out groups")
    for who, chans in res["goodness_of_fit"].items():
        if isinstance(chans, dict) and who in ("base", "best_candidate"):
            for ch, c in chans.items():
                print(f"  fit {who:15s} {ch:9s} chi2/N {c['chi2_per_residual']:.4g} (bound {c['bound']:.3g}, "
                      f"rho1 {c['lag1_autocorrelation']:.2f})")
    for r in res["ranking"]:
        print(f"  {r['cause']:32s} {r['stage']:8s} score {r['score']:12.5g}  in-sample {r['in_sample_cost_per_sample']:10.4g}  "
              + ", ".join(f"{k} = {v:.4g}" for k, v in r["parameters"].items()))
    for line in res["findings"][:6]:
        print(f"  - {line}")
    g = res["gain"]
    if g:
        print(f"held-out velocity RMSE: base {g['velocity_rmse_base_m_per_s'] * 1e3:.3f} mm/s -> extended "
              f"{g['velocity_rmse_extended_m_per_s'] * 1e3:.3f} mm/s (noise {g['velocity_noise_m_per_s'] * 1e3:.3f})")
        print(f"held-out force RMSE: base {g['force_rmse_base_N']:.4f} N -> extended {g['force_rmse_extended_N']:.4f} N "
              f"(noise {g['force_noise_N']:.4f})")
    for name in ("D_SE", "R_SE", "d_SE_max_N_s_per_m", "d_SE_N_s_per_m"):
        if name in res["parameters"]:
            p = res["parameters"][name]
            print(f"  {name} = {p['value']:.5g} ± {p['sd'] if p['sd'] is not None else float('nan'):.2g} {p['unit']}")
    flagged = [k for k, v in res["parameters"].items() if not v["identifiable"]]
    print(f"not identifiable: {flagged or 'none'}")


if __name__ == "__main__":
    main()
