"""The offline runner: a protocol simulated by the core and recorded, without ROS.

Each trial runs through ``simulate_trial`` and the instrument models and is written by
the one recorder (``recorder.py``). With ``exact=True`` (default) the core advances one
1 ms sample at a time exactly as the rig node's stepper does, and protocol trial i gets
the rig's noise seed of its i-th trial (``noise_seed_for``), so a protocol run here and
the same run through ROS (rig node + experiment client) give byte-identical trial files.
``exact=False`` steps across sample ticks (dense output, ~3x cheaper, agreeing to the
integration tolerance): the model lab's dataset generator uses it. No ROS import.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

from ..checks import value_text
from ..instruments import instrument_readings
from ..io.recording import columns_from_result
from ..model import Config, Extensions, TrialResult, Variant, simulate_trial
from .definition import Protocol, TrialSpec
from .plan import noise_seed_for
from .recorder import Recorder, parameter_file_ref, simulation_block, trial_meta, trial_name

__all__ = ["simulate_spec", "record_result", "run_offline"]


def simulate_spec(config: Config, spec: TrialSpec, *, variant: Variant = Variant.NONE,
                  extensions: Extensions = Extensions(), exact: bool = True) -> TrialResult:
    """Simulate one protocol trial with the core (``exact``: the rig's 1 ms stepping)."""
    return simulate_trial(config, spec.mode, spec.plan, load_kg=spec.load_kg,
                          length_m=spec.length_m, variant=variant, extensions=extensions,
                          dense=not exact)


def record_result(result: TrialResult, config: Config, *, seed: int | None,
                  spec: TrialSpec | None = None, states: bool = False,
                  parameter_file: Any = None, simulation_extra: Mapping[str, Any] | None = None
                  ) -> tuple[dict, dict]:
    """Columns and metadata of a simulated trial read through the instruments with
    transducer noise ``seed``; the ``simulation`` block names ``parameter_file``
    (default ``config.source``) by its name and content hash (``parameter_file_ref``)."""
    readings = instrument_readings(result, config.instruments, result.mode, seed)
    sim = simulation_block(variant=result.variant, **parameter_file_ref(config, parameter_file),
                           seed=seed, extensions=result.extensions,
                           lift_off_time_s=result.lift_off_time_s, **(simulation_extra or {}))
    meta = trial_meta(spec, mode=result.mode, load_kg=result.load_kg, length_m=result.length_m,
                      release_time_s=result.release_time_s, plan=result.plan,
                      instruments=config.instruments, simulation=sim)
    return columns_from_result(result, readings, states=states), meta


def run_offline(protocol: Protocol, out_dir, config: Config, *, variant: Variant = Variant.NONE,
                extensions: Extensions = Extensions(), seed: int = 0, states: bool = False,
                first: int | None = None, resume: bool = False, overwrite: bool = False,
                exact: bool = True, parameter_file: Any = None,
                simulation_extra: Mapping[str, Any] | None = None,
                manifest_extra: Mapping[str, Any] | None = None,
                progress: Callable[[TrialSpec, str], None] | None = None) -> dict:
    """Simulate and record ``protocol`` (its ``first`` trials) into ``out_dir``.

    ``resume`` skips trials already complete on disk; ``overwrite`` replaces them.
    ``progress(spec, name)`` is called after each trial. Returns the manifest."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed = {value_text(seed)}; allowed: an integer >= 0")
    trials = protocol.trials[:first] if first else protocol.trials
    rec = Recorder(out_dir, protocol, trials, seed=seed, acquisition="offline", states=states,
                   extra={"variant": Variant(variant).value,
                          **parameter_file_ref(config, parameter_file),
                          **(manifest_extra or {})})
    rec.open(resume=resume, overwrite=overwrite)
    for spec in trials:
        if resume and rec.done(spec):
            continue
        res = simulate_spec(config, spec, variant=variant, extensions=extensions, exact=exact)
        cols, meta = record_result(res, config, seed=noise_seed_for(seed, spec.index), spec=spec,
                                   states=states, parameter_file=parameter_file,
                                   simulation_extra=simulation_extra)
        rec.write(spec, cols, meta, overwrite=overwrite)
        if progress is not None:
            progress(spec, trial_name(spec))
    rec.write_manifest()
    return rec.manifest()
