"""Simulated protocol datasets with a chosen mechanism hidden in them.

``make_dataset`` runs a protocol (the paper's 48 trials, or a reduced one for tests)
through the core with a mechanism of the library switched on at a chosen magnitude,
reads every trial through the instrument models (encoder quantisation, transducer
noise and ADC, seeded per trial) and writes it in the recording format. The truth goes
into each trial's ``"simulation"`` block and into ``manifest.json``, both of which the
model lab never reads (the dataset reader hides the block; a lone JSON is no trial).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..instruments import instrument_readings
from ..io import columns_from_result, meta_from_result, write_trial
from ..model import Config, Mode, TrialPlan, load_config, simulate_trial
from .mechanisms import MECHANISMS, NONE, ModelSpec, base_spec, get_value, parameter_spec, set_values

__all__ = ["ProtocolTrial", "paper_protocol", "reduced_protocol", "tiny_protocol", "PROTOCOLS",
           "hidden_spec", "make_dataset"]


@dataclass(frozen=True)
class ProtocolTrial:
    """One trial of a protocol: mode, load (kg) or length (relative to l_m,0), plan."""
    mode: Mode
    load_kg: float | None
    length_rel: float | None
    plan: TrialPlan


def paper_protocol(config: Config) -> list[ProtocolTrial]:
    """Sect. 2.1.2: isometric series at 10 lengths, concentric and quick release with 9
    loads twice each, an isometric check at l_m,0 after each series: 48 trials."""
    p = config.protocol
    iso = TrialPlan.default(Mode.ISOMETRIC, p)
    con = TrialPlan.default(Mode.CONCENTRIC, p)
    qr = TrialPlan.default(Mode.QUICK_RELEASE, p)
    out = [ProtocolTrial(Mode.ISOMETRIC, None, r, iso) for r in p.isometric_lengths_rel]
    out += [ProtocolTrial(Mode.CONCENTRIC, m, None, con) for m in p.loads_kg for _ in range(2)]
    out.append(ProtocolTrial(Mode.ISOMETRIC, None, 1.0, iso))
    out += [ProtocolTrial(Mode.QUICK_RELEASE, m, None, qr) for m in p.loads_kg for _ in range(2)]
    out.append(ProtocolTrial(Mode.ISOMETRIC, None, 1.0, iso))
    return out


def reduced_protocol(config: Config) -> list[ProtocolTrial]:
    """A few short trials per mode for tests: isometric at 0.91, 1.00, 1.08 l_m,0 (0.6 s
    stimulation from 0.1 s), concentric at 100, 400 and 1800 g (0.5 s recorded), quick
    release at 200 and 1000 g (released 0.6 s after onset, when the force is near its
    plateau): 8 trials, 5 loads, ~1/8 of the paper protocol's simulation cost."""
    iso = TrialPlan(0.1, 0.6, None, 0.9)
    con = TrialPlan(0.0, 1.0, None, 0.5)
    qr = TrialPlan(0.0, 1.0, 0.6, 1.0)
    out = [ProtocolTrial(Mode.ISOMETRIC, None, r, iso) for r in (0.91, 1.0, 1.08)]
    out += [ProtocolTrial(Mode.CONCENTRIC, m, None, con) for m in (0.1, 0.4, 1.8)]
    out += [ProtocolTrial(Mode.QUICK_RELEASE, m, None, qr) for m in (0.2, 1.0)]
    return out


def tiny_protocol(config: Config) -> list[ProtocolTrial]:
    """Smallest useful protocol (unit tests of the machinery): 1 isometric, 2 concentric."""
    return [ProtocolTrial(Mode.ISOMETRIC, None, 1.0, TrialPlan(0.1, 0.6, None, 0.8)),
            ProtocolTrial(Mode.CONCENTRIC, 0.1, None, TrialPlan(0.0, 1.0, None, 0.4)),
            ProtocolTrial(Mode.CONCENTRIC, 1.0, None, TrialPlan(0.0, 1.0, None, 0.4))]


PROTOCOLS = {"paper": paper_protocol, "reduced": reduced_protocol, "tiny": tiny_protocol}


def hidden_spec(config: Config, mechanism: str | None, magnitude: float | Mapping[str, float] | None = None,
                base_overrides: Mapping[str, float] | None = None) -> tuple[ModelSpec, dict[str, float]]:
    """The truth: base parameters (with overrides) plus the mechanism at its magnitude.

    ``magnitude``: a number sets the mechanism's first parameter (the others keep the
    parameter file's values), a mapping sets parameters by name; None uses the middle
    of the mechanism's draw range. Returns (spec, the mechanism's parameter values).
    """
    spec = base_spec(config)
    if base_overrides:
        paths = {parameter_spec(k).path: v for k, v in base_overrides.items()}
        for k, v in base_overrides.items():
            parameter_spec(k).check(float(v))
        spec = set_values(spec, paths)
    if mechanism in (None, NONE):
        return spec, {}
    if mechanism not in MECHANISMS:
        raise ValueError(f"mechanism = {mechanism!r} is unknown; allowed: none, " + ", ".join(MECHANISMS))
    mech = MECHANISMS[mechanism]
    values = {p.spec.name: get_value(spec, p.spec.path) for p in mech.parameters}
    if magnitude is None:
        p0 = mech.parameters[0]
        values[p0.spec.name] = 0.5 * (p0.draw[0] + p0.draw[1])
    elif isinstance(magnitude, Mapping):
        for k, v in magnitude.items():
            if k not in values:
                raise ValueError(f"magnitude names {k!r}, which is not a parameter of {mechanism}; "
                                 f"allowed: {', '.join(values)}")
            values[k] = float(v)
    else:
        values[mech.parameters[0].spec.name] = float(magnitude)
    for p in mech.parameters:
        p.spec.check(values[p.spec.name])
    return mech.apply(spec, values), values


def make_dataset(out_dir: str | Path, mechanism: str | None = None,
                 magnitude: float | Mapping[str, float] | None = None, *, protocol: str | Sequence[ProtocolTrial] = "reduced",
                 seed: int = 0, params: str | Path | None = None,
                 base_overrides: Mapping[str, float] | None = None,
                 instruments: Mapping[str, float] | None = None, overwrite: bool = False,
                 states: bool = False) -> dict:
    """Write a simulated dataset; returns the manifest (also written as manifest.json).

    Parameters: ``mechanism`` (a library name or ``none``), ``magnitude`` (see
    ``hidden_spec``), ``protocol`` ('paper', 'reduced', 'tiny' or a list of
    ProtocolTrial), ``seed`` (transducer noise, per trial via SeedSequence.spawn),
    ``params`` (parameter file, default config/table2.yaml), ``base_overrides`` (base
    parameters of the truth that differ from the file, by short name),
    ``instruments`` (InstrumentParameters overrides, e.g. transducer_noise_sd_N),
    ``states`` (also write the true-state columns, for debugging).
    """
    config = load_config(params)
    if instruments:
        config = dataclasses.replace(config, instruments=dataclasses.replace(config.instruments, **instruments))
    spec, values = hidden_spec(config, mechanism, magnitude, base_overrides)
    if isinstance(protocol, str):
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol = {protocol!r} is unknown; allowed: {', '.join(PROTOCOLS)}")
        trials = PROTOCOLS[protocol](config)
    else:
        trials = list(protocol)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed = {seed!r}; allowed: integer >= 0")
    out = Path(out_dir)
    seeds = np.random.SeedSequence(seed).spawn(len(trials))
    l_m0 = config.rig.l_m0_m
    names = []
    for i, (pt, ss) in enumerate(zip(trials, seeds)):
        length = None if pt.length_rel is None else pt.length_rel * l_m0
        res = simulate_trial(spec.config, pt.mode, pt.plan, load_kg=pt.load_kg, length_m=length,
                             variant=spec.variant, extensions=spec.extensions)
        trial_seed = int(ss.generate_state(1)[0])
        readings = instrument_readings(res, spec.config.instruments, seed=trial_seed)
        cond = (f"{pt.load_kg * 1e3:.0f}g" if pt.mode is not Mode.ISOMETRIC
                else f"{pt.length_rel:.2f}lm0")
        name = f"{i:02d}_{pt.mode.value}_{cond}"
        sim = {"variant": spec.variant.value, "parameter_file": str(config.source) if config.source else None,
               "seed": trial_seed, "mechanism": mechanism or NONE, "mechanism_parameters": values,
               "extensions": {"coulomb_friction_N": spec.extensions.coulomb_friction_N,
                              "series_compliance_m_per_N": spec.extensions.series_compliance_m_per_N,
                              "activation": spec.extensions.activation.value},
               "base_overrides": dict(base_overrides or {})}
        meta = meta_from_result(res, spec.config.instruments, simulation=sim, trial_index=i, condition=cond)
        write_trial(out, name, columns_from_result(res, readings, states=states), meta, overwrite=overwrite)
        names.append(name)
    manifest = {"format": "hill-rig-lab-manifest/1", "mechanism": mechanism or NONE,
                "mechanism_parameters": values, "base_overrides": dict(base_overrides or {}),
                "protocol": protocol if isinstance(protocol, str) else "custom", "seed": seed,
                "parameter_file": str(config.source) if config.source else None, "trials": names}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


