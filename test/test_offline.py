"""The offline path end to end (issue 7): `hill-rig protocol` and `hill-rig main
--offline` as a user runs them (the installed console script in a subprocess), with
assertions on the files they write.

References: the protocol files' own numbers (config/protocol_tiny.yaml and
protocol_reduced.yaml, read here with yaml, not through the package), the recording
format's reader, physics (a concentric load rises, a heavier one less), and the hidden
truth of the story (Table 2 perturbed as issue 8 states, + force-dependent serial damping
at Table 2's D_SE, R_SE) that the lab, told only table2.yaml, must name.
"""
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hill_rig_ros.io.recording import read_dataset

REPO = Path(__file__).resolve().parents[1]
L0 = 0.0615  # l_m,0 of config/table2.yaml, m
#: the 13 parameters the paper tuned (Sect. 3.1), perturbed in the story's hidden truth
TUNED = ("F_max_N", "A_rel0", "B_rel0_per_s", "dW_des", "nu_CE_des", "dW_asc", "nu_CE_asc",
         "L_PEE0", "nu_PEE", "F_PEE", "dU_SEE_nll", "dU_SEE_l", "tau_q_s")


def hill_rig(*args, cwd, timeout=300):
    exe = shutil.which("hill-rig") or shutil.which("hill-rig", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "hill_rig_ros.cli"]
    return subprocess.run(cmd + list(args), cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_hill_rig_protocol_writes_the_protocol_seeded_and_resumable(tmp_path):
    tiny = yaml.safe_load((REPO / "config" / "protocol_tiny.yaml").read_text())
    loads = tiny["series"][1]["loads_kg"]
    r = hill_rig("protocol", "--protocol", "tiny", "--seed", "2", "--out", "a", "--first", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = hill_rig("protocol", "--protocol", "tiny", "--seed", "2", "--out", "a", "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "3 of 3 trials of tiny" in r.stdout
    trials = read_dataset(tmp_path / "a", include_simulation=True)
    assert [t.mode for t in trials] == ["isometric", "concentric", "concentric"]
    iso, c1, c2 = trials
    assert iso.mtc_length_m == pytest.approx(L0 * tiny["series"][0]["lengths_rel"][0], rel=1e-12)
    assert iso.n_samples == round(tiny["timing"]["isometric"]["duration_s"] * 1000)
    assert iso.force_N.max() > 20.0 and iso.load_kg is None  # an isometric contraction at l_0
    assert [c1.load_kg, c2.load_kg] == loads
    assert c1.mtc_length_m == pytest.approx(0.97 * L0, rel=1e-12) and c1.force_N is None
    assert c1.encoder_counts[-1] > c2.encoder_counts[-1] > 0  # both lift, the lighter one higher
    # one seeding scheme: trial i of a run with seed s has noise seed s * 10^6 + i
    assert [t.simulation["seed"] for t in trials] == [2_000_001, 2_000_002, 2_000_003]
    assert [t.meta["trial_index"] for t in trials] == [0, 1, 2]
    man = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert man["format"] == "hill-rig-manifest/1" and man["acquisition"] == "offline"
    assert man["trials"] == [t.name for t in trials] and man["n_trials"] == 3 and man["seed"] == 2
    # resumed = written in one go (same bytes); an existing run is not silently overwritten
    r = hill_rig("protocol", "--protocol", "tiny", "--seed", "2", "--out", "b", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for t in trials:
        for ext in (".csv", ".json"):
            assert (tmp_path / "a" / (t.name + ext)).read_bytes() == (tmp_path / "b" / (t.name + ext)).read_bytes()
    r = hill_rig("protocol", "--protocol", "tiny", "--seed", "2", "--out", "b", cwd=tmp_path)
    assert r.returncode == 2 and "already holds 3 trial(s)" in r.stderr


def test_trials_name_the_parameter_file_by_name_and_content_hash_not_by_its_path(tmp_path):
    """Issue 19 item 5: a run from a parameter file in a directory of the recording
    machine names it in every trial's ``simulation`` block and in the manifest by its
    name and the SHA-256 of its bytes (hashed here with hashlib), and the directory
    appears in no byte of the dataset."""
    home = tmp_path / "home_of_the_recording_machine"
    home.mkdir()
    params = home / "my_rig.yaml"  # Table 2 with a comment of its own: another file's hash
    params.write_bytes((REPO / "config" / "table2.yaml").read_bytes() + b"\n# my rig\n")
    sha = hashlib.sha256(params.read_bytes()).hexdigest()
    assert sha != hashlib.sha256((REPO / "config" / "table2.yaml").read_bytes()).hexdigest()
    r = hill_rig("protocol", "--protocol", "tiny", "--params", str(params), "--first", "2",
                 "--out", "out", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    trials = read_dataset(tmp_path / "out", include_simulation=True)
    assert [(t.simulation["parameter_file"], t.simulation["parameter_file_sha256"])
            for t in trials] == [("my_rig.yaml", sha)] * 2
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert (man["parameter_file"], man["parameter_file_sha256"]) == ("my_rig.yaml", sha)
    files = [p for p in (tmp_path / "out").rglob("*") if p.is_file()]
    assert len(files) == 5
    for p in files:
        assert home.name.encode() not in p.read_bytes(), p.name


def test_a_simulation_block_refuses_a_path_for_the_parameter_file():
    from hill_rig_ros.protocol import simulation_block
    with pytest.raises(ValueError, match=r"^simulation.parameter_file = '/home/me/table2.yaml'; "
                       r"allowed: a file name without a directory"):
        simulation_block(variant="none", parameter_file="/home/me/table2.yaml",
                         parameter_file_sha256=None, seed=1, extensions={},
                         lift_off_time_s=None)


def test_hill_rig_simulate_one_trial_defaults_from_the_paper_protocol(tmp_path):
    paper = yaml.safe_load((REPO / "config" / "protocol_paper.yaml").read_text())
    r = hill_rig("simulate", "--mode", "quick_release", "--load-kg", "0.4", "--out", "qr", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    t = read_dataset(tmp_path)[0]
    qr = paper["timing"]["quick_release"]
    assert t.release_time_s == qr["release_s"] and t.n_samples == round(qr["duration_s"] * 1000)
    assert t.meta["stim_duration_s"] == qr["stim_duration_s"] and t.load_kg == 0.4


def test_hill_rig_main_offline_tells_the_story_on_a_reduced_protocol(tmp_path):
    """The README's main command without ROS on the reduced protocol: dataset, figures,
    RESULT.json and report; the rig simulates a hidden truth that is *not* the lab's
    parameter file (OUT/truth/params.yaml: Table 2 perturbed, plus force-dependent serial
    damping), and the lab, told only table2.yaml, names that truth."""
    reduced = yaml.safe_load((REPO / "config" / "protocol_reduced.yaml").read_text())
    table2 = yaml.safe_load((REPO / "config" / "table2.yaml").read_text())["muscle"]
    n = sum(len(s.get("lengths_rel", s.get("loads_kg", []))) for s in reduced["series"])
    r = hill_rig("main", "--offline", "--protocol", "reduced", "--effort", "fast", "--seed", "1",
                 "--out", "story", cwd=tmp_path, timeout=480)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    out = tmp_path / "story"
    # the hidden truth differs from the file the lab is told, and the rig simulated it
    hidden = yaml.safe_load((out / "truth" / "params.yaml").read_text())["muscle"]
    for name in TUNED:
        assert hidden[name] != table2[name] and abs(hidden[name] / table2[name] - 1) <= 0.1, name
    assert (hidden["D_SE"], hidden["R_SE"]) == (table2["D_SE"], table2["R_SE"]) == (0.3, 0.01)
    trials = read_dataset(out / "dataset", include_simulation=True)
    assert len(trials) == n == 8
    truth_sha = hashlib.sha256((out / "truth" / "params.yaml").read_bytes()).hexdigest()
    assert {(t.simulation["variant"], t.simulation["parameter_file"],
             t.simulation["parameter_file_sha256"]) for t in trials} == {
        ("serial_damping_force_dependent", "params.yaml", truth_sha)}
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == [
        "fig5_quick_release_force_velocity.png", "fig6_concentric_velocity.png", "fig7_isometric_force.png"]
    assert all(p.stat().st_size > 10_000 for p in (out / "figures").glob("*.png"))
    res = json.loads((out / "RESULT.json").read_text())
    # the lab was told table2.yaml, not the truth
    assert Path(res["parameter_file"]).name == "table2.yaml"
    assert "truth" not in Path(res["parameter_file"]).parts
    # the truth of the story (or its simpler form when R_SE cannot be told from 1)
    assert res["cause"] in ("serial_damping_force_dependent", "serial_damping_constant"), (
        res["cause"], res["best_candidate"], res["explained_fraction"], res["goodness_of_fit"])
    assert (out / "report" / "report.md").is_file()
    assert f"cause named: {res['cause']}" in r.stdout and "verdict: truth" in r.stdout


def test_unwritable_output_is_refused_before_the_first_trial(tmp_path):
    """A path under a regular file cannot become a directory: a clear error, exit 2,
    nothing simulated (the disk-full and read-only cases over ROS: test_client_faults)."""
    (tmp_path / "file").write_text("x")
    r = hill_rig("protocol", "--protocol", "tiny", "--out", "file/data", cwd=tmp_path)
    assert r.returncode == 2 and "cannot be created" in r.stderr and "[ 1/3]" not in r.stdout
