"""Recording columns and metadata from a core TrialResult (duck-typed: no import of
hill_rig_ros.model), for writers of simulated trials."""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..model.parameters import Mode
from .recording_schema import FORMAT, STATE_COLUMNS


def columns_from_result(result: Any, readings: Mapping[str, Any], *,
                        states: bool = False) -> dict:
    """Recording columns of a core TrialResult: time_s and stim from the result, the
    instrument readings (``hill_rig_ros.instruments.instrument_readings``), and with
    ``states=True`` the true states q, l_ce_m, l_m_m, v_m_m_per_s, f_mtc_N."""
    cols = {"time_s": np.asarray(result.time_s, dtype=np.float64),
            "stim": np.asarray(result.stim, dtype=np.float64),
            "encoder_counts": readings["encoder_counts"],
            "force_N": readings["force_N"]}
    if readings.get("force_raw") is not None:
        cols["force_raw"] = readings["force_raw"]
    if states:
        for col in STATE_COLUMNS:
            cols[col] = np.asarray(getattr(result, col), dtype=np.float64)
    return cols


def meta_from_result(result: Any, instruments: Any, *, simulation: Mapping | None = None,
                     **extra: Any) -> dict:
    """Trial metadata for a core TrialResult and InstrumentParameters-like settings.

    Uses result.mode, load_kg, length_m, release_time_s and plan (stim_on_s,
    stim_duration_s, duration_s, stim_level when present). ``simulation`` is the
    block saying what produced the trial (at least variant, parameter_file, seed);
    ``extra`` keys (e.g. trial_index, condition, created_utc) are added as given.
    """
    mode = Mode(result.mode)
    meta: dict[str, Any] = {
        "format": FORMAT,
        "mode": mode.value,
        "load_kg": None if mode is Mode.ISOMETRIC else result.load_kg,
        "mtc_length_m": result.length_m,
        "release_time_s": result.release_time_s if mode is Mode.QUICK_RELEASE else None,
        "sample_rate_hz": instruments.sample_rate_hz,
        "encoder": {"counts_per_rev": instruments.encoder_counts_per_rev,
                    "reel_circumference_m": instruments.reel_circumference_m},
        "force_transducer": {"range_N": instruments.transducer_range_N,
                             "resolution_N": instruments.transducer_resolution_N,
                             "noise_sd_N": instruments.transducer_noise_sd_N,
                             "compliance_m_per_N": instruments.transducer_compliance_m_per_N},
    }
    plan = getattr(result, "plan", None)
    if plan is not None:
        for key in ("duration_s", "stim_on_s", "stim_duration_s", "stim_level"):
            if getattr(plan, key, None) is not None:
                meta[key] = getattr(plan, key)
    meta.update(extra)
    if simulation is not None:
        meta["simulation"] = dict(simulation)
    return meta
