"""The package is installed like a ROS package (issue 3, section 4).

After ./scripts/test's set-up (a non-editable pip install into .venv, AMENT_PREFIX_PATH
pointing there) the ament index finds hill_rig_ros, its share directory holds
package.xml, config/ and msg_defs/, the `ros2 run` executables sit in
<prefix>/lib/hill_rig_ros/ and start the installed package, package.xml declares what
setup.py needs, and the installed modules are the source tree's (pytest.ini: tests
import the source tree, launched processes the installed copy).

Independent references: the source tree itself (file contents), the layout that
ament_index_python and ros2run use (<prefix>/share/ament_index/resource_index/packages/
PKG and <prefix>/lib/PKG/EXE), and Fast DDS's own XML parser.
"""

import hashlib
import importlib.metadata
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "hill_rig_ros"
EXECUTABLES = ["rig_node", "experiment_client", "analysis_node"]
CONSOLE_SCRIPTS = {
    "hill-rig": "hill_rig_ros.cli:main",
    "rig_node": "hill_rig_ros.nodes.rig_node:main",
    "experiment_client": "hill_rig_ros.nodes.experiment_client:main",
    "analysis_node": "hill_rig_ros.nodes.analysis_node:main",
}
# PyPI requirement of setup.py -> rosdep key that package.xml must carry for colcon users.
ROSDEP_KEY = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "pyyaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "numba": "python3-numba",
    "tqdm": "python3-tqdm",
    "pytest": "python3-pytest",
    "pytest-timeout": "python3-pytest-timeout",
}
# The rmw is the ROS user's choice (any installed one works); the wheel is needed only
# because rclpy from PyPI cannot import without an rmw wheel.
NOT_A_PACKAGE_XML_DEPENDENCY = {"ros-kilted-rmw-fastrtps-cpp"}
# Optional extras (pip only, no rosdep keys): rosbag2 recordings and the cluster engine.
# colcon users pip-install them if they want them (docs/recording-format.md, docs/cluster.md).
OPTIONAL_EXTRAS = {"bag", "cluster"}

pytestmark = pytest.mark.skipif(
    not os.environ.get("AMENT_PREFIX_PATH"),
    reason="AMENT_PREFIX_PATH is unset: run through ./scripts/test, which installs the "
    "package into .venv and sets AMENT_PREFIX_PATH (or source scripts/env.sh)",
)


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def in_venv():
    return sys.prefix != sys.base_prefix


@pytest.fixture(scope="module")
def prefix():
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix(PACKAGE))


@pytest.fixture(scope="module")
def share():
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(PACKAGE))


@pytest.fixture(scope="module")
def dist():
    return importlib.metadata.distribution(PACKAGE)


def test_ament_index_finds_the_package_in_this_prefix(prefix):
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file()
    if in_venv():
        # The prefix found is the venv that runs this test, not some other checkout's.
        assert prefix.resolve() == Path(sys.prefix).resolve()


def test_share_directory_holds_package_xml_config_and_msg_defs(prefix, share):
    assert share.resolve() == (prefix / "share" / PACKAGE).resolve()
    for name in ("package.xml", "LICENSE", "CHANGELOG.rst"):
        assert (share / name).is_file(), f"{name} not installed in {share}"
        assert sha256(share / name) == sha256(REPO / name), f"{share / name} differs"
    for sub in ("config", "msg_defs"):
        src_files = [p for p in (REPO / sub).rglob("*") if p.is_file() and "__pycache__" not in p.parts]
        for src in src_files:
            installed = share / src.relative_to(REPO)
            assert installed.is_file(), f"{src.relative_to(REPO)} not installed in {share}"
            assert sha256(installed) == sha256(src), f"{installed} differs from {src}"
    assert (share / "config" / "fastdds_profile.xml").is_file()


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_ros2_run_executable_is_installed_and_executable(prefix, exe):
    # ros2run looks only in <prefix>/lib/<package>/ for an executable file.
    path = prefix / "lib" / PACKAGE / exe
    assert path.is_file()
    assert os.access(path, os.X_OK)
    if in_venv():
        # The pip install ships scripts/ros_lib/EXE (under colcon, setup.cfg's script_dir
        # may put setuptools' own wrapper there instead; both start the same main).
        assert path.read_bytes() == (REPO / "scripts" / "ros_lib" / exe).read_bytes()


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_ros2_run_executable_starts_the_installed_package(prefix, exe, tmp_path):
    # Run from an empty directory with a decoy PYTHONPATH: the launcher must pick the
    # prefix's interpreter and ignore both (a sourced ROS install sets PYTHONPATH).
    path = prefix / "lib" / PACKAGE / exe
    if not path.read_text().startswith("#!/bin/sh\n"):
        pytest.skip(f"{path} is not this package's launcher (a colcon script_dir wrapper)")
    env = dict(os.environ, HILL_RIG_LAUNCHER_CHECK="1", PYTHONPATH=str(tmp_path / "decoy"))
    proc = subprocess.run(
        [str(path)], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=60,
    )
    lines = proc.stdout.splitlines()
    assert lines, proc.stderr
    if (prefix / "pyvenv.cfg").is_file():
        assert Path(lines[0]).resolve() == prefix.resolve()
    if not (REPO / PACKAGE / "nodes" / f"{exe}.py").is_file():
        pytest.skip(f"{PACKAGE}/nodes/{exe}.py is not written yet")
    assert proc.returncode == 0, proc.stderr


def test_installed_modules_are_the_source_tree(dist):
    # Tests import the source tree, launched processes the install: the same bytes.
    if dist.read_text("RECORD") is None:
        pytest.skip("not a wheel install (colcon?): the comparison is for the pip install")
    site = Path(dist.locate_file(""))
    installed = {
        str(f) for f in dist.files
        if str(f).startswith(PACKAGE + "/") and str(f).endswith(".py")
    }
    source = {
        p.relative_to(REPO).as_posix()
        for p in (REPO / PACKAGE).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    not_installed = sorted(source - installed)
    assert not not_installed, (
        f"not installed (is an __init__.py missing in their directory?): {not_installed}")
    assert not sorted(installed - source), "installed modules that the source tree lacks"
    for rel in sorted(source):
        assert sha256(site / rel) == sha256(REPO / rel), f"{rel}: installed copy is stale"


def test_every_subpackage_is_installed(dist):
    # find_packages picks up every directory with an __init__.py.
    for init in (REPO / PACKAGE).rglob("__init__.py"):
        rel = init.relative_to(REPO).as_posix()
        assert Path(dist.locate_file(rel)).is_file(), f"{rel} missing from the install"


def test_package_xml_declares_what_setup_py_needs(dist):
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert root.findtext("export/build_type") == "ament_python"

    import hill_rig_ros

    version = root.findtext("version")
    assert version == dist.version == hill_rig_ros.__version__

    run_deps = {e.text for tag in ("exec_depend", "depend") for e in root.iter(tag)}
    test_deps = {e.text for tag in ("test_depend", "depend") for e in root.iter(tag)}
    assert {"rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "std_srvs",
            "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces"} <= run_deps

    missing = []
    for req in dist.requires:
        name = re.match(r"[A-Za-z0-9._-]+", req).group(0).lower()
        extra = re.search(r'extra\s*==\s*"([^"]+)"', req)
        if name in NOT_A_PACKAGE_XML_DEPENDENCY or (extra and extra.group(1) in OPTIONAL_EXTRAS):
            continue
        if name.startswith("ros-kilted-"):
            key = name[len("ros-kilted-"):].replace("-", "_")
        else:
            assert name in ROSDEP_KEY, f"no rosdep key known for requirement {req!r}"
            key = ROSDEP_KEY[name]
        deps = test_deps if extra and extra.group(1) == "test" else run_deps
        if key not in deps:
            missing.append(f"{key} (for {req})")
    assert not missing, "package.xml lacks: " + ", ".join(missing)


def test_requirements_are_bounded(dist):
    # A fresh install must reproduce: every requirement has an upper bound.
    for req in dist.requires:
        spec = req.split(";")[0]
        assert "<" in spec or "~=" in spec or "==" in spec, f"unbounded requirement {req!r}"


def test_console_scripts_are_declared_and_installed(dist):
    declared = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    assert declared == CONSOLE_SCRIPTS
    bindir = Path(sys.prefix) / "bin"
    if in_venv():
        for name in CONSOLE_SCRIPTS:
            assert os.access(bindir / name, os.X_OK), f"{bindir / name} missing"


def test_hill_rig_help_runs(tmp_path):
    if not (REPO / PACKAGE / "cli.py").is_file():
        pytest.skip(f"{PACKAGE}/cli.py is not written yet")
    exe = Path(sys.prefix) / "bin" / "hill-rig"
    if in_venv():
        cmd = [str(exe)]  # the console script pip made
    else:  # colcon: the script sits in lib/hill_rig_ros; run the same entry point
        cmd = [sys.executable, "-c", "import sys; from hill_rig_ros.cli import main; sys.exit(main())"]
    proc = subprocess.run(cmd + ["--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "usage" in proc.stdout.lower()


NODE_PROBE = """
import rclpy
from rclpy.context import Context
ctx = Context()
rclpy.init(context=ctx)
node = rclpy.create_node("hill_rig_profile_probe", context=ctx)
node.destroy_node()
rclpy.shutdown(context=ctx)
print("probe ok")
"""


def _probe_profile(profile, tmp_path):
    env = dict(os.environ, FASTDDS_DEFAULT_PROFILES_FILE=str(profile))
    return subprocess.run([sys.executable, "-c", NODE_PROBE], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.ros
def test_fastdds_profile_is_accepted_by_fast_dds(share, tmp_path):
    pytest.importorskip("rclpy")
    profile = share / "config" / "fastdds_profile.xml"
    # Control: Fast DDS reports a profile it cannot parse on stderr (and goes on with
    # defaults), so a silent stderr below does mean the profile was taken.
    broken = tmp_path / "broken.xml"
    broken.write_text(profile.read_text().replace("<count>20</count>", "<cuont>20</cuont>"))
    bad = _probe_profile(broken, tmp_path)
    assert "probe ok" in bad.stdout, bad.stderr
    assert "XMLPARSER" in bad.stderr

    good = _probe_profile(profile, tmp_path)
    assert "probe ok" in good.stdout, good.stderr
    assert "XMLPARSER" not in good.stderr and "Error" not in good.stderr, good.stderr

    disc = ET.parse(profile).getroot().find(
        ".//{http://www.eprosima.com}participant[@is_default_profile='true']"
        "/{http://www.eprosima.com}rtps/{http://www.eprosima.com}builtin"
        "/{http://www.eprosima.com}discovery_config")
    ns = {"d": "http://www.eprosima.com"}
    assert disc.findtext("d:initialAnnouncements/d:count", namespaces=ns) == "20"
    assert disc.findtext("d:initialAnnouncements/d:period/d:nanosec", namespaces=ns) == "100000000"
    assert disc.findtext("d:leaseAnnouncement/d:sec", namespaces=ns) == "0"
    assert disc.findtext("d:leaseAnnouncement/d:nanosec", namespaces=ns) == "500000000"


@pytest.mark.ros
def test_rclpy_uses_fast_dds_and_finds_the_wheels_in_the_ament_index(prefix):
    rclpy = pytest.importorskip("rclpy")
    from ament_index_python.packages import get_package_prefix

    assert rclpy.get_rmw_implementation_identifier() == "rmw_fastrtps_cpp"
    for pkg in ("rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "std_srvs",
                "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces"):
        assert get_package_prefix(pkg)


def test_pytest_runs_with_the_isolated_ros_environment():
    # test/conftest.py: in-process discovery only, logs in a temporary directory.
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "OFF"
    log_dir = Path(os.environ["ROS_LOG_DIR"])
    assert log_dir.is_dir() and log_dir != Path.home() / ".ros" / "log"
    assert 0 <= int(os.environ["ROS_DOMAIN_ID"]) <= 232


# --- package hygiene a ROS user checks first (issue 10, section 2) ----------------------

def test_license_file_is_the_apache_2_0_text_package_xml_declares():
    root = ET.parse(REPO / "package.xml").getroot()
    lic = root.find("license")
    assert lic.text == "Apache-2.0" and lic.get("file") == "LICENSE"
    text = (REPO / "LICENSE").read_text()
    # The licence's own landmarks (apache.org/licenses/LICENSE-2.0.txt): title, version,
    # the nine sections, the end marker, and the appendix with the boilerplate notice.
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    sections = re.findall(r"^\s+(\d)\. ([A-Z][A-Za-z ]+)\.", text, flags=re.M)
    assert [int(n) for n, _ in sections] == list(range(1, 10)), sections
    assert sections[0][1] == "Definitions" and sections[8][1] == "Accepting Warranty or Additional Liability"
    assert "END OF TERMS AND CONDITIONS" in text
    assert 'Licensed under the Apache License, Version 2.0 (the "License");' in text
    # setup.py's licence metadata agrees
    assert importlib.metadata.metadata(PACKAGE)["License"] == "Apache-2.0"


def test_package_xml_has_website_repository_and_bugtracker_urls():
    root = ET.parse(REPO / "package.xml").getroot()
    urls = {u.get("type", "website"): u.text for u in root.findall("url")}
    assert set(urls) == {"website", "repository", "bugtracker"}
    for kind, url in urls.items():
        assert re.match(r"^https?://[^\s/]+\.[^\s/]+(/\S*)?$", url), f"{kind}: {url!r}"
    # REP 149 order: url after license, before the dependencies
    tags = [e.tag for e in root]
    assert tags.index("license") < tags.index("url") < tags.index("exec_depend")


def test_changelog_is_ros_style_and_its_newest_release_is_package_xml_version():
    # The layout catkin_generate_changelog writes and bloom reads: a title block, then one
    # section per version "X.Y.Z (YYYY-MM-DD)", newest first, optionally a "Forthcoming"
    # section on top, each heading underlined with '-' of its length.
    import datetime
    lines = (REPO / "CHANGELOG.rst").read_text().splitlines()
    assert lines[1] == f"Changelog for package {PACKAGE}"
    assert set(lines[0]) == set(lines[2]) == {"^"} and len(lines[0]) == len(lines[1])
    headings = [(i, lines[i]) for i in range(3, len(lines) - 1)
                if lines[i + 1] and set(lines[i + 1]) == {"-"}]
    assert headings, "no version sections"
    for i, h in headings:
        assert len(lines[i + 1]) == len(h), f"underline of {h!r} has the wrong length"
    titles = [h for _, h in headings]
    if titles[0] == "Forthcoming":
        titles = titles[1:]
    releases = []
    for h in titles:
        m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+) \((\d{4}-\d{2}-\d{2})\)", h)
        assert m, f"version heading {h!r} is not 'X.Y.Z (YYYY-MM-DD)'"
        datetime.date.fromisoformat(m.group(4))
        releases.append((tuple(map(int, m.groups()[:3])), m.group(4)))
    assert releases == sorted(releases, reverse=True), "versions must be newest first"
    version = ET.parse(REPO / "package.xml").getroot().findtext("version")
    assert ".".join(map(str, releases[0][0])) == version
    # every section says something
    starts = [i for i, _ in headings] + [len(lines)]
    for (i, h), end in zip(headings, starts[1:]):
        assert any(ln.startswith("* ") for ln in lines[i + 2:end]), f"section {h!r} is empty"


def test_optional_extras_are_declared_and_the_default_install_stays_lean(dist):
    extras = set(dist.metadata.get_all("Provides-Extra") or [])
    assert {"ros", "test", "bag", "cluster"} <= extras
    base = [r for r in dist.requires if "extra ==" not in r]
    names = {re.match(r"[A-Za-z0-9._-]+", r).group(0).lower() for r in base}
    # tqdm: the model lab's progress bar (issue 8), pure Python, ~80 kB
    assert names == {"numpy", "scipy", "pyyaml", "matplotlib", "numba", "tqdm"}
    bag = [r for r in dist.requires if 'extra == "bag"' in r]
    cluster = [r for r in dist.requires if 'extra == "cluster"' in r]
    assert any(r.startswith("rosbags") for r in bag)
    assert any(r.startswith("distributed") for r in cluster)
