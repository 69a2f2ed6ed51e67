"""The experiment client writes every trial also as a rosbag2 folder (issue 10, section 1).

A rig node (sim time) and the client run in one process on a fresh Context (discovery
OFF). References, recorded independently by a spy node in the test: the rig's lossless
``/rig/samples`` batches (their ``k_device`` column: a sample's stamp is
``epoch_ns + k_device * 1 ms``, msg_defs/interfaces.yaml) and the live ``/rig/encoder``
messages the spy received (best effort: a subset of the samples, each with the rig's own
header stamp). Required: the bag's messages carry exactly those stamps and values, the
bag gives the CSV pair's samples, and a bag left without its trial's JSON is replaced on
resume.
"""
import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
rclpy = pytest.importorskip("rclpy")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from hill_rig_ros.io import read_trial  # noqa: E402
from hill_rig_ros.io.bag import read_trial_bag  # noqa: E402
from hill_rig_ros.nodes.experiment_client import ExperimentRunner  # noqa: E402
from hill_rig_ros.nodes.facade import RigClient  # noqa: E402
from hill_rig_ros.nodes.endpoints import ros_contract  # noqa: E402
from hill_rig_ros.protocol import parse_protocol, rows_from_batch  # noqa: E402

pytestmark = pytest.mark.ros

PROTOCOL = {
    "format": "hill-rig-protocol/1", "name": "bags", "rest_s": 3600.0,
    "timing": {"isometric": {"stim_on_s": 0.02, "stim_duration_s": 0.1, "duration_s": 0.15},
               "concentric": {"stim_on_s": 0.0, "stim_duration_s": 0.15, "duration_s": 0.15}},
    "series": [{"mode": "isometric", "lengths_rel": [1.0]},
               {"mode": "concentric", "length_rel": 0.97, "loads_kg": [0.1]}],
}


@pytest.fixture
def bench(ros):
    ros.rig(variant="serial_damping_force_dependent")  # the device under test, kept by ros
    rows, live = [], []
    c = ros_contract()

    def on_samples(msg):
        d = msg.layout.dim
        names, r = rows_from_batch(d[1].label, d[0].size, d[1].size, msg.data)
        rows.append((names, r))

    c.subscribe_to(ros.node, "rig", "samples", on_samples)
    deep = QoSProfile(depth=20000, reliability=ReliabilityPolicy.BEST_EFFORT)
    ros.node.create_subscription(c.msg_type("sensor_msgs/msg/JointState"), "/rig/encoder",
                                 lambda m: live.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                        m.header.frame_id, list(m.name), m.position[0])),
                                 deep)
    ros.spin_in_background()
    client = RigClient(context=ros.ctx, timeout_s=10.0)
    assert client.wait_for_rig()
    try:
        yield client, rows, live
    finally:
        client.close()


def _bag_messages(bag):
    ts = get_typestore(Stores.ROS2_KILTED)
    out = {}
    with Reader(bag) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def test_client_bags_carry_the_rigs_stamps_and_values(bench, tmp_path):
    client, rows, live = bench
    proto = parse_protocol(PROTOCOL, l_m0_m=client.l_m0_m)
    runner = ExperimentRunner(client, proto, tmp_path, bags=True, log=lambda line: None)
    assert runner.run()["written"] == 2
    names, table = rows[0][0], np.concatenate([r for _, r in rows])
    col = {n: i for i, n in enumerate(names)}
    matched = 0
    for spec, name in zip(proto.trials, runner.written):
        bag = tmp_path / "bags" / name
        msgs = _bag_messages(bag)
        state = [m for _, m in msgs["/rig/state"]]
        assert len(state) == 1
        state = json.loads(state[0].data)
        assert state["status"] == "done" and state["trial"] == spec.index
        # stamps: epoch + k_device x 1 ms of the rig's own sample record
        mine = table[table[:, col["trial"]] == state["trial"]]
        stamps = state["epoch_ns"] + mine[:, col["k_device"]].astype(np.int64) * 1_000_000
        for topic in ("/rig/encoder", "/rig/encoder_counts", "/rig/stimulation_applied"):
            assert [t for t, _ in msgs[topic]] == stamps.tolist(), topic
        assert np.array_equal([m.data for _, m in msgs["/rig/encoder_counts"]],
                              mine[:, col["encoder_counts"]])
        assert np.array_equal([m.data for _, m in msgs["/rig/stimulation_applied"]], mine[:, col["stim"]])
        if spec.mode.value == "isometric":
            assert [t for t, _ in msgs["/rig/force"]] == stamps.tolist()
            assert np.array_equal([m.wrench.force.x for _, m in msgs["/rig/force"]], mine[:, col["force_N"]])
        else:
            assert "/rig/force" not in msgs
        # what the rig published live (the spy's subset) is what the bag holds at that stamp
        in_bag = {t: (m.header.frame_id, list(m.name), m.position[0]) for t, m in msgs["/rig/encoder"]}
        for t, frame, jn, pos in live:
            if t in in_bag:
                assert in_bag[t] == (frame, jn, pos)
                matched += 1
        # the bag gives the CSV pair's samples
        cols, meta = read_trial_bag(bag)
        ref = read_trial(tmp_path / name)
        assert list(cols) == list(ref.columns)
        for k, a in ref.columns.items():
            assert (a is None and cols[k] is None) or np.array_equal(cols[k], a, equal_nan=True), k
        assert meta == {k: v for k, v in ref.meta.items() if k != "csv_sha256"}
    assert matched > 50, f"only {matched} live /rig/encoder messages matched the bags"


def test_a_bag_without_its_trials_json_is_replaced_on_resume(bench, tmp_path):
    client, _, _ = bench
    proto = parse_protocol(PROTOCOL, l_m0_m=client.l_m0_m)
    first = ExperimentRunner(client, proto, tmp_path, bags=True, log=lambda line: None)
    first.run()
    name = first.written[1]
    # as if killed between the bag and the CSV pair: the trial is incomplete
    (tmp_path / f"{name}.json").unlink()
    (tmp_path / f"{name}.csv").unlink()
    old_stamp = _bag_messages(tmp_path / "bags" / name)["/rig/encoder"][0][0]
    again = ExperimentRunner(client, proto, tmp_path, bags=True, resume=True, log=lambda line: None)
    summary = again.run()
    assert summary["written"] == 1 and summary["skipped"] == 1
    new = _bag_messages(tmp_path / "bags" / name)
    assert new["/rig/encoder"][0][0] > old_stamp  # the rerun's device clock, not the old bag
    cols, _ = read_trial_bag(tmp_path / "bags" / name)
    assert np.array_equal(cols["encoder_counts"], read_trial(tmp_path / name).encoder_counts)
    assert sorted(p.name for p in (tmp_path / "bags").iterdir()) == sorted(first.written)


def test_the_main_jobs_ros_path_writes_bags_by_default(tmp_path):
    # hill-rig main records through run_protocol_through_ros (story.py)
    from hill_rig_ros.nodes.experiment_client import run_protocol_through_ros
    summary = run_protocol_through_ros(tmp_path, protocol="tiny", first=1, log=lambda line: None)
    assert summary["written"] == 1
    (json_path,) = [p for p in tmp_path.glob("*.json") if p.name != "manifest.json"]
    cols, _ = read_trial_bag(tmp_path / "bags" / json_path.stem)
    assert np.array_equal(cols["stim"], read_trial(json_path).stim)


def test_bags_and_trials_name_the_rigs_parameter_file_by_name_and_hash(ros, tmp_path):
    """Issue 19 item 5: a rig started with a parameter file in a directory of its machine;
    the client's trial JSONs, the bags' metadata.yaml and the bags' messages (the rig's
    /rig/state among them) name the file by its name and the SHA-256 of its bytes
    (hashed here with hashlib), and the directory appears in no byte of what was written."""
    import hashlib
    from pathlib import Path

    import yaml

    from hill_rig_ros.model import default_config_path

    home = tmp_path / "home_of_the_rig_machine"
    home.mkdir()
    params = home / "my_rig.yaml"  # Table 2 with a comment of its own: another file's hash
    params.write_bytes(Path(default_config_path()).read_bytes() + b"\n# my rig\n")
    sha = hashlib.sha256(params.read_bytes()).hexdigest()
    ros.rig(params_file=str(params))
    ros.spin_in_background()
    client = RigClient(context=ros.ctx, timeout_s=10.0)
    try:
        assert client.wait_for_rig()
        proto = parse_protocol(PROTOCOL, l_m0_m=client.l_m0_m)
        out = tmp_path / "out"
        runner = ExperimentRunner(client, proto, out, bags=True, log=lambda line: None)
        assert runner.run()["written"] == 2
    finally:
        client.close()
    for name in runner.written:
        sim = json.loads((out / f"{name}.json").read_text())["simulation"]
        assert (sim["parameter_file"], sim["parameter_file_sha256"]) == ("my_rig.yaml", sha)
        info = yaml.safe_load((out / "bags" / name / "metadata.yaml").read_text())
        bag_sim = json.loads(info["rosbag2_bagfile_information"]["custom_data"][
            "hill_rig_ros.trial"])["simulation"]
        assert (bag_sim["parameter_file"], bag_sim["parameter_file_sha256"]) == ("my_rig.yaml", sha)
        state = json.loads(_bag_messages(out / "bags" / name)["/rig/state"][0][1].data)
        assert (state["config"]["params_file"], state["config"]["params_sha256"]) == (
            "my_rig.yaml", sha)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert len(files) >= 2 * 2 + 1 + 2 * 2  # CSV + JSON each, the manifest, two bag files each
    for p in files:
        assert home.name.encode() not in p.read_bytes(), p
