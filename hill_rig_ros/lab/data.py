"""The model lab's view of a dataset: what was measured, nothing else.

A dataset is a directory in the recording format (docs/recording-format.md). The lab
reads it with ``hill_rig_ros.io.read_dataset`` *without* the ``"simulation"`` block and
without the true-state columns (the reader drops both by default; the lab never asks for
them), so it sees exactly what a real rig records: time, stimulation, encoder counts,
transducer force, and the metadata of the protocol and the instruments.

From each trial it derives
- the protocol (stimulation onset, duration, level, release instant) from the metadata,
  checked against the stimulation column;
- the measured signals: encoder position (m, + up), its smoothed velocity and
  acceleration (``hill_rig_ros.analysis.smoothing`` when available), the force from
  m (g + a) while the load moves, and the transducer force (isometric mode);
- the noise levels from the instrument metadata: encoder quantisation r/sqrt(12), and
  transducer noise (+) ADC step/sqrt(12);
- the analysis window and the residual samples used by the fit;
- the group used for leave-one-out: one load (concentric and quick release of that load
  together) or one isometric length.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import read_dataset

__all__ = ["LabTrial", "Windows", "load_dataset", "smooth_position", "SMOOTHER"]


@dataclass(frozen=True)
class Windows:
    """Analysis windows (s) and residual strides (samples).

    ``concentric_s``: from the trial start (stimulation onset in the paper's protocol)
    to this time; ``quick_release_s``: from release to release + this; isometric: the
    record from its start to ``isometric_after_stim_s`` after the stimulation ends,
    every ``isometric_stride``-th sample (force noise is white, so thinning loses only
    statistical weight). The relaxation after the stimulation is left out by default:
    it is eccentric, where the damped variants extrapolate their concentric branch
    (Sect. 2.2.3) and the undamped one follows van Soest & Bobbert, and where the paper
    itself finds the model's fall times wrong (Sect. 3.2.1), so it would decide between
    mechanisms on a region none of them claims to describe.
    """
    concentric_s: float = 0.5
    quick_release_s: float = 0.4
    isometric_after_stim_s: float = 0.0
    isometric_stride: int = 2
    position_stride: int = 1

    def __post_init__(self):
        for name in ("concentric_s", "quick_release_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.05 <= v <= 5.0):
                raise ValueError(f"windows.{name} = {v!r}; allowed: 0.05 <= {name} <= 5 (s)")
        v = self.isometric_after_stim_s
        if not (math.isfinite(v) and 0.0 <= v <= 10.0):
            raise ValueError(f"windows.isometric_after_stim_s = {v!r}; allowed: 0 <= isometric_after_stim_s <= 10 (s)")
        for name in ("isometric_stride", "position_stride"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 100):
                raise ValueError(f"windows.{name} = {v!r}; allowed: integer 1..100 (samples)")


@dataclass
class LabTrial:
    """One measured trial as the lab uses it (SI units; velocity + when the load rises)."""
    name: str
    mode: str
    load_kg: float | None
    length_m: float
    stim_on_s: float
    stim_duration_s: float
    stim_level: float
    release_s: float | None
    duration_s: float
    time_s: np.ndarray
    stim: np.ndarray
    sample_rate_hz: float
    position_m: np.ndarray | None = None
    velocity_m_per_s: np.ndarray | None = None
    acceleration_m_per_s2: np.ndarray | None = None
    force_N: np.ndarray | None = None
    sigma_position_m: float = float("nan")
    sigma_force_N: float = float("nan")
    sigma_velocity_m_per_s: float = float("nan")
    transducer_compliance_m_per_N: float | None = None
    encoder_resolution_m: float = 5e-6
    window: tuple[float, float] = (0.0, 0.0)
    residual_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    smoothing: dict = field(default_factory=dict)

    @property
    def group(self) -> str:
        """Leave-one-out group: one load (both modes) or one isometric length."""
        if self.mode == "isometric":
            return f"length {self.length_m * 1e3:.2f} mm"
        return f"load {self.load_kg * 1e3:.0f} g"

    @property
    def label(self) -> str:
        if self.mode == "isometric":
            return f"isometric {self.length_m * 1e3:.2f} mm"
        return f"{self.mode} {self.load_kg * 1e3:.0f} g"

    @property
    def measured(self) -> np.ndarray:
        """The measured signal the fit compares: force (isometric) or position."""
        return self.force_N if self.mode == "isometric" else self.position_m

    @property
    def sigma(self) -> float:
        return self.sigma_force_N if self.mode == "isometric" else self.sigma_position_m

    @property
    def motion_start_s(self) -> float:
        """Instant from which the load may move: stimulation onset or release."""
        return self.release_s if self.mode == "quick_release" else self.stim_on_s

    @property
    def sim_duration_s(self) -> float:
        """Record length the model must simulate to cover the window (s)."""
        return min(self.duration_s, self.window[1] + 2.0 / self.sample_rate_hz)


# ---- smoothing ----------------------------------------------------------------------
def _savgol_fallback(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Quintic Savitzky-Golay, 41 samples (passband >> 30 Hz): used only when the
    analysis package is missing or fails on a record."""
    from scipy.signal import savgol_filter
    w = 41 if x.size >= 41 else max(7, (x.size // 2) * 2 - 1)
    if x.size < w:
        return np.gradient(x) * fs, np.zeros_like(x)
    v = savgol_filter(x, w, 5, deriv=1, delta=1.0 / fs, mode="interp")
    a = savgol_filter(x, w, 5, deriv=2, delta=1.0 / fs, mode="interp")
    return v, a


SMOOTHER = "hill_rig_ros.analysis.smoothing.smooth_encoder"


def smooth_position(position_m: np.ndarray, sample_rate_hz: float, resolution_m: float,
                    start_index: int = 0, onset_s: float | None = None,
                    lam: float | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Velocity (m/s) and acceleration (m/s^2) of an encoder position record.

    The offline smoother of ``hill_rig_ros.analysis.smoothing`` (penalised spline, lam
    by UBRE from the quantisation SD, onset located between samples) runs on the record
    from ``start_index`` (stimulation onset or release: the load provably rests before);
    ``onset_s`` passes a known onset (the release instant), ``lam`` a fixed smoothing.
    Samples before ``start_index`` are zero. Returns (velocity, acceleration, info) with
    info = {"method", "lam", "onset_s"}; the method is a quintic Savitzky-Golay filter
    when the analysis package is missing or fails on the record (info says so).
    """
    x = np.asarray(position_m, dtype=float)
    v = np.zeros_like(x)
    a = np.zeros_like(x)
    seg = x[start_index:]
    info = {"method": "none", "lam": None, "onset_s": None}
    if seg.size < 8:
        return v, a, info
    t0 = start_index / sample_rate_hz
    try:
        from ..analysis.smoothing import smooth_encoder
        kw = {}
        if onset_s is not None:
            kw["onset_s"] = float(onset_s)
        if lam is not None:
            kw["lam"] = float(lam)
        out = smooth_encoder(seg, sample_rate_hz, resolution_m, t0_s=t0, **kw)
        vs, as_ = np.asarray(out.velocity_m_per_s, float), np.asarray(out.acceleration_m_per_s2, float)
        segs = list(getattr(out, "segments", ()))
        first = segs[0] if segs else None
        info = {"method": SMOOTHER + (f" ({getattr(first, 'method', '')})" if first is not None else ""),
                "lam": getattr(first, "lam", None), "onset_s": getattr(first, "onset_s", None)}
    except Exception as exc:  # noqa: BLE001 - ImportError, or a record the spline cannot take
        vs, as_ = _savgol_fallback(seg, sample_rate_hz)
        info = {"method": f"savgol-fallback ({type(exc).__name__}: {exc})", "lam": None, "onset_s": None}
    v[start_index:] = vs
    a[start_index:] = as_
    return v, a, info


# ---- reading ----------------------------------------------------------------------------
def _protocol_from_trial(tr) -> tuple[float, float, float]:
    """(stim_on_s, stim_duration_s, stim_level) from the stimulation column, checked
    against the metadata when present (the column is what was applied)."""
    t = tr.time_s
    s = tr.stim
    dt = 1.0 / tr.sample_rate_hz
    on = np.flatnonzero(s > 0)
    if on.size == 0:
        raise ValueError(f"trial {tr.name!r}: stimulation column is zero throughout; the lab "
                         "needs stimulated trials")
    t_on = float(t[on[0]])
    t_off = float(t[on[-1]]) + dt
    level = float(np.max(s))
    meta = tr.meta
    if meta.get("stim_on_s") is not None and abs(meta["stim_on_s"] - t_on) > 1.5 * dt:
        raise ValueError(f"trial {tr.name!r}: stim_on_s = {meta['stim_on_s']!r} in the metadata "
                         f"but the stimulation column starts at {t_on!r} s")
    return t_on, t_off - t_on, level


def load_dataset(directory: str | Path, windows: Windows | None = None,
                 g_m_per_s2: float = 9.81) -> list[LabTrial]:
    """Read a dataset directory into LabTrials (no simulation block, no true states)."""
    windows = windows or Windows()
    raw = read_dataset(directory)  # hides "simulation" and the state columns by default
    if not raw:
        raise ValueError(f"dataset {directory}: no complete trials (NAME.csv + NAME.json) found")
    out = []
    for tr in raw:
        if tr.simulation is not None or tr.states:  # pragma: no cover - reader guarantees it
            raise RuntimeError("the model lab must not see the simulation block or true states")
        fs = float(tr.sample_rate_hz)
        on, dur, level = _protocol_from_trial(tr)
        ft = tr.meta["force_transducer"]
        res_m = tr.resolution_m
        lt = LabTrial(
            name=tr.name, mode=tr.mode, load_kg=tr.load_kg, length_m=float(tr.mtc_length_m),
            stim_on_s=on, stim_duration_s=dur, stim_level=level,
            release_s=tr.release_time_s, duration_s=tr.duration_s,
            time_s=np.asarray(tr.time_s, float), stim=np.asarray(tr.stim, float),
            sample_rate_hz=fs, encoder_resolution_m=res_m,
            transducer_compliance_m_per_N=float(ft["compliance_m_per_N"]))
        if tr.mode == "isometric":
            f = tr.force_N
            if f is None or np.isnan(f).all():
                raise ValueError(f"trial {tr.name!r}: isometric trial without force readings")
            lt.force_N = np.asarray(f, float)
            lt.sigma_force_N = math.sqrt(ft["noise_sd_N"] ** 2 + ft["resolution_N"] ** 2 / 12.0)
            t1 = min(float(lt.time_s[-1]), lt.stim_on_s + lt.stim_duration_s + windows.isometric_after_stim_s)
            lt.window = (0.0, t1)
            idx = np.arange(0, int(round(t1 * fs)) + 1, windows.isometric_stride)
            lt.residual_index = idx[~np.isnan(lt.force_N[idx])]
        else:
            lt.position_m = tr.position_m.astype(float)
            lt.sigma_position_m = res_m / math.sqrt(12.0)
            start = int(round(lt.motion_start_s * fs))
            lt.velocity_m_per_s, lt.acceleration_m_per_s2, lt.smoothing = smooth_position(
                lt.position_m, fs, res_m, start_index=start,
                onset_s=lt.release_s if tr.mode == "quick_release" else None)
            if tr.mode == "concentric":
                t1 = lt.stim_on_s + windows.concentric_s
            else:
                if lt.release_s is None:
                    raise ValueError(f"trial {tr.name!r}: quick_release without release_time_s")
                t1 = lt.release_s + windows.quick_release_s
            t1 = min(t1, float(lt.time_s[-1]))
            lt.window = (lt.motion_start_s, t1)
            k0 = int(round(lt.window[0] * fs))
            k1 = int(round(t1 * fs))
            lt.residual_index = np.arange(k0, k1 + 1, windows.position_stride)
            # velocity noise of the smoother, for feature SDs
            lt.sigma_velocity_m_per_s = _velocity_noise(lt)
        out.append(lt)
    return out


def _velocity_noise(lt: LabTrial) -> float:
    """Smoothed-velocity noise SD (m/s): white noise of the encoder's quantisation SD
    pushed through the same smoother (seeded, mid-record SD)."""
    n = int(lt.residual_index[-1] - lt.residual_index[0]) + 1
    if n < 50:
        return float("nan")
    rng = np.random.default_rng(12345)
    noise = rng.normal(0.0, lt.sigma_position_m, n)
    try:
        from ..analysis.smoothing import smooth_encoder
        v = np.asarray(smooth_encoder(noise, lt.sample_rate_hz, lt.encoder_resolution_m,
                                      start="free").velocity_m_per_s)
    except Exception:  # noqa: BLE001 - analysis package missing or failing
        v, _ = _savgol_fallback(noise, lt.sample_rate_hz)
    m = n // 10
    return float(np.std(v[m:n - m]))
