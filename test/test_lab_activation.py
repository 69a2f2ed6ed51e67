"""Activation dynamics from isometric onset and relaxation (issue 18 item 5): where a
relaxation is fitted data, the base fit frees beta_q beside tau_q, and both come back on
our own isometric recordings (perturbed truth with nuisances, data integrated 100x more
tightly than the lab predicts, through the instrument models; the lab reads the files)."""

import numpy as np
import pytest

from hill_rig_ros.lab import data as labdata
from hill_rig_ros.lab import truth as labtruth
from hill_rig_ros.lab.identify import FitProblem, NuisanceOptions, fit, free_specs
from hill_rig_ros.lab.mechanisms import base_spec, set_values
from hill_rig_ros.lab.pipeline import base_parameters
from hill_rig_ros.lab.search import fit_start
from hill_rig_ros.lab.simulate import Predictor
from hill_rig_ros.model import load_config, simulate_trial
from hill_rig_ros.protocol import parse_protocol

#: three isometric lengths, 0.4 s stimulation, 0.4 s of relaxation recorded
PROTOCOL = {"format": "hill-rig-protocol/1", "name": "isometric_relaxation",
            "timing": {"isometric": {"stim_on_s": 0.1, "stim_duration_s": 0.4, "duration_s": 0.9}},
            "series": [{"name": "isometric", "mode": "isometric", "lengths_rel": [0.94, 1.0, 1.06]}]}
#: the truth against the parameter file (Table 2: tau_q 25 ms, beta_q 1)
TAU_Q, BETA_Q, FMAX_FACTOR = 0.034, 1.6, 1.04
NUISANCES = NuisanceOptions(extra_mass=False, delay=True, lengths=False, force_offsets=True,
                            fmax_variability=True, encoder_scale=False)


@pytest.fixture(scope="module")
def relaxation_dataset(tmp_path_factory):
    config = load_config()
    spec = set_values(base_spec(config), {"muscle.tau_q_s": TAU_Q, "muscle.beta_q": BETA_Q,
                                          "muscle.F_max_N": config.muscle.F_max_N * FMAX_FACTOR})
    truth = labtruth.Truth(spec, delay_s=0.003, force_offset_sd_N=0.05, fmax_sd=0.01, force_noise_sd_N=0.01)
    proto = parse_protocol(PROTOCOL, l_m0_m=config.rig.l_m0_m)
    d = tmp_path_factory.mktemp("iso_relax")
    mp = pytest.MonkeyPatch()
    # not the lab's own numbers: the data integrated with a 100x tighter tolerance
    mp.setattr(labtruth, "simulate_trial", lambda *a, **k: simulate_trial(*a, **{**k, "rtol": 1e-9}))
    try:
        labtruth.write_truth_dataset(d, truth, protocol=proto, seed=5)
    finally:
        mp.undo()
    return d


def test_the_default_free_set_frees_beta_q_only_where_a_relaxation_is_fitted(relaxation_dataset):
    config = load_config()
    with_relax = labdata.load_dataset(relaxation_dataset)
    without = labdata.load_dataset(relaxation_dataset, windows=labdata.Windows(isometric_after_stim_s=0.0))
    assert all(t.fits_relaxation for t in with_relax) and not any(t.fits_relaxation for t in without)
    names = {p.name for p in base_parameters(config, None, NUISANCES, with_relax)}
    assert {"tau_q_s", "beta_q"} <= names
    names = {p.name for p in base_parameters(config, None, NUISANCES, without)}
    assert "tau_q_s" in names and "beta_q" not in names
    # and the data agree: without the relaxation beta_q has no effect on any residual
    for trials, visible in ((with_relax, True), (without, False)):
        with Predictor(trials, workers=0) as pr:
            prob = FitProblem(pr, base_spec(config), free_specs(["beta_q"]))
            col = prob.jacobian(prob.start_z())[:, 0]
        assert bool(np.linalg.norm(col) > 10.0) is visible


def test_tau_q_and_beta_q_are_recovered_from_onset_and_relaxation(relaxation_dataset):
    config = load_config()
    trials = labdata.load_dataset(relaxation_dataset)
    free = free_specs(["F_max_N", "tau_q_s", "beta_q"]) + [p for p in NUISANCES.free_specs(config)]
    with Predictor(trials) as pr:
        # from the parameter file, the delay mid-range (as the lab starts its base fit)
        res = fit(FitProblem(pr, fit_start(base_spec(config), free), free, nuisance=NUISANCES), max_nfev=30)
    for name, truth in (("tau_q_s", TAU_Q), ("beta_q", BETA_Q),
                        ("F_max_N", config.muscle.F_max_N * FMAX_FACTOR)):
        est = res.estimates[name]
        assert est.identifiable, (name, est.reason)
        # the reported interval (value +- 2 SD) holds the truth and is informative
        assert abs(est.value - truth) <= 2.0 * est.sd, (name, est.value, est.sd, truth)
        assert est.sd < 0.05 * truth, (name, est.sd)
    # and the start (the parameter file) was outside it: the data moved the estimate
    assert abs(config.muscle.beta_q - res.values["beta_q"]) > 4.0 * res.estimates["beta_q"].sd
    assert abs(config.muscle.tau_q_s - res.values["tau_q_s"]) > 4.0 * res.estimates["tau_q_s"].sd
