"""The model lab on measured curves (``hill-rig-curve/1``, e.g. the paper's Figs. 5-7).

A curve is not a recording: it has no stimulation column, its time axis may be aligned
to lift-off, the quick-release path has no time axis at all, and its error is unknown.
So each curve is compared with the model's *same observable*:

- ``velocity_time`` (Fig. 6): the model's load velocity (shortening positive) against the
  time since the model's *own* lift-off, at the curve's abscissae;
- ``force_time`` (Fig. 7): the model's MTC force at the curve's times, over the
  stimulation (onset to end; the relaxation after it is a feature only, as in the lab's
  trial windows: it is eccentric, where no candidate claims to be right, Sect. 3.2.1);
- ``force_velocity`` (Fig. 5): **velocity at given force** along the path from the release
  up to the velocity maximum (no time axis needed): for each measured point (F_i, v_i)
  before the measured velocity maximum (from 5 % of it on: the first, nearly vertical
  stretch at almost constant force is ill-posed) the model's velocity where its own path passes
  F_i (its path from the release to its velocity maximum, force made monotone; above the
  model's start force its velocity is 0, below its force at the maximum its maximum).

Residuals are divided by the noise SD: the known SD of the error model, or, for
``"estimate"``, the digitizing error estimated from the curves themselves
(``noise_difference``: Gasser-Sroka-Jennen pseudo-residuals of neighbouring points,
robust), one SD per figure (the median of its curves' estimates: one plot scale, one
digitizer); ``noise_local_fit``, the cross-validated residual of a local quadratic fit,
is the second, independent estimator, kept per curve as a check. Features follow the
paper wherever they apply: peak velocity and its time, the mean velocity 100-160 ms after
lift-off, eigenoscillation frequency and damping (concentric); start force, peak velocity
and the force there (quick release); passive force, plateau, peak, rise and fall times
(isometric).

``LabCurve`` is an observation of the lab's fit (docs/model-lab.md): ``condition`` (what
to simulate), ``group`` (leave-one-out: one load, or one isometric length), ``channel``
(one per figure), ``sigma``, ``residual_index`` and ``model_minus_data(prediction)``.
``analyze_curves`` runs the lab's fit, ranking and verdict on a curve dataset.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = ["LabCurve", "load_curves", "noise_difference", "noise_local_fit", "model_observable",
           "curve_features", "FEATURE_UNITS", "CURVE_SIM_S"]

#: Simulated record lengths (s) per observable: concentric covers the latency to lift-off
#: (0.18 s at 1800 g with Table 2) plus the 160 ms shown; quick release the 1 s hold plus
#: 0.25 s (the velocity maximum comes within 0.1 s). Isometric: up to the last fitted point.
CURVE_SIM_S = {"velocity_time": 0.45, "force_velocity": 1.25}

FEATURE_UNITS = {
    "peak_velocity_m_per_s": "m/s", "peak_time_s": "s", "late_velocity_m_per_s": "m/s",
    "oscillation_frequency_hz": "Hz",
    "damping_ratio": "1", "start_force_N": "N", "force_at_peak_velocity_N": "N",
    "passive_force_N": "N", "plateau_force_N": "N", "peak_force_N": "N", "rise_time_s": "s",
    "fall_time_s": "s",
}


# ---------------------------------------------------------------------------------
# noise of a curve from the curve itself

def _gsj(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Gasser-Sroka-Jennen (1986) pseudo-residuals, normalised to unit variance under
    white noise: the miss of each interior point by the line through its neighbours."""
    x0, x1, x2 = x[:-2], x[1:-1], x[2:]
    span = x2 - x0
    ok = span > 0
    a = np.where(ok, (x2 - x1) / np.where(ok, span, 1.0), 0.5)
    b = 1.0 - a
    e = a * y[:-2] + b * y[2:] - y[1:-1]
    return e / np.sqrt(a * a + b * b + 1.0)


def noise_difference(x, y) -> float:
    """Noise SD of y(x) from neighbouring points (robust GSJ: 1.4826 x median |e|).

    Curvature of the curve between neighbours biases plain differences upward; the
    median ignores the few triples on sharp bends (a digitizer places its points densely
    there, so few are affected)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    order = np.argsort(x, kind="stable")
    e = _gsj(x[order], y[order])
    if e.size < 3:
        return float("nan")
    return float(1.4826 * np.median(np.abs(e)))


def noise_local_fit(x, y, half_width: int = 3) -> float:
    """Noise SD of y(x) from a cross-validated local quadratic fit: each point is
    predicted by a least-squares parabola through its ``half_width`` neighbours on each
    side (itself left out); the miss e_i has variance sigma^2 (1 + |w_i|^2) under white
    noise, w_i being the prediction weights, so sigma = 1.4826 median(|e_i| / sqrt(1 + |w_i|^2)).
    Unlike ``noise_difference`` it follows the curve's curvature, over a wider
    neighbourhood: a second, independent estimator of the same SD."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    n = xs.size
    m = half_width
    if n < 2 * m + 1:
        return float("nan")
    z = []
    for i in range(m, n - m):
        nb = np.r_[i - m:i, i + 1:i + m + 1]
        dx = xs[nb] - xs[i]
        scale = float(np.max(np.abs(dx))) or 1.0
        A = np.vander(dx / scale, 3, increasing=True)
        try:
            w = np.linalg.pinv(A)[0]          # prediction weights at dx = 0
        except np.linalg.LinAlgError:  # pragma: no cover
            continue
        e = ys[i] - w @ ys[nb]
        z.append(e / math.sqrt(1.0 + float(w @ w)))
    return float(1.4826 * np.median(np.abs(z))) if z else float("nan")


# ---------------------------------------------------------------------------------
# the lab's view of a curve

@dataclass
class LabCurve:
    """One measured curve as the lab uses it (SI; velocity positive while shortening)."""
    name: str
    observable: str
    mode: str
    load_kg: float | None
    length_m: float
    stim_on_s: float
    stim_duration_s: float
    stim_level: float
    release_s: float | None
    x: np.ndarray                       # time (s) or, for force_velocity, velocity (m/s)
    y: np.ndarray                       # velocity (m/s) or force (N)
    sigma: float                        # noise SD of y used for the residuals
    sigma_check: float                  # the second estimator (local quadratic fit)
    sigma_source: str
    sigma_curve: float = float("nan")   # this curve's own estimate (noise_difference)
    meta: dict = field(default_factory=dict)
    transducer_compliance_m_per_N: float | None = None
    residual_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    sample_rate_hz: float = 1000.0
    kind: str = "curve"

    # --- what the simulator needs (data.LabTrial's interface) ------------------------
    @property
    def sim_duration_s(self) -> float:
        if self.observable == "force_time":   # up to the last fitted point (the relaxation is a feature only)
            return round(min(float(self.x[self.residual_index].max()) + 0.01, 3.0), 3)
        return CURVE_SIM_S[self.observable]

    @property
    def duration_s(self) -> float:
        return self.sim_duration_s

    @property
    def group(self) -> str:
        if self.mode == "isometric":
            return f"length {self.length_m * 1e3:.2f} mm"
        return f"load {self.load_kg * 1e3:.0f} g"

    @property
    def label(self) -> str:
        if self.mode == "isometric":
            return f"isometric {self.meta.get('mtc_length_rel', self.length_m / 0.0615):.2f} l_m,0"
        return f"{self.mode.replace('_', ' ')} {self.load_kg * 1e3:.0f} g"

    @property
    def condition(self):
        """What the core must simulate (the lab's ``Condition``)."""
        try:
            from .data import Condition
        except ImportError:  # the lab before its observation interface
            from .simulate import Condition
        return Condition(self.mode, self.load_kg, round(self.length_m, 9), round(self.stim_on_s, 6),
                         round(self.stim_duration_s, 6), round(self.stim_level, 9),
                         None if self.release_s is None else round(self.release_s, 6),
                         round(self.sim_duration_s, 6), self.transducer_compliance_m_per_N)

    @property
    def record_condition(self):
        """``condition`` over the whole curve (the isometric relaxation included: features,
        figures)."""
        import dataclasses
        c = self.condition
        if self.observable == "force_time":
            c = dataclasses.replace(c, duration_s=round(min(float(self.x.max()) + 0.01, 3.0), 3))
        return c

    @property
    def channel(self) -> str:
        """Noise channel: one per figure (observable), whose curves share the digitizing error."""
        return f"curve {self.observable}"

    @property
    def noise_floor(self) -> float:
        return self.sigma

    @property
    def n_residuals(self) -> int:
        return int(self.residual_index.size)

    @property
    def abscissa(self) -> np.ndarray:
        """Where the residuals are taken: time (s), or force (N) for a quick-release path."""
        return (self.y if self.observable == "force_velocity" else self.x)[self.residual_index]

    @property
    def ordinate(self) -> np.ndarray:
        """The compared measured value: velocity (m/s) or force (N)."""
        return (self.x if self.observable == "force_velocity" else self.y)[self.residual_index]

    def model_minus_data(self, pred) -> np.ndarray:
        """Model minus measurement at the fitted points, in the curve's unit (m/s or N);
        NaN where the model has no value (e.g. lift-off too late for the record)."""
        return model_observable(self, pred, self.abscissa) - self.ordinate

    # --- residuals given a simulation --------------------------------------------------
    def residual(self, pred) -> np.ndarray:
        """(model - data) / sigma at the fitted points, in the curve's own terms: velocity
        at the measured time (concentric), force at the measured time (isometric), velocity
        at the measured force (quick release). A failed prediction, or a point the model
        does not reach (e.g. a lift-off too late for the simulated record), gives 1e4."""
        if not getattr(pred, "ok", False):
            return np.full(self.n_residuals, 1e4)
        r = self.model_minus_data(pred) / self.sigma
        return np.where(np.isfinite(r), r, 1e4)


def _fit_rows(observable: str, x: np.ndarray, y: np.ndarray, stim_on: float, stim_dur: float) -> np.ndarray:
    if observable == "force_time":
        return np.flatnonzero(x <= stim_on + stim_dur + 1e-9)
    if observable == "force_velocity":
        # x is the velocity: up to its maximum, without the first, nearly vertical stretch
        # (velocity rising at almost constant force, where velocity-at-force is ill-posed:
        # a force offset of a few 0.1 N moves it by the whole stretch)
        k = int(np.argmax(x))
        rows = np.arange(k + 1)
        return rows[x[rows] >= 0.05 * x[k]]
    return np.arange(x.size)


def load_curves(items, config=None) -> list[LabCurve]:
    """LabCurves of ``io.curve.Curve`` objects (``read_items``/``read_curves``)."""
    out = []
    for c in items:
        st = c.stimulation
        obs = c.observable
        if obs == "force_velocity":
            x, y = np.asarray(c.shortening_velocity_m_per_s, float), np.asarray(c.force_N, float)
        elif obs == "force_time":
            x, y = np.asarray(c.time_s, float), np.asarray(c.force_N, float)
        else:
            x, y = np.asarray(c.time_s, float), np.asarray(c.shortening_velocity_m_per_s, float)
        on = 0.0 if st["on_s"] is None else float(st["on_s"])
        dur = 1.0 if st["duration_s"] is None else float(st["duration_s"])
        em = c.error_model
        if obs == "force_velocity":
            k = int(np.argmax(x)) + 1                   # the path up to the velocity maximum
            xs, ys = y[:k], x[:k]                       # velocity as a function of force
        else:
            xs, ys = x, y
        s_diff = noise_difference(xs, ys)
        s_fit = noise_local_fit(xs, ys)
        col = "shortening_velocity_m_per_s" if obs != "force_time" else "force_N"
        if em["kind"] == "known_sd" and col in em.get("sd", {}):
            sigma, source = float(em["sd"][col]), "known SD (error model)"
        else:
            sigma, source = s_diff, "estimated from the curve (neighbour differences, robust)"
        rows = _fit_rows(obs, x, y, on, dur)
        out.append(LabCurve(
            name=c.name, observable=obs, mode=c.mode, load_kg=c.load_kg, length_m=float(c.mtc_length_m),
            stim_on_s=on, stim_duration_s=dur, stim_level=float(st["level"]),
            release_s=c.release_time_s if c.mode == "quick_release" else None,
            x=x, y=y, sigma=float(sigma), sigma_check=float(s_fit), sigma_source=source, sigma_curve=float(s_diff),
            meta=dict(c.meta), residual_index=rows))
    # one digitizing error per figure: its curves share the plot's scale and the digitizer
    # (per-curve estimates scatter by 8x, mostly from the estimator's curvature and density
    # bias on short or sparse curves); the median of the figure's per-curve estimates
    for obs in OBSERVABLES_LAB:
        est = [lc for lc in out if lc.observable == obs and lc.sigma_source.startswith("estimated")]
        if est:
            pooled = float(np.median([lc.sigma_curve for lc in est]))
            for lc in est:
                lc.sigma = pooled
                lc.sigma_source = (f"estimated from the curves of its figure (median over {len(est)} curves "
                                   f"of robust neighbour differences)")
    return out


OBSERVABLES_LAB = ("velocity_time", "force_time", "force_velocity")


# ---------------------------------------------------------------------------------
# the model's same observable

def _model_path(lc: LabCurve, pred) -> tuple[np.ndarray, np.ndarray, int]:
    """Model (velocity, force) from the release on, and the index of its velocity maximum
    (within 0.3 s)."""
    k0 = int(round(lc.release_s * 1000.0))
    v = np.asarray(pred.velocity_m_per_s, float)[k0:]
    f = np.asarray(pred.force_N, float)[k0:]
    kmax = int(np.argmax(v[: min(v.size, 300)]))
    return v, f, kmax


def model_observable(lc: LabCurve, pred, x: np.ndarray) -> np.ndarray:
    """The model's value of the curve's observable at abscissae ``x`` (see module doc)."""
    x = np.asarray(x, float)
    t = np.asarray(pred.time_s, float)
    if lc.observable == "velocity_time":
        if pred.lift_off_time_s is None or not math.isfinite(pred.lift_off_time_s):
            return np.zeros(x.size)            # the model never lifts the load: it does not move
        tau = t - pred.lift_off_time_s
        v = np.asarray(pred.velocity_m_per_s, float)
        # beyond the simulated record (a lift-off later than CURVE_SIM_S allows for) the
        # model holds its last value: finite, and wrong where the data move
        return np.interp(x, tau, v, left=0.0, right=float(v[-1]))
    if lc.observable == "force_time":
        f = np.asarray(pred.force_N, float)
        return np.interp(x, t, f, left=float(f[0]), right=float(f[-1]))
    # force_velocity: x are the measured forces here (velocity at given force)
    v, f, kmax = _model_path(lc, pred)
    vv, ff = v[: kmax + 1], np.minimum.accumulate(f[: kmax + 1])
    # np.interp needs increasing abscissae: force falls along the path
    return np.interp(x, ff[::-1], vv[::-1], left=float(vv[-1]), right=0.0)


def model_curve(lc: LabCurve, pred) -> tuple[np.ndarray, np.ndarray]:
    """The model's curve in the figure's coordinates, densely (for overlays and features):
    (tau, v) since its lift-off up to the curve's last time; (t, F); or the (v, F) path from
    the release to a little beyond its velocity maximum (as Fig. 5 plots the data)."""
    t = np.asarray(pred.time_s, float)
    if lc.observable == "velocity_time":
        if pred.lift_off_time_s is None:
            return np.zeros(0), np.zeros(0)
        tau = t - pred.lift_off_time_s
        sel = (tau >= 0) & (tau <= float(lc.x.max()) + 1e-9)
        return tau[sel], np.asarray(pred.velocity_m_per_s, float)[sel]
    if lc.observable == "force_time":
        sel = t <= float(lc.x.max()) + 1e-9
        return t[sel], np.asarray(pred.force_N, float)[sel]
    v, f, kmax = _model_path(lc, pred)
    end = min(v.size, int(kmax * 1.3) + 3)
    return v[:end], f[:end]


# ---------------------------------------------------------------------------------
# features

def _smooth(x, y, lam=None):
    from scipy.interpolate import make_smoothing_spline
    order = np.argsort(x, kind="stable")
    xs, ys = np.asarray(x, float)[order], np.asarray(y, float)[order]
    keep = np.concatenate([[True], np.diff(xs) > 0])
    xs, ys = xs[keep], ys[keep]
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


def summarize_sigmas(curves: Sequence[LabCurve]) -> list[dict]:
    """Noise per curve by both estimators (for reports and the agreement test)."""
    return [{"curve": c.name, "sigma": c.sigma, "sigma_curve": c.sigma_curve, "sigma_check": c.sigma_check,
             "source": c.sigma_source,
             "unit": "N" if c.observable == "force_time" else "m/s"} for c in curves]


# ---------------------------------------------------------------------------------
# the lab on a curve dataset

def dataset_curves(dataset_dir) -> list[LabCurve]:
    """The LabCurves of a dataset directory (its ``hill-rig-curve/*`` pairs)."""
    from ..io.curve import read_curves
    return load_curves(read_curves(dataset_dir))


def dataset_has_curves(dataset_dir) -> bool:
    """True when the directory holds at least one ``hill-rig-curve/*`` pair."""
    from ..io.curve import read_curves
    from pathlib import Path as _Path
    return _Path(dataset_dir).is_dir() and bool(read_curves(dataset_dir))


def _finite(x):
    """JSON-ready copy: numpy scalars -> Python, non-finite numbers -> None."""
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _rmse(d: np.ndarray | None) -> float | None:
    if d is None or d.size == 0 or not np.all(np.isfinite(d)):
        return None
    return float(np.sqrt(np.mean(d * d)))


def _held_out_errors(curves, pr, lr) -> dict[str, float | None]:
    """Per curve: RMS error (curve units) of the prediction at its group's leave-one-out
    parameters (the lab's ``loo_refit`` simulations)."""
    out = {}
    for i, c in enumerate(curves):
        p = (lr.predictions.get(c.group) or {}).get(pr.trial_condition[i]) if lr is not None else None
        out[c.name] = _rmse(c.model_minus_data(p)) if p is not None and p.ok else None
    return out


#: "fast" effort on curves: 21 curves, 21 conditions (the paper's protocol trials are cheaper to
#: fit: repeated conditions, exact encoder noise); about 2 minutes on 2 busy cores
CURVES_FAST = dict(base_nfev=16, screen_nfev=4, refine_nfev=8, top=2, n_draws=2, loo_iter=1)


def analyze_curves(dataset_dir, params=None, *, effort="fast", workers: int | None = None, nuisance="off",
                   tolerance: float = 0.5, free: Sequence[str] | None = None, penalty: float | None = None,
                   json_path=None, report_dir=None, progress=None, windows=None, noise_from_data: bool = True,
                   keep: bool = False) -> dict:
    """The model lab on the measured curves of a dataset (docs/measured-data.md).

    Every curve is an observation of the lab's fit (``LabCurve``: its condition, its own
    noise channel with the digitizing error estimated from the curve, ``model_minus_data``);
    the lab's own stages run unchanged on them: the base fit (standard Hill model with the
    nuisances), the screen/refine ranking of the mechanism library with leave-one-group-out
    refits (groups: one load — its concentric and quick-release curves — or one isometric
    length), and the verdict (a cause only when it fits within the noise and explains the
    held-out misfit; else ``unexplained``). The held-out gain is stated per curve: RMS error of
    the leave-one-out predictions of the base model and of the best candidate.

    Nuisances are off by default: each curve is one trial of its condition, so the per-trial
    F_max factor would be set by its prior alone; a transducer offset and a delay after the
    recorded stimulation have nothing to act on (no raw transducer reading; concentric curves
    are aligned at lift-off); ``nuisance=None`` is "off" too, ``identify.NuisanceOptions()``
    fits the lab's default set (measured: in sample 25 500 vs 40 800 per point, held out
    worse in every figure: the extra mass and tau_q went to their bounds).

    Returns a dict in the spirit of RESULT.json (``hill-rig-lab-result/1`` keys where they
    apply, plus ``curves``); ``_specs`` holds the fitted base and best-candidate models.
    """
    import json as _json
    import time as _time
    from pathlib import Path as _Path
    from ..model import load_config
    from . import api
    from .identify import FitProblem, fit, free_specs
    if not hasattr(FitProblem, "raw_residual"):  # the lab before its observation interface
        raise ImportError("the model lab's fit does not take observations (model_minus_data) yet")
    from .mechanisms import BASE_PARAMETERS, DEFAULT_FREE, MECHANISMS, NONE, base_spec, mechanism_names
    from .select import judge, loo_refit, rank, refine
    from .simulate import Predictor
    t0 = _time.perf_counter()
    opts = dict(api.THOROUGH)
    if effort == "fast":
        opts.update(CURVES_FAST)
    elif isinstance(effort, dict):
        opts.update(effort)
    elif effort != "thorough":
        raise ValueError(f"effort = {effort!r}; allowed: 'thorough', 'fast' or a mapping")
    config = load_config(params)
    curves = dataset_curves(dataset_dir)
    if not curves:
        raise ValueError(f"dataset {dataset_dir}: no measured curves (hill-rig-curve/1) found")
    # a mixed dataset: its trials are observations of the same fit (groups by load/length merge)
    from ..io import read_dataset
    trials = []
    if read_dataset(dataset_dir):
        from .data import load_dataset
        trials = load_dataset(dataset_dir, windows, noise_from_data=noise_from_data)
    observations = list(curves) + list(trials)
    free_names = list(DEFAULT_FREE if free is None else free)
    for n in free_names:
        if n not in BASE_PARAMETERS:
            raise ValueError(f"free parameter {n!r} is unknown; allowed: {', '.join(BASE_PARAMETERS)}")
    # None (the lab's command line without --no-nuisance) means the curves' default: off
    nopts = api._nuisance_options("off" if nuisance is None else nuisance)
    base_free = free_specs(free_names) + [p for p in nopts.free_specs(config) if p.name not in free_names]
    file_spec = base_spec(config)
    say = progress if callable(progress) else (lambda m: None)
    from ._blas import single_threaded_blas
    with single_threaded_blas(), Predictor(observations, workers=workers) as pr:
        prob = FitProblem(pr, file_spec, base_free, label="base fit (curves)", nuisance=nopts)
        say(f"lab on curves: {len(curves)} curves, {len(trials)} trials, {len(base_free)} parameters")
        base = fit(prob, max_nfev=opts["base_nfev"])
        rk = rank(pr, base, file_spec, base_free, top=opts["top"], screen_nfev=opts["screen_nfev"],
                  refine_nfev=opts["refine_nfev"], penalty=penalty, loo_iter=opts["loo_iter"])
        vd = judge(rk, tolerance)
        base_c = rk.candidates[NONE]
        best = vd.best_candidate if vd.best_candidate in MECHANISMS else None
        best_c = rk.candidates[best] if best else None
        if best_c is not None and best_c.fine is None:
            best_c.fine = refine(pr, best_c, base_free, max_nfev=opts["refine_nfev"])
            best_c.loo = loo_refit(best_c.fine, file_spec, n_iter=opts["loo_iter"])
            best_c.stage = "refined"
        held_base = _held_out_errors(curves, pr, base_c.loo)
        held_best = _held_out_errors(curves, pr, best_c.loo) if best_c else {}
        # every candidate with real leave-one-out refits (the paper's mechanism among them when
        # it was refined): held-out RMS per figure
        held_by_candidate = {name: _held_out_errors(curves, pr, c.loo) for name, c in rk.candidates.items()
                             if c.loo is not None and getattr(c.loo, "refit", False)}
        base_fit = base_c.fine or base
        n_sims = pr.n_simulations
    ranking = [{"cause": name, "score": api._num(c.score), "stage": c.stage, "n_parameters": c.n_params,
                "held_out_cost_per_sample": api._num(c.loo.score_over(c.loo.score_groups) if c.loo else None),
                "in_sample_cost_per_sample": api._num(c.best_fit.cost_per_sample if c.best_fit else None),
                "parameters": ({p.spec.name: api._num(c.best_fit.values.get(p.spec.name))
                                for p in MECHANISMS[name].parameters} if name in MECHANISMS and c.best_fit else {})}
               for name, c in ((n, rk.candidates[n]) for n in rk.order)]
    per_curve = {}
    for c in curves:
        b, e = held_base.get(c.name), held_best.get(c.name)
        per_curve[c.name] = {"observable": c.observable, "label": c.label,
                             "unit": "N" if c.observable == "force_time" else "m/s",
                             "noise_sd": c.sigma, "noise_sd_check": c.sigma_check,
                             "held_out_rmse_base": b, "held_out_rmse_best": e,
                             "gain": (b / e) if b and e else None}
    # what the starting point (the parameter file with force-dependent serial damping: for
    # config/table2.yaml the paper's final model), the fitted base model and the best candidate
    # get wrong, per curve in numbers (the measured story's statements)
    from ..measured_story import evaluate, paper_model_discrepancies
    from ..model import Extensions, Variant
    from .mechanisms import ModelSpec
    data_f = {c.name: curve_features(c) for c in curves}
    stated = {}
    for key, spec in (("parameter_file_serial_damping_force_dependent",
                       ModelSpec(config, Variant.SERIAL_DAMPING_FORCE_DEPENDENT, Extensions())),
                      ("base_fit", base_fit.spec), ("best_fit", best_c.fine.spec if best_c else None)):
        if spec is not None:
            rows, lines = paper_model_discrepancies(curves, data_f, evaluate(curves, spec))
            stated[key] = {"findings": lines, "discrepancies": rows}
    last = vd.notes[-1] if vd.notes else ""
    findings = [last if last.startswith(vd.cause) else f"verdict: {vd.cause}"]
    held_rms = {}
    for name, errs in held_by_candidate.items():
        held_rms[name] = {}
        for obs in OBSERVABLES_LAB:
            v = [errs[c.name] for c in curves if c.observable == obs and errs.get(c.name) is not None]
            held_rms[name][obs] = float(np.sqrt(np.mean(np.square(v)))) if v else None
    words = {"velocity_time": ("concentric velocity", 1e3, "mm/s"),
             "force_velocity": ("quick-release velocity at force", 1e3, "mm/s"),
             "force_time": ("isometric force", 1.0, "N")}
    for obs in OBSERVABLES_LAB:
        word, scale, unit = words[obs]
        parts = [f"{scale * v[obs]:.3g} {unit} ({'standard Hill model' if n == NONE else n})"
                 for n, v in held_rms.items() if v.get(obs) is not None]
        if parts:
            findings.append(f"held-out RMS error, {word} (each group predicted from the others' fit): "
                            + ", ".join(parts))
    for key, who in (("parameter_file_serial_damping_force_dependent",
                      "parameter file + force-dependent serial damping"), ("base_fit", "fitted standard Hill model")):
        if key in stated:
            findings += [f"{who}, {ln}" for ln in stated[key]["findings"]]
    def pooled(errs, obs):
        v = [errs[c.name] for c in curves if c.observable in obs and errs.get(c.name) is not None]
        return float(np.sqrt(np.mean(np.square(v)))) if v else None
    vel = ("velocity_time", "force_velocity")
    gain = None if best_c is None else {
        "held_out": "leave-one-group-out refits (one load: its concentric and quick-release curves; or one "
                    "isometric length), best candidate " + str(best),
        "velocity_rmse_base_m_per_s": pooled(held_base, vel), "velocity_rmse_extended_m_per_s": pooled(held_best, vel),
        "force_rmse_base_N": pooled(held_base, ("force_time",)),
        "force_rmse_extended_N": pooled(held_best, ("force_time",)),
        "velocity_noise_m_per_s": None, "force_noise_N": None, "feature_errors": {},
        "per_trial": {n: {"base": c["held_out_rmse_base"], "extended": c["held_out_rmse_best"], "unit": c["unit"]}
                      for n, c in per_curve.items()}}
    result = {
        "format": api.RESULT_FORMAT, "dataset": str(dataset_dir), "parameter_file": str(config.source),
        "n_trials": len(trials), "n_curves": len(curves),
        "cause": vd.cause, "unexplained": vd.cause == "unexplained", "best_candidate": vd.best_candidate,
        "explained_fraction": api._num(vd.explained_fraction),
        "explained_fraction_in_sample": api._num(vd.explained_fraction_in_sample),
        "best_scored": rk.winner, "ranking": ranking,
        "margin": float(rk.margin) if math.isfinite(rk.margin) else 0.0,
        "margin_groups_fraction": api._num(rk.margin_groups),
        "penalty_per_parameter": api._num(rk.penalty_per_param),
        "goodness_of_fit": api._clean(vd.goodness) if hasattr(api, "_clean") else None,
        "findings": findings, "notes": rk.notes + vd.notes,
        "gain": gain,
        "stated": stated,
        "curves": per_curve,
        "held_out_rms_by_figure": held_rms,
        "base_fit": {"cost_per_sample": api._num(base_fit.cost_per_sample),
                     "parameters": {n: e.as_dict() for n, e in base_fit.estimates.items()}},
        "best_fit": (None if best_c is None else
                     {"mechanism": best, "cost_per_sample": api._num(best_c.fine.cost_per_sample),
                      "parameters": {n: e.as_dict() for n, e in best_c.fine.estimates.items()}}),
        "causes_known": list(mechanism_names()) + ["unexplained"],
        "timing": {"seconds": round(_time.perf_counter() - t0, 2), "simulations": n_sims},
    }
    result = _finite(result)
    if json_path is not None:
        p = _Path(json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(_json.dumps(result, indent=2) + "\n")
        os.replace(tmp, p)
    result["_specs"] = {"base_fit": base_fit.spec, "extended_fit": best_c.fine.spec if best_c else None}
    if report_dir is not None:
        _curve_report(report_dir, result, curves)
    if keep:
        result["_internals"] = {"curves": curves, "trials": trials, "ranking": rk, "verdict": vd}
    return result


def _curve_report(report_dir, result: dict, curves) -> None:
    """report.md and Fig. 5/6/7-like overlays: measured curves, fitted base, best candidate."""
    from pathlib import Path as _Path
    from ..measured_story import evaluate, figures
    d = _Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    models, labels = {}, {}
    for key, label in (("base_fit", "fitted standard Hill model"),
                       ("extended_fit", f"fitted + {result.get('best_candidate')}")):
        spec = result["_specs"].get(key)
        if spec is not None:
            models[key], labels[key] = evaluate(curves, spec), label
    paths = figures(d, curves, models, labels, fig11=False)
    lines = [f"# Model lab on {result['n_curves']} measured curves ({result['n_trials']} trials)", "",
             f"verdict: **{result['cause']}** (best candidate {result['best_candidate']}, explained fraction "
             f"{result['explained_fraction']})", ""]
    lines += [f"- {x}" for x in result["findings"]] + [""] + [f"- note: {x}" for x in result["notes"]]
    lines += ["", "| curve | noise SD | held-out RMS, standard Hill | held-out RMS, best candidate | unit |",
              "|---|---|---|---|---|"]
    for n, c in result["curves"].items():
        f = lambda v: "n/a" if v is None else f"{v:.3g}"   # noqa: E731
        lines.append(f"| {n} | {f(c['noise_sd'])} | {f(c['held_out_rmse_base'])} | {f(c['held_out_rmse_best'])} "
                     f"| {c['unit']} |")
    lines += [""] + [f"![{p.stem}]({p.name})" for p in paths]
    (d / "report.md").write_text("\n".join(lines) + "\n")
