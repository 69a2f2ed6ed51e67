#!/usr/bin/env python3
"""Accuracy (and speed) of hill_rig_ros.analysis.smoothing; prints its figures.

Issue 3, sect. 3: on quantised 1 kHz encoder records (5 µm per count) with a known
truth that includes a 10-20 Hz damped oscillation (zeta 0.05-0.3): mid-record velocity
RMSE <= 0.08 mm/s, acceleration RMSE <= 0.02 m/s^2, oscillation amplitude within 3 %,
damping ratio within 0.01; on simulated concentric and quick-release trials of every
protocol load, m (g + a) within 5 % (or 0.05 N) of the true MTC force from 10 ms after
lift-off / release on. shared/NOTES.md: the best linear estimator cannot beat ~0.04 mm/s
and ~0.006 m/s^2 for content up to 30 Hz.

Sections (all by default):
  A  synthetic records: table over (f, zeta) and seeds, several lam choices
  F  force m (g + a) at a release with a(0) = 5 m/s^2, by time after the release
  S  simulated rig trials, every protocol load, through the encoder model
  O  the online estimator: lag, cost per sample, agreement with the offline smoother

Run:  python3 benchmarks/bench_smoothing.py [--sections A,F,S,O] [--seeds 5] [--quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hill_rig_ros.analysis.smoothing import (  # noqa: E402
    QUANTISATION_SD_M, OnlineSmoother, force_from_motion, smooth_encoder, smooth_record,
)

DT = 1e-3
STEP = 5e-6
B_OSC = 0.02      # velocity amplitude of the oscillation, m/s


def release_truth(t, f_hz, zeta, b=B_OSC, a0=5.0, v_peak=0.1, t_decay=0.3):
    """From rest at t = 0 (x = v = 0, a = a0): velocity V (e^{-t/T} - e^{-t/T'}) + b
    e^{-zeta w t} sin(w_d t); returns x, v, a and the baseline parameters."""
    wn = 2 * np.pi * f_hz
    wd = wn * np.sqrt(1 - zeta ** 2)
    s = zeta * wn
    tau = v_peak / (a0 - b * wd)
    tp = 1 / (1 / tau + 1 / t_decay)
    e1, e2, eo = np.exp(-t / t_decay), np.exp(-t / tp), np.exp(-s * t)
    amp = -b * wd / wn ** 2
    x = v_peak * (t_decay * (1 - e1) - tp * (1 - e2)) + amp * (eo * (np.cos(wd * t) + s / wd * np.sin(wd * t)) - 1)
    v = v_peak * (e1 - e2) + b * eo * np.sin(wd * t)
    a = v_peak * (-e1 / t_decay + e2 / tp) + b * eo * (wd * np.cos(wd * t) - s * np.sin(wd * t))
    return x, v, a, (v_peak, tau, t_decay)


def _vmodel(p, t):
    vp, tau, td, b, zeta, f, ph = p
    wn = 2 * np.pi * f
    tp = 1 / (1 / tau + 1 / td)
    return vp * (np.exp(-t / td) - np.exp(-t / tp)) + \
        b * np.exp(-zeta * wn * t) * np.sin(wn * np.sqrt(1 - zeta ** 2) * t + ph)


def fit_velocity(t, v, p0):
    p0 = np.asarray(p0, float)
    return least_squares(lambda p: _vmodel(p, t) - v, p0, x_scale=np.abs(p0) + 1e-3).x


def fit_position(t, y, p0):
    """The truth's family fitted to the quantised positions themselves (+ an offset): the
    statistical floor of any estimate of zeta from these data."""
    p0 = np.r_[p0, 0.0]
    fine = np.linspace(0, t[-1], 20 * t.size + 1)

    def xm_fine(p):
        vp, tau, td, b, zeta, f, ph, c = p
        v = _vmodel([vp, tau, td, b, zeta, f, ph], fine)
        x = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(fine))])
        return c + np.interp(t, fine, x)
    sc = np.abs(p0) + 1e-6
    return least_squares(lambda p: xm_fine(p) - y, p0, x_scale=sc).x


def quantise(x, rng):
    """Encoder reading with a random start phase (error uniform on +-STEP/2)."""
    return np.round((x + rng.uniform(-STEP / 2, STEP / 2)) / STEP) * STEP


def rest_prefix(y, n=20):
    return (np.arange(y.size + n) - n) * DT, np.r_[np.zeros(n), y]


METHODS = {
    "adaptive": dict(onset_s=0.0),
    "ubre": dict(onset_s=0.0, method="ubre"),
    "gcv": dict(onset_s=0.0, method="gcv"),
    "discrepancy": dict(onset_s=0.0, method="discrepancy"),
    "fixed 40 Hz": dict(onset_s=0.0, method="fixed", cutoff_hz=40.0),
    "cubic gcv free": dict(start="free", method="gcv", penalty_order=2),
}


def section_a(seeds: int, quick: bool) -> None:
    print("\n== A. synthetic quantised records (1 kHz, 5 µm, random encoder phase), 1 s from rest,"
          f" oscillation {B_OSC * 1e3:.0f} mm/s on a 0.1 m/s rise ==")
    print("   mid-record = 0.1 s from either end; worst over seeds; zeta/amplitude from a fit of the")
    print("   truth's own family (baseline + damped sine) to the smoothed velocity over the whole record")
    print("   targets: v <= 0.080 mm/s, a <= 0.020 m/s^2, |dA| <= 3 %, |dzeta| <= 0.01")
    t = np.arange(1000) * DT
    mid = (t >= 0.1) & (t <= t[-1] - 0.1)
    cases = [(10.0, 0.05), (10.0, 0.3), (15.0, 0.15), (20.0, 0.05), (20.0, 0.3)] if quick else \
        [(f, z) for f in (10.0, 15.0, 20.0) for z in (0.05, 0.15, 0.3)]
    methods = ["adaptive", "ubre"] if quick else list(METHODS)
    hdr = f"{'method':<15} {'f Hz':>5} {'zeta':>5} | {'v mm/s':>7} {'a m/s2':>7} | {'dzeta':>7} {'dA %':>6} | {'pass':>4}"
    summary = {}
    floor = {}
    for f, z in cases:
        x, v, a, base = release_truth(t, f, z)
        pt = [*base, B_OSC, z, f, 0.0]
        ys = [quantise(x, np.random.default_rng(s)) for s in range(seeds)]
        if not quick:
            floor[(f, z)] = np.std([fit_position(t, y, pt)[4] - z for y in ys[:3]])
        for name in methods:
            rows = []
            for y in ys:
                tt, yy = rest_prefix(y)
                kw = dict(METHODS[name])
                if kw.get("start") == "free":
                    sm = smooth_record(t, y, QUANTISATION_SD_M, **kw)
                    vs, as_ = sm.velocity_m_per_s, sm.acceleration_m_per_s2
                else:
                    sm = smooth_record(tt, yy, QUANTISATION_SD_M, **kw)
                    vs, as_ = sm.velocity_m_per_s[20:], sm.acceleration_m_per_s2[20:]
                p = fit_velocity(t, vs, pt)
                rows.append((np.sqrt(np.mean((vs - v)[mid] ** 2)), np.sqrt(np.mean((as_ - a)[mid] ** 2)),
                             p[4] - z, p[3] / B_OSC - 1))
            r = np.array(rows)
            worst = [r[:, 0].max() * 1e3, r[:, 1].max(), r[np.abs(r[:, 2]).argmax(), 2],
                     100 * r[np.abs(r[:, 3]).argmax(), 3]]
            ok = worst[0] <= 0.08 and worst[1] <= 0.02 and abs(worst[2]) <= 0.01 and abs(worst[3]) <= 3
            summary.setdefault(name, []).append((ok, worst))
    print(hdr)
    for name in methods:
        for (f, z), (ok, w) in zip(cases, summary[name]):
            print(f"{name:<15} {f:5.0f} {z:5.2f} | {w[0]:7.3f} {w[1]:7.4f} | {w[2]:+7.4f} {w[3]:+6.2f} | "
                  f"{'yes' if ok else 'NO':>4}")
        print("-" * len(hdr))
    for name in methods:
        w = np.array([s[1] for s in summary[name]])
        print(f"{name:<15} worst of all cases: v {w[:, 0].max():.3f} mm/s, a {w[:, 1].max():.4f} m/s^2, "
              f"|dzeta| {np.abs(w[:, 2]).max():.4f}, |dA| {np.abs(w[:, 3]).max():.2f} %; "
              f"{sum(s[0] for s in summary[name])}/{len(cases)} cases meet all four targets")
    if floor:
        print("statistical floor: SD of zeta from a fit to the quantised positions themselves (3 seeds): " +
              ", ".join(f"{f:.0f} Hz/{z:.2f}: {sd:.4f}" for (f, z), sd in floor.items()))


def section_f(seeds: int) -> None:
    print("\n== F. force m (g + a) at a release, a(0) = 5 m/s^2 (1 kg, g = 9.81; small 10 Hz ripple) ==")
    t = np.arange(600) * DT
    x, v, a, _ = release_truth(t, 10.0, 0.3, b=0.005)
    m, g = 1.0, 9.81
    f_true = force_from_motion(m, a, g)
    ks = [0, 1, 2, 5, 10, 20, 50]
    print(f"{'method':<34}" + "".join(f"{f'{k} ms':>9}" for k in ks) + "   (max |dF|/F over seeds, %)")
    runs = [("adaptive, onset at the release", dict(onset_s=0.0), True),
            ("adaptive, no onset info (free)", dict(start="free"), False),
            ("fixed 40 Hz, onset at the release", dict(onset_s=0.0, method="fixed"), True),
            ("natural cubic GCV (Reinsch), free", dict(start="free", method="gcv", penalty_order=2), False),
            ("natural quintic GCV, free", dict(start="free", method="gcv", penalty_order=3), False)]
    for name, kw, prefixed in runs:
        errs = []
        for s in range(seeds):
            y = quantise(x, np.random.default_rng(100 + s))
            if prefixed:
                tt, yy = rest_prefix(y)
                acc = smooth_record(tt, yy, QUANTISATION_SD_M, **kw).acceleration_m_per_s2[20:]
            else:
                acc = smooth_record(t, y, QUANTISATION_SD_M, **kw).acceleration_m_per_s2
            errs.append(np.abs(force_from_motion(m, acc, g) - f_true) / f_true)
        e = np.max(errs, axis=0)
        print(f"{name:<34}" + "".join(f"{100 * e[k]:9.2f}" for k in ks))
    print(f"true force: {f_true[0]:.3f} N at the release")


def _quantise_encoder(h, phase_m):
    """hill_rig_ros.instruments' encoder (counts = floor(h / r + 1/2)) with an optional
    extra start phase; the instrument's own convention is phase 0."""
    try:
        from hill_rig_ros.instruments import Encoder
        enc = Encoder(20000, 0.1)
        return enc.position_m(enc.counts(h + phase_m * (h != 0)))
    except ImportError:
        return np.floor((h + phase_m * (h != 0)) / STEP + 0.5) * STEP


def section_s(phases: int, variants) -> None:
    try:
        from hill_rig_ros.model import Mode, Variant, load_config, simulate_trial
    except ImportError as exc:
        print(f"\n== S. skipped: hill_rig_ros.model not importable ({exc}) ==")
        return
    cfg = load_config()
    g = cfg.rig.g_m_per_s2
    print("\n== S. simulated trials (core simulate_trial, Table 2), encoder model, smooth_encoder defaults ==")
    print("   record cut at stimulation onset (concentric) or at the release (quick release), as the")
    print("   model lab does; criterion |m (g + a) - F_MTC| <= max(5 % F_MTC, 0.05 N) from onset + 10 ms on")
    print(f"   encoder start phase: the instrument's own, plus {phases - 1} random sub-count phases")
    for vname in variants:
        variant = Variant(vname)
        print(f"\n-- variant {vname} --")
        print(f"{'mode':<14}{'load g':>7} {'onset ms':>9} {'est-true':>9} {'worst':>7} {'at ms':>6} "
              f"{'fail':>5} {'of':>5} {'fc max':>7} {'time s':>7}")
        total_fail = total_n = 0
        for mode in (Mode.CONCENTRIC, Mode.QUICK_RELEASE):
            for load in cfg.protocol.loads_kg:
                r = simulate_trial(cfg, mode, load_kg=load, variant=variant)
                onset = r.lift_off_time_s if mode is Mode.CONCENTRIC else r.release_time_s
                k0 = int(round(r.release_time_s * 1000)) if mode is Mode.QUICK_RELEASE else 0
                free = np.array([str(getattr(p, "value", p)) == "free" for p in r.phase])[k0:]
                worst, where, fails, n_all, fcmax, dts, d_on = 0.0, 0.0, 0, 0, 0.0, [], []
                for ph in range(phases):
                    phase = 0.0 if ph == 0 else np.random.default_rng(ph).uniform(-STEP / 2, STEP / 2)
                    pos = _quantise_encoder(r.height_m, phase)
                    t0 = time.perf_counter()
                    sm = smooth_encoder(pos[k0:], cfg.instruments.sample_rate_hz, STEP, t0_s=r.time_s[k0])
                    dts.append(time.perf_counter() - t0)
                    tt = r.time_s[k0:]
                    f = r.f_mtc_N[k0:]
                    sel = (tt >= onset + 0.010) & free
                    q = np.abs(force_from_motion(load, sm.acceleration_m_per_s2, g) - f)[sel] / \
                        np.maximum(0.05 * np.abs(f[sel]), 0.05)
                    if q.max() > worst:
                        worst, where = q.max(), (tt[sel][q.argmax()] - onset) * 1e3
                    fails += int((q > 1).sum())
                    n_all += q.size
                    fcmax = max(fcmax, float(np.nanmax(sm.cutoff_hz)))
                    d_on.append(sm.segments[0].onset_s - onset)
                total_fail += fails
                total_n += n_all
                print(f"{mode.value:<14}{load * 1e3:7.0f} {onset * 1e3:9.1f} {np.mean(d_on) * 1e3:+9.2f} "
                      f"{worst:7.2f} {where:6.0f} {fails:5d} {n_all:5d} {fcmax:7.0f} {np.mean(dts):7.3f}")
        print(f"variant {vname}: {total_fail} of {total_n} samples outside the tolerance "
              f"({100 * total_fail / max(total_n, 1):.3f} %); 'worst' = max error / tolerance")


def section_o() -> None:
    print("\n== O. online estimator (fixed lam, 40 Hz half-gain) vs offline smooth_record(method='fixed',"
          " locate_onset=False) ==")
    t0 = time.perf_counter()
    est = OnlineSmoother(sample_rate_hz=1000.0, resolution_m=STEP)
    build = time.perf_counter() - t0
    print(f"lag {est.lag_samples} samples = {est.lag_s * 1e3:.0f} ms (kernel tails < 1e-4 of their weight); "
          f"construction {build:.2f} s")
    t = np.arange(1500) * DT
    x, _, _, _ = release_truth(t, 18.0, 0.1, a0=30.0)
    tt, y = rest_prefix(quantise(x, np.random.default_rng(9)), 200)
    per = []
    out = []
    for xi in y:
        a0 = time.perf_counter()
        o = est.update(xi)
        per.append(time.perf_counter() - a0)
        if o is not None:
            out.append(o)
    out += est.flush()
    online = np.array(out)
    per = np.array(per) * 1e6
    off = smooth_record(tt, y, method="fixed", cutoff_hz=est.cutoff_hz, locate_onset=False)
    s0 = off.segments[0].start
    inner = slice(s0 + est.lag_samples, y.size - est.lag_samples)
    dv = np.abs(online[:, 1] - off.velocity_m_per_s)
    da = np.abs(online[:, 2] - off.acceleration_m_per_s2)
    print(f"cost per update: mean {per.mean():.1f} µs, p99 {np.percentile(per, 99):.1f} µs, "
          f"max {per.max():.0f} µs (target <= 50 µs)")
    print(f"interior (onset + lag .. end - lag): max |dv| {dv[inner].max() * 1e3:.5f} mm/s, "
          f"max |da| {da[inner].max():.5f} m/s^2 (max |a| {np.abs(off.acceleration_m_per_s2).max():.1f})")
    print(f"whole record incl. onset rows and end: max |dv| {dv.max() * 1e3:.5f} mm/s, max |da| {da.max():.5f} m/s^2")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sections", default="A,F,S,O")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--phases", type=int, default=3, help="encoder start phases per simulated trial")
    ap.add_argument("--variants", default="serial_damping_force_dependent,none")
    ap.add_argument("--quick", action="store_true", help="fewer cases and methods")
    args = ap.parse_args(argv)
    secs = set(args.sections.upper().split(","))
    print(f"bench_smoothing: numpy {np.__version__}, load average {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    if "A" in secs:
        section_a(args.seeds, args.quick)
    if "F" in secs:
        section_f(args.seeds)
    if "S" in secs:
        section_s(1 if args.quick else args.phases, args.variants.split(","))
    if "O" in secs:
        section_o()
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
