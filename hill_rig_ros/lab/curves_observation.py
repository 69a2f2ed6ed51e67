"""The lab's view of a measured curve (``LabCurve``, an ``observation.Observation``:
condition, group, channel, noise SD, residuals) and the model's same observable at the
curve's abscissae (docs/measured-data.md).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .curves_noise import noise_difference, noise_local_fit
from .data import Condition, ConditionFields

#: Simulated record lengths (s) per observable: concentric covers the latency to lift-off
#: (0.18 s at 1800 g with Table 2) plus the 160 ms shown; quick release the 1 s hold plus
#: 0.25 s (the velocity maximum comes within 0.1 s). Isometric: up to the last fitted point.
CURVE_SIM_S = {"velocity_time": 0.45, "force_velocity": 1.25}


# ---------------------------------------------------------------------------------
# the lab's view of a curve

@dataclass
class LabCurve(ConditionFields):
    """One measured curve as the lab uses it (SI; velocity positive while shortening).
    ``condition`` is what the core simulates for its residuals (isometric: up to the last
    fitted point, the relaxation included); ``record_condition`` covers the whole curve
    (features, figures)."""
    name: str
    observable: str
    condition: Condition
    x: np.ndarray                       # time (s) or, for force_velocity, velocity (m/s)
    y: np.ndarray                       # velocity (m/s) or force (N)
    sigma: float                        # noise SD of y used for the residuals
    sigma_check: float                  # the second estimator (local quadratic fit)
    sigma_source: str
    sigma_curve: float = float("nan")   # this curve's own estimate (noise_difference)
    meta: dict = field(default_factory=dict)
    residual_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    sample_rate_hz: float = 1000.0

    @property
    def duration_s(self) -> float:
        return self.condition.duration_s

    @property
    def group(self) -> str:
        if self.mode == "isometric":
            return f"length {self.length_m * 1e3:.2f} mm"
        return f"load {self.load_kg * 1e3:.0f} g"

    @property
    def label(self) -> str:
        if self.mode == "isometric":
            return f"isometric {self.meta.get('mtc_length_rel', self.length_m / 0.0615):.2f} l_m,0"
        return f"{self.mode.value.replace('_', ' ')} {self.load_kg * 1e3:.0f} g"

    @property
    def record_condition(self) -> Condition:
        """``condition`` over the whole curve (the isometric relaxation included)."""
        if self.observable == "force_time":
            return dataclasses.replace(self.condition, duration_s=round(min(float(self.x.max()) + 0.01, 3.0), 3))
        return self.condition

    @property
    def channel(self) -> str:
        """Noise channel: one per figure (observable), whose curves share the digitizing error."""
        return f"curve {self.observable}"

    @property
    def figure(self) -> str:
        """Where its held-out error is pooled: its figure, as its noise channel."""
        return self.channel

    @property
    def figure_unit(self) -> str:
        return "N" if self.observable == "force_time" else "m/s"

    @property
    def fits_relaxation(self) -> bool:
        """True for an isometric curve whose fitted points reach past the stimulation's end:
        its relaxation is fitted data (the fall of activation, ``beta_q``)."""
        if self.observable != "force_time" or self.residual_index.size == 0:
            return False
        return float(self.x[self.residual_index].max()) > self.stim_on_s + self.stim_duration_s + 0.02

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

    @property
    def prediction_samples(self) -> None:
        """None: ``model_minus_data`` interpolates the whole prediction (velocity, force,
        lift-off)."""
        return None

    def model_minus_data(self, pred) -> np.ndarray:
        """Model minus measurement at the fitted points, in the curve's unit (m/s or N);
        NaN where the model has no value (e.g. lift-off too late for the record)."""
        return model_observable(self, pred, self.abscissa) - self.ordinate


def _fit_rows(observable: str, x: np.ndarray, y: np.ndarray, stim_on: float, stim_dur: float) -> np.ndarray:
    if observable == "force_time":
        return np.arange(x.size)      # onset, plateau and relaxation: the whole record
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
        # simulated: isometric up to the last fitted point, else CURVE_SIM_S
        sim_s = round(min(float(x[rows].max()) + 0.01, 3.0), 3) if obs == "force_time" else CURVE_SIM_S[obs]
        release = c.release_time_s if c.mode == "quick_release" else None
        cond = Condition(c.mode, c.load_kg, round(float(c.mtc_length_m), 9), round(on, 6), round(dur, 6),
                         round(float(st["level"]), 9), None if release is None else round(release, 6),
                         round(sim_s, 6), None)
        out.append(LabCurve(
            name=c.name, observable=obs, condition=cond, x=x, y=y, sigma=float(sigma), sigma_check=float(s_fit),
            sigma_source=source, sigma_curve=float(s_diff), meta=dict(c.meta), residual_index=rows))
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
