"""Pure numerical core of hill_rig_ros (no ROS imports): Günther, Schmitt & Wank (2007).

parameters  frozen SI dataclasses, Enums, config loading and validation (Table 2)
elements    one function per equation of the paper (Eqs. 1, 4-24)
mechanics   the state-space contract: state (q, l_CE, x, v), inputs, packed parameters, rhs
integrate   adaptive Dormand-Prince / Rosenbrock over one sample with located events
rig         the 1 ms stepper (what the rig node calls)
trial       timed trial plans and the batch simulator (what the model lab calls)
"""
from .parameters import (
    Activation, Config, ConfigError, Extensions, HatzeParameters, HillActivation, InstrumentParameters, Mode,
    ModePlanDefaults, MuscleParameters, Phase, ProtocolDefaults, RigParameters, Variant, default_config_path,
    load_config, write_config,
)
from .rig import DT_S, Rig, Sample, check_stim, length_range_m
from .trial import TrialPlan, TrialResult, simulate_trial, simulate_trial_scipy

__all__ = [
    "Activation", "Config", "ConfigError", "Extensions", "HatzeParameters", "HillActivation",
    "InstrumentParameters", "Mode", "ModePlanDefaults", "MuscleParameters", "Phase", "ProtocolDefaults",
    "RigParameters", "Variant", "default_config_path", "load_config", "write_config", "DT_S", "Rig", "Sample", "check_stim",
    "length_range_m", "TrialPlan", "TrialResult", "simulate_trial", "simulate_trial_scipy",
]
