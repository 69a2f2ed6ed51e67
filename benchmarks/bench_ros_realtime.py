#!/usr/bin/env python3
"""Benchmark: the rig node in real time (realtime_factor 1.0), issue 3 section 6.

Starts the rig node as its own process (isometric mode, so both instruments stream:
~/force + ~/force_raw and ~/encoder + ~/encoder_counts, plus ~/stimulation_applied, all
at 1 kHz with the contract's sensor-data QoS), subscribes from this process to ~/force and
~/encoder, lets it run, and prints

- achieved tick rate (rig's own count over wall time) and received message rates;
- tick lateness p50 / p99 / max and ticks later than 1 ms (the rig's histogram, read from
  its /diagnostics);
- samples lost at the subscriber in this process, counted from the device stamps between
  the first and the last message received (i.e. after discovery).

Targets (issue 3): 1000.0 Hz, p99 lateness <= 0.5 ms, no sample lost after discovery.

    python benchmarks/bench_ros_realtime.py            # 60 s
    python benchmarks/bench_ros_realtime.py --short    # 10 s
"""
from __future__ import annotations

import argparse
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="10 s instead of 60 s")
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="rig parameter rt_priority (SCHED_FIFO priority of the device loop); "
                    "the subscriber here then runs SCHED_FIFO one below it")
    opts = ap.parse_args()
    seconds = opts.seconds or (10.0 if opts.short else 60.0)

    env = ros_env()
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
                                           "ROS_LOG_DIR")})
    if "FASTDDS_DEFAULT_PROFILES_FILE" in env:
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"]
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from hill_rig_ros.nodes.interfaces import contract

    c = contract()
    rig = start_rig(env, {"realtime_factor": 1.0, "mode": "isometric",
                          "rt_priority": opts.rt_priority})
    rclpy.init()
    node = rclpy.create_node("bench_realtime_subscriber")
    stamps = {"force": [], "encoder": []}
    diag = {}
    windows = []   # /diagnostics windows after discovery
    measuring = [False]

    def on_diag(m):
        d = {kv.key: kv.value for kv in m.status[0].values}
        diag.update(d)
        if measuring[0]:
            windows.append(d)

    def on(key):
        def cb(msg):
            s = msg.header.stamp
            stamps[key].append(s.sec * 1_000_000_000 + s.nanosec)
        return cb

    c.subscribe_to(node, "rig", "force", on("force"))
    c.subscribe_to(node, "rig", "encoder", on("encoder"))
    node.create_subscription(c.msg_type("diagnostic_msgs/msg/DiagnosticArray"), "/diagnostics",
                             on_diag, c.qos("diagnostics"))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    sub_prio = "normal"
    if opts.rt_priority > 1:
        try:  # the consumer is a real-time one too: spinning thread SCHED_FIFO
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.rt_priority - 1))
            sub_prio = f"SCHED_FIFO {opts.rt_priority - 1}"
        except (PermissionError, OSError) as exc:
            sub_prio = f"normal ({exc})"
    import gc
    gc.freeze()  # a full collection here takes ~60 ms: a real-time consumer avoids it
    t_launch = time.monotonic()
    try:
        while not (stamps["force"] and stamps["encoder"]):
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() - t_launch > 30 or rig.poll() is not None:
                print("rig did not come up / no samples within 30 s")
                print(stop(rig))
                return 1
        t_disc = time.monotonic() - t_launch
        measuring[0] = True
        t0 = time.monotonic()
        n0 = {k: len(v) for k, v in stamps.items()}
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.05)
        wall = time.monotonic() - t0
        rates = {k: (len(v) - n0[k]) / wall for k, v in stamps.items()}
        n_win = len(windows)
        end = time.monotonic() + 3.0
        while len(windows) == n_win and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        out = stop(rig)

    print(f"rig node in real time for {seconds:.0f} s (isometric: force + encoder at 1 kHz; "
          f"subscriber in another process, {sub_prio}; rig rt_priority {opts.rt_priority}; discovery took "
          f"{t_disc:.2f} s; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    import json

    import numpy as np
    if len(windows) >= 2:
        # the first window after discovery began before it: leave it out
        hist = np.zeros(20001, dtype=np.int64)
        for w in windows[1:]:
            for us, cnt in json.loads(w["lateness_hist_window_us"]).items():
                hist[int(us)] += cnt
        n = int(hist.sum())
        cum = np.cumsum(hist)
        p50 = int(np.searchsorted(cum, 0.50 * n)) * 1e-3
        p99 = int(np.searchsorted(cum, 0.99 * n)) * 1e-3
        mx = max(float(w["lateness_max_window_s"]) for w in windows[1:]) * 1e3
        late = int(hist[1000:].sum())
        print(f"  achieved tick rate         {float(diag['achieved_rate_hz']):9.2f} Hz  (rig's ticks "
              f"/ wall time since its start; target 1000.0)")
        print(f"  after discovery, {n} ticks ({len(windows) - 1} diagnostics windows):")
        print(f"  tick lateness p50          {p50:9.3f} ms")
        print(f"  tick lateness p99          {p99:9.3f} ms  (target <= 0.5)")
        print(f"  tick lateness max          {mx:9.3f} ms")
        print(f"  ticks later than 1 ms      {late:9d}  of {n}")
        print(f"  since the rig's start (incl. discovery): p99 "
              f"{float(diag['lateness_p99_s']) * 1e3:.3f} ms, max "
              f"{float(diag['lateness_max_s']) * 1e3:.3f} ms, {int(diag['late_ticks'])} late of "
              f"{int(diag['ticks'])}")
    else:
        print("  (no /diagnostics received at the end)")
        print(out[-2000:])
    lost_total = 0
    for key, s in stamps.items():
        a = np.asarray(s, dtype=np.int64)
        d = np.diff(a)
        span = int((a[-1] - a[0]) // 1_000_000) + 1
        lost = span - a.size
        lost_total += lost
        print(f"  ~/{key:<8} received {a.size:7d} of {span:7d} stamps after discovery: "
              f"lost {lost}, duplicates {int((d == 0).sum())}, out of order {int((d < 0).sum())}; "
              f"{rates[key]:.1f} msg/s")
    print(f"  samples lost at the subscriber: {lost_total}  (target 0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
