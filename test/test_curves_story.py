"""The measured story (second half of `hill-rig main`) on the digitized set: Table 2 with
force-dependent serial damping against the real experiment, in numbers; figures."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hill_rig_ros.measured_story import find_digitized, run_measured_story

DIGITIZED = Path(__file__).parent / "data" / "guenther2007_measured_digitized"


@pytest.fixture(scope="module")
def story(tmp_path_factory):
    out = tmp_path_factory.mktemp("story") / "measured"
    return out, run_measured_story(out, source=DIGITIZED, lab=False)


def _line(lines, label):
    return next(ln for ln in lines if ln.startswith(label + ":"))


def test_table2_discrepancies_are_stated_in_numbers(story):
    out, r = story
    lines = r["paper_model"]["findings"]
    assert len(lines) == 21                                       # one statement per measured curve
    # 1800 g: the model reaches its velocity maximum far too early (Sect. 3.1.2: "latencies ...
    # significantly lower in our model"); the README's measured 0.0119 m/s at 79 ms
    ln = _line(lines, "concentric 1800 g")
    assert re.search(r"peak time \d+ ms vs 80 ms measured", ln)
    assert re.search(r"peak velocity [\d.]+ mm/s vs 11\.9 mm/s measured", ln)
    # quick release: Table 2 holds ~27.7 N at l_m,0, the 1000 g release started at 25.2 N
    ln = _line(lines, "quick release 1000 g")
    assert "start force 27.69 N vs 25.20 N measured" in ln
    # isometric rise and relaxation far too slow at l_m,0 (Sects. 3.1.3, 3.2.1)
    ln = _line(lines, "isometric 1.00 l_m,0")
    assert "rise time" in ln and "fall time" in ln
    rows = {(d["curve"], d["feature"]): d for d in r["paper_model"]["discrepancies"]}
    d = rows[("i100_isometric", "fall_time_s")]
    assert d["model"] > 2 * d["data"]
    # the numbers on disk are the ones returned, JSON without NaN
    disk = json.loads((out / "MEASURED.json").read_text())
    assert disk["paper_model"]["findings"] == lines


def test_figures_and_report(story):
    out, r = story
    names = {Path(p).name for p in r["figures"]}
    assert names == {"fig5_quick_release.png", "fig6_concentric_velocity.png", "fig7_isometric_force.png",
                     "fig11_damping_variants_100g.png"}
    for p in r["figures"]:
        assert Path(p).stat().st_size > 10_000
    text = (out / "report.md").read_text()
    assert "What Table 2 with force-dependent serial damping gets wrong" in text
    assert len(r["noise"]) == 21


def test_the_digitized_set_is_found_without_a_path():
    assert (find_digitized() / "concentric").is_dir()
    with pytest.raises(FileNotFoundError, match="not found"):
        find_digitized("/nonexistent/guenther")   # an explicit wrong path is not silently replaced
