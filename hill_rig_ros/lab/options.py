"""The options of a lab run, with one meaning for every kind of data.

- ``effort`` names one budget (``EFFORTS``), whatever the dataset holds; a mapping
  overrides the named keys of ``thorough``. The budget says how many evaluations each
  stage gets and how many candidates and starts it tries; every stage runs at every
  effort (a stage with a zero budget is skipped because the budget says so, never because
  of where the verdict is heading).
- ``nuisance``: ``None`` is the default set of the kinds of data in the dataset (the
  union of each kind's documented default: trials fit every nuisance, curves none, see
  ``trial_kind`` / ``curve_kind``); a mapping of ``identify.NuisanceOptions`` fields
  overrides only the keys it names; ``"off"`` switches every nuisance off; a
  ``NuisanceOptions`` is used as it is.
- ``progress``: None (silent), "bar" (a tqdm bar on stderr) or a callable that receives
  one line per stage.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Mapping

from ..checks import value_text
from .identify import NuisanceOptions
from .mechanisms import MECHANISMS
from .progress import Progress

__all__ = ["THOROUGH", "FAST", "QUICK", "EFFORTS", "effort_budget", "nuisance_options", "progress_of",
           "check_tolerance"]

#: Evaluation budgets of the base fit, the screen, the refinement and the polish; how many
#: mechanisms are refined (``top``) and refined more (``extend_top``: every mechanism not
#: yet refined, since the screen's 8-12 evaluations on a few parameters are a rough look),
#: the base model's restarts around the parameter file, the leave-one-group-out iterations
#: and the Monte Carlo draws of the feature SDs. Sized so that the fits reach the noise
#: level under the nuisances on the paper's trial protocol (docs/model-lab.md).
THOROUGH = dict(base_nfev=80, screen_nfev=12, refine_nfev=60, top=3, n_draws=4, loo_iter=2, screen_starts=2,
                polish_nfev=100, extend_top=len(MECHANISMS), restarts=8, restart_nfev=80)
#: The default, and the main job's effort; the effort the shipped thresholds are calibrated
#: at (config/lab_thresholds.yaml). Issue 18 asks for a 28-trial recording in <= 120 s on 2
#: idle cores: measured 158 s on calibration case_000 (196k simulations; 198 s before the
#: workers computed only the samples a Jacobian reads; ``benchmarks/bench_lab_calibration.py``
#: prints the times). Smaller budgets (base 36, refinements 12, polish 16, restarts 2 x 20:
#: ~100 s) left right-model damping fits unconverged (benchmarks/README.md). Against the
#: budgets before (restarts 8 x 60, refinements 50, polish 80, two screen starts: 281 s on a
#: none case) the restarts and the refinements carry most of the cut; each refinement races
#: its two starts (``screening.refine``).
FAST = dict(base_nfev=60, screen_nfev=8, refine_nfev=20, top=2, n_draws=2, loo_iter=1, screen_starts=1,
            polish_nfev=30, extend_top=len(MECHANISMS), restarts=2, restart_nfev=40)
#: A quick look: every stage, each with a few evaluations (the measured story's default on
#: the 21 digitized curves, whose conditions are not repeated and cost as much as trials).
QUICK = dict(base_nfev=16, screen_nfev=4, refine_nfev=8, top=2, n_draws=2, loo_iter=1, screen_starts=1,
             polish_nfev=8, extend_top=len(MECHANISMS), restarts=1, restart_nfev=16)
EFFORTS = {"thorough": THOROUGH, "fast": FAST, "quick": QUICK}


def effort_budget(effort) -> dict:
    """The budget of an effort name or of a mapping over ``THOROUGH``'s keys."""
    if isinstance(effort, str):
        if effort not in EFFORTS:
            raise ValueError(f"effort = {effort!r}; allowed: {', '.join(map(repr, EFFORTS))} or a mapping")
        return {**THOROUGH, **EFFORTS[effort]}
    if isinstance(effort, Mapping):
        unknown = set(effort) - set(THOROUGH)
        if unknown:
            raise ValueError(f"effort has unknown key(s) {sorted(unknown)}; allowed: {sorted(THOROUGH)}")
        return {**THOROUGH, **effort}
    raise ValueError(f"effort = {effort!r}; allowed: {', '.join(map(repr, EFFORTS))} or a mapping")


def nuisance_options(nuisance, defaults: Iterable[NuisanceOptions]) -> NuisanceOptions:
    """The nuisances of a run: ``nuisance`` (module docstring) over ``defaults``, the
    default sets of the kinds of data present (a nuisance is on when any kind's default
    has it on)."""
    if isinstance(nuisance, NuisanceOptions):
        return nuisance
    if isinstance(nuisance, str) and nuisance == "off":
        return NuisanceOptions.off()
    switches = [f.name for f in dataclasses.fields(NuisanceOptions) if f.type in (bool, "bool")]
    base = NuisanceOptions.off()
    for d in defaults:
        base = dataclasses.replace(base, **{k: getattr(base, k) or getattr(d, k) for k in switches})
    if nuisance is None:
        return base
    if isinstance(nuisance, Mapping):
        known = {f.name for f in dataclasses.fields(NuisanceOptions)}
        unknown = set(nuisance) - known
        if unknown:
            raise ValueError(f"nuisance has unknown key(s) {sorted(unknown)}; allowed: {sorted(known)}")
        return dataclasses.replace(base, **dict(nuisance))
    raise ValueError(f"nuisance = {nuisance!r}; allowed: None, 'off', a mapping or NuisanceOptions")


def progress_of(progress) -> Progress:
    """The ``Progress`` of a ``progress`` option (module docstring)."""
    if progress == "bar":
        return Progress(bar=True)
    if progress is None:
        return Progress()
    if callable(progress):
        return Progress(lines=progress)
    raise ValueError(f"progress = {progress!r}; allowed: None, 'bar' or a callable")


def check_tolerance(tolerance) -> float:
    """The goodness-of-fit tolerance as float (0 <= tolerance <= 100), else ValueError."""
    if not (isinstance(tolerance, (int, float)) and not isinstance(tolerance, bool)
            and math.isfinite(tolerance) and 0 <= tolerance <= 100):
        raise ValueError(f"tolerance = {value_text(tolerance)}; allowed: 0 <= tolerance <= 100")
    return float(tolerance)
