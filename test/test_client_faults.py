"""Faults survived, nothing lost (issue 10, §3): the experiment client and the rig node as
separate processes, started and killed by the test, on a short protocol in sim time
(realtime_factor 0).

- the client killed with SIGKILL mid-protocol: every trial on disk complete and readable,
  nothing half-written that looks complete; ``--resume`` finishes the protocol without
  duplicates;
- the rig killed mid-protocol: the client gives up with a clear message and exit 2 within
  30 s, and what it wrote is complete;
- a full disk or a read-only output directory: a clear error before the first trial, or
  at the failing trial with every trial before it intact.

References: the protocol file written here (its trial count and order), the recording
format's reader (which verifies each CSV against its JSON's SHA-256), the manifest.
"""
import contextlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
from hill_rig_ros.io.recording import read_dataset  # noqa: E402

pytestmark = pytest.mark.ros

N_TRIALS = 16
SHORT = {  # 16 short isometric trials: long enough to be killed in the middle of
    "format": "hill-rig-protocol/1", "name": "faults", "rest_s": 120.0,
    "timing": {"isometric": {"stim_on_s": 0.02, "stim_duration_s": 0.1, "duration_s": 0.15}},
    "series": [{"mode": "isometric", "lengths_rel": [0.94, 0.97, 1.0, 1.03], "repeats": 4}],
}


def _exe(name):
    exe = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if exe is None:
        pytest.skip(f"console script {name} not installed")
    return exe


def _start_rig(env, log):
    return subprocess.Popen([_exe("rig_node"), "--ros-args", "-p", "realtime_factor:=0.0",
                             "-p", "seed:=4"], env=env, stdout=log, stderr=subprocess.STDOUT)


def _client_cmd(protocol, out, *extra):
    return [_exe("experiment_client"), "--protocol", str(protocol), "--out", str(out), *extra]


@contextlib.contextmanager
def _client_running(protocol, out, env, *, after_trials: int):
    """The experiment client on ``protocol``, yielded once ``after_trials`` trials are on
    disk; killed on the way out if it still runs."""
    client = subprocess.Popen(_client_cmd(protocol, out), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_trials(out, after_trials, client)
        yield client
    finally:
        if client.poll() is None:
            client.kill()


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _wait_for_trials(out: Path, n: int, proc, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if len(list(out.glob("*.json"))) - (out / "manifest.json").exists() >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"client exited early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.005)
    raise AssertionError(f"fewer than {n} trials within {timeout_s} s")


def _assert_intact(out: Path) -> list:
    """Every complete trial reads (SHA-256 verified); the only leftovers are temporaries
    (hidden names) or a CSV without JSON, which readers skip; the manifest lists exactly
    the complete trials."""
    trials = read_dataset(out)
    names = {t.name for t in trials}
    for p in out.iterdir():
        stem = p.name.rsplit(".", 1)[0]
        assert p.name.startswith(".") or p.name == "manifest.json" or stem in names \
            or (p.suffix == ".csv" and not p.with_suffix(".json").exists()), p.name
    # the manifest is rewritten after each trial's JSON: a kill between the two leaves it
    # one trial behind (the JSONs are the truth; --resume rewrites it), never ahead
    man = json.loads((out / "manifest.json").read_text())
    assert man["trials"] == sorted(names)[:len(man["trials"])] and len(names) - len(man["trials"]) <= 1
    return trials


def _wait_until_rig_answers(rig, timeout_s: float = 90.0) -> None:
    """The rig process up (its first start may compile the core) before a client starts,
    seen from a Context of this test (LOCALHOST discovery, ros_localhost_env)."""
    import rclpy
    from rclpy.context import Context

    from hill_rig_ros.nodes.facade import RigClient
    ctx = Context()
    rclpy.init(context=ctx)
    client = RigClient(context=ctx, timeout_s=timeout_s, node_name="fault_probe")
    try:
        if not client.wait_for_rig():
            raise AssertionError(f"rig_node did not answer within {timeout_s} s "
                                 f"(exit code {rig.poll()})")
    finally:
        client.close()
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def setup(tmp_path, ros_localhost_env):
    proto = tmp_path / "faults.yaml"
    proto.write_text(yaml.safe_dump(SHORT))
    log = open(tmp_path / "rig.log", "w")
    rig = _start_rig(ros_localhost_env, log)
    try:
        _wait_until_rig_answers(rig)
        yield proto, ros_localhost_env, rig
    finally:
        _stop(rig)
        log.close()


def test_client_killed_mid_protocol_then_resume_finishes_without_duplicates(setup, tmp_path):
    proto, env, _ = setup
    out = tmp_path / "data"
    with _client_running(proto, out, env, after_trials=4) as client:
        client.send_signal(signal.SIGKILL)
        client.wait(timeout=10)
    before = _assert_intact(out)
    assert 4 <= len(before) < N_TRIALS, len(before)
    r = subprocess.run(_client_cmd(proto, out, "--resume"), env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    after = _assert_intact(out)
    assert json.loads((out / "manifest.json").read_text())["trials"] == [t.name for t in after]
    assert len(after) == N_TRIALS  # the protocol's count: nothing missing, nothing twice
    assert [t.meta["trial_index"] for t in after] == list(range(N_TRIALS))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries left
    assert r.stderr.count("already recorded, skipped") >= len(before)


def test_rig_killed_mid_protocol_client_gives_up_within_30_s(setup, tmp_path):
    proto, env, rig = setup
    out = tmp_path / "data"
    with _client_running(proto, out, env, after_trials=3) as client:
        rig.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        try:
            client.wait(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError("the client still hangs 30 s after the rig died") from None
        waited = time.monotonic() - t_kill
    err = client.stderr.read()
    assert client.returncode == 2, err[-2000:]
    assert "stopped answering" in err and "--resume" in err, err[-2000:]
    assert waited <= 30.0
    assert 3 <= len(_assert_intact(out)) < N_TRIALS


def test_disk_full_at_a_trial_keeps_the_trials_before_it(setup, tmp_path):
    """The file-size limit (RLIMIT_FSIZE) makes the disk refuse the first CSV above 9 kB:
    the 0.15 s trials fit, the 0.6 s third trial does not."""
    proto, env, _ = setup
    doc = dict(SHORT, series=[{"mode": "isometric", "lengths_rel": [0.97, 1.0]},
                              {"mode": "isometric", "lengths_rel": [1.03], "duration_s": 0.6},
                              {"mode": "isometric", "lengths_rel": [1.0]}])
    proto.write_text(yaml.safe_dump(doc))
    out = tmp_path / "data"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (9000, 9000))
    r = subprocess.run(_client_cmd(proto, out), env=env, capture_output=True, text=True,
                       timeout=120, preexec_fn=limit)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "trial 3/4 003_isometric_L063.345mm_r1 could not be written" in r.stderr
    assert "the 2 trial(s) on disk are intact" in r.stderr
    assert [t.name for t in _assert_intact(out)] == ["001_isometric_L059.655mm_r1",
                                                     "002_isometric_L061.500mm_r1"]
    assert not (out / "003_isometric_L063.345mm_r1.json").exists()


def _in_mount_namespace(script: str, env) -> subprocess.CompletedProcess:
    """Run a shell script as root of a new user + mount namespace (mounts there are
    private to it); skip where the kernel does not allow that."""
    probe = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("no user/mount namespaces here: " + probe.stderr.decode()[-200:])
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("fault", ["full", "read-only"])
def test_full_or_read_only_output_refused_before_the_first_trial(setup, tmp_path, fault):
    proto, env, _ = setup
    out = tmp_path / "data"
    out.mkdir()
    cmd = " ".join(f"'{c}'" for c in _client_cmd(proto, out))
    if fault == "full":  # 64 kB of tmpfs: less than the 16 trials need
        script = f"mount -t tmpfs -o size=64k tmpfs '{out}' && exec {cmd}"
        expect = "MB free; the 16 trials need about"
    elif os.geteuid() != 0:
        out.chmod(0o555)
        script = f"exec {cmd}"
        expect = "is not writable"
    else:  # root ignores permissions: a read-only bind mount
        script = f"mount --bind '{out}' '{out}' && mount -o remount,bind,ro '{out}' && exec {cmd}"
        expect = "is not writable"
    r = _in_mount_namespace(script, env)
    if r.returncode != 2 and "mount" in r.stderr and "experiment_client" not in r.stderr:
        pytest.skip(f"mount refused here: {r.stderr[-200:]}")
    assert r.returncode == 2, r.stderr[-2000:]
    assert expect in r.stderr
    assert "trial 1/16" not in r.stderr  # refused before the protocol started
    assert not list(out.glob("*.csv"))
