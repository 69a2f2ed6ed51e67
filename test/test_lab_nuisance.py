"""Nuisances are parameters (issue 8, section 1): fitted, reported, switchable off."""
import dataclasses
import json

import numpy as np
import pytest

from hill_rig_ros.lab import data as labdata
from hill_rig_ros.lab.identify import FitProblem, NuisanceOptions, fit, free_specs
from hill_rig_ros.lab.mechanisms import Nuisance, base_spec, set_values
from hill_rig_ros.lab.simulate import Predictor, simulate_condition
from hill_rig_ros.lab.truth import draw_truth, write_truth_dataset
from hill_rig_ros.model import load_config


def test_before_the_delayed_stimulation_a_passively_lifted_load_moves_unstimulated():
    # a light load on a long MTC with a short PEE (L_PEE0 0.91 of the file) rises from t = 0
    # on the passive force alone; with a 10 ms delay the muscle is not yet stimulated then,
    # so the first 10 ms are those of a trial that is never stimulated - not a copy of the
    # stimulated trial shifted by 10 ms (which would hold the load still until 10 ms)
    from hill_rig_ros.lab.data import Condition
    cfg = load_config()
    cfg = cfg.replace_muscle(L_PEE0=0.91 * cfg.muscle.L_PEE0)
    cond = Condition("concentric", 0.1, 0.062, 0.0, 0.5, 1.0, None, 0.1, None)
    spec = set_values(base_spec(cfg), {"nuisance.delay_s": 10e-3})
    delayed = simulate_condition(spec, cond)
    never = simulate_condition(base_spec(cfg), dataclasses.replace(cond, stim_level=0.0))
    prompt = simulate_condition(base_spec(cfg), cond)
    # equal to the integration tolerance (the dense stepper ends a segment where STIM switches)
    np.testing.assert_allclose(delayed.height_m[:11], never.height_m[:11], rtol=0, atol=1e-9)
    assert never.height_m[10] > 0.5e-3                      # the passive lift is real: > 0.5 mm
    assert np.max(np.abs(delayed.height_m[10:90] - prompt.height_m[:80])) > 0.5e-3


@pytest.fixture(scope="module")
def heavy_dataset(tmp_path_factory):
    """The issue's example: the moving mass is 5 g above the recorded 100 g load (and
    1000 g + 5 g), nothing else differs from the parameter file."""
    d = tmp_path_factory.mktemp("lab_heavy")
    cfg = load_config()
    truth = draw_truth(cfg, np.random.default_rng(0), perturb=0.0, nuisances=False, sensor_noise=False)
    truth.extra_moving_mass_kg = 0.005
    write_truth_dataset(d, truth, "tiny", seed=2)
    return d


def _base_fit(directory, nuisance):
    cfg = load_config()
    trials = labdata.load_dataset(directory)
    free = free_specs(["F_max_N", "A_rel0", "B_rel0_per_s", "tau_q_s", "dU_SEE_nll", "dU_SEE_l"]) \
        + nuisance.free_specs(cfg)
    with Predictor(trials, workers=2) as pr:
        prob = FitProblem(pr, base_spec(cfg), free, nuisance=nuisance)
        return fit(prob, max_nfev=25)


def test_extra_mass_is_fitted_and_without_it_the_fit_fails(heavy_dataset):
    on = _base_fit(heavy_dataset, NuisanceOptions(delay=False, lengths=False, fmax_variability=False))
    off = _base_fit(heavy_dataset, NuisanceOptions.off())
    g_on, g_off = on.goodness(), off.goodness()
    assert all(c.within_noise for c in g_on.values()), {k: c.chi2_per_residual for k, c in g_on.items()}
    assert not g_off["position"].within_noise
    assert on.values["extra_moving_mass_kg"] == pytest.approx(0.005, abs=5e-4)
    est = on.estimates["extra_moving_mass_kg"]
    assert est.identifiable and est.sd < 5e-4


def test_the_extra_mass_enters_the_core_as_load(heavy_dataset):
    trials = labdata.load_dataset(heavy_dataset)
    spec = base_spec(load_config())
    t = next(t for t in trials if t.mode == "concentric")
    heavy = set_values(spec, {"nuisance.extra_moving_mass_kg": 0.01})
    p0, p1 = simulate_condition(spec, t.condition), simulate_condition(heavy, t.condition)
    # a heavier load lifts off later (the muscle must first reach (m + dm) g)
    assert p1.lift_off_time_s > p0.lift_off_time_s
    assert Nuisance().extra_moving_mass_kg == 0.0


def test_force_offsets_are_profiled_per_trial(tmp_path):
    cfg = load_config()
    truth = draw_truth(cfg, np.random.default_rng(1), perturb=0.0, nuisances=False, sensor_noise=False)
    truth.force_offset_sd_N = 0.2
    write_truth_dataset(tmp_path, truth, "tiny", seed=3)
    trials = labdata.load_dataset(tmp_path)
    with Predictor(trials, workers=0) as pr:
        spec = base_spec(cfg)
        on = FitProblem(pr, spec, free_specs(["F_max_N"]), nuisance=NuisanceOptions(
            extra_mass=False, delay=False, lengths=False, fmax_variability=False))
        off = FitProblem(pr, spec, free_specs(["F_max_N"]), nuisance=NuisanceOptions.off())
        preds = pr.predict(spec)
        r_on, r_off = on.residual_from(preds), off.residual_from(preds)
        nu = on.trial_nuisances(preds)
    iso = [i for i, t in enumerate(trials) if t.mode == "isometric"]
    # the offset is the mean of data - model over the window: the profiled residual has mean 0
    a, b = on.offsets[iso[0]]
    assert abs(float(np.mean(r_on[a:b]))) < 1e-9
    assert float(r_on @ r_on) < float(r_off @ r_off)
    name = trials[iso[0]].name
    e = (preds[pr.trial_condition[iso[0]]].force_N[trials[iso[0]].residual_index]
         - trials[iso[0]].force_N[trials[iso[0]].residual_index])
    assert nu[name]["offset_N"] == pytest.approx(-float(np.mean(e)), rel=1e-6)


_QR_TWICE = """format: hill-rig-protocol/1
name: quick_release_twice
rest_s: 0.0
timing:
  isometric:     {stim_on_s: 0.1, stim_duration_s: 0.6, duration_s: 0.8}
  quick_release: {stim_on_s: 0.0, stim_duration_s: 1.0, release_s: 0.6, duration_s: 1.0}
series:
  - {name: isometric, mode: isometric, lengths_rel: [1.00]}
  - {name: quick_release, mode: quick_release, length_rel: 1.00, loads_kg: [0.2], repeats: 2}
"""


@pytest.fixture(scope="module")
def qr_twice(tmp_path_factory):
    """One 200 g quick release recorded twice, each with its own F_max (SD 2 %), white
    sensor noise; parameters, mass and timing as in the file."""
    d = tmp_path_factory.mktemp("lab_qr_twice")
    proto = d / "protocol.yaml"
    proto.write_text(_QR_TWICE)
    truth = draw_truth(load_config(), np.random.default_rng(5), perturb=0.0, nuisances=False)
    truth.fmax_sd = 0.02
    write_truth_dataset(d / "data", truth, str(proto), seed=7)
    return d / "data"


@pytest.mark.parametrize("mode", ["quick_release", "concentric"])
def test_the_delay_moves_the_stimulation_not_the_record(qr_twice, mode):
    from hill_rig_ros.model import simulate_trial
    cfg = load_config()
    trials = labdata.load_dataset(qr_twice)
    t = next(t for t in trials if t.mode == "quick_release")
    c = t.condition if mode == "quick_release" else dataclasses.replace(
        t.condition, mode="concentric", release_s=None, load_kg=0.5)
    p3 = simulate_condition(set_values(base_spec(cfg), {"nuisance.delay_s": 3e-3}), c)
    # the definition: the stimulation reaches the muscle 3 ms later, the release stays put
    plan = dataclasses.replace(c.plan, stim_on_s=c.stim_on_s + 3e-3)
    ref = simulate_trial(cfg, c.mode, plan, load_kg=c.load_kg, length_m=c.length_m)
    np.testing.assert_array_equal(p3.height_m, ref.height_m)
    # continuous in the delay (the optimiser's finite differences need it)
    p2 = simulate_condition(set_values(base_spec(cfg), {"nuisance.delay_s": 2e-3}), c)
    p3m = simulate_condition(set_values(base_spec(cfg), {"nuisance.delay_s": 3e-3 - 1e-6}), c)
    step = np.max(np.abs(p3.height_m - p2.height_m))
    assert step > 0 and np.max(np.abs(p3m.height_m - p3.height_m)) < 2e-3 * step


def test_repeated_quick_releases_are_simulated_at_their_own_f_max(qr_twice):
    cfg = load_config()
    trials = labdata.load_dataset(qr_twice)
    qr = [i for i, t in enumerate(trials) if t.mode == "quick_release"]
    truth = {trials[i].name: json.loads((qr_twice / f"{trials[i].name}.json").read_text())["simulation"]["fmax_factor"]
             for i in qr}
    assert abs(truth[trials[qr[0]].name] - truth[trials[qr[1]].name]) > 1e-3   # the draw differs per trial
    nopts = NuisanceOptions(extra_mass=False, delay=False, lengths=False)
    with Predictor(trials, workers=0) as pr:
        assert pr.trial_condition[qr[0]] != pr.trial_condition[qr[1]]   # one simulation each
        prob = FitProblem(pr, base_spec(cfg), free_specs(["F_max_N"]), nuisance=nopts)
        z = prob.start_z()

        def chi2(i):
            p = prob.predictions(z)[pr.trial_condition[i]]
            e = prob.profile(i, prob.raw_residual(i, p))[0][:trials[i].residual_index.size]
            return float(e @ e) / e.size

        linear = [chi2(i) for i in qr]
        for _ in range(3):
            prob.recentre(z)
        simulated = [chi2(i) for i in qr]
        got = prob.trial_nuisances(prob.predictions(z))
    # the linear profile alone cannot follow a light load released from a different force
    assert max(linear) > 10.0
    # simulated at the profiled factor: the residual is the sensor noise, the factor the truth's
    assert max(simulated) < 1.5, simulated
    for i in qr:
        assert got[trials[i].name]["fmax_factor"] == pytest.approx(truth[trials[i].name], abs=2e-3)


def test_corrected_heights_never_go_below_the_support(heavy_dataset):
    # F_max 3 % too high: each concentric trial's profiled F_max factor is below 1, and its
    # linear correction (a later lift-off) is negative around the simulated lift-off, where
    # the load sits on its support
    cfg = load_config()
    trials = labdata.load_dataset(heavy_dataset)
    spec = set_values(base_spec(cfg), {"muscle.F_max_N": 1.03 * cfg.muscle.F_max_N})
    with Predictor(trials, workers=0) as pr:
        prob = FitProblem(pr, spec, free_specs(["F_max_N"]), nuisance=NuisanceOptions(
            extra_mass=False, delay=False, lengths=False, force_offsets=False))
        preds = prob.predictions(prob.start_z())
        conc = [i for i, t in enumerate(trials) if t.mode == "concentric"]
        assert conc
        for i in conc:
            p = preds[pr.trial_condition[i]]
            assert prob.trial_nuisances({pr.trial_condition[i]: p} | preds)[trials[i].name]["fmax_factor"] < 1.0
            assert np.min(prob.corrected_prediction(i, p).height_m) >= 0.0


def test_the_encoder_scale_is_fitted(tmp_path):
    # a reel 1 % larger than its nominal circumference: every recorded height is 1.01 of
    # the true one (truth side: Truth.encoder_scale), on a perturbed null truth; the lab
    # fits that scale and finds nothing else (measured without the nuisance, on this truth
    # with its recorded counts scaled by 1.01: "unexplained", position chi^2/N 24)
    from hill_rig_ros.lab.api import analyze
    truth = draw_truth(load_config(), np.random.default_rng(70_000), None)
    truth.encoder_scale = 1.01
    write_truth_dataset(tmp_path, truth, "reduced", seed=0)
    effort = {"base_nfev": 25, "screen_nfev": 5, "refine_nfev": 10, "top": 1, "n_draws": 1, "loo_iter": 1,
              "polish_nfev": 10, "extend_top": 1, "restarts": 1, "restart_nfev": 25}
    res = analyze(tmp_path, effort=effort)
    assert res["cause"] == "none", (res["notes"], res["goodness_of_fit"])
    scale = res["nuisance"]["encoder_scale"]
    # within 0.1 % (10 % of the imposed error; quantisation and noise allow far less)
    assert scale["value"] == pytest.approx(1.01, abs=1e-3) and scale["unit"] == "1"
    assert res["nuisance"]["options"]["encoder_scale"] is True
