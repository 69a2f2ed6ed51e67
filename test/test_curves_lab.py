"""The model lab on measured curves, end to end at reduced effort (a subset of the
digitized set: 2 loads in both modes, 2 isometric lengths)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hill_rig_ros.io.importer import import_dataset

DIGITIZED = Path(__file__).parent / "data" / "guenther2007_measured_digitized"
FILES = ["concentric/31_concentric_piglet_guenther200.dat", "concentric/31_concentric_piglet_guenther800.dat",
         "quickrelease/34_quickrelease_piglet_guenther200.dat", "quickrelease/34_quickrelease_piglet_guenther800.dat",
         "isometric/33_isometric_piglet_guenther100.dat", "isometric/33_isometric_piglet_guenther108.dat"]
EFFORT = dict(base_nfev=6, screen_nfev=2, refine_nfev=3, top=1, n_draws=1, loo_iter=1)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from hill_rig_ros.lab.curves import analyze_curves
    out = tmp_path_factory.mktemp("lab") / "subset"
    import_dataset([DIGITIZED / f for f in FILES], out, source_format="guenther2007-digitized")
    return out, analyze_curves(out, effort=EFFORT, workers=2, json_path=out.parent / "RESULT.json")


def test_the_lab_on_measured_curves_says_unexplained_with_numbers(lab):
    out, r = lab
    assert r["n_curves"] == 6 and r["format"].startswith("hill-rig-lab-result/")
    # no candidate brings the misfit near the digitizing error (chi^2 per point in the
    # thousands: the curves are precise, the models are not), so no cause can be named
    assert r["cause"] == "unexplained"
    assert any("beyond the noise" in n for n in r["notes"])
    assert r["best_candidate"] in r["causes_known"]
    # every curve has held-out predictions of the base model, in its own unit
    per = r["curves"]
    assert set(per) == {"c0200g_concentric", "c0800g_concentric", "q0200g_quick_release",
                        "q0800g_quick_release", "i100_isometric", "i108_isometric"}
    for name, c in per.items():
        assert c["held_out_rmse_base"] is not None and c["held_out_rmse_base"] > 10 * c["noise_sd"], name
    assert r["findings"][0].startswith("unexplained")
    assert sum("held-out RMS error" in f for f in r["findings"]) == 3          # one per figure
    # the starting point's discrepancies, per curve in numbers (Table 2: the 800 g quick release
    # starts at 27.69 N, the measured one at 26.97 N)
    t2 = r["stated"]["parameter_file_serial_damping_force_dependent"]["findings"]
    assert len(t2) == 6
    assert "start force 27.69 N vs 26.97 N measured" in next(f for f in t2 if f.startswith("quick release 800 g"))
    assert (out.parent / "RESULT.json").is_file()


def test_the_fitted_base_model_beats_table2_in_sample_on_the_concentric_curves(lab):
    """The standard Hill model fitted to these curves against Table 2's standard Hill
    model (same structure, the paper's hand-tuned values): the fit must do better where it
    puts its weight (Fig. 6 has the smallest digitizing error relative to the misfit)."""
    from hill_rig_ros.io.curve import read_curves
    from hill_rig_ros.lab.curves import load_curves
    from hill_rig_ros.lab.mechanisms import ModelSpec
    from hill_rig_ros.measured_story import evaluate
    from hill_rig_ros.model import Extensions, Variant, load_config
    out, r = lab
    curves = [c for c in load_curves(read_curves(out)) if c.observable == "velocity_time"]
    t2 = evaluate(curves, ModelSpec(load_config(), Variant.NONE, Extensions()))
    fit = evaluate(curves, r["_specs"]["base_fit"])
    rms_t2 = np.sqrt(np.mean([t2[c.name]["rmse"] ** 2 for c in curves]))
    rms_fit = np.sqrt(np.mean([fit[c.name]["rmse"] ** 2 for c in curves]))
    assert rms_fit < 0.8 * rms_t2
