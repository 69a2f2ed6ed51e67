#!/usr/bin/env python3
"""Model lab: N analyses one after the other vs as tasks of Dask (issues 10 §4, 19 item 4).

Makes N simulated datasets (the eight hidden mechanisms in turn, seeded), then analyzes
the same N in one run, with the same options, as:

- ``serial, 1 lab worker``: ``--engine local``, one dataset after the other in this
  process, each lab run with one simulation process (``lab_workers=1``);
- ``dask``: ``--engine dask``, a LocalCluster of W single-threaded worker processes
  (default: one per core), the lab's processes per task chosen by the engine (0 with one
  task slot per core: simulations inside the task); its wall time includes the cluster's
  start-up and the workers' warm-up;
- ``serial, lab default``: ``--engine local`` with the lab's default simulation
  processes (one per core, at most 4);
- with ``--in-process``, also ``serial, in-process``: ``lab_workers=0``, the per-task
  set-up of the Dask run, one after the other (the ratio to it is Dask's scaling alone,
  without the round trips to a simulation process that the first baseline pays).

Prints one line per run (wall, CPU time of this process and its reaped children, 1-min
load average before and after) and the ratios side by side:

    serial, 1 lab worker / dask     (issue 19 target on 2 idle cores: >= 1.8)
    serial, lab default  / dask     (target: >= 1.0, Dask no slower)

and checks that every run names the same causes with the same margins. CPU time is not
measured for an outside cluster (``--address``; its workers are not children of this
process). The wall figures are only meaningful next to the load average: on a shared
machine, quote them with it.

On a loaded Linux machine with autogroup scheduling (``/proc/sys/kernel/
sched_autogroup_enabled``), every session gets an equal share of the cores however many
processes it runs, so a parallel run gets no more CPU than a serial one and the wall
ratios there say how much work each run did, not how it scales. So the benchmark also
prints an estimate of the idle-machine times from the CPU time of each task (``cpu_s``
of the summary rows): one after the other with at most one process busy at a time (one
lab worker, or in-process), the sum of its tasks (for one lab worker an upper bound:
the lab's optimiser and its simulation process overlap a little); on Dask, its start-up
and warm-up (wall, as measured) plus the busiest worker's tasks; for the lab's default
(two processes at once) only a lower bound, its tasks' CPU time over the cores.

    python3 benchmarks/bench_lab_batch.py                        # 8 datasets, tiny protocol, effort quick
    python3 benchmarks/bench_lab_batch.py --effort fast --in-process
    python3 benchmarks/bench_lab_batch.py --address tcp://scheduler:8786   # a running cluster
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from hill_rig_ros.lab.batch import analyze_many, format_table  # noqa: E402
from hill_rig_ros.lab.dataset import make_dataset  # noqa: E402
from hill_rig_ros.lab.mechanisms import mechanism_names  # noqa: E402


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed_batch(label: str, dirs, out, *, cpu: bool = True, **kw) -> dict:
    """One analyze_many call with its wall time, CPU time and the load around it."""
    load0, c0, t0 = os.getloadavg()[0], _cpu_s(), time.perf_counter()
    rows = analyze_many(dirs, out, **kw)
    wall = time.perf_counter() - t0
    run = {"label": label, "rows": rows, "wall_s": wall, "cpu_s": _cpu_s() - c0 if cpu else None,
           "load": (load0, os.getloadavg()[0])}
    cpu_txt = "      n/a" if run["cpu_s"] is None else f"{run['cpu_s']:7.1f} s"
    print(f"{label:<24} wall {wall:7.1f} s   CPU {cpu_txt}   load {load0:5.2f} -> {run['load'][1]:5.2f}",
          flush=True)
    return run


def _idle_estimate(runs, dask, summary, cores: int) -> str:
    """The idle-machine times estimated from the tasks' CPU times (module docstring)."""
    def cpu(run):
        return sum(x["cpu_s"] or 0.0 for x in run["rows"])
    per_worker: dict[str, float] = {}
    for x in dask["rows"]:
        per_worker[x["worker"]] = per_worker.get(x["worker"], 0.0) + (x["cpu_s"] or 0.0)
    overhead = summary["startup_s"] + summary["warmup_s"]
    t_dask = overhead + max(per_worker.values(), default=0.0)
    lines = [f"idle estimate from CPU time: dask {overhead:.1f} s start-up + warm-up + busiest of "
             f"{len(per_worker)} workers {max(per_worker.values(), default=0.0):.1f} CPU-s "
             f"(tasks {cpu(dask):.1f} CPU-s in all) = {t_dask:.1f} s"]
    ratios = []
    for r in runs:
        if r is dask:
            continue
        if r["label"] == "serial, lab default":
            bound = cpu(r) / cores
            lines.append(f"  {r['label']}: tasks {cpu(r):.1f} CPU-s, >= {bound:.1f} s on {cores} cores")
            ratios.append(f"{r['label']} / dask >= {bound / t_dask:.2f}x")
        else:
            lines.append(f"  {r['label']}: tasks {cpu(r):.1f} CPU-s, one process busy at a time: "
                         f"<= {cpu(r):.1f} s")
            ratios.append(f"{r['label']} / dask ~ {cpu(r) / t_dask:.2f}x")
    lines.append("estimated idle ratios: " + "   ".join(ratios))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--datasets", type=int, default=8)
    ap.add_argument("--protocol", default="tiny", choices=("tiny", "reduced", "paper"))
    ap.add_argument("--effort", default="quick", choices=("quick", "fast", "thorough"))
    ap.add_argument("--cluster-workers", type=int, default=None,
                    help="LocalCluster worker processes (default: one per core)")
    ap.add_argument("--address", default=None, help="a running Dask scheduler instead of a LocalCluster")
    ap.add_argument("--in-process", action="store_true",
                    help="also one after the other with the simulations in-process (lab_workers=0)")
    ap.add_argument("--table", action="store_true", help="print the Dask run's summary table")
    args = ap.parse_args(argv)
    if args.datasets < 1:
        ap.error(f"--datasets {args.datasets}: at least 1")
    names = list(mechanism_names())
    with tempfile.TemporaryDirectory(prefix="bench_lab_batch-") as tmp:
        dirs = []
        for i in range(args.datasets):
            mech = names[i % len(names)]
            d = os.path.join(tmp, f"ds{i:02d}_{mech}")
            make_dataset(d, None if mech == "none" else mech, None, protocol=args.protocol, seed=100 + i)
            dirs.append(d)
        where = f"cluster {args.address}" if args.address else \
            f"LocalCluster, {args.cluster_workers or os.cpu_count()} workers"
        print(f"{args.datasets} datasets ({args.protocol} protocol), effort {args.effort}, "
              f"{os.cpu_count()} cores; dask: {where}", flush=True)
        opts = dict(effort=args.effort)
        runs = [timed_batch("serial, 1 lab worker", dirs, os.path.join(tmp, "serial1"), engine="local",
                            lab_workers=1, **opts)]
        runs.append(timed_batch("dask", dirs, os.path.join(tmp, "dask"), engine="dask", address=args.address,
                                n_workers=None if args.address else args.cluster_workers,
                                cpu=args.address is None, **opts))
        runs.append(timed_batch("serial, lab default", dirs, os.path.join(tmp, "serialD"), engine="local", **opts))
        if args.in_process:
            runs.append(timed_batch("serial, in-process", dirs, os.path.join(tmp, "serial0"), engine="local",
                                    lab_workers=0, **opts))
        dask = runs[1]
        with open(os.path.join(tmp, "dask", "summary.json")) as fh:
            summary = json.load(fh)
        tasks = [x["seconds"] for x in dask["rows"] if x["seconds"] is not None]
        print(f"dask: start-up {summary['startup_s']:.1f} s, warm-up {summary['warmup_s']:.1f} s; "
              f"tasks {sum(tasks):.1f} s in all, {min(tasks, default=0):.1f}-{max(tasks, default=0):.1f} s "
              f"each; lab workers per task: {summary['lab_workers']}")
        if args.table:
            print(format_table(dask["rows"]))
        verdicts = {r["label"]: [(x["cause"], x["margin"], x["error"]) for x in r["rows"]] for r in runs}
        same = all(v == verdicts[dask["label"]] for v in verdicts.values())
        failed = sum(1 for r in runs for x in r["rows"] if x["error"])
        print()
        ratios = [(r["label"], r["wall_s"] / dask["wall_s"]) for r in runs if r is not dask]
        print("   ".join(f"{label} / dask: {ratio:.2f}x" for label, ratio in ratios))
        print("targets (2 idle cores): serial, 1 lab worker / dask >= 1.8; serial, lab default / dask >= 1.0")
        print()
        print(_idle_estimate(runs, dask, summary, os.cpu_count() or 1))
        print(f"same causes and margins in every run: {same}; failed analyses: {failed}; "
              f"load average now {os.getloadavg()[0]:.2f} (1 min), {os.getloadavg()[2]:.2f} (15 min)")
        return 0 if same and not failed else 1


if __name__ == "__main__":
    sys.exit(main())
