#!/usr/bin/env python3
"""Benchmark of the numerical core (issue 2, section 8): speed and accuracy, one core.

a. The paper's 28 protocol conditions (10 isometric lengths, 9 concentric and 9
   quick-release loads, default plans) for each of the 5 variants: wall time of the
   28 trials with the compiled integrator (``simulate_trial``) at several rtol and with
   ``simulate_trial_scipy(method="LSODA", rtol=1e-6)`` on the same rhs, each against the
   reference ``simulate_trial_scipy(method="Radau", rtol=1e-8)``.
   Error of one trial: e_F = max_k |F_k - F_ref,k| / max_k |F_ref,k| (MTC force) and
   e_v = max_k |v_k - v_ref,k| / max_k |v_ref,k| (MTC velocity dl_m/dt), k over all 1 ms
   samples. "err" of a variant = max over its trials of e_F and of e_v, e_v taken over
   the concentric and quick-release trials; the isometric e_v (v_m there is only the
   transducer's deflection rate, ~1e-4 of the concentric velocities, and the rig has no
   sensor for it) is printed in its own column. Target: one variant's 28 trials with
   err <= 1e-5 in <= 0.2 s, >= 3x (stretch 20x) faster than LSODA at equal or better err.
   The Radau reference (~1 s per trial) is cached in benchmarks/.cache/ (gitignored),
   keyed by condition + variant and by a hash of the model sources, the parameter file
   and the numpy/scipy versions, so a changed core recomputes it.
b. The 1 ms stepper: one trial driven sample by sample through ``Rig.step()`` from
   Python: sim seconds per wall second (target >= 50x) and per-step cost p50/p99/max.
c. Serial damping makes the model cheaper to integrate (Sect. 4 of the paper): rhs
   evaluations per variant at 100 g and 1800 g concentric, for the compiled integrator
   (its own counter; it takes at least one step per 1 ms sample) and for solve_ivp RK45
   and LSODA at rtol 1e-6 over the continuous trial (no restart at sample ticks, events
   for lift-off and landing; every call of the rhs counted).

Compile time is reported apart: numba compiling from scratch in a fresh process with an
empty cache (``cold``), and the first call in this process (on-disk cache load).
The process is pinned to one CPU (sched_setaffinity) unless --no-pin.

    python3 benchmarks/bench_core.py                 # everything (first run ~3 min: Radau)
    python3 benchmarks/bench_core.py --quick         # 3 lengths + 3 loads per mode (9 conditions)
    python3 benchmarks/bench_core.py --sections b,c  # stepper and rhs counts only (~10 s)
"""
from __future__ import annotations

import os

# one core: no BLAS / numba thread pools (before numpy / numba are imported)
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
CACHE_DIR = REPO / "benchmarks" / ".cache"

VARIANTS = ["none", "parallel_damping", "serial_damping_constant", "serial_damping_force_dependent",
            "external_damping"]
ISO_RELS = [0.85, 0.88, 0.91, 0.94, 0.97, 1.00, 1.03, 1.06, 1.08, 1.10]   # l_m / l_m0 (issue 2, sect. 8)
LOADS_KG = [0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.4, 1.8]
QUICK_RELS = [0.85, 1.00, 1.10]
QUICK_LOADS = [0.1, 0.6, 1.8]
TARGET_ERR, TARGET_WALL_S, TARGET_SPEEDUP, STRETCH_SPEEDUP = 1e-5, 0.2, 3.0, 20.0
STEPPER_TARGET = 50.0


def conditions(quick: bool) -> list[tuple[str, float]]:
    rels, loads = (QUICK_RELS, QUICK_LOADS) if quick else (ISO_RELS, LOADS_KG)
    return ([("isometric", r) for r in rels] + [("concentric", m) for m in loads]
            + [("quick_release", m) for m in loads])


def _kw(cfg, mode, value):
    if mode == "isometric":
        return {"length_m": value * cfg.rig.l_m0_m}
    return {"load_kg": value}


def pin_one_cpu() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError) as e:  # pragma: no cover - non-Linux
        return f"not pinned ({e})"


# --------------------------------------------------------------------------- compile time
_COLD_SNIPPET = r"""
import json, time
t0 = time.perf_counter()
from hill_rig_ros.model import Mode, load_config, simulate_trial
t1 = time.perf_counter()
cfg = load_config()
simulate_trial(cfg, Mode.CONCENTRIC, load_kg=0.1)
t2 = time.perf_counter()
simulate_trial(cfg, Mode.CONCENTRIC, load_kg=0.1)
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_call_s": t2 - t1, "second_call_s": t3 - t2}))
"""


def cold_compile() -> dict | None:
    """Import + first trial in a fresh interpreter whose numba cache directory is empty."""
    with tempfile.TemporaryDirectory(prefix="hill-rig-numba-cold-") as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d, PYTHONPATH=str(REPO))
        try:
            out = subprocess.run([sys.executable, "-c", _COLD_SNIPPET], env=env, capture_output=True,
                                 text=True, timeout=600, check=True)
        except (subprocess.SubprocessError, OSError) as e:
            print(f"  cold compile run failed: {e}")
            return None
        return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- reference cache
def source_hash(cfg) -> str:
    import scipy
    h = hashlib.sha256()
    for p in sorted((REPO / "hill_rig_ros" / "model").glob("*.py")):
        if p.name != "peer.py":
            h.update(p.name.encode() + p.read_bytes())
    src = Path(cfg.source) if getattr(cfg, "source", None) else None
    if src is not None and src.is_file():
        h.update(src.read_bytes())
    h.update(f"numpy {np.__version__} scipy {scipy.__version__}".encode())
    return h.hexdigest()[:16]


def _key(variant, mode, value):
    return f"{variant}|{mode}|{value:g}"


class ReferenceCache:
    """Radau rtol=1e-8 trials (force and velocity per sample, wall time), one .npz file."""

    def __init__(self, cfg, refresh: bool):
        self.path = CACHE_DIR / f"reference_radau_rtol1e-08_{source_hash(cfg)}.npz"
        self.data: dict[str, np.ndarray] = {}
        if self.path.is_file() and not refresh:
            with np.load(self.path) as z:
                self.data = {k: z[k] for k in z.files}
        self.dirty = False

    def get(self, cfg, variant, mode, value):
        from hill_rig_ros.model import simulate_trial_scipy
        k = _key(variant, mode, value)
        if k + "|F" not in self.data:
            t0 = time.perf_counter()
            r = simulate_trial_scipy(cfg, mode, variant=variant, method="Radau", rtol=1e-8, **_kw(cfg, mode, value))
            self.data[k + "|wall"] = np.array(time.perf_counter() - t0)
            self.data[k + "|F"], self.data[k + "|v"] = r.f_mtc_N, r.v_m_m_per_s
            self.data[k + "|nfev"] = np.array(r.stats.get("rhs_evaluations", -1))
            self.dirty = True
        return self.data[k + "|F"], self.data[k + "|v"], float(self.data[k + "|wall"])

    def save(self):
        if not self.dirty:
            return
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp.npz")
        np.savez(tmp, **self.data)
        os.replace(tmp, self.path)
        self.dirty = False


def trial_errors(F, v, F_ref, v_ref):
    eF = float(np.max(np.abs(F - F_ref)) / np.max(np.abs(F_ref)))
    vs = float(np.max(np.abs(v_ref)))
    ev = float(np.max(np.abs(v - v_ref)) / vs) if vs > 0 else 0.0
    return eF, ev


def summarise_errors(conds, results, refs):
    """(err_F, err_v, isometric e_v, worst trial) over a set of trials (see module docstring)."""
    eF = ev = ev_iso = 0.0
    head_max, worst = -1.0, ""
    for (mode, value), (F, v), (F_ref, v_ref) in zip(conds, results, refs):
        a, b = trial_errors(F, v, F_ref, v_ref)
        eF = max(eF, a)
        if mode == "isometric":
            ev_iso = max(ev_iso, b)
            head = a
        else:
            ev = max(ev, b)
            head = max(a, b)
        if head > head_max:
            head_max, worst = head, f"{mode} {value:g}"
    return eF, ev, ev_iso, worst


# --------------------------------------------------------------------------- section a
def section_a(cfg, variants, conds, rtols, repeat, refresh, lsoda_rtols):
    from hill_rig_ros.model import simulate_trial, simulate_trial_scipy
    print(f"\n== a. {len(conds)} protocol trials per variant: compiled integrator vs LSODA, "
          f"errors against Radau rtol=1e-8")
    cache = ReferenceCache(cfg, refresh)
    print(f"  reference cache: {cache.path.relative_to(REPO)} ({len(cache.data) // 4} trials cached)")
    rows = []
    for var in variants:
        t0 = time.perf_counter()
        refs = []
        ref_wall = 0.0
        for mode, value in conds:
            F, v, w = cache.get(cfg, var, mode, value)
            refs.append((F, v))
            ref_wall += w
        cache.save()
        fresh = time.perf_counter() - t0
        res_rows = []
        for rtol in rtols:
            walls, cpus, results = [], [], None
            for _ in range(repeat):
                t1, c1 = time.perf_counter(), time.process_time()
                out = [simulate_trial(cfg, mode, variant=var, rtol=rtol, **_kw(cfg, mode, value))
                       for mode, value in conds]
                walls.append(time.perf_counter() - t1)
                cpus.append(time.process_time() - c1)
                results = out
            nrhs = sum(r.stats["rhs_evaluations"] for r in results)
            errs = summarise_errors(conds, [(r.f_mtc_N, r.v_m_m_per_s) for r in results], refs)
            res_rows.append(dict(solver="compiled", rtol=rtol, wall=min(walls), wall_med=statistics.median(walls),
                                 cpu=min(cpus), nrhs=nrhs, errs=errs))
        for lrt in lsoda_rtols:
            t1, c1 = time.perf_counter(), time.process_time()
            out = [simulate_trial_scipy(cfg, mode, variant=var, method="LSODA", rtol=lrt, **_kw(cfg, mode, value))
                   for mode, value in conds]
            wall, cpu = time.perf_counter() - t1, time.process_time() - c1
            errs = summarise_errors(conds, [(r.f_mtc_N, r.v_m_m_per_s) for r in out], refs)
            res_rows.append(dict(solver="LSODA", rtol=lrt, wall=wall, wall_med=wall, cpu=cpu,
                                 nrhs=sum(r.stats["rhs_evaluations"] for r in out), errs=errs))
        rows.append((var, ref_wall, fresh, res_rows))
        _print_variant(var, ref_wall, fresh, res_rows, len(conds))
    _print_verdict(rows, len(conds))
    return rows


def _print_variant(var, ref_wall, fresh, res_rows, n):
    lsoda = next((r for r in res_rows if r["solver"] == "LSODA"), None)
    print(f"\n  variant {var}   (Radau rtol=1e-8 reference: {ref_wall:.1f} s for {n} trials"
          f"{'' if fresh < 1.0 else f'; computed now in {fresh:.1f} s'})")
    print(f"  {'solver':9s} {'rtol':>6s} {'wall s':>7s} {'med s':>7s} {'cpu s':>7s} {'ms/trial':>8s} "
          f"{'rhs evals':>10s} {'err_F':>8s} {'err_v':>8s} {'err':>8s} {'iso e_v':>8s} {'xLSODA':>7s} "
          f"{'(cpu)':>6s}  worst trial")
    for r in res_rows:
        eF, ev, ev_iso, worst = r["errs"]
        sp = f"{lsoda['wall'] / r['wall']:6.1f}x" if lsoda else "      -"
        spc = f"{lsoda['cpu'] / r['cpu']:5.1f}x" if lsoda else "     -"
        print(f"  {r['solver']:9s} {r['rtol']:6.0e} {r['wall']:7.3f} {r['wall_med']:7.3f} {r['cpu']:7.3f} "
              f"{1e3 * r['wall'] / n:8.2f} {r['nrhs']:10d} {eF:8.1e} {ev:8.1e} {max(eF, ev):8.1e} {ev_iso:8.1e} "
              f"{sp} {spc}  {worst}")


def _print_verdict(rows, n):
    print(f"\n  verdict (target: err <= {TARGET_ERR:g}, <= {TARGET_WALL_S} s for the 28 trials on one core, "
          f">= {TARGET_SPEEDUP:g}x LSODA at equal or better err; stretch >= {STRETCH_SPEEDUP:g}x).\n"
          f"  Times: min over repeats of wall time; cpu (process time) in brackets, which is what counts "
          f"when other\n  processes share the CPU (see the load average); flags use the smaller of the two.")
    scale = 28.0 / n
    for var, _, _, res_rows in rows:
        lsoda = next((r for r in res_rows if r["solver"] == "LSODA"), None)
        ok = [r for r in res_rows if r["solver"] == "compiled" and max(r["errs"][:2]) <= TARGET_ERR]
        if not ok:
            print(f"  {var:32s} no tested rtol reaches err <= {TARGET_ERR:g}")
            continue
        best = max(ok, key=lambda r: r["rtol"])          # loosest tolerance that meets the error target
        err = max(best["errs"][:2])
        t_best = min(best["wall"], best["cpu"])
        sp = (min(lsoda["wall"], lsoda["cpu"]) / t_best) if lsoda else float("nan")
        better = lsoda is None or err <= max(lsoda["errs"][:2])
        t28 = t_best * scale
        flags = [f"time {'OK' if t28 <= TARGET_WALL_S else 'MISSED'}",
                 f"speed-up {'OK' if sp >= TARGET_SPEEDUP and better else 'MISSED'}",
                 f"stretch {'OK' if sp >= STRETCH_SPEEDUP and better else 'missed'}"]
        extra = "" if n == 28 else f" (scaled x{scale:.2f}: ~{t28:.3f} s for 28, an estimate)"
        print(f"  {var:32s} rtol {best['rtol']:.0e}: err {err:.1e}, {best['wall']:.3f} s ({best['cpu']:.3f} s cpu)"
              f"{extra}, {sp:.0f}x LSODA (LSODA err {max(lsoda['errs'][:2]) if lsoda else float('nan'):.1e}): "
              + ", ".join(flags))


# --------------------------------------------------------------------------- section b
def section_b(cfg, variants):
    from hill_rig_ros.model import Mode, Rig, TrialPlan
    print("\n== b. 1 ms stepper: one trial through Rig.step() from Python")
    print(f"  {'mode':19s} {'variant':32s} {'samples':>7s} {'sim/wall':>9s} {'sim/cpu':>8s} {'p50 us':>7s} "
          f"{'p99 us':>7s} {'max us':>7s} {'rhs/step':>8s}")
    cases = [("isometric", None), ("concentric", 0.1), ("quick_release", 0.1), ("concentric", 1.8)]
    worst = worst_cpu = float("inf")
    for var in variants:
        for mode, load in cases:
            kw = {} if load is None else {"load_kg": load}
            plan = TrialPlan.default(Mode(mode), cfg.protocol)
            stim = plan.stim_array()
            rel = plan.release_tick if mode == "quick_release" else None
            rig = Rig(cfg, mode, variant=var, **kw)
            for _ in range(2):       # warm-up trial, then the measured one
                rig.reset()
                costs = np.empty(stim.size - 1)
                pc = time.perf_counter_ns
                t_start, c_start = time.perf_counter(), time.process_time()
                for k in range(stim.size - 1):
                    if k == rel:
                        rig.release()
                    a = pc()
                    rig.step(stim[k])
                    costs[k] = pc() - a
                wall, cpu = time.perf_counter() - t_start, time.process_time() - c_start
            ratio = (stim.size - 1) * 1e-3 / wall
            ratio_cpu = (stim.size - 1) * 1e-3 / cpu
            worst = min(worst, ratio)
            worst_cpu = min(worst_cpu, ratio_cpu)
            us = costs / 1e3
            name = f"{mode}{'' if load is None else f' {load * 1000:.0f} g'}"
            print(f"  {name:19s} {var:32s} {stim.size:7d} {ratio:8.0f}x {ratio_cpu:7.0f}x {np.percentile(us, 50):7.1f} "
                  f"{np.percentile(us, 99):7.1f} {us.max():7.1f} {rig.stats[0] / (stim.size - 1):8.1f}")
    print(f"  slowest case {worst:.0f}x real time: target >= {STEPPER_TARGET:g}x "
          f"{'met' if worst >= STEPPER_TARGET else 'MISSED'}")
    # wall time includes the time slices other processes took (max us above); the CPU
    # time of this process does not: on a loaded machine the two differ by the load
    print(f"  (slowest in CPU time {worst_cpu:.0f}x; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs: a wall-time figure below the CPU one is machine load)")
    return worst


# --------------------------------------------------------------------------- section c
def continuous_nfev(cfg, variant, load_kg, method, rtol):
    """rhs calls of solve_ivp over a whole concentric trial, integrated without sample restarts."""
    from scipy.integrate import solve_ivp

    from hill_rig_ros.model import Mode, Rig, TrialPlan
    from hill_rig_ros.model.integrate import SCALE
    from hill_rig_ros.model.mechanics import P_FREE, P_RESTING, X_SUPPORT, lift_off_margin, rhs
    rig = Rig(cfg, Mode.CONCENTRIC, load_kg=load_kg, variant=variant)
    P, flags = rig.P, rig.flags
    plan = TrialPlan.default(Mode.CONCENTRIC, cfg.protocol)
    t_on, t_off, t_end = plan.stim_on_s, plan.stim_on_s + plan.stim_duration_s, (plan.n_samples - 1) * 1e-3
    segments = [(0.0, t_on, 0.0), (t_on, t_off, plan.stim_level), (t_off, t_end, 0.0)]
    y, phase = rig.y.copy(), rig._phase
    calls = [0]
    dy = np.empty(4)
    for a, b, s in segments:
        t = a
        while t < b - 1e-12:
            ph = phase

            def f(_t, yy, ph=ph, s=s):
                calls[0] += 1
                rhs(yy, s, ph, P, flags, dy)
                return dy.copy()

            def lift(_t, yy, ph=ph):
                return lift_off_margin(yy, P, flags) if ph == P_RESTING else -1.0
            lift.terminal, lift.direction = True, 1.0

            def land(_t, yy, ph=ph):
                return yy[2] - P[X_SUPPORT] if ph == P_FREE else -1.0
            land.terminal, land.direction = True, 1.0
            sol = solve_ivp(f, (t, b), y, method=method, rtol=rtol, atol=SCALE * rtol, events=[lift, land])
            y, t = sol.y[:, -1].copy(), sol.t[-1]
            if sol.status == 1:
                if ph == P_RESTING and len(sol.t_events[0]):
                    phase, y[3] = P_FREE, 0.0
                elif ph == P_FREE and len(sol.t_events[1]):
                    phase, y[2], y[3] = P_RESTING, P[X_SUPPORT], 0.0
                    if lift_off_margin(y, P, flags) > 0.0:
                        phase = P_FREE
            elif sol.status < 0:
                raise RuntimeError(sol.message)
    return calls[0]


def section_c(cfg, variants):
    from hill_rig_ros.model import Mode, simulate_trial
    print("\n== c. rhs evaluations per concentric trial (1.2 s record): does serial damping make "
          "integration cheaper?")
    print("  compiled: the core's integrator (rtol 1e-7; >= 1 DOPRI5 step per 1 ms sample: 1 rhs at each\n"
          "  sample's start + 6 per step); RK45 / LSODA: solve_ivp at rtol 1e-6 over the continuous trial\n"
          "  (calls of the rhs; event-function calls not counted)")
    print(f"  {'load':>6s} {'variant':32s} {'compiled':>9s} {'steps':>6s} {'rej':>5s} {'RK45':>8s} "
          f"{'LSODA':>8s}   none/this: {'compiled':>8s} {'RK45':>7s} {'LSODA':>7s}")
    out = {}
    for load in (0.1, 1.8):
        base = None
        for var in variants:
            r = simulate_trial(cfg, Mode.CONCENTRIC, load_kg=load, variant=var)
            rk = continuous_nfev(cfg, var, load, "RK45", 1e-6)
            ls = continuous_nfev(cfg, var, load, "LSODA", 1e-6)
            n = r.stats["rhs_evaluations"]
            if var == "none":
                base = (n, rk, ls)
            out[(load, var)] = (n, rk, ls)
            ratio = (f"{base[0] / n:8.2f}x {base[1] / rk:6.2f}x {base[2] / ls:6.2f}x" if base
                     else f"{'-':>9s} {'-':>7s} {'-':>7s}")
            print(f"  {load * 1000:4.0f} g {var:32s} {n:9d} {r.stats['steps']:6d} "
                  f"{r.stats['rejected']:5d} {rk:8d} {ls:8d}              {ratio}")
    return out


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 isometric lengths and 3 loads per mode (9 trials)")
    ap.add_argument("--sections", default="a,b,c", help="comma-separated subset of a,b,c (default all)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variants (default all 5)")
    ap.add_argument("--rtols", default="1e-6,1e-7,1e-8", help="rtol values of the compiled integrator")
    ap.add_argument("--lsoda-rtols", default="1e-6", help="rtol values of LSODA (default 1e-6)")
    ap.add_argument("--repeat", type=int, default=5, help="timing repeats of the compiled runs (min reported)")
    ap.add_argument("--refresh-reference", action="store_true", help="recompute the cached Radau reference")
    ap.add_argument("--no-cold-compile", action="store_true", help="skip the fresh-process numba compile timing")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    a = ap.parse_args(argv)
    sections = {s.strip() for s in a.sections.split(",") if s.strip()}
    if not sections <= {"a", "b", "c"}:
        ap.error(f"--sections {a.sections!r}: allowed a, b, c")
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"--variants: unknown {bad}; allowed: {', '.join(VARIANTS)}")
    if a.repeat < 1:
        ap.error("--repeat must be >= 1")
    rtols = [float(x) for x in a.rtols.split(",")]
    lsoda_rtols = [float(x) for x in a.lsoda_rtols.split(",") if x.strip()]

    pin = "not pinned" if a.no_pin else pin_one_cpu()
    import platform

    import numba
    import scipy
    print(f"bench_core: python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numba {numba.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {pin}")
    print(f"  load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min)")
    if not a.no_cold_compile:
        c = cold_compile()
        if c:
            print(f"  numba cold compile (fresh process, empty cache): import {c['import_s']:.2f} s, first trial "
                  f"{c['first_call_s']:.2f} s (compile), second trial {1e3 * c['second_call_s']:.1f} ms")
    t0 = time.perf_counter()
    from hill_rig_ros.model import Mode, load_config, simulate_trial
    from hill_rig_ros.model._jit import ENABLED
    t1 = time.perf_counter()
    cfg = load_config()
    for mode, kw in (("isometric", {}), ("concentric", {"load_kg": 0.1}), ("quick_release", {"load_kg": 0.1})):
        simulate_trial(cfg, Mode(mode), **kw)
    t2 = time.perf_counter()
    print(f"  this process: import {t1 - t0:.2f} s, warm-up (first trial per mode: numba on-disk cache load) "
          f"{t2 - t1:.2f} s; numba {'enabled' if ENABLED else 'DISABLED (pure Python)'}")

    if "a" in sections:
        section_a(cfg, variants, conditions(a.quick), rtols, a.repeat, a.refresh_reference, lsoda_rtols)
    if "b" in sections:
        section_b(cfg, ["serial_damping_force_dependent", "none"])
    if "c" in sections:
        section_c(cfg, variants)
    print(f"\nload average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
