"""Trials as rosbag2 (MCAP) folders: hill_rig_ros/io/bag.py (issue 10, section 1).

Independent references: rclpy's own serializer (``rclpy.serialization.serialize_message``
of the message the rig node publishes, built here from docs/ros-interface.md), the
``rosbags`` reader (a second program reading the bag), and the CSV pair the same trial was
written to by hill_rig_ros.io.recording (its files' bytes and its reader).
"""

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from hill_rig_ros.io import read_trial, write_trial  # noqa: E402
from hill_rig_ros.io import bag as B  # noqa: E402
from hill_rig_ros.model import Mode, TrialPlan, Variant, load_config, simulate_trial  # noqa: E402
from hill_rig_ros.protocol import record_result  # noqa: E402

STAMP0 = 1_765_000_000_123_000_000  # an epoch-like device clock with a sub-second part
PERIOD_NS = 1_000_000               # 1 kHz


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Three short simulated trials (one per mode) as CSV pairs, and their bags."""
    d = tmp_path_factory.mktemp("bag_ds")
    cfg = load_config()
    plans = {Mode.ISOMETRIC: TrialPlan(0.02, 0.15, None, 0.25),
             Mode.CONCENTRIC: TrialPlan(0.0, 0.3, None, 0.3),
             Mode.QUICK_RELEASE: TrialPlan(0.0, 0.3, 0.15, 0.3)}
    paths = {}
    for i, (mode, load) in enumerate(((Mode.ISOMETRIC, None), (Mode.CONCENTRIC, 0.1),
                                       (Mode.QUICK_RELEASE, 0.2))):
        res = simulate_trial(cfg, mode, plans[mode], load_kg=load,
                             variant=Variant.SERIAL_DAMPING_FORCE_DEPENDENT)
        cols, meta = record_result(res, cfg, seed=11 + i)  # the one recorder (hill_rig_ros.protocol)
        paths[mode.value] = write_trial(d / "csv", f"t{i:02d}_{mode.value}", cols, {**meta, "trial_index": i})
    bags = {m: B.export_trial_bag(p, d / "bags", stamp0_ns=STAMP0) for m, p in paths.items()}
    return paths, bags


def _raw_messages(bag):
    out = {}
    with Reader(bag) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((c.msgtype, t, bytes(raw)))
    return out


# --- CDR bytes as rclpy serializes them ----------------------------------------------

class _Cdr:
    """Plain little-endian CDR (XCDR1, what rmw_fastrtps writes for ROS 2 messages),
    written out from the spec: 4-byte encapsulation header 00 01 00 00, each primitive
    aligned to its size counted from the end of that header, strings as uint32 length
    (with the NUL) + bytes + NUL, sequences as uint32 count + elements. ``pad`` holds the
    positions of the alignment bytes (zero here; rclpy leaves whatever was in memory)."""

    def __init__(self):
        self.b = bytearray(b"\x00\x01\x00\x00")
        self.pad = set()

    def _align(self, n):
        while (len(self.b) - 4) % n:
            self.pad.add(len(self.b))
            self.b.append(0)

    def i32(self, v, fmt="<i"):
        self._align(4)
        self.b += struct.pack(fmt, v)

    def u32(self, v):
        self.i32(v, "<I")

    def f64(self, v):
        self._align(8)
        self.b += struct.pack("<d", v)

    def string(self, s):
        self.u32(len(s) + 1)
        self.b += s.encode() + b"\x00"

    def header(self, t_ns, frame):
        self.i32(t_ns // 10**9)
        self.u32(t_ns % 10**9)
        self.string(frame)


def _spec_bytes(topic, t_ns, value):
    c = _Cdr()
    if topic == "/rig/force":
        c.header(t_ns, "force_transducer")
        for v in (value, 0.0, 0.0, 0.0, 0.0, 0.0):   # wrench.force xyz, torque xyz
            c.f64(v)
    elif topic == "/rig/encoder":
        c.header(t_ns, "reel")
        c.u32(1)
        c.string("load")
        c.u32(1)
        c.f64(value)
        c.u32(0)   # velocity: empty
        c.u32(0)   # effort: empty
    elif topic in ("/rig/force_raw", "/rig/encoder_counts"):
        c.i32(value)
    else:
        c.f64(value)
    return bytes(c.b), c.pad


@pytest.mark.ros
def test_every_message_is_what_rclpy_serializes_byte_for_byte(dataset):
    rclpy = pytest.importorskip("rclpy")
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Int32

    assert rclpy.get_rmw_implementation_identifier() == "rmw_fastrtps_cpp"
    paths, bags = dataset
    step_m = 0.1 / 20000
    checked = 0
    for mode, ks in (("isometric", (0, 1, 57, -1)), ("concentric", (0, 150, -1))):
        trial = read_trial(paths[mode])
        msgs = _raw_messages(bags[mode])
        for k in ks:
            k = k % trial.n_samples
            t = STAMP0 + k * PERIOD_NS
            counts = int(trial.encoder_counts[k])
            w = WrenchStamped()
            w.header.stamp.sec, w.header.stamp.nanosec = t // 10**9, t % 10**9
            w.header.frame_id = "force_transducer"
            j = JointState()
            j.header.stamp.sec, j.header.stamp.nanosec = t // 10**9, t % 10**9
            j.header.frame_id = "reel"
            j.name = ["load"]
            j.position = [counts * step_m]
            expected = {"/rig/encoder": (j, counts * step_m),
                        "/rig/encoder_counts": (Int32(data=counts), counts),
                        "/rig/stimulation_applied": (Float64(data=float(trial.stim[k])),
                                                     float(trial.stim[k]))}
            if mode == "isometric":
                w.wrench.force.x = float(trial.force_N[k])
                expected["/rig/force"] = (w, float(trial.force_N[k]))
                expected["/rig/force_raw"] = (Int32(data=int(trial.force_raw[k])),
                                              int(trial.force_raw[k]))
            for topic, (ros_msg, value) in expected.items():
                _, stamp, ours = msgs[topic][k]
                assert stamp == t
                spec, pad = _spec_bytes(topic, t, value)
                assert ours == spec, f"{topic} sample {k}: not the CDR of the spec"
                theirs = serialize_message(ros_msg)
                differ = {i for i in range(len(ours)) if ours[i] != theirs[i]}
                assert differ <= pad, (f"{topic} sample {k}: bytes {sorted(differ - pad)} "
                                       f"differ from rclpy's outside the alignment padding")
                # rclpy returns JointState in a buffer of its size estimate, a few bytes
                # longer than the content (the tail is never read); the rest match in length
                if topic == "/rig/encoder":
                    assert len(theirs) - len(ours) in (0, 4, 8), topic
                else:
                    assert len(theirs) == len(ours), topic
                assert deserialize_message(ours, type(ros_msg)) == ros_msg
                checked += 1
    assert checked == 4 * 5 + 3 * 3
    assert _spec_bytes("/rig/force", STAMP0, 1.0)[1]  # the padding case is exercised


# --- the rosbags reader sees the rig's topics, types, counts and stamps --------------

@pytest.mark.parametrize("mode", ["isometric", "concentric", "quick_release"])
def test_rosbags_reader_sees_topics_types_counts_and_stamps_of_the_csv_pair(dataset, mode):
    paths, bags = dataset
    trial = read_trial(paths[mode])
    n = trial.n_samples
    bag = bags[mode]
    assert (bag / "metadata.yaml").is_file()
    assert [p.suffix for p in bag.iterdir() if p.name != "metadata.yaml"] == [".mcap"]
    types = {"/rig/encoder": "sensor_msgs/msg/JointState",
             "/rig/encoder_counts": "std_msgs/msg/Int32",
             "/rig/stimulation_applied": "std_msgs/msg/Float64"}
    if mode == "isometric":
        types.update({"/rig/force": "geometry_msgs/msg/WrenchStamped",
                      "/rig/force_raw": "std_msgs/msg/Int32"})
    ts = get_typestore(Stores.ROS2_KILTED)
    with Reader(bag) as r:
        assert {c.topic: c.msgtype for c in r.connections} == types
        assert {c.topic: c.msgcount for c in r.connections} == {t: n for t in types}
        assert r.start_time == STAMP0
        got = {t: [] for t in types}
        for c, t, raw in r.messages():
            got[c.topic].append((t, ts.deserialize_cdr(raw, c.msgtype)))
    grid = STAMP0 + np.arange(n) * PERIOD_NS
    for topic, items in got.items():
        assert np.array_equal([t for t, _ in items], grid), topic
    enc = [m for _, m in got["/rig/encoder"]]
    assert all(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
               for (t, _), m in zip(got["/rig/encoder"], enc))
    assert {m.header.frame_id for m in enc} == {"reel"} and all(m.name == ["load"] for m in enc)
    # docs/ros-interface.md: position = counts x 5 um
    np.testing.assert_allclose([m.position[0] for m in enc], trial.encoder_counts * 5e-6,
                               rtol=0, atol=1e-15)
    assert np.array_equal([m.data for _, m in got["/rig/encoder_counts"]], trial.encoder_counts)
    assert np.array_equal([m.data for _, m in got["/rig/stimulation_applied"]], trial.stim)
    if mode == "isometric":
        assert np.array_equal([m.wrench.force.x for _, m in got["/rig/force"]], trial.force_N)
        assert {m.header.frame_id for _, m in got["/rig/force"]} == {"force_transducer"}
        assert np.array_equal([m.data for _, m in got["/rig/force_raw"]], trial.force_raw)
    else:
        assert trial.encoder_counts.max() > 0  # the load moved: counts are not all zero


# --- round trip: bag -> the same trial as the CSV pair -------------------------------

@pytest.mark.parametrize("mode", ["isometric", "concentric", "quick_release"])
def test_bag_gives_the_same_samples_and_metadata_as_the_csv_pair(dataset, mode, tmp_path):
    paths, bags = dataset
    ref = read_trial(paths[mode])
    cols, meta = B.read_trial_bag(bags[mode])
    assert list(cols) == list(ref.columns)
    for name, a in ref.columns.items():
        if a is None:
            assert cols[name] is None, name
        else:
            assert cols[name].dtype == a.dtype, name
            assert np.array_equal(cols[name], a, equal_nan=True), name
    want = dict(ref.meta)
    want.pop("csv_sha256")
    assert meta == want
    assert "simulation" not in meta
    assert B.read_trial_bag(bags[mode], include_simulation=True)[1]["simulation"] == \
        read_trial(paths[mode], include_simulation=True).simulation
    # writing what the bag holds as a CSV pair again reproduces the original files' bytes
    _, full = B.read_trial_bag(bags[mode], include_simulation=True)
    out = write_trial(tmp_path, ref.name, cols, full)
    assert out.read_bytes() == ref.json_path.read_bytes()
    assert (tmp_path / f"{ref.name}.csv").read_bytes() == ref.csv_path.read_bytes()


def test_lost_transducer_samples_stay_lost(dataset, tmp_path):
    # An outside recording may miss single force readings (empty cells): no /rig/force
    # message for those samples, NaN again on read.
    paths, _ = dataset
    tr = read_trial(paths["isometric"], include_simulation=True)
    force = tr.force_N.copy()
    lost = [3, 4, 100]
    force[lost] = np.nan
    cols = dict(tr.columns, force_N=force)
    write_trial(tmp_path / "csv", "lossy", cols, tr.meta)
    bag = B.export_trial_bag(tmp_path / "csv" / "lossy", tmp_path / "bags")
    with Reader(bag) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts["/rig/force"] == counts["/rig/force_raw"] == tr.n_samples - len(lost)
    assert counts["/rig/encoder"] == tr.n_samples
    got, _ = B.read_trial_bag(bag)
    ref = read_trial(tmp_path / "csv" / "lossy")
    assert np.array_equal(got["force_N"], ref.force_N, equal_nan=True)
    assert np.array_equal(got["force_raw"], ref.force_raw, equal_nan=True)
    assert np.isnan(got["force_N"][lost]).all() and np.isnan(got["force_raw"][lost]).all()


def test_final_rig_state_is_written_at_its_device_stamp(dataset, tmp_path):
    paths, _ = dataset
    tr = read_trial(paths["concentric"])
    state = {"format": "hill-rig-state/1", "status": "done", "trial": 7, "epoch_ns": 5 * 10**9,
             "k_device0": 1000, "k_device": 1000 + tr.n_samples}
    stamp0 = B.stamp0_ns_of_state(state)
    assert stamp0 == 5 * 10**9 + 1000 * PERIOD_NS
    bag = B.write_trial_bag(tmp_path, "s", tr.columns, tr.meta, stamp0_ns=stamp0, rig_state=state)
    msgs = _raw_messages(bag)
    (typ, t, raw), = msgs["/rig/state"]
    assert typ == "std_msgs/msg/String"
    assert t == 5 * 10**9 + (1000 + tr.n_samples) * PERIOD_NS
    assert json.loads(get_typestore(Stores.ROS2_KILTED).deserialize_cdr(raw, typ).data) == state
    assert msgs["/rig/stimulation_applied"][0][1] == stamp0
    cols, _ = B.read_trial_bag(bag)
    assert np.array_equal(cols["encoder_counts"], tr.encoder_counts)


# --- nothing half-written looks complete; bad bags are named ---------------------------

def test_interrupted_write_leaves_no_bag_and_keeps_the_old_one(dataset, tmp_path, monkeypatch):
    paths, _ = dataset
    tr = read_trial(paths["concentric"])
    good = B.write_trial_bag(tmp_path, "x", tr.columns, tr.meta)
    before = {p.name: p.read_bytes() for p in good.iterdir()}
    from rosbags.rosbag2 import Writer
    real = Writer.write
    calls = {"n": 0}

    def dying(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] == 500:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the trial
        return real(self, *a, **kw)

    monkeypatch.setattr(Writer, "write", dying)
    with pytest.raises(KeyboardInterrupt):
        B.write_trial_bag(tmp_path, "x", tr.columns, tr.meta, overwrite=True)
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        B.write_trial_bag(tmp_path, "y", tr.columns, tr.meta)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]  # no 'y', no temporaries
    assert {p.name: p.read_bytes() for p in good.iterdir()} == before
    monkeypatch.setattr(Writer, "write", real)
    with pytest.raises(FileExistsError, match="overwrite"):
        B.write_trial_bag(tmp_path, "x", tr.columns, tr.meta)


def test_bad_input_is_refused_before_anything_is_written(dataset, tmp_path):
    paths, _ = dataset
    tr = read_trial(paths["concentric"])
    with pytest.raises(ValueError, match="bag name must match"):
        B.write_trial_bag(tmp_path, "../evil", tr.columns, tr.meta)
    with pytest.raises(ValueError, match="column 'stim' must lie in"):
        B.write_trial_bag(tmp_path, "s", dict(tr.columns, stim=tr.stim * 2), tr.meta)
    with pytest.raises(ValueError, match="'n_samples' is 5"):
        B.write_trial_bag(tmp_path, "s", tr.columns, dict(tr.meta, n_samples=5))
    with pytest.raises(ValueError, match="whole-nanosecond"):
        B.write_trial_bag(tmp_path, "s", tr.columns, dict(tr.meta, sample_rate_hz=3.0,
                                                          duration_s=None))
    assert not any(tmp_path.iterdir())


def _rewrite_without(src, dst, topic, skip_k):
    """Copy bag src to dst, dropping message number skip_k of topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    import yaml
    custom = yaml.safe_load((src / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    ts = get_typestore(Stores.ROS2_KILTED)
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for k, v in custom.items():
            w.set_custom_data(k, v)
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in r.connections}
        seen = {}
        for c, t, raw in r.messages():
            i = seen[c.topic] = seen.get(c.topic, -1) + 1
            if c.topic == topic and i == skip_k:
                continue
            w.write(conns[c.id], t, raw)
    return dst


def test_a_bag_with_a_sample_missing_is_an_error_naming_topic_and_sample(dataset, tmp_path):
    _, bags = dataset
    bad = _rewrite_without(bags["concentric"], tmp_path / "bad", "/rig/encoder_counts", 42)
    with pytest.raises(ValueError, match=r"/rig/encoder_counts has 299 of 300 samples "
                                         r"\(first missing k = 42\)"):
        B.read_trial_bag(bad)


def test_not_a_trial_bag(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    with pytest.raises(FileNotFoundError, match="metadata.yaml"):
        B.read_trial_bag(tmp_path)
    with Writer(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP):
        pass
    with pytest.raises(ValueError, match="not a hill_rig_ros trial bag"):
        B.read_trial_bag(tmp_path / "other")


def test_bag_module_imports_no_ros():
    import subprocess
    import sys
    code = ("import sys, hill_rig_ros.io.bag as b; b._rosbags(); "
            "print([m for m in ('rclpy', 'rosidl_runtime_py') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent,
                         env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent)))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_hill_rig_import_from_rosbag2_gives_back_the_csv_pairs(dataset, tmp_path):
    from hill_rig_ros.io import read_dataset
    from hill_rig_ros.io.importer import ImportFailure, import_dataset
    paths, bags = dataset
    bag_dir = next(iter(bags.values())).parent        # DATASET/bags/ with the three bags
    rep = import_dataset([bag_dir], tmp_path / "ds", source_format="rosbag2")
    assert sorted(i["name"] for i in rep.items) == sorted(Path(p).stem for p in paths.values())
    for p in paths.values():
        p = Path(p)
        for suffix in (".csv", ".json"):  # the very files the bags were made from
            assert (tmp_path / "ds" / (p.stem + suffix)).read_bytes() == \
                p.with_suffix(suffix).read_bytes()
    assert len(read_dataset(tmp_path / "ds")) == 3
    with pytest.raises(ImportFailure, match="no rosbag2 folder"):
        import_dataset([tmp_path / "ds"], tmp_path / "ds2", source_format="rosbag2")
