"""Noise from the data: each channel's SD, the residuals' autocorrelation and the
effective number of independent residuals (docs/model-lab.md, "Noise").

Estimator of the measurement noise SD (model-free). For a smooth signal plus white
noise, the 4th difference d_k = sum_j (-1)^j C(4, j) x_(k+j) has variance 70 sigma^2
(sum of squared binomial coefficients) from the noise, while the signal's 4th
differences are negligible at 1 kHz (an oscillation of amplitude A at f contributes
A (2 pi f dt)^4: 3e-8 m for 0.13 mm at 20 Hz). The SD is the RMS of the 4th
differences / sqrt(70) after dropping the few beyond 6 robust SDs (1.4826 MAD), where
the signal itself jumps (the acceleration step at a release). Not the MAD itself: for
quantisation-dominated noise (a discrete distribution) 1.4826 MAD over-estimates the SD
by ~30 %, the trimmed RMS is within ~4 % (measured on quantised ramps with 0-3 um
jitter). It is pooled over a channel's trials as the
median of the per-trial estimates weighted by their sample counts. Quantisation of a
slowly moving signal is not white (the reading stays at one count for many samples), so
the metadata's SD (encoder step / sqrt(12), transducer noise (+) ADC step / sqrt(12)) is
the floor: the SD used is max(floor, estimate).

The 4th differences see only the white part of the noise: coloured noise (drift,
vibration, an AR(1) amplifier) and mains hum (50 Hz passes a 4th difference at 1 kHz
with gain 0.0096) are nearly invisible to them, and a fit would then be judged against
too small an SD (measured on null data with AR(1) force noise, phi 0.9, SD 15 mN:
chi^2/N 1.75 > 1.5, "unexplained"). So each channel has a second estimate from the
samples *at rest* (``LabTrial.rest_index``: before the stimulation, or before a quick
release), where the true signal is constant whatever the model: their SD about the
trial's mean, corrected for the variance the mean absorbs under AR(1) correlation
(factor 1 - (1 + rho) / ((1 - rho) n), at least 0.5), pooled over the channel's trials
as a sample-weighted variance (only segments of >= 30 samples). The estimate used is
the larger of the two; where nothing is at rest long enough it is the white one.

Autocorrelation and effective sample size of a residual vector r (one trial, in channel
units): lag-1 autocorrelation rho = sum r_k r_(k+1) / sum r_k^2 and, for an AR(1)
process, N_eff = N (1 - rho) / (1 + rho) (clipped to [1, N]). Where the model is right
the residual is the noise (rho ~ 0, N_eff ~ N); a systematic misfit shows as rho -> 1.
Both go into RESULT.json "goodness_of_fit" per channel, and N_eff scales the
significance tests of the ranking (docs/model-lab.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

__all__ = ["NoiseEstimate", "white_noise_sd", "rest_noise_variance", "channel_noise", "lag1_autocorrelation", "effective_n",
           "ChannelFit", "channel_fit"]

_C4 = math.sqrt(70.0)


@dataclass(frozen=True)
class NoiseEstimate:
    """Noise SD of one channel estimated from the data (channel units)."""
    channel: str
    sd: float
    n: int                  # samples that went into the estimate


def white_noise_sd(x: np.ndarray) -> float:
    """White-noise SD of a smooth signal plus noise: RMS of the 4th differences / sqrt(70),
    without those beyond 6 robust SDs (module docstring)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 9:
        return float("nan")
    d = np.diff(x, 4)
    dev = np.abs(d - np.median(d))
    s = 1.4826 * float(np.median(dev))
    if s == 0.0:
        s = float(np.sqrt(np.mean(d * d)))
    keep = dev <= 6.0 * s
    return float(np.sqrt(np.mean(d[keep] ** 2)) / _C4)


#: fewest samples at rest that make a rest-noise estimate
MIN_REST_SAMPLES = 30


def rest_noise_variance(x: np.ndarray) -> float:
    """Noise variance from a segment whose true signal is constant: variance about its
    mean, divided by 1 - (1 + rho) / ((1 - rho) n) (>= 0.5; rho the lag-1
    autocorrelation, in [0, 0.99]) for what the mean absorbs of correlated noise."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < MIN_REST_SAMPLES:
        return float("nan")
    d = x - x.mean()
    rho = min(max(lag1_autocorrelation(d), 0.0), 0.99)
    keep = max(1.0 - (1.0 + rho) / ((1.0 - rho) * n), 0.5)
    return float(d @ d) / (n - 1) / keep


def channel_noise(observations: Sequence) -> dict[str, NoiseEstimate]:
    """Per channel: the larger of (a) the white-noise SD (each observation's residual
    window; sample-count-weighted median of the per-trial estimates) and (b) the rest
    SD (observations with a ``rest_index`` of >= MIN_REST_SAMPLES samples; pooled
    variance weighted by samples): module docstring."""
    parts: dict[str, list[tuple[float, int]]] = {}
    rest: dict[str, list[tuple[float, int]]] = {}
    for o in observations:
        idx = o.residual_index
        if idx.size < 9:
            continue
        sig = o.measured[idx[0]:idx[-1] + 1]
        sd = white_noise_sd(sig)
        if math.isfinite(sd):
            parts.setdefault(o.channel, []).append((sd, int(sig.size)))
        ri = getattr(o, "rest_index", None)
        if ri is not None and ri.size >= MIN_REST_SAMPLES:
            v = rest_noise_variance(o.measured[ri])
            if math.isfinite(v):
                rest.setdefault(o.channel, []).append((v, int(ri.size)))
    out = {}
    for ch, p in parts.items():
        sds = np.array([a for a, _ in p])
        w = np.array([b for _, b in p], float)
        order = np.argsort(sds)
        cw = np.cumsum(w[order])
        med = float(sds[order][np.searchsorted(cw, 0.5 * cw[-1])])
        n = int(w.sum())
        if ch in rest:
            v = np.array([a for a, _ in rest[ch]])
            wr = np.array([b for _, b in rest[ch]], float)
            med = max(med, math.sqrt(float(v @ wr) / float(wr.sum())))
        out[ch] = NoiseEstimate(ch, med, n)
    return out


def lag1_autocorrelation(r: np.ndarray) -> float:
    """Lag-1 autocorrelation of a residual vector (about zero, not about its mean:
    a residual offset is misfit, not noise)."""
    r = np.asarray(r, float)
    if r.size < 3:
        return 0.0
    den = float(r @ r)
    return float(r[:-1] @ r[1:]) / den if den > 0 else 0.0


def effective_n(r: np.ndarray) -> float:
    """N (1 - rho) / (1 + rho) for the lag-1 autocorrelation rho (AR(1)); in [1, N]."""
    n = np.asarray(r).size
    if n == 0:
        return 0.0
    rho = min(max(lag1_autocorrelation(r), 0.0), 0.999)
    return float(min(max(n * (1.0 - rho) / (1.0 + rho), 1.0), n))


@dataclass
class ChannelFit:
    """Goodness of fit of one channel: residual RMS against the noise SD."""
    channel: str
    n: int
    n_eff: float
    rms: float                  # residual RMS (channel units)
    noise_sd: float             # the SD used (max(floor, estimate))
    chi2_per_residual: float    # mean (r / noise_sd)^2
    rho1: float                 # lag-1 autocorrelation of the residuals (pooled over trials)
    bound: float                # within noise if chi2_per_residual <= bound
    within_noise: bool

    def as_dict(self) -> dict:
        def f(x):
            return float(x) if math.isfinite(x) else None
        return {"n_residuals": self.n, "n_effective": f(self.n_eff), "residual_rms": f(self.rms),
                "noise_sd": f(self.noise_sd), "chi2_per_residual": f(self.chi2_per_residual),
                "lag1_autocorrelation": f(self.rho1), "bound": f(self.bound), "within_noise": self.within_noise}


def fit_bound(n_eff: float, tolerance: float) -> float:
    """Largest chi^2 per residual still "within noise": 1 + max(tolerance, 4 sqrt(2 / N_eff))
    (a chi^2 with N_eff degrees of freedom exceeds 1 + 4 sqrt(2/N_eff) with probability
    < 1e-4; ``tolerance`` allows for what no lab model describes, e.g. the noise's own
    colour)."""
    return 1.0 + max(tolerance, 4.0 * math.sqrt(2.0 / max(n_eff, 1.0)))


def channel_fit(per_obs: Iterable[tuple[str, np.ndarray, float]], tolerance: float = 0.5) -> dict[str, ChannelFit]:
    """Per channel from (channel, residual in channel units, noise SD) per observation."""
    acc: dict[str, dict] = {}
    for ch, r, sd in per_obs:
        r = np.asarray(r, float)
        if r.size == 0:
            continue
        a = acc.setdefault(ch, {"ss": 0.0, "chi2": 0.0, "n": 0, "neff": 0.0, "lag": 0.0, "sd": []})
        a["ss"] += float(r @ r)
        a["chi2"] += float(r @ r) / sd ** 2
        a["n"] += r.size
        a["neff"] += effective_n(r)
        a["lag"] += float(r[:-1] @ r[1:]) if r.size > 1 else 0.0
        a["sd"].append(sd)
    out = {}
    for ch, a in acc.items():
        c2 = a["chi2"] / a["n"]
        b = fit_bound(a["neff"], tolerance)
        out[ch] = ChannelFit(ch, a["n"], a["neff"], math.sqrt(a["ss"] / a["n"]), float(np.median(a["sd"])), c2,
                             a["lag"] / a["ss"] if a["ss"] > 0 else 0.0, b, bool(c2 <= b))
    return out
