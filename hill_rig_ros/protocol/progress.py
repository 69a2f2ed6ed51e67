"""Progress text and time-left estimates of a protocol run. No ROS import."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from .definition import TrialSpec

__all__ = ["format_duration", "TimeLeft", "format_progress"]


def format_duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


@dataclass
class TimeLeft:
    """Estimate of the time a protocol still needs (wall s), from the sim speed seen so
    far (sim s of trials per wall s) and the rests still to wait (0 when skipped)."""
    wait_rests: bool
    sim_done_s: float = 0.0
    wall_done_s: float = 0.0

    def record(self, sim_s: float, wall_s: float) -> None:
        self.sim_done_s += sim_s
        self.wall_done_s += wall_s

    def estimate(self, remaining: Iterable[TrialSpec]) -> float:
        remaining = list(remaining)
        sim = sum(t.duration_s for t in remaining)
        speed = self.sim_done_s / self.wall_done_s if self.wall_done_s > 0 else 1.0
        rest = sum(t.rest_s for t in remaining) if self.wait_rests else 0.0
        return sim / max(speed, 1e-9) + rest


def format_progress(spec: TrialSpec, time_left_s: float, status: str = "running") -> str:
    """'trial 12/48 [concentric] concentric 300 g #2: running, about 1 min 10 s left'."""
    return (f"trial {spec.index}/{spec.n_trials} [{spec.series}] {spec.describe()}: {status}, "
            f"about {format_duration(time_left_s)} left")
