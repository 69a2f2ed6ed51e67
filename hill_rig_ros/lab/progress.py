"""Progress of a lab run: one bar (stage, fraction, time left) instead of a line per
optimiser evaluation.

``Progress`` knows the stages of a run and their expected share of the work; the fit
calls ``tick()`` once per residual or Jacobian evaluation, which moves the bar within the
current stage (never past its share). With ``bar=True`` a tqdm bar is drawn on stderr;
``lines`` receives one line per stage instead (e.g. for logs); both off is silent.
Progress never influences a result.
"""
from __future__ import annotations

import sys
from typing import Callable

__all__ = ["Progress", "STAGES"]

#: Stages of ``api.analyze`` and their share of a typical run's time (measured on the
#: paper protocol; only the display depends on them).
STAGES = {"base fit": 0.15, "screen": 0.30, "refine": 0.25, "held-out refits": 0.20, "polish": 0.0,
          "nested starts": 0.0,
          "diagnose": 0.07, "report": 0.03}


class Progress:
    def __init__(self, bar: bool = False, lines: Callable[[str], None] | None = None, file=None):
        self._bar = None
        self.lines = lines
        self._done = 0.0          # finished stages' shares
        self._share = 0.0         # current stage's share
        self._expected = 1
        self._ticks = 0
        self.counter = None       # callable -> simulations so far (set by the run)
        self.marks: list[tuple[str, float, int]] = []   # (stage, start time, simulations at start)
        if bar:
            from tqdm import tqdm
            self._bar = tqdm(total=100.0, file=file or sys.stderr, unit="%", dynamic_ncols=True,
                             bar_format="{desc:<28} {percentage:3.0f}%|{bar}| {elapsed}<{remaining}")

    def stage(self, name: str, expected_ticks: int = 1, detail: str = "") -> None:
        """Start stage ``name`` (a key of STAGES or any name) expecting ``expected_ticks``."""
        import time
        self.marks.append((name, time.perf_counter(), self.counter() if self.counter else 0))
        self._done += self._share
        self._share = STAGES.get(name, 0.0)
        self._expected = max(int(expected_ticks), 1)
        self._ticks = 0
        self._draw()
        if self._bar is not None:
            self._bar.set_description_str(f"lab: {name}" + (f" ({detail})" if detail else ""))
        if self.lines is not None:
            self.lines(f"lab: {name}" + (f" ({detail})" if detail else ""))

    def message(self, text: str) -> None:
        """A line for the log (written above the bar, or to ``lines``)."""
        if self._bar is not None:
            self._bar.write(text, file=sys.stderr)
        elif self.lines is not None:
            self.lines(text)

    def tick(self, n: int = 1) -> None:
        self._ticks += n
        self._draw()

    def _draw(self) -> None:
        if self._bar is None:
            return
        frac = min(self._ticks / self._expected, 1.0)
        pos = 100.0 * min(self._done + self._share * frac, 1.0)
        if pos > self._bar.n:
            self._bar.update(pos - self._bar.n)

    def stage_times(self) -> dict[str, dict]:
        """Per stage: wall seconds and simulations (timing figures for RESULT.json)."""
        import time
        out = {}
        marks = self.marks + [("end", time.perf_counter(), self.counter() if self.counter else 0)]
        for (name, t0, n0), (_, t1, n1) in zip(marks, marks[1:]):
            d = out.setdefault(name, {"seconds": 0.0, "simulations": 0})
            d["seconds"] = round(d["seconds"] + t1 - t0, 2)
            d["simulations"] += n1 - n0
        return out

    def close(self) -> None:
        if self._bar is not None:
            self._done, self._share = 1.0, 0.0
            self._draw()
            self._bar.close()
            self._bar = None
