"""The Predictor's worker path gives the fit what the in-process path gives it.

The second method is the in-process simulation (``workers=0``, full predictions): what the
observations read of a worker's lean prediction, and what ``each`` makes of it, must be
bit for bit the same.
"""
from pathlib import Path

import numpy as np
import pytest

from hill_rig_ros.lab.api import load_observations
from hill_rig_ros.io.importer import import_dataset
from hill_rig_ros.lab.dataset import make_dataset
from hill_rig_ros.lab.mechanisms import base_spec, set_values
from hill_rig_ros.lab.simulate import Prediction, Predictor
from hill_rig_ros.model import load_config

DIGITIZED = Path(__file__).resolve().parent / "data" / "guenther2007_measured_digitized"


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    d = tmp_path_factory.mktemp("predictor")
    make_dataset(d, None, protocol="tiny", seed=3)
    return load_observations(d)


def _specs():
    s = base_spec(load_config())
    return [s, set_values(s, {"muscle.F_max_N": 29.0, "nuisance.delay_s": 0.004})]


def _read(obs, pr, preds):
    return [o.model_minus_data(preds[pr.trial_condition[i]]) for i, o in enumerate(obs)]


def test_lean_predictions_read_the_same_as_full_ones(trials):
    specs = _specs()
    with Predictor(trials, workers=0) as here:
        full = here.predict_many(specs)
    with Predictor(trials, workers=2) as pool:
        lean = pool.predict_many(specs, lean=True)
    for f, ln in zip(full, lean):
        for a, b in zip(_read(trials, here, f), _read(trials, pool, ln)):
            assert a.size > 0 and np.array_equal(a, b)
        # only the samples the observations read were sent: the rest is not a value
        p = next(iter(ln.values()))
        assert np.isnan(p.height_m).any() or np.isnan(p.force_N).any()


def test_each_is_applied_per_spec_in_spec_order(trials):
    specs = _specs()
    with Predictor(trials, workers=2) as pool:
        preds = pool.predict_many(specs)
        sums = pool.predict_many(specs, each=lambda p: sum(float(np.nansum(x.force_N)) for x in p.values()))
    assert sums == [sum(float(np.nansum(x.force_N)) for x in p.values()) for p in preds]
    assert sums[0] != sums[1]


def test_an_observation_that_reads_the_whole_prediction_gets_all_of_it(tmp_path):
    files = ["concentric/31_concentric_piglet_guenther200.dat", "isometric/33_isometric_piglet_guenther100.dat"]
    import_dataset([DIGITIZED / f for f in files], tmp_path / "curves", source_format="guenther2007-digitized")
    curves = load_observations(tmp_path / "curves")
    assert all(c.prediction_samples is None for c in curves)
    with Predictor(curves[:3], workers=2) as pool:
        preds = pool.predict_many(_specs()[:1], lean=True)[0]
    assert all(isinstance(p, Prediction) and np.isfinite(p.force_N).all() and np.isfinite(p.height_m).all()
               for p in preds.values() if p.ok)
