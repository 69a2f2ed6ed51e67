"""Diagnosis: data vs model features with honest SDs, findings in words."""
import numpy as np
import pytest

from hill_rig_ros.lab import diagnose as D
from hill_rig_ros.lab.data import load_dataset
from hill_rig_ros.lab.dataset import make_dataset
from hill_rig_ros.lab.identify import FitProblem, fit, free_specs
from hill_rig_ros.lab.mechanisms import MECHANISMS, base_spec
from hill_rig_ros.lab.simulate import Predictor
from hill_rig_ros.model import load_config


@pytest.fixture(scope="module")
def null_compare(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab_diag_null")
    make_dataset(d, None, protocol="reduced", seed=4)
    trials = load_dataset(d)
    with Predictor(trials) as pr:
        res = fit(FitProblem(pr, base_spec(load_config()), free_specs(None)), max_nfev=15)
        disc, data_f, model_f = D.compare(trials, res, None, n_draws=4)
    return trials, res, disc, data_f, model_f


def test_when_the_model_is_the_truth_discrepancies_are_noise(null_compare):
    # data simulated by the base model itself: every feature difference must be
    # explained by the stated SDs (z ~ N(0, 1); allow a heavy tail, not a bias)
    trials, res, disc, _, _ = null_compare
    z = np.array([d.z for d in disc if np.isfinite(d.z)])
    assert len(z) >= 30
    assert np.median(np.abs(z)) < 1.5
    assert np.max(np.abs(z)) < 5.0
    features = {d.feature for d in disc}
    for f in ("lift_off_latency_s", "peak_velocity_m_per_s", "oscillation_frequency_hz", "damping_ratio",
              "oscillation_amplitude_m_per_s", "force_at_release_N", "passive_force_N", "plateau_force_N",
              "rise_time_s"):
        assert f in features and f in D.FEATURE_UNITS


def test_no_findings_when_the_model_is_the_truth(null_compare):
    trials, _, disc, data_f, model_f = null_compare
    assert D.findings(trials, disc, data_f, model_f) == []


def test_smoothed_and_exact_model_velocity_give_the_same_features(null_compare):
    # the MC draws use the exact model velocity, the compared model features the data's
    # smoother on the quantised height: both must agree within the velocity noise
    trials, res, _, _, _ = null_compare
    pr_preds = res.predictions
    for i, t in enumerate(trials):
        if t.mode == "isometric":
            continue
        p = pr_preds[res.problem.predictor.trial_condition[i]]
        a = D.model_features(t, p, smooth=True).values["peak_velocity_m_per_s"]
        b = D.model_features(t, p, smooth=False).values["peak_velocity_m_per_s"]
        assert abs(a - b) < max(5 * t.sigma_velocity_m_per_s, 5e-4 * abs(b)), t.name


def test_eigenoscillation_finding_for_missing_serial_damping(tmp_path):
    # Table 2 truth with force-dependent serial damping, the undamped model fitted to it:
    # the lab must say that the model's eigenoscillation decays too slowly (Sect. 3.2.3)
    make_dataset(tmp_path, "serial_damping_force_dependent", {"D_SE": 0.3, "R_SE": 0.01}, protocol="reduced",
                 seed=6)
    trials = load_dataset(tmp_path)
    with Predictor(trials) as pr:
        res = fit(FitProblem(pr, base_spec(load_config()), free_specs(None)), max_nfev=10)
        disc, data_f, model_f = D.compare(trials, res, None, n_draws=0)
    text = D.findings(trials, disc, data_f, model_f)
    assert any("oscillation" in s and "zeta" in s for s in text), text
    # and the numbers behind it: at 1800 g the data's oscillation decays faster
    dz = [d for d in disc if "_concentric_1800g" in d.trial and d.feature == "damping_ratio"][0]
    assert dz.data > dz.model + 3 * np.hypot(dz.data_sd, dz.model_sd)
    assert MECHANISMS  # the library is importable alongside


def test_discrepancy_without_any_sd_is_zero_when_equal_and_signed_infinite_otherwise():
    import warnings
    from hill_rig_ros.lab.diagnose import Discrepancy
    with warnings.catch_warnings():
        warnings.simplefilter("error")      # inf * sign(0) = nan came with a RuntimeWarning
        assert Discrepancy("t", "f", 1.0, 1.0, "m", 0.0, 0.0).z == 0.0
        assert Discrepancy("t", "f", 1.0, 2.0, "m", 0.0, float("nan")).z == float("inf")
        assert Discrepancy("t", "f", 2.0, 1.0, "m", 0.0, 0.0).z == -float("inf")
        assert Discrepancy("t", "f", 1.0, 2.0, "m", 0.3, 0.4).z == pytest.approx(2.0)
