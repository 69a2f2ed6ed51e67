"""Simulated trials through the instrument models, written in the recording format.

The glue between the core (``hill_rig_ros.model``), the instruments and the recording
format, shared by ``hill-rig simulate``, the offline protocol run and the model lab's
dataset generator. No ROS import.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from .instruments import instrument_readings
from .io.recording import columns_from_result, meta_from_result, write_trial
from .model import Config, Extensions, Mode, TrialPlan, TrialResult, Variant, simulate_trial

__all__ = ["Condition", "paper_conditions", "paper_trials", "record_trial", "simulate_and_record"]


@dataclass(frozen=True)
class Condition:
    """One protocol condition: mode, load (kg; None in isometric mode), length (m; None = mode default)."""
    mode: Mode
    load_kg: float | None = None
    length_m: float | None = None

    @property
    def name(self) -> str:
        if self.mode is Mode.ISOMETRIC:
            return f"isometric_{self.length_m * 1e3:.2f}mm" if self.length_m is not None else "isometric_l0"
        return f"{self.mode.value}_{round(self.load_kg * 1000):04d}g"


def paper_conditions(config: Config) -> list[Condition]:
    """The 28 conditions of Sect. 2.1.2: 10 isometric lengths, 9 concentric and 9 quick-release loads."""
    p, l0 = config.protocol, config.rig.l_m0_m
    conds = [Condition(Mode.ISOMETRIC, None, r * l0) for r in p.isometric_lengths_rel]
    conds += [Condition(Mode.CONCENTRIC, m) for m in p.loads_kg]
    conds += [Condition(Mode.QUICK_RELEASE, m) for m in p.loads_kg]
    return conds


def paper_trials(config: Config) -> list[Condition]:
    """The 48 trials of Sect. 2.1.2 in order: isometric series, concentric loads twice each,
    an isometric check at l_m,0, quick-release loads twice each, an isometric check at l_m,0."""
    p, l0 = config.protocol, config.rig.l_m0_m
    trials = [Condition(Mode.ISOMETRIC, None, r * l0) for r in p.isometric_lengths_rel]
    for mode in (Mode.CONCENTRIC, Mode.QUICK_RELEASE):
        for m in p.loads_kg:
            trials += [Condition(mode, m), Condition(mode, m)]
        trials.append(Condition(Mode.ISOMETRIC, None, l0))
    return trials


def record_trial(directory: str | Path, name: str, result: TrialResult, config: Config, *, seed: int | None,
                 states: bool = False, extra: dict[str, Any] | None = None, overwrite: bool = False) -> Path:
    """Pass a simulated trial through the instruments and write it (CSV, then JSON, atomically)."""
    readings = instrument_readings(result, config.instruments, result.mode, seed)
    columns = columns_from_result(result, readings, states=states)
    ext = result.extensions
    simulation = {
        "variant": result.variant.value,
        "parameter_file": config.source,
        "seed": seed,
        "extensions": {f.name: getattr(getattr(ext, f.name), "value", getattr(ext, f.name))
                       for f in dataclasses.fields(ext)},
        "lift_off_time_s": result.lift_off_time_s,
        "producer": "hill_rig_ros.sim",
    }
    meta = meta_from_result(result, config.instruments, simulation=simulation, **(extra or {}))
    return write_trial(directory, name, columns, meta, overwrite=overwrite)


def simulate_and_record(directory: str | Path, conditions: Iterable[Condition], config: Config, *,
                        variant: Variant = Variant.NONE, extensions: Extensions = Extensions(),
                        seed: int = 0, states: bool = False, plans: dict[Mode, TrialPlan] | None = None,
                        progress=None) -> list[Path]:
    """Simulate and record a list of trials; trial i gets noise seed ``seed + i``."""
    paths = []
    conditions = list(conditions)
    for i, c in enumerate(conditions):
        plan = (plans or {}).get(c.mode) or TrialPlan.default(c.mode, config.protocol)
        res = simulate_trial(config, c.mode, plan, load_kg=c.load_kg, length_m=c.length_m, variant=variant,
                             extensions=extensions)
        name = f"trial{i + 1:03d}_{c.name}"
        paths.append(record_trial(directory, name, res, config, seed=seed + i, states=states,
                                  extra={"trial_index": i, "condition": c.name}))
        if progress is not None:
            progress(i + 1, len(conditions), name)
    return paths
