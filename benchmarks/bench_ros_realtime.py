#!/usr/bin/env python3
"""Benchmark: the rig node in real time (realtime_factor 1.0) against the platform's own
jitter, in the same run (issues 3 section 6, 11 and 19).

Three processes run at once for the measured period:

- the rig node (isometric mode, so both instruments stream: ~/force + ~/force_raw and
  ~/encoder + ~/encoder_counts, plus ~/stimulation_applied, all at 1 kHz);
- a bare deadline loop: a Python process that only sleeps to absolute 1 ms deadlines
  with the rig's own sleep (hill_rig_ros.timing.sleep_until_ns) and records how late it
  woke, started from this process as before issue 19 (same priority as the rig's device
  loop, --rt-priority; the rig's device process now leads a session of its own, the
  bare loop stays in this one: docs/ros-interface.md, Timing);
- this process: a counting subscriber to ~/force and ~/encoder (best effort as the
  contract's sensor-data QoS, history depth --depth; it only reads each message's stamp
  and DDS sequence number).

It prints the tick lateness of the rig (its 1 Hz /diagnostics histograms after
discovery) and of the bare loop over the same period, p50 / p99 / max and ticks later
than 1 ms, and their ratios (issue 19: rig p99 <= 2x bare p99, late ticks per tick
<= max(2x bare, 0.05 %)); why the rig's late ticks were late (the device process
counts each under a cause: waiting for a CPU, its own CPU time, a garbage collection,
or blocked);
the device side (messages the rig published per 1 kHz topic vs its ticks, samples
lost there); the subscriber side: stamps received vs the stamps of the span, split into
messages the rig never published (publisher fell behind) and messages published but
not delivered (DDS sequence-number gaps: transport / subscriber queue overflow), and how
far the subscriber lagged behind (take time minus DDS reception time); the load average.
Figures depend on machine load; the ratios are what compares.

    python benchmarks/bench_ros_realtime.py                  # 60 s
    python benchmarks/bench_ros_realtime.py --short          # 10 s
    python benchmarks/bench_ros_realtime.py --rt-priority 50 # SCHED_FIFO (root / rtprio)
    python benchmarks/bench_ros_realtime.py --runs 3         # 3 x 60 s and the medians
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def ros_env(domain: int | None = None) -> dict:
    """Environment for the benchmark's processes: localhost discovery on a domain of its
    own, logs in a temporary directory, the shipped Fast DDS discovery profile."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain if domain is not None else 150 + os.getpid() % 70)
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="hill_rig_ros-bench-log-"))
    profile = REPO / "config" / "fastdds_profile.xml"
    if profile.is_file():
        env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(profile))
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start_rig(env: dict, params: dict) -> subprocess.Popen:
    args = [sys.executable, "-m", "hill_rig_ros.nodes.rig_node", "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return subprocess.Popen(args, env=env, cwd=str(REPO), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.stdout.read() if proc.stdout else ""


# -- the bare loop (run as its own process: --bare-loop SECONDS) -------------------------

def bare_loop(seconds: float, prio: int) -> dict:
    """Sleep to absolute 1 ms deadlines for ``seconds``; lateness histogram as the rig
    keeps it (same sleep, same statistics, same gc freeze, same priority)."""
    from hill_rig_ros.timing import SWITCH_INTERVAL_S, LatenessStats, sleep_until_ns
    sched = "normal"
    if prio > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            sched = f"SCHED_FIFO {prio}"
        except (PermissionError, OSError) as exc:
            sched = f"normal ({exc})"
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    gc.freeze()
    stats = LatenessStats()
    n_ticks = int(seconds * 1000)
    t0 = time.monotonic_ns()
    for n in range(n_ticks):
        deadline = t0 + n * 1_000_000
        now = time.monotonic_ns()
        if now < deadline:
            sleep_until_ns(deadline)
            now = time.monotonic_ns()
        stats.add(now - deadline)
    return {"sched": sched, "hist": {int(i): int(stats.hist[i])
                                      for i in stats.hist.nonzero()[0]},
            "max_s": stats.max_s}


def last_attr(windows: list[dict]) -> bool:
    return windows[-1].get("late_causes_attributed", "True") == "True"


def summary(hist: dict[int, int]) -> dict:
    import numpy as np
    h = np.zeros(20001, dtype=np.int64)
    for us, c in hist.items():
        h[int(us)] += c
    n = int(h.sum())
    cum = np.cumsum(h)
    pct = lambda p: int(np.searchsorted(cum, p * n)) * 1e-3  # noqa: E731 (ms)
    return {"n": n, "p50": pct(0.5), "p99": pct(0.99), "late": int(h[1000:].sum())}


# -- main --------------------------------------------------------------------------------

def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="10 s instead of 60 s")
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority of the rig's device loop and of the bare loop "
                    "(rig parameter rt_priority); the subscriber here runs one below it")
    ap.add_argument("--depth", type=int, default=5000,
                    help="history depth of the counting subscriber (best effort)")
    ap.add_argument("--executor", choices=("events", "single"), default="events",
                    help="executor of the counting subscriber (rclpy's EventsExecutor or "
                    "SingleThreadedExecutor)")
    ap.add_argument("--runs", type=int, default=1,
                    help="measured runs one after another (each with a fresh rig node); "
                    "with more than one, the medians are printed at the end")
    ap.add_argument("--bare-loop", type=float, default=None, help=argparse.SUPPRESS)
    opts = ap.parse_args()
    if opts.bare_loop is not None:
        print(json.dumps(bare_loop(opts.bare_loop, opts.rt_priority)))
        return 0
    seconds = opts.seconds or (10.0 if opts.short else 60.0)
    results = []
    for i in range(opts.runs):
        if opts.runs > 1:
            print(f"== run {i + 1} of {opts.runs}")
        res = run_once(opts, seconds)
        if res is None:
            return 1
        results.append(res)
    if opts.runs > 1:
        import statistics
        med = {k: statistics.median(r[k] for r in results) for k in results[0]}
        print(f"== median of {opts.runs} runs of {seconds:.0f} s (load average "
              + ", ".join(f"{r['load0']:.1f} -> {r['load1']:.1f}" for r in results) + "):")
        print(f"  late ticks rig {med['late_rig']:.0f} / bare {med['late_bare']:.0f} "
              f"(per tick {100 * med['frac_rig']:.3f} % / {100 * med['frac_bare']:.3f} %, "
              f"median ratio {med['late_ratio']:.2f}); p99 rig {med['p99_rig']:.3f} / bare "
              f"{med['p99_bare']:.3f} ms (median ratio {med['p99_ratio']:.2f}); lost on the "
              f"device side: {max(r['dev_lost'] for r in results)} at most")
        ok_late = med["frac_rig"] <= max(2 * med["frac_bare"], 0.0005)
        print(f"  targets (issue 19, on the medians): late ticks <= max(2x bare, 0.05 % of "
              f"ticks): {'met' if ok_late else 'NOT met'}; p99 <= 2x: "
              f"{'met' if med['p99_ratio'] <= 2 else 'NOT met'}; 0 lost: "
              f"{'met' if all(r['dev_lost'] == 0 for r in results) else 'NOT met'}")
    return 0


def run_once(opts, seconds: float) -> dict | None:
    """One measured run (rig node, bare loop, subscriber); prints its report and returns
    its figures, or None when the rig did not come up."""
    load0 = os.getloadavg()

    env = ros_env()
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
                                           "ROS_LOG_DIR")})
    if "FASTDDS_DEFAULT_PROFILES_FILE" in env:
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"]
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from hill_rig_ros.nodes.endpoints import ros_contract

    c = ros_contract()
    rig = start_rig(env, {"realtime_factor": 1.0, "mode": "isometric",
                          "rt_priority": opts.rt_priority})
    rclpy.init()
    node = rclpy.create_node("bench_realtime_subscriber")
    # per topic: (stamp ns, DDS publication sequence number, take - reception time ns)
    got = {"force": [], "encoder": []}
    windows = []   # /diagnostics windows after discovery
    measuring = [False]

    def on_diag(m):
        if m.status and m.status[0].name == "rig: device loop" and measuring[0]:
            windows.append({kv.key: kv.value for kv in m.status[0].values})

    dds_lost = {k: [0] for k in got}  # messages the DDS reader saw missing (message_lost)

    def counter(key):
        rows = got[key]

        def cb(msg):
            s = msg.header.stamp
            rows.append((s.sec * 1_000_000_000 + s.nanosec, time.time_ns()))
        return cb

    def on_lost(key):
        def cb(info):
            dds_lost[key][0] = info.total_count
        return cb

    sub_qos = QoSProfile(depth=opts.depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST)
    for key in got:
        c.subscribe_to(node, "rig", key, counter(key), qos_overrides={"sensor_data": sub_qos},
                       event_callbacks=SubscriptionEventCallbacks(message_lost=on_lost(key)))
    node.create_subscription(c.msg_type("diagnostic_msgs/msg/DiagnosticArray"), "/diagnostics",
                             on_diag, c.qos("diagnostics"))
    # rclpy's C++ events executor: a Python executor's own overhead per message
    # (~0.3 ms) cannot keep up with 2 kHz on a loaded machine
    ex = EventsExecutor() if opts.executor == "events" else SingleThreadedExecutor()
    ex.add_node(node)
    sub_prio = "normal"
    if opts.rt_priority > 1:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.rt_priority - 1))
            sub_prio = f"SCHED_FIFO {opts.rt_priority - 1}"
        except (PermissionError, OSError) as exc:
            sub_prio = f"normal ({exc})"
    gc.freeze()  # a full collection here takes ~0.1 s: a real-time consumer avoids it
    t_launch = time.monotonic()
    bare = None
    try:
        while not (got["force"] and got["encoder"]):
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() - t_launch > 30 or rig.poll() is not None:
                print("rig did not come up / no samples within 30 s")
                print(stop(rig))
                return None
        t_disc = time.monotonic() - t_launch
        for _ in range(100):  # let the first diagnostics window after discovery pass
            ex.spin_once(timeout_sec=0.01)
        measuring[0] = True
        n0 = {k: len(v) for k, v in got.items()}
        lost0 = {k: v[0] for k, v in dds_lost.items()}
        bare = subprocess.Popen([sys.executable, __file__, "--bare-loop", str(seconds),
                                 "--rt-priority", str(opts.rt_priority)], env=env,
                                stdout=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.05)
        wall = time.monotonic() - t0
        n_win = len(windows)
        end = time.monotonic() + 3.0
        while len(windows) == n_win and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        bare_out, _ = bare.communicate(timeout=seconds + 30)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        out = stop(rig)
        if bare is not None and bare.poll() is None:
            bare.kill()
    load1 = os.getloadavg()
    b = json.loads(bare_out)

    print(f"rig node in real time for {seconds:.0f} s, with a bare deadline loop over the same "
          f"period (isometric: force + encoder at 1 kHz; subscriber in another process, "
          f"{sub_prio}, depth {opts.depth}, {opts.executor} executor; rig rt_priority {opts.rt_priority}, bare loop "
          f"{b['sched']} in this process's session, the rig's device process in a session "
          f"of its own; discovery took {t_disc:.2f} s)")
    print(f"  load average {load0[0]:.1f} at start, {load1[0]:.1f} at end (1 min) on "
          f"{os.cpu_count()} CPUs")
    if len(windows) < 2:
        print("  (no /diagnostics received at the end)")
        print(out[-2000:])
        return None
    # the first window may have begun before the bare loop: leave it out
    w_in = windows[1:]
    hist: dict[int, int] = {}
    for w in w_in:
        for us, cnt in json.loads(w["lateness_hist_window_us"]).items():
            hist[int(us)] = hist.get(int(us), 0) + cnt
    r, bb = summary(hist), summary(b["hist"])
    r_max = max(float(w["lateness_max_window_s"]) for w in w_in) * 1e3
    print("  tick lateness                  rig      bare loop   rig / bare")
    print(f"    ticks                  {r['n']:9d}    {bb['n']:9d}")
    print(f"    p50                    {r['p50']:9.3f}    {bb['p50']:9.3f} ms")
    ratio = lambda a, d: a / d if d else float("inf") if a else 1.0  # noqa: E731
    print(f"    p99                    {r['p99']:9.3f}    {bb['p99']:9.3f} ms  "
          f"{ratio(r['p99'], bb['p99']):6.2f}   (target <= 2)")
    print(f"    max                    {r_max:9.3f}    {b['max_s'] * 1e3:9.3f} ms")
    # the rig's windows and the bare loop need not span the same number of ticks: the
    # late ticks compare as fractions of each one's ticks
    fr, fb = r["late"] / max(r["n"], 1), bb["late"] / max(bb["n"], 1)
    print(f"    later than 1 ms        {r['late']:9d}    {bb['late']:9d}     "
          f"{ratio(fr, fb):6.2f}   (per tick; {100 * fr:.3f} % / {100 * fb:.3f} %)")
    ok_late = fr <= max(2 * fb, 0.0005)
    ok_p99 = r["p99"] <= 2 * bb["p99"]
    print(f"  targets (issue 19): late ticks <= max(2x the bare loop's, 0.05 % of ticks): "
          f"{'met' if ok_late else 'NOT met'}; p99 <= 2x: {'met' if ok_p99 else 'NOT met'}")
    causes: dict[str, int] = {}
    for w in w_in:
        for k, v in json.loads(w.get("late_causes_window", "{}")).items():
            causes[k] = causes.get(k, 0) + v
    if causes:
        what = {"descheduled": "waiting for a CPU (other threads / processes ran)",
                "own_compute": "the loop's own CPU time (a long tick or call)",
                "gc": "a garbage collection in the device process",
                "blocked": "neither running nor runnable (GIL, lock, page fault, VM steal)",
                "unattributed": "no scheduler statistics on this kernel"}
        print("  why the rig's late ticks were late (device process, per tick; a tick that "
              "catches up after a late one counts under that one's cause"
              + ("" if last_attr(windows) else "; NO schedstat: descheduled/blocked unknown")
              + "):")
        for k, v in sorted(causes.items(), key=lambda kv: -kv[1]):
            if v:
                print(f"    {k:<13} {v:7d}  {what.get(k, '')}")
    last = windows[-1]
    ticks = int(last["ticks"])
    pub = json.loads(last["live_published"])
    backlog = int(last.get("publish_backlog", 0))
    overruns = int(last.get("ring_overruns", 0))
    print(f"  device side since the rig's start ({ticks} ticks, "
          f"{float(last['achieved_rate_hz']):.2f} Hz): published per 1 kHz topic "
          + ", ".join(f"{k} {v}" for k, v in pub.items())
          + f"; {backlog} in flight to the publisher at that moment")
    dev_lost = overruns + max(0, max(ticks - v - backlog for v in pub.values()))
    print(f"    samples lost on the device side: {dev_lost}  (target 0; ticks - published - "
          f"in flight, + ring overruns {overruns}); gc in the device loop: "
          f"{last['gc_collections']} collections, longest "
          f"{float(last['gc_pause_max_s']) * 1e3:.2f} ms "
          f"(automatic collection {'on' if last.get('gc_automatic') == 'True' else 'off'}, "
          f"{last.get('gc_between_ticks', '?')} run between ticks)")
    lost_total = span_total = 0
    print("  subscriber side (after discovery):")
    for key, rows in got.items():
        a = np.asarray(rows[n0[key]:], dtype=np.int64)
        st, lag = a[:, 0], a[:, 1] - a[:, 0]
        span = int((st[-1] - st[0]) // 1_000_000) + 1
        lost = span - st.size
        undelivered = dds_lost[key][0] - lost0[key]
        lost_total += lost
        span_total += span
        print(f"    ~/{key:<8} received {st.size:7d} of {span:7d} stamps ({st.size / wall:.1f}/s): "
              f"lost {lost}, of which the DDS reader reported {undelivered} as lost on the way "
              f"(published, not delivered); out of order {int((np.diff(st) < 0).sum())}; "
              f"stamp-to-callback latency p50 {np.percentile(lag, 50) / 1e6:.3f} ms, p99 "
              f"{np.percentile(lag, 99) / 1e6:.3f} ms, max {lag.max() / 1e6:.1f} ms")
    pct = 100.0 * lost_total / span_total if span_total else 0.0
    print(f"  samples lost at the subscriber: {lost_total} ({pct:.3f} %, target <= 0.1 %)")
    if lost_total:
        behind = ("publisher fell behind (the device published fewer messages than ticks)"
                  if dev_lost else "subscriber fell behind (every tick was published; "
                  "the latency above shows how far behind it ran)")
        print(f"  who fell behind: {behind}")
    return {"late_rig": r["late"], "late_bare": bb["late"], "frac_rig": fr, "frac_bare": fb,
            "late_ratio": ratio(fr, fb), "p99_rig": r["p99"], "p99_bare": bb["p99"],
            "p99_ratio": ratio(r["p99"], bb["p99"]), "dev_lost": dev_lost,
            "load0": load0[0], "load1": load1[0]}


if __name__ == "__main__":
    sys.exit(main())
