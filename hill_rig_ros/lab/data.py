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
  acceleration (``hill_rig_ros.analysis.smoothing``), and the transducer force
  (isometric mode);
- the noise levels: estimated from the data per channel (``noise``), with the
  instrument metadata's SD (encoder quantisation r/sqrt(12); transducer noise (+) ADC
  step/sqrt(12)) as a floor;
- the analysis window and the residual samples used by the fit;
- the group used for leave-one-out: one load (concentric and quick release of that load
  together) or one isometric length.

Each ``LabTrial`` is an observation of the lab's fit (``observation.Observation``: what
the fit, the noise bookkeeping and the leave-one-group-out folds use of it); measured
curves (``curves_observation.LabCurve``) are the other kind, and a dataset may hold both.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..checks import check_number, value_text
from ..io import read_dataset
from ..model import Mode, TrialPlan

__all__ = ["Condition", "ConditionFields", "LabTrial", "Windows", "load_dataset", "lab_trials", "smooth_position", "SMOOTHER"]


@dataclass(frozen=True)
class Windows:
    """Analysis windows (s) and residual strides (samples).

    ``concentric_s``: from the trial start (stimulation onset in the paper's protocol)
    to this time; ``quick_release_s``: from release to release + this; isometric: the
    record from its start to ``isometric_after_stim_s`` after the stimulation ends,
    every ``isometric_stride``-th sample (force noise is white, so thinning loses only
    statistical weight). The relaxation after the stimulation is fitted data (issue 18):
    it is the only part of a record that shows the fall of activation (Eq. 1: time
    constant tau_q / beta_q, where the rise shows tau_q alone), and the paper finds the
    model's fall times wrong there (Sect. 3.2.1). 0.3 s covers the fall to a few % of the
    plateau for fall times up to 0.1 s (measured 55-90 ms, Table 2 model 90-300 ms, Fig. 6);
    the window ends with the record where that is shorter. 0 leaves the relaxation out.
    """
    concentric_s: float = 0.5
    quick_release_s: float = 0.4
    isometric_after_stim_s: float = 0.3
    isometric_stride: int = 2
    position_stride: int = 1

    def __post_init__(self):
        for name in ("concentric_s", "quick_release_s"):
            check_number(f"windows.{name}", getattr(self, name), unit="s", lo=0.05, hi=5.0)
        check_number("windows.isometric_after_stim_s", self.isometric_after_stim_s, unit="s", lo=0.0, hi=10.0)
        for name in ("isometric_stride", "position_stride"):
            check_number(f"windows.{name}", getattr(self, name), unit="samples", lo=1, hi=100, integer=True)


@dataclass(frozen=True)
class Condition:
    """What determines a trial's model prediction (SI units): the one definition of a
    trial's condition in the lab (``LabTrial.condition``; ``simulate`` simulates each
    distinct condition once). ``duration_s`` is the length the model must simulate to
    cover the analysis window, not the record length."""
    mode: Mode
    load_kg: float | None
    length_m: float
    stim_on_s: float
    stim_duration_s: float
    stim_level: float
    release_s: float | None
    duration_s: float
    transducer_compliance_m_per_N: float | None
    repeat: int = 0     # the k-th repeat of a quick release (simulated per trial, simulate.conditions_of)

    def __post_init__(self):
        object.__setattr__(self, "mode", Mode(self.mode))

    @property
    def plan(self) -> TrialPlan:
        return TrialPlan(self.stim_on_s, self.stim_duration_s,
                         self.release_s if self.mode is Mode.QUICK_RELEASE else None,
                         self.duration_s, self.stim_level)


class ConditionFields:
    """The fields of an observation's ``condition``, read-only (one definition: ``Condition``)."""
    mode = property(lambda self: self.condition.mode)
    load_kg = property(lambda self: self.condition.load_kg)
    length_m = property(lambda self: self.condition.length_m)
    stim_on_s = property(lambda self: self.condition.stim_on_s)
    stim_duration_s = property(lambda self: self.condition.stim_duration_s)
    stim_level = property(lambda self: self.condition.stim_level)
    release_s = property(lambda self: self.condition.release_s)
    transducer_compliance_m_per_N = property(lambda self: self.condition.transducer_compliance_m_per_N)


@dataclass
class LabTrial(ConditionFields):
    """One measured trial as the lab uses it (SI units; velocity + when the load rises).

    An *observation* of the fit (see the module docstring): ``condition`` says what to
    simulate, ``channel`` which noise it carries, ``model_minus_data`` compares a
    prediction with the measurement at ``residual_index``.
    """
    name: str
    condition: Condition
    record_duration_s: float
    time_s: np.ndarray
    stim: np.ndarray
    sample_rate_hz: float
    position_m: np.ndarray | None = None
    velocity_m_per_s: np.ndarray | None = None
    acceleration_m_per_s2: np.ndarray | None = None
    force_N: np.ndarray | None = None
    sigma_position_m: float = float("nan")     # noise SD used by the fit (set by the lab)
    sigma_force_N: float = float("nan")
    sigma_velocity_m_per_s: float = float("nan")
    noise_floor: float = float("nan")          # the instrument metadata's noise SD (a floor)
    encoder_resolution_m: float = 5e-6
    window: tuple[float, float] = (0.0, 0.0)
    residual_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    smoothing: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return self.record_duration_s

    @property
    def group(self) -> str:
        """Leave-one-out group: one load (both modes) or one isometric length."""
        if self.mode is Mode.ISOMETRIC:
            return f"length {self.length_m * 1e3:.2f} mm"
        return f"load {self.load_kg * 1e3:.0f} g"

    @property
    def label(self) -> str:
        if self.mode is Mode.ISOMETRIC:
            return f"isometric {self.length_m * 1e3:.2f} mm"
        return f"{self.mode.value} {self.load_kg * 1e3:.0f} g"

    @property
    def channel(self) -> str:
        """Noise channel of the fitted signal: 'force' (transducer) or 'position' (encoder)."""
        return "force" if self.mode is Mode.ISOMETRIC else "position"

    @property
    def figure(self) -> str:
        """Where its held-out error is pooled: "concentric velocity", "quick_release
        velocity" or "isometric force"."""
        return "isometric force" if self.mode is Mode.ISOMETRIC else f"{self.mode.value} velocity"

    @property
    def figure_unit(self) -> str:
        return "N" if self.mode is Mode.ISOMETRIC else "m/s"

    @property
    def measured(self) -> np.ndarray:
        """The measured signal the fit compares: force (isometric) or position."""
        return self.force_N if self.mode is Mode.ISOMETRIC else self.position_m

    @property
    def sigma(self) -> float:
        return self.sigma_force_N if self.mode is Mode.ISOMETRIC else self.sigma_position_m

    @sigma.setter
    def sigma(self, value: float) -> None:
        if self.mode is Mode.ISOMETRIC:
            self.sigma_force_N = float(value)
        else:
            self.sigma_position_m = float(value)

    @property
    def n_residuals(self) -> int:
        return int(self.residual_index.size)

    @property
    def prediction_samples(self) -> np.ndarray:
        """The samples of the measured channel that ``model_minus_data`` reads."""
        return self.residual_index

    def model_minus_data(self, pred) -> np.ndarray:
        """Model minus measurement at the residual samples (channel units: N or m)."""
        model = pred.measured(self.mode)
        idx = self.residual_index
        return model[np.minimum(idx, model.size - 1)] - self.measured[idx]

    @property
    def motion_start_s(self) -> float:
        """Instant from which the load may move: stimulation onset or release."""
        return self.release_s if self.mode is Mode.QUICK_RELEASE else self.stim_on_s

    @property
    def fits_relaxation(self) -> bool:
        """True for an isometric trial whose fitted samples reach past the stimulation's
        end: its relaxation is fitted data (the fall of activation, ``beta_q``)."""
        if self.mode is not Mode.ISOMETRIC or self.residual_index.size == 0:
            return False
        return float(self.residual_index[-1]) / self.sample_rate_hz > self.stim_on_s + self.stim_duration_s + 0.02

    @property
    def rest_index(self) -> np.ndarray:
        """Samples at which the measured signal is at rest whatever the model: before the
        stimulation (isometric force, concentric position) or before the release (quick
        release position; the load is held), minus 2 samples of margin."""
        k = int(math.floor(self.motion_start_s * self.sample_rate_hz)) - 2
        return np.arange(max(k, 0))


# ---- smoothing ----------------------------------------------------------------------
SMOOTHER = "hill_rig_ros.analysis.smoothing.smooth_encoder"


def smooth_position(position_m: np.ndarray, sample_rate_hz: float, resolution_m: float,
                    start_index: int = 0, onset_s: float | None = None,
                    lam: float | None = None, extra_noise_sd_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, dict]:
    """Velocity (m/s) and acceleration (m/s^2) of an encoder position record.

    The offline smoother of ``hill_rig_ros.analysis.smoothing`` (penalised spline,
    adaptive smoothing from the noise SD: quantisation SD in quadrature with
    ``extra_noise_sd_m``, onset located between samples) runs on the record from
    ``start_index`` (stimulation onset or release: the load provably rests before);
    ``onset_s`` passes a known onset (the release instant), ``lam`` a fixed smoothing.
    Samples before ``start_index`` are zero. Returns (velocity, acceleration, info) with
    info = {"method", "lam", "onset_s"}. A record the smoother refuses raises (its
    error names the problem); there is no silent fallback.
    """
    from ..analysis.smoothing import smooth_encoder
    x = np.asarray(position_m, dtype=float)
    v = np.zeros_like(x)
    a = np.zeros_like(x)
    seg = x[start_index:]
    info = {"method": "none", "lam": None, "onset_s": None}
    if seg.size < 8:
        return v, a, info
    t0 = start_index / sample_rate_hz
    kw = {}
    if onset_s is not None:
        kw["onset_s"] = float(onset_s)
    if lam is not None:
        kw["lam"] = float(lam)
    if extra_noise_sd_m > 0:
        # noise beyond quantisation: runs of equal readings inside the motion are not
        # rest, and the smoother's onset search between samples failed on such records
        # (a Cholesky factor not positive definite): onsets at the last rest sample
        kw.update(extra_noise_sd_m=float(extra_noise_sd_m), locate_onset=False, min_rest_samples=25)
    out = smooth_encoder(seg, sample_rate_hz, resolution_m, t0_s=t0, **kw)
    vs, as_ = np.asarray(out.velocity_m_per_s, float), np.asarray(out.acceleration_m_per_s2, float)
    segs = list(getattr(out, "segments", ()))
    first = segs[0] if segs else None
    info = {"method": SMOOTHER + (f" ({getattr(first, 'method', '')})" if first is not None else ""),
            "lam": getattr(first, "lam", None), "onset_s": getattr(first, "onset_s", None)}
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
        raise ValueError(f"trial {tr.name!r}: stim_on_s = {value_text(meta['stim_on_s'])} in the metadata "
                         f"but the stimulation column starts at {value_text(t_on)} s")
    return t_on, t_off - t_on, level


def load_dataset(directory: str | Path, windows: Windows | None = None,
                 g_m_per_s2: float = 9.81, noise_from_data: bool = True) -> list[LabTrial]:
    """Read a dataset directory into LabTrials (no simulation block, no true states).

    Noise SDs: each channel's SD is estimated from the data themselves
    (``noise.channel_noise``: the larger of the white-noise SD from 4th differences and
    the SD of the samples at rest, each pooled over the channel's trials), with the
    instrument metadata's SD (quantisation r/sqrt(12); transducer noise (+) ADC
    step/sqrt(12)) as a floor. ``noise_from_data=False`` uses the metadata alone.
    """
    raw = read_dataset(directory)  # hides "simulation" and the state columns by default
    if not raw:
        raise ValueError(f"dataset {directory}: no complete trials (NAME.csv + NAME.json) found")
    return lab_trials(raw, windows, g_m_per_s2, noise_from_data)


def lab_trials(raw, windows: Windows | None = None, g_m_per_s2: float = 9.81,
               noise_from_data: bool = True) -> list[LabTrial]:
    """LabTrials of ``io`` trials read without their simulation block and true states
    (``load_dataset``'s noise and windows)."""
    from .noise import channel_noise
    windows = windows or Windows()
    out = []
    for tr in raw:
        if tr.simulation is not None or tr.states:  # pragma: no cover - reader guarantees it
            raise RuntimeError("the model lab must not see the simulation block or true states")
        fs = float(tr.sample_rate_hz)
        on, dur, level = _protocol_from_trial(tr)
        ft = tr.meta["force_transducer"]
        res_m = tr.resolution_m
        mode = Mode(tr.mode)
        release = tr.release_time_s
        if mode is Mode.QUICK_RELEASE and release is None:
            raise ValueError(f"trial {tr.name!r}: quick_release without release_time_s")
        t_end = float(np.asarray(tr.time_s)[-1])
        if mode is Mode.ISOMETRIC:
            window = (0.0, min(t_end, on + dur + windows.isometric_after_stim_s))
        elif mode is Mode.CONCENTRIC:
            window = (on, min(t_end, on + windows.concentric_s))
        else:
            window = (release, min(t_end, release + windows.quick_release_s))
        sim_dur = round(min(tr.duration_s, window[1] + 2.0 / fs), 6)
        cond = Condition(mode, None if tr.load_kg is None else round(float(tr.load_kg), 9),
                         round(float(tr.mtc_length_m), 9), round(on, 6), round(dur, 6), round(level, 9),
                         None if release is None else round(float(release), 6), sim_dur,
                         float(ft["compliance_m_per_N"]))
        lt = LabTrial(name=tr.name, condition=cond, record_duration_s=float(tr.duration_s),
                      time_s=np.asarray(tr.time_s, float), stim=np.asarray(tr.stim, float),
                      sample_rate_hz=fs, encoder_resolution_m=res_m, window=window)
        if mode is Mode.ISOMETRIC:
            f = tr.force_N
            if f is None or np.isnan(f).all():
                raise ValueError(f"trial {tr.name!r}: isometric trial without force readings")
            lt.force_N = np.asarray(f, float)
            lt.noise_floor = math.sqrt(ft["noise_sd_N"] ** 2 + ft["resolution_N"] ** 2 / 12.0)
            idx = np.arange(0, int(round(window[1] * fs)) + 1, windows.isometric_stride)
            lt.residual_index = idx[~np.isnan(lt.force_N[idx])]
        else:
            lt.position_m = tr.position_m.astype(float)
            lt.noise_floor = res_m / math.sqrt(12.0)
            k0 = int(round(window[0] * fs))
            k1 = int(round(window[1] * fs))
            lt.residual_index = np.arange(k0, k1 + 1, windows.position_stride)
        lt.sigma = lt.noise_floor
        out.append(lt)
    if noise_from_data:
        for ch, est in channel_noise(out).items():
            for lt in out:
                if lt.channel == ch:
                    lt.sigma = max(lt.noise_floor, est.sd)
    for lt in out:
        if lt.mode is not Mode.ISOMETRIC:
            extra = math.sqrt(max(lt.sigma ** 2 - lt.noise_floor ** 2, 0.0))
            start = int(round(lt.motion_start_s * lt.sample_rate_hz))
            lt.velocity_m_per_s, lt.acceleration_m_per_s2, lt.smoothing = smooth_position(
                lt.position_m, lt.sample_rate_hz, lt.encoder_resolution_m, start_index=start,
                onset_s=lt.release_s if lt.mode is Mode.QUICK_RELEASE else None, extra_noise_sd_m=extra)
            # velocity noise of the smoother, for feature SDs
            lt.sigma_velocity_m_per_s = _velocity_noise(lt, extra)
    return out


def _velocity_noise(lt: LabTrial, extra_noise_sd_m: float = 0.0) -> float:
    """Smoothed-velocity noise SD (m/s): white noise of the position noise SD pushed
    through the same smoother (seeded, mid-record SD)."""
    from ..analysis.smoothing import smooth_encoder
    n = int(lt.residual_index[-1] - lt.residual_index[0]) + 1
    if n < 50:
        return float("nan")
    rng = np.random.default_rng(12345)
    noise = rng.normal(0.0, lt.sigma_position_m, n)
    v = np.asarray(smooth_encoder(noise, lt.sample_rate_hz, lt.encoder_resolution_m, start="free",
                                  extra_noise_sd_m=extra_noise_sd_m).velocity_m_per_s)
    m = n // 10
    return float(np.std(v[m:n - m]))
