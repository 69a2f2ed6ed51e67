"""pytest-wide set-up: a ROS 2 environment that keeps test runs apart.

Set once per pytest run, in ``pytest_configure`` (before any test module, and so before
rclpy, is imported):

- ``ROS_LOG_DIR``: a fresh temporary directory, so rclpy's per-process log files never
  pile up in ~/.ros/log. Removed after a run that passed; kept (path printed) otherwise.
- ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``: a test's nodes talk to each other inside the
  test process only, so two test runs at once on one machine (or a rig someone is
  driving on the same domain) never see each other. rcl reads the variable when a
  Context is initialised, so a test that spans processes switches it back for its own
  Context with the ``ros_localhost_env`` fixture below.
- ``ROS_DOMAIN_ID``: when unset, a domain in 1..100 derived from the process id, so even
  LOCALHOST tests of concurrent runs rarely share a domain (0, the default of a user's
  own rig, is never chosen).
- ``FASTDDS_DEFAULT_PROFILES_FILE``: the shipped discovery profile when unset (for runs
  of pytest without ./scripts/test, which sets it).

No rclpy import here: tests of the numerical core run without ROS.
"""

import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
_ros_log_dir = None


def pytest_configure(config):
    global _ros_log_dir
    _ros_log_dir = tempfile.mkdtemp(prefix="hill_rig_ros-test-ros-log-")
    os.environ["ROS_LOG_DIR"] = _ros_log_dir
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    os.environ.pop("ROS_STATIC_PEERS", None)
    if not os.environ.get("ROS_DOMAIN_ID"):
        os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)
    profile = REPO_ROOT / "config" / "fastdds_profile.xml"
    if not os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE") and profile.is_file():
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)


def pytest_sessionfinish(session, exitstatus):
    if _ros_log_dir and exitstatus == 0:
        shutil.rmtree(_ros_log_dir, ignore_errors=True)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if _ros_log_dir and exitstatus != 0 and os.path.isdir(_ros_log_dir) and os.listdir(_ros_log_dir):
        terminalreporter.write_line(f"ROS logs of this run kept in {_ros_log_dir}")


@pytest.fixture
def ros_localhost_env(monkeypatch):
    """Environment for a test whose nodes live in more than one process.

    Switches ROS_AUTOMATIC_DISCOVERY_RANGE to LOCALHOST for the test's duration (create
    the test's own Context after requesting this fixture) and returns a copy of the
    environment to pass as ``env=`` to the processes it starts; they share this run's
    ROS_DOMAIN_ID, ROS_LOG_DIR and Fast DDS profile.
    """
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return dict(os.environ)
