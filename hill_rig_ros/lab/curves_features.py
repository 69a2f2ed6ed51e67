"""The paper's features of a measured curve (peak velocity and its time, the late
velocity, the eigenoscillation; start force and the velocity maximum of a quick release;
passive force, plateau, peak, rise and fall times of an isometric contraction), from the
data or from a model's curve in the same coordinates.
"""
from __future__ import annotations

import math

import numpy as np

from .curves_observation import LabCurve

FEATURE_UNITS = {
    "peak_velocity_m_per_s": "m/s", "peak_time_s": "s", "late_velocity_m_per_s": "m/s",
    "oscillation_frequency_hz": "Hz",
    "damping_ratio": "1", "start_force_N": "N", "force_at_peak_velocity_N": "N",
    "passive_force_N": "N", "plateau_force_N": "N", "peak_force_N": "N", "rise_time_s": "s",
    "fall_time_s": "s",
}


# ---------------------------------------------------------------------------------
# features

#: Abscissas closer than this fraction of the curve's median spacing are one point (their
#: mean): a digitized pair 1e-7 of the span apart made the GCV spline's banded Cholesky
#: fail ("the problem is ill-posed") on a curve control; no digitizer resolves such a gap.
SAME_ABSCISSA = 1e-3


def _merge_close_abscissas(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted (x, y) with runs of abscissas closer than ``SAME_ABSCISSA`` x the median
    spacing (and exact repeats) replaced by their mean point."""
    gaps = np.diff(xs)
    pos = gaps[gaps > 0]
    tol = SAME_ABSCISSA * float(np.median(pos)) if pos.size else 0.0
    run = np.concatenate([[0], np.cumsum(gaps > tol)])
    n = int(run[-1]) + 1
    if n == xs.size:
        return xs, ys
    count = np.bincount(run, minlength=n)
    return np.bincount(run, xs, n) / count, np.bincount(run, ys, n) / count


def _smooth(x, y, lam=None):
    from scipy.interpolate import make_smoothing_spline
    order = np.argsort(x, kind="stable")
    xs, ys = _merge_close_abscissas(np.asarray(x, float)[order], np.asarray(y, float)[order])
    span = xs[-1] - xs[0]
    spl = make_smoothing_spline((xs - xs[0]) / span, ys, lam=lam)
    return (lambda q: spl((np.asarray(q, float) - xs[0]) / span)), spl


def _crossing_time(t, f, level, rising=True):
    idx = np.flatnonzero(f >= level) if rising else np.flatnonzero(f <= level)
    if idx.size == 0 or idx[0] == 0:
        return float("nan")
    i = int(idx[0])
    f0, f1 = f[i - 1], f[i]
    frac = (level - f0) / (f1 - f0) if f1 != f0 else 0.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def curve_features(lc: LabCurve, x=None, y=None, *, dense: bool = False) -> dict[str, float]:
    """The paper's features of a curve (the data's by default, or any (x, y) in the same
    coordinates, e.g. the model's ``model_curve``). Data are smoothed (spline, GCV) before
    peaks and crossings are read; ``dense`` model curves (1 ms, noise-free) are read as
    they are. NaN where a feature does not apply or the curve does not cover it."""
    from .features import fit_damped_oscillation
    x = lc.x if x is None else np.asarray(x, float)
    y = lc.y if y is None else np.asarray(y, float)
    nan = float("nan")
    out: dict[str, float] = {}
    if x.size < 4:
        return out
    if lc.observable == "velocity_time":
        if dense:
            tg, vg = x, y
        else:
            f, _ = _smooth(x, y)
            tg = np.arange(max(0.0, x.min()), x.max(), 5e-4)
            vg = f(tg)
        k = int(np.argmax(vg))
        out["peak_velocity_m_per_s"] = float(vg[k])
        out["peak_time_s"] = float(tg[k])
        # Sect. 3.1.2: "too low velocities in the model at greater shortening of the CE (t > 100 ms)"
        late = (tg >= 0.1) & (tg <= 0.16)
        out["late_velocity_m_per_s"] = float(np.mean(vg[late])) if late.sum() >= 5 and tg[-1] >= 0.15 else nan
        out["oscillation_frequency_hz"] = nan
        out["damping_ratio"] = nan
        w = float(tg[-1] - tg[k])
        if w > 0.06 and (tg.size - k) >= 20:
            try:
                osc = fit_damped_oscillation(tg, vg, t_start=float(tg[k]), window_s=w,
                                             f_range_hz=(max(5.0, 1.2 / w), 45.0))
                if osc.detected:
                    out["oscillation_frequency_hz"] = float(osc.frequency_hz)
                    out["damping_ratio"] = float(osc.damping_ratio)
            except ValueError:
                pass
        return out
    if lc.observable == "force_time":
        on, off = lc.stim_on_s, lc.stim_on_s + lc.stim_duration_s
        if dense:
            tg, fg = x, y
        else:
            tg = np.arange(x.min(), x.max(), 1e-3)
            fg = np.interp(tg, x, y)      # digitized isometric curves are sparse: piecewise linear
        pre = tg < on
        out["passive_force_N"] = float(np.mean(fg[pre])) if pre.sum() >= 3 and tg[0] < on - 0.03 else nan
        pl = (tg >= off - 0.1) & (tg < off)
        out["plateau_force_N"] = float(np.mean(fg[pl])) if pl.any() else nan
        act = (tg >= on) & (tg <= off)
        out["peak_force_N"] = float(np.max(fg[act])) if act.any() else nan
        base = out["passive_force_N"]
        top = out["plateau_force_N"]
        if math.isfinite(base) and math.isfinite(top) and top > base:
            ta, fa = tg[act], fg[act]
            t10 = _crossing_time(ta, fa, base + 0.1 * (top - base))
            t90 = _crossing_time(ta, fa, base + 0.9 * (top - base))
            out["rise_time_s"] = t90 - t10
        else:
            out["rise_time_s"] = nan
        after = tg >= off - 0.02
        if math.isfinite(top) and after.sum() > 5 and tg[-1] > off + 0.1:
            ta, fa = tg[after], fg[after]
            end = float(np.min(fa))
            t90 = _crossing_time(ta, fa, end + 0.9 * (top - end), rising=False)
            t10 = _crossing_time(ta, fa, end + 0.1 * (top - end), rising=False)
            out["fall_time_s"] = t10 - t90
        else:
            out["fall_time_s"] = nan
        return out
    # force_velocity: x = velocity, y = force along the path
    out["start_force_N"] = float(y[0])
    k = int(np.argmax(x))
    out["peak_velocity_m_per_s"] = float(x[k])
    out["force_at_peak_velocity_N"] = float(y[k])
    return out
