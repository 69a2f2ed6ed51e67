"""One lookup of the package's data files and one YAML loader (hill_rig_ros.resources)."""

import os
import sys
from pathlib import Path

import pytest

from hill_rig_ros.resources import load_yaml, share_candidates, share_file

REPO = Path(__file__).resolve().parent.parent


def test_source_tree_first_then_ament_share_then_prefix():
    c = share_candidates("config/table2.yaml")
    assert c[0] == REPO / "config" / "table2.yaml"
    assert c[-1] == Path(sys.prefix) / "share" / "hill_rig_ros" / "config" / "table2.yaml"
    if os.environ.get("AMENT_PREFIX_PATH"):  # ./scripts/test installs into an ament prefix
        from ament_index_python.packages import get_package_share_directory
        assert Path(get_package_share_directory("hill_rig_ros")) / "config" / "table2.yaml" in c
    assert share_file("msg_defs/interfaces.yaml") == REPO / "msg_defs" / "interfaces.yaml"


def test_missing_file_names_every_place_looked_in():
    with pytest.raises(FileNotFoundError) as e:
        share_file("config/nothing.yaml")
    for c in share_candidates("config/nothing.yaml"):
        assert str(c) in str(e.value)


def test_yaml_exponents_without_dot_are_floats(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("a: 1e3\nb: -2E-4\nc: 1.5e+2\nd: 12\ne: '1e3'\nf: 1e\n")
    assert load_yaml(p) == {"a": 1000.0, "b": -2e-4, "c": 150.0, "d": 12, "e": "1e3", "f": "1e"}


def test_yaml_errors_name_the_file(tmp_path):
    class MyError(ValueError):
        pass
    with pytest.raises(MyError, match=r"nowhere\.yaml: protocol file not found$"):
        load_yaml(tmp_path / "nowhere.yaml", what="protocol file", error=MyError)
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: not valid YAML: "):
        load_yaml(bad)
