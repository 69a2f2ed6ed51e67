"""Simulated truths that are not the lab's own model (issue 8, section 5: no inverse crime).

``draw_truth`` draws, seeded, what a real rig would hide from the lab:

- all 13 tuned base parameters (``DEFAULT_FREE``) perturbed by up to +-10 %, l_SEE,0 by
  +-1 % and l_CE,opt by +-2 % (the lab gets the unperturbed parameter file);
- an extra moving mass (0-20 g) and an electromechanical delay (0-10 ms, whole ms: the
  stimulation reaches the muscle that much after the recorded onset);
- a transducer offset per isometric trial (SD 0.05 N) and trial-to-trial F_max
  variability (SD 1 %);
- sensor noise beyond quantisation: white position noise before the encoder's
  quantisation (0.5-3 um) and white force noise on top of the transducer's own
  (0.005-0.02 N), neither written into the metadata;
- optionally a mechanism of the library at a magnitude from its draw range, and
  optionally an effect *outside* the library (``OUT_OF_LIBRARY``):
  ``fatigue`` - the excitation reaching the muscle decays during each stimulation,
  u(t) = level (1 - phi (1 - exp(-(t - t_on) / tau))), phi 0.15-0.3, tau 0.2-0.5 s, while
  the recorded stimulation column stays the nominal rectangle (isometric plateaus sag,
  shortening slows within a trial: no nuisance and no mechanism scales or shifts that);
  ``two_mechanisms`` - external damping and dry friction at once (each alone explains
  part of it).

``write_truth_dataset`` runs a protocol through the core under such a truth, reads it
through the instrument models and writes it in the recording format, with the nominal
load, timing and stimulation in the files and the truth in ``manifest.json`` and each
trial's ``"simulation"`` block (which the lab never reads).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..checks import value_text
from ..instruments import instrument_readings
from ..io import columns_from_result, meta_from_result, write_trial
from ..model import Config, Mode, TrialPlan, simulate_trial
from ..protocol import Protocol, load_protocol, parameter_file_ref
from .mechanisms import DEFAULT_FREE, MECHANISMS, NONE, ModelSpec, base_spec, parameter_spec, set_values
from .result import clean, write_json_atomic

__all__ = ["Truth", "OUT_OF_LIBRARY", "draw_truth", "write_truth_dataset", "FatiguePlan"]

#: Effects outside the lab's library that ``draw_truth`` can hide.
OUT_OF_LIBRARY = ("fatigue", "two_mechanisms")


@dataclass(frozen=True)
class FatiguePlan(TrialPlan):
    """A trial plan whose applied excitation decays during the stimulation (the truth's
    fatigue); ``stim_array`` is what reaches the muscle, not what was recorded."""
    fatigue_fraction: float = 0.0
    fatigue_tau_s: float = 1.0

    def stim_array(self) -> np.ndarray:
        s = super().stim_array()
        if self.fatigue_fraction <= 0:
            return s
        t = np.arange(s.size) * 1e-3 - self.stim_on_s
        decay = 1.0 - self.fatigue_fraction * (1.0 - np.exp(-np.maximum(t, 0.0) / self.fatigue_tau_s))
        return s * decay


@dataclass
class Truth:
    """What the simulated rig really is (SI units)."""
    spec: ModelSpec
    mechanism: str = NONE
    mechanism_parameters: dict = field(default_factory=dict)
    out_of_library: str | None = None
    base_factors: dict = field(default_factory=dict)       # parameter -> truth / file
    extra_moving_mass_kg: float = 0.0
    delay_s: float = 0.0
    force_offset_sd_N: float = 0.0
    fmax_sd: float = 0.0
    position_noise_sd_m: float = 0.0
    force_noise_sd_N: float = 0.0
    fatigue_fraction: float = 0.0
    fatigue_tau_s: float = 1.0
    # noise no white-noise estimator sees (set by hand; draw_truth leaves them 0): AR(1)
    # force noise (marginal SD, lag-1 coefficient) and mains hum (amplitude, frequency)
    force_noise_ar1_sd_N: float = 0.0
    force_noise_ar1_phi: float = 0.0
    mains_hum_N: float = 0.0
    mains_hz: float = 50.0
    # recorded height per true height (a reel off its nominal circumference; set by hand)
    encoder_scale: float = 1.0

    @property
    def expected_cause(self) -> str:
        """What an honest lab should answer."""
        return "unexplained" if self.out_of_library else self.mechanism

    def as_dict(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k != "spec"}
        d["variant"] = self.spec.variant.value
        d["expected_cause"] = self.expected_cause
        return d


def draw_truth(config: Config, rng: np.random.Generator, mechanism: str | None = None,
               magnitude: Mapping[str, float] | None = None, out_of_library: str | None = None,
               perturb: float = 0.10, nuisances: bool = True, sensor_noise: bool = True) -> Truth:
    """A seeded truth (module docstring). ``mechanism`` from the library (or none);
    ``magnitude`` its parameters (default: drawn from its draw range); ``out_of_library``
    one of ``OUT_OF_LIBRARY``; ``perturb`` the relative range of the 13 tuned parameters;
    ``nuisances`` / ``sensor_noise`` off for controlled experiments."""
    spec = base_spec(config)
    m = config.muscle
    factors = {}
    for name in DEFAULT_FREE:
        factors[name] = float(rng.uniform(1 - perturb, 1 + perturb)) if perturb else 1.0
    factors["l_SEE0_m"] = float(rng.uniform(0.99, 1.01)) if perturb else 1.0
    factors["l_CE_opt_m"] = float(rng.uniform(0.98, 1.02)) if perturb else 1.0
    # the truth as drawn, not clipped to the lab's bounds (the lab must reach it)
    spec = set_values(spec, {parameter_spec(name).path: getattr(m, name) * f for name, f in factors.items()})
    mech_vals: dict = {}
    name = NONE if mechanism in (None, NONE) else mechanism
    if out_of_library is not None and out_of_library not in OUT_OF_LIBRARY:
        raise ValueError(f"out_of_library = {out_of_library!r}; allowed: {', '.join(OUT_OF_LIBRARY)}")
    if name != NONE:
        if name not in MECHANISMS:
            raise ValueError(f"mechanism = {mechanism!r} is unknown; allowed: none, " + ", ".join(MECHANISMS))
        mech = MECHANISMS[name]
        mech_vals = dict(magnitude) if magnitude else mech.draw(rng)
        spec = mech.apply(spec, mech_vals)
    t = Truth(spec, name, mech_vals, out_of_library, factors)
    if out_of_library == "fatigue":
        t.fatigue_fraction = float(rng.uniform(0.15, 0.3))
        t.fatigue_tau_s = float(rng.uniform(0.2, 0.5))
    elif out_of_library == "two_mechanisms":
        ext = MECHANISMS["external_damping"]
        fric = MECHANISMS["coulomb_friction"]
        a, b = ext.draw(rng), fric.draw(rng)
        spec = fric.apply(ext.apply(t.spec, a), b)
        t.spec = spec
        t.mechanism_parameters = {**t.mechanism_parameters, **a, **b}
    if nuisances:
        t.extra_moving_mass_kg = float(rng.uniform(0.0, 0.02))
        t.delay_s = float(rng.integers(0, 11)) * 1e-3
        t.force_offset_sd_N = 0.05
        t.fmax_sd = 0.01
    if sensor_noise:
        t.position_noise_sd_m = float(rng.uniform(0.5e-6, 3e-6))
        t.force_noise_sd_N = float(rng.uniform(0.005, 0.02))
    return t


def write_truth_dataset(out_dir: str | Path, truth: Truth, protocol: str | Path | Protocol = "reduced",
                        seed: int = 0, overwrite: bool = False) -> dict:
    """Simulate ``protocol`` under ``truth`` and write it (nominal load, timing and
    stimulation in the files); returns the manifest (also manifest.json)."""
    config = truth.spec.config
    # the one protocol definition (hill_rig_ros.protocol: 'paper', 'reduced', 'tiny' or a file)
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol, l_m0_m=config.rig.l_m0_m)
    trials = proto.trials
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed = {value_text(seed)}; allowed: integer >= 0")
    out = Path(out_dir)
    seeds = np.random.SeedSequence(seed).spawn(len(trials))
    l_m0 = config.rig.l_m0_m
    names = []
    for i, (pt, ss) in enumerate(zip(trials, seeds)):
        rng = np.random.default_rng(ss)
        length = pt.length_m
        nominal = pt.plan
        plan = FatiguePlan(nominal.stim_on_s + truth.delay_s, nominal.stim_duration_s, nominal.release_s,
                           nominal.duration_s, nominal.stim_level, truth.fatigue_fraction, truth.fatigue_tau_s)
        spec = truth.spec
        fmax_factor = 1.0
        if truth.fmax_sd > 0:
            fmax_factor = float(1.0 + truth.fmax_sd * rng.standard_normal())
            spec = set_values(spec, {"muscle.F_max_N": spec.config.muscle.F_max_N * fmax_factor})
        load = None if pt.load_kg is None else pt.load_kg + truth.extra_moving_mass_kg
        res = simulate_trial(spec.config, pt.mode, plan, load_kg=load, length_m=length,
                             variant=spec.variant, extensions=spec.extensions)
        offset = float(truth.force_offset_sd_N * rng.standard_normal()) if pt.mode is Mode.ISOMETRIC else 0.0
        seen = dataclasses.replace(res) if hasattr(res, "__dataclass_fields__") else res
        jitter = truth.position_noise_sd_m * rng.standard_normal(res.height_m.size)
        jitter[0] = 0.0     # the encoder is zeroed on the resting load at the trial start
        seen.height_m = res.height_m * truth.encoder_scale + jitter
        seen.f_mtc_N = res.f_mtc_N + offset + truth.force_noise_sd_N * rng.standard_normal(res.f_mtc_N.size)
        if truth.force_noise_ar1_sd_N > 0 or truth.mains_hum_N > 0:
            # a stream of its own: truths without these draw exactly what they drew before
            seen.f_mtc_N = seen.f_mtc_N + _coloured_force_noise(truth, res.f_mtc_N.size, np.random.default_rng([seed, i, 7]))
        trial_seed = int(ss.generate_state(1)[0])
        readings = instrument_readings(seen, config.instruments, seed=trial_seed)
        cond = (f"{pt.load_kg * 1e3:.0f}g" if pt.mode is not Mode.ISOMETRIC else f"{pt.length_m / l_m0:.2f}lm0")
        name = f"{i:02d}_{pt.mode.value}_{cond}"
        sim = {"variant": spec.variant.value, **parameter_file_ref(config),
               "seed": trial_seed, "truth": truth.as_dict(), "fmax_factor": fmax_factor, "force_offset_N": offset}
        cols = columns_from_result(res, readings)
        cols["stim"] = TrialPlan(nominal.stim_on_s, nominal.stim_duration_s, nominal.release_s,
                                 nominal.duration_s, nominal.stim_level).stim_array()
        meta = meta_from_result(res, config.instruments, simulation=clean(sim), trial_index=i, condition=cond)
        meta["load_kg"] = None if pt.mode is Mode.ISOMETRIC else pt.load_kg
        for key in ("stim_on_s", "stim_duration_s", "duration_s", "stim_level"):
            meta[key] = getattr(nominal, key)
        write_trial(out, name, cols, meta, overwrite=overwrite)
        names.append(name)
    manifest = {"format": "hill-rig-lab-manifest/1", "truth": clean(truth.as_dict()),
                "mechanism": truth.mechanism, "expected_cause": truth.expected_cause,
                "protocol": protocol if isinstance(protocol, str) else "custom", "seed": seed,
                "trials": names}
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def _coloured_force_noise(truth: Truth, n: int, rng: np.random.Generator) -> np.ndarray:
    """AR(1) noise of marginal SD ``force_noise_ar1_sd_N`` plus mains hum (random phase)."""
    out = np.zeros(n)
    if truth.force_noise_ar1_sd_N > 0:
        phi, sd = truth.force_noise_ar1_phi, truth.force_noise_ar1_sd_N
        w = rng.standard_normal(n) * sd * math.sqrt(1.0 - phi * phi)
        out[0] = rng.standard_normal() * sd
        for k in range(1, n):
            out[k] = phi * out[k - 1] + w[k]
    if truth.mains_hum_N > 0:
        t = np.arange(n) * 1e-3
        out += truth.mains_hum_N * np.sin(2.0 * math.pi * truth.mains_hz * t + rng.uniform(0.0, 2.0 * math.pi))
    return out
