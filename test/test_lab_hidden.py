"""Hidden effects: the lab must name the mechanism hidden in simulated data (issue 4, §6).

Each case draws — seeded — the mechanism's magnitude from its physiological draw range
(``Mechanism.draw``, chosen comfortably above the detection limits measured by
benchmarks/bench_lab_detection.py) and perturbs seven base parameters of the truth by up
to ±5 % (so the lab's parameter file is not the truth), simulates the reduced protocol
through the instrument models, and hands the lab only the directory. Required: the named
cause is the hidden one, and the held-out gain is positive beyond the noise; the null
case gives ``none`` and no gain. Every mechanism of the library is hidden once.
"""
import json
import math

import numpy as np
import pytest

from hill_rig_ros.lab import cli as labcli
from hill_rig_ros.lab.api import analyze
from hill_rig_ros.lab.dataset import make_dataset
from hill_rig_ros.lab.mechanisms import MECHANISMS, NONE, mechanism_names
from hill_rig_ros.model import load_config

PERTURBED = ("F_max_N", "A_rel0", "B_rel0_per_s", "tau_q_s", "dU_SEE_nll", "dW_asc", "nu_PEE")
CASES = [(NONE, 1)] + [(name, 20 + i) for i, name in enumerate(MECHANISMS)]


def hidden_dataset(directory, mechanism, seed):
    rng = np.random.default_rng(seed)
    magnitude = None if mechanism == NONE else MECHANISMS[mechanism].draw(rng)
    m = load_config().muscle
    base = {n: getattr(m, n) * rng.uniform(0.95, 1.05) for n in PERTURBED}
    make_dataset(directory, None if mechanism == NONE else mechanism, magnitude, protocol="reduced",
                 seed=seed, base_overrides=base)
    return magnitude


def test_every_mechanism_is_hidden_in_this_suite():
    assert {c for c, _ in CASES} == set(mechanism_names())


@pytest.mark.parametrize("mechanism, seed", CASES, ids=[c for c, _ in CASES])
def test_hidden_mechanism_is_named_with_held_out_gain(tmp_path, mechanism, seed):
    magnitude = hidden_dataset(tmp_path, mechanism, seed)
    res = analyze(tmp_path, effort="fast")
    json.dumps(res)  # JSON-clean
    assert res["cause"] == mechanism, (res["ranking"][:3], res["notes"])
    names = [r["cause"] for r in res["ranking"]]
    assert sorted(names) == sorted(mechanism_names())
    scores = [r["score"] for r in res["ranking"]]
    assert scores == sorted(scores) and res["margin"] >= 0
    if mechanism == NONE:
        assert res["gain"] is None
        return
    g = res["gain"]
    # gain beyond noise: the extended model's held-out velocity error is below the base
    # model's by more than three times the smoothed-velocity noise, and its force error
    # is no worse than the base model's plus the transducer noise
    assert g["velocity_rmse_base_m_per_s"] - g["velocity_rmse_extended_m_per_s"] > 3 * g["velocity_noise_m_per_s"]
    assert g["force_rmse_extended_N"] <= g["force_rmse_base_N"] + g["force_noise_N"]
    # the extension's own parameters come back near the hidden values (fast effort:
    # loose tolerance, and only where the parameter is identifiable)
    for name, true in magnitude.items():
        est = res["parameters"][name]
        if est["identifiable"]:
            assert est["value"] == pytest.approx(true, rel=0.5, abs=0.02 * (true or 1.0)), name


def test_cli_writes_result_and_report(tmp_path):
    data = tmp_path / "data"
    make_dataset(data, "serial_damping_force_dependent", {"D_SE": 0.3, "R_SE": 0.01}, protocol="reduced", seed=5)
    out = tmp_path / "out"
    import argparse
    ap = argparse.ArgumentParser()
    labcli.add_subcommands(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["analyze", str(data), "--json", str(out / "RESULT.json"), "--report", str(out),
                          "--effort", "fast", "--quiet"])
    assert labcli.run(args) == 0
    res = json.loads((out / "RESULT.json").read_text())
    # schema of issue 4 §5
    for key in ("cause", "ranking", "margin", "gain", "discrepancies", "parameters"):
        assert key in res
    assert res["cause"] == "serial_damping_force_dependent"
    assert all({"cause", "score"} <= set(r) for r in res["ranking"])
    assert {"velocity_rmse_base_m_per_s", "velocity_rmse_extended_m_per_s", "force_rmse_base_N",
            "force_rmse_extended_N"} <= set(res["gain"])
    assert res["discrepancies"] and all({"trial", "feature", "data", "model", "unit"} <= set(d)
                                        for d in res["discrepancies"])
    for p in res["parameters"].values():
        assert {"value", "sd", "unit", "identifiable"} <= set(p)
    # Table 2's d_SE,max = 60 N s/m comes back (derived from D_SE, F_max, A_rel0, B_rel0)
    assert res["parameters"]["d_SE_max_N_s_per_m"]["value"] == pytest.approx(60.0, rel=0.02)
    # the report: Markdown and the figures of the paper
    md = (out / "report.md").read_text()
    for fig in ("velocity_time.png", "force_velocity.png", "isometric_force.png", "residual_spectra.png",
                "ranking.png", "gain.png"):
        assert (out / fig).stat().st_size > 1000 and fig in md
    # the eigenoscillation story is told in words and numbers
    assert any("zeta" in f or "eigenoscillation" in f for f in res["findings"])
    assert not any(math.isnan(x) for d in res["discrepancies"] for x in (d["data"] or 0.0, d["model"] or 0.0))


def test_make_dataset_rejects_bad_requests(tmp_path):
    with pytest.raises(ValueError, match="unknown"):
        make_dataset(tmp_path, "no_such_mechanism", 1.0)
    with pytest.raises(ValueError, match="not a parameter"):
        make_dataset(tmp_path, "external_damping", {"R_SE": 0.1})
    with pytest.raises(ValueError, match="out of the lab's bounds"):
        make_dataset(tmp_path, "external_damping", 1e6)
    with pytest.raises(ValueError, match="protocol"):
        make_dataset(tmp_path, None, protocol="weekly")
