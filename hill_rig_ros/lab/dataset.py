"""Simulated protocol datasets with a chosen mechanism hidden in them.

``make_dataset`` runs a protocol (the paper's 48 trials, or a reduced one for tests)
through the core with a mechanism of the library switched on at a chosen magnitude,
reads every trial through the instrument models (encoder quantisation, transducer
noise and ADC, seeded per trial) and writes it in the recording format — all through
the acquisition layer's offline runner and recorder (``hill_rig_ros.protocol``: one
protocol definition, one naming and seeding scheme, one manifest). The truth goes
into each trial's ``"simulation"`` block and into ``manifest.json``, both of which the
model lab never reads (the dataset reader hides the block; a lone JSON is no trial).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping

from ..model import Config, load_config
from ..protocol import PROTOCOL_NAMES, Protocol, load_protocol, run_offline
from .mechanisms import MECHANISMS, NONE, ModelSpec, base_spec, get_value, parameter_spec, set_values

__all__ = ["PROTOCOLS", "hidden_spec", "make_dataset"]

#: Protocols by name (config/protocol_NAME.yaml): paper (48 trials), reduced (8), tiny (3).
PROTOCOLS = PROTOCOL_NAMES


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
                 magnitude: float | Mapping[str, float] | None = None, *, protocol: str | Path | Protocol = "reduced",
                 seed: int = 0, params: str | Path | None = None,
                 base_overrides: Mapping[str, float] | None = None,
                 instruments: Mapping[str, float] | None = None, overwrite: bool = False,
                 states: bool = False) -> dict:
    """Write a simulated dataset; returns the manifest (also written as manifest.json).

    Parameters: ``mechanism`` (a library name or ``none``), ``magnitude`` (see
    ``hidden_spec``), ``protocol`` ('paper', 'reduced', 'tiny', a protocol file or a
    ``Protocol``), ``seed`` (transducer noise; trial i gets ``noise_seed_for(seed, i)``),
    ``params`` (parameter file, default config/table2.yaml), ``base_overrides`` (base
    parameters of the truth that differ from the file, by short name),
    ``instruments`` (InstrumentParameters overrides, e.g. transducer_noise_sd_N),
    ``states`` (also write the true-state columns, for debugging).
    """
    config = load_config(params)
    if instruments:
        config = dataclasses.replace(config, instruments=dataclasses.replace(config.instruments, **instruments))
    spec, values = hidden_spec(config, mechanism, magnitude, base_overrides)
    if isinstance(protocol, str) and "/" not in protocol and not protocol.endswith(".yaml") \
            and protocol not in PROTOCOLS:
        raise ValueError(f"protocol = {protocol!r} is unknown; allowed: {', '.join(PROTOCOLS)} or a protocol file")
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol, l_m0_m=config.rig.l_m0_m)
    truth = {"mechanism": mechanism or NONE, "mechanism_parameters": values,
             "base_overrides": dict(base_overrides or {})}
    # dense stepping (exact=False): the lab sweeps many datasets, and none of them is
    # compared byte for byte with a ROS recording
    return run_offline(proto, out_dir, spec.config, variant=spec.variant, extensions=spec.extensions,
                       seed=seed, states=states, overwrite=overwrite, exact=False,
                       parameter_file=config.source, simulation_extra=truth, manifest_extra=truth)
