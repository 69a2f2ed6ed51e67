"""Signal analysis of the rig's records: smoothing and differentiation of encoder positions.

smoothing   penalised smoothing splines (Reinsch 1967, generalised to a 4th-derivative
            penalty) for offline records, and the matching fixed-lag online estimator

Pure numpy/scipy; no ROS import (docs/smoothing.md).
"""
from .smoothing import (
    ENCODER_RESOLUTION_M, ONLINE_CUTOFF_HZ, QUANTISATION_SD_M, OnlineSmoother, Segment, Smoothed,
    counts_to_position, cutoff_to_lam, detect_motion, force_from_motion, force_valid_mask,
    lam_to_cutoff, smooth_encoder, smooth_record,
)

__all__ = [
    "ENCODER_RESOLUTION_M", "ONLINE_CUTOFF_HZ", "QUANTISATION_SD_M", "OnlineSmoother", "Segment",
    "Smoothed", "counts_to_position", "cutoff_to_lam", "detect_motion", "force_from_motion",
    "force_valid_mask", "lam_to_cutoff", "smooth_encoder", "smooth_record",
]
