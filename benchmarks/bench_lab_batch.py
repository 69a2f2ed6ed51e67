#!/usr/bin/env python3
"""Model lab: many datasets, one after the other vs on a Dask LocalCluster (issue 10, §4).

Makes N simulated datasets (hidden mechanisms in turn, seeded), then analyzes all of them
twice in the same run and prints the wall times side by side:

- local: ``--engine local``, one dataset after the other in this process, each lab run with
  its default simulation processes (one per core, at most 4);
- dask:  ``--engine dask``, a LocalCluster of W single-threaded workers, each task a lab run
  with C / W simulation processes (C cores).

Both must give the same causes (checked). The figure depends on the machine's load: run it
on an idle machine, or read it next to the load average it prints.

    python3 benchmarks/bench_lab_batch.py                       # 4 datasets, tiny protocol
    python3 benchmarks/bench_lab_batch.py --datasets 8 --protocol reduced --effort fast
    python3 benchmarks/bench_lab_batch.py --address tcp://scheduler:8786   # a real cluster
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.batch import analyze_many, format_table  # noqa: E402
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402
from hill_rig_ros.lab.mechanisms import mechanism_names  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--datasets", type=int, default=4)
    ap.add_argument("--protocol", default="tiny", choices=("tiny", "reduced", "paper"))
    ap.add_argument("--effort", default="fast", choices=("fast", "thorough"))
    ap.add_argument("--cluster-workers", type=int, default=None, help="LocalCluster workers (default: cores)")
    ap.add_argument("--address", default=None, help="a running Dask scheduler instead of a LocalCluster")
    args = ap.parse_args(argv)
    names = list(mechanism_names())
    with tempfile.TemporaryDirectory(prefix="bench_lab_batch-") as tmp:
        dirs = []
        for i in range(args.datasets):
            mech = names[i % len(names)]
            d = os.path.join(tmp, f"ds{i:02d}_{mech}")
            make_dataset(d, None if mech == "none" else mech, None, protocol=args.protocol, seed=100 + i)
            dirs.append(d)
        print(f"{args.datasets} datasets ({args.protocol} protocol), effort {args.effort}, "
              f"{os.cpu_count()} cores, load average before: {os.getloadavg()[0]:.2f}")
        t0 = time.perf_counter()
        local = analyze_many(dirs, os.path.join(tmp, "local"), engine="local", effort=args.effort)
        t_local = time.perf_counter() - t0
        load_mid = os.getloadavg()[0]
        t0 = time.perf_counter()
        dask = analyze_many(dirs, os.path.join(tmp, "dask"), engine="dask", address=args.address,
                            n_workers=None if args.address else args.cluster_workers, effort=args.effort)
        t_dask = time.perf_counter() - t0
        print(format_table(dask))
        same = [a["cause"] for a in local] == [b["cause"] for b in dask]
        print(f"\nlocal (one after the other): {t_local:7.1f} s wall")
        print(f"dask  ({'cluster ' + args.address if args.address else 'LocalCluster'}): {t_dask:7.1f} s wall "
              f"(incl. cluster start-up)")
        print(f"speed-up local / dask: {t_local / t_dask:.2f}x   same causes: {same}   "
              f"load average: {load_mid:.2f} (between), {os.getloadavg()[0]:.2f} (after)")
        return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
