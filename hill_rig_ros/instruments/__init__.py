"""Instrument models of the piglet rig (Günther et al. 2007, Sect. 2.1.1).

- ``Encoder``: 20000-count incremental encoder on a 100 mm reel (5 µm per count),
  concentric and quick-release set-ups only.
- ``StrainGauge``: ±100 N strain-gauge transducer + DC amplifier noise + ADC, in line
  in the isometric set-up only.
- ``InstrumentSet``: both, for one mode, sample by sample (rig node) or per trial.
- ``instrument_readings``: a core TrialResult -> the recorded instrument columns.

Pure Python/numpy; no ROS import.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ..model.parameters import Mode
from .encoder import MODES, Encoder, has_reel, normalise_mode
from .strain_gauge import (DEFAULT_COMPLIANCE_M_PER_N, DEFAULT_NOISE_SD_N, DEFAULT_RANGE_N,
                           DEFAULT_RESOLUTION_N, StrainGauge)

__all__ = ["Encoder", "StrainGauge", "InstrumentSet", "Reading", "instrument_readings",
           "has_reel", "has_transducer", "normalise_mode", "MODES",
           "DEFAULT_RANGE_N", "DEFAULT_RESOLUTION_N", "DEFAULT_NOISE_SD_N",
           "DEFAULT_COMPLIANCE_M_PER_N"]


def has_transducer(mode: Any) -> bool:
    """True where the force transducer is in line (isometric mode only, Fig. 1)."""
    return normalise_mode(mode) is Mode.ISOMETRIC


class Reading(NamedTuple):
    """Instrument readings of one sample.

    encoder_counts : int (0 in isometric mode); position_m : float, counts * 5 µm
    (m, + up); force_N : float or None (None where the mode has no transducer);
    force_raw : int or None (ADC code, force_N = force_raw * resolution_N).
    """
    encoder_counts: int
    position_m: float
    force_N: float | None
    force_raw: int | None


class InstrumentSet:
    """The instruments of one set-up (``mode``): encoder and/or strain gauge.

    ``read`` (per sample) and ``read_trial`` (whole trial) give identical numbers for
    the same seed: the gauge's noise stream advances one value per transducer sample
    in both. A fresh InstrumentSet (or ``reseed``) per trial makes a trial's noise
    depend only on its seed.
    """

    def __init__(self, encoder: Encoder, gauge: StrainGauge, mode: Any):
        self.encoder = encoder
        self.gauge = gauge
        self.mode = normalise_mode(mode)
        self.has_reel = has_reel(self.mode)
        self.has_transducer = has_transducer(self.mode)

    @classmethod
    def from_parameters(cls, instruments: Any, mode: Any, seed: Any = None) -> "InstrumentSet":
        """From an InstrumentParameters-like object, the mode and the noise seed."""
        return cls(Encoder.from_parameters(instruments),
                   StrainGauge.from_parameters(instruments, seed), mode)

    def reseed(self, seed: Any) -> None:
        """Restart the transducer noise stream (e.g. at a trial reset)."""
        self.gauge.reseed(seed)

    def read(self, height_m: float, f_mtc_N: float) -> Reading:
        """Readings for one sample from the true load height (m) and MTC tension (N)."""
        if self.has_reel:
            counts = self.encoder.counts(height_m)
        else:
            counts = 0
        if self.has_transducer:
            force, raw = self.gauge.read(f_mtc_N)
        else:
            force = raw = None
        return Reading(counts, counts * self.encoder.resolution_m, force, raw)

    def read_sample(self, sample: Any) -> Reading:
        """Readings for a core ``Sample`` (uses ``height_m`` and ``f_mtc_N``)."""
        return self.read(sample.height_m, sample.f_mtc_N)

    def read_trial(self, height_m, f_mtc_N) -> dict:
        """Columns for a whole trial: ``encoder_counts`` (int64; zeros in isometric
        mode), ``force_N`` (float64 in isometric mode, else None), ``force_raw``
        (int64 in isometric mode, else None)."""
        h = np.asarray(height_m, dtype=np.float64)
        f = np.asarray(f_mtc_N, dtype=np.float64)
        if h.ndim != 1 or f.shape != h.shape:
            raise ValueError(f"height_m and f_mtc_N must be 1-dimensional arrays of equal "
                             f"length, got shapes {h.shape} and {f.shape}")
        counts = self.encoder.counts_in_mode(h, self.mode)
        if self.has_transducer:
            force, raw = self.gauge.read_array(f)
        else:
            force = raw = None
        return {"encoder_counts": counts, "force_N": force, "force_raw": raw}


def instrument_readings(result: Any, instruments: Any, mode: Any = None,
                        seed: Any = None) -> dict:
    """Recorded instrument columns of a core ``TrialResult``.

    Parameters
    ----------
    result : TrialResult-like
        Needs ``height_m`` (m, + up) and ``f_mtc_N`` (N) per 1 ms sample, and ``mode``
        unless ``mode`` is given.
    instruments : InstrumentParameters-like
        Encoder and transducer settings (field names of hill_rig_ros.model).
    mode : Mode or str, optional
        Set-up; defaults to ``result.mode``.
    seed : None | int | SeedSequence | Generator
        Transducer noise seed; record it in the trial's ``"simulation"`` block.

    Returns
    -------
    dict with ``encoder_counts`` (int64 array; zeros in isometric mode), ``force_N``
    (float64 array in isometric mode; None otherwise, the transducer being in line
    only there) and ``force_raw`` (int64 ADC codes or None).
    """
    if mode is None:
        mode = result.mode
    return InstrumentSet.from_parameters(instruments, mode, seed).read_trial(
        result.height_m, result.f_mtc_N)
