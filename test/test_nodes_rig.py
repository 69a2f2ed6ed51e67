"""The rig node as a ROS 2 device (issue 3, sections 1 and 5).

Launch-free, following rclpy's own tests: the ``ros`` fixture of test/conftest.py (a fresh
Context per test, explicit bounded spin_once(timeout_sec=...), teardown that destroys the
nodes and shuts the context down; discovery range OFF so concurrent runs never cross-talk).

Independent references: the core's whole-trial simulator ``simulate_trial`` (a second
code path: compiled loop vs. the rig's 1 ms stepper driven over ROS), the instrument
models' vectorised path (the rig uses the scalar one), the encoder geometry of the paper
(20000 counts on a 100 mm reel = 5 um), the interface contract msg_defs/interfaces.yaml,
and rclpy's documented parameter behaviour.
"""
import math
import os
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402

from hill_rig_ros.instruments import instrument_readings  # noqa: E402
from hill_rig_ros.model import TrialPlan, load_config, simulate_trial  # noqa: E402
from hill_rig_ros.contract import resolve  # noqa: E402
from hill_rig_ros.nodes.endpoints import ros_contract  # noqa: E402
from hill_rig_ros.nodes.rig_node import RigNode  # noqa: E402
from hill_rig_ros.protocol import noise_seed_for  # noqa: E402

pytestmark = pytest.mark.ros

C = ros_contract()
T = C.msg_type
RES_M = 0.1 / 20000  # Sect. 2.1.1: 20000 counts per revolution of a 100 mm reel


def run_trial(h, col, trial=1, timeout_s=30.0):
    res = h.start_trial()
    assert res.success, res.message
    assert h.spin_until(lambda: col.final(trial) is not None, timeout_s), "trial did not end"
    n = col.final(trial)["plan"]["n_samples"]
    assert h.spin_until(lambda: col.n_rows >= n, 5.0)
    return col.table(trial), col.final(trial)


# --------------------------------------------------------------------------- graph --

def test_endpoints_match_the_contract(ros):
    """Every topic and service the contract lists for the rig exists with its type
    (realtime_factor 0: /clock included), and the rig has no undeclared ones."""
    ros.rig()
    spec = C.nodes["rig"]
    want_pub = {resolve(e["topic"], "/rig"): e["type"] for e in spec["publishers"].values()}
    want_sub = {resolve(e["topic"], "/rig"): e["type"] for e in spec["subscriptions"].values()}
    want_srv = {resolve(e["name"], "/rig"): e["type"] for e in spec["services"].values()}

    def graph():
        pubs = dict(ros.node.get_publisher_names_and_types_by_node("rig", "/"))
        subs = dict(ros.node.get_subscriber_names_and_types_by_node("rig", "/"))
        srvs = dict(ros.node.get_service_names_and_types_by_node("rig", "/"))
        return pubs, subs, srvs

    assert ros.spin_until(lambda: set(want_srv) <= set(graph()[2]), 5.0)
    pubs, subs, srvs = graph()
    for name, typ in want_pub.items():
        assert pubs.get(name) == [typ], name
    for name, typ in want_sub.items():
        assert subs.get(name) == [typ], name
    for name, typ in want_srv.items():
        assert srvs.get(name) == [typ], name
    ours = set(want_pub) | {"/rosout", "/parameter_events"}
    assert set(pubs) <= ours, set(pubs) - ours
    assert set(subs) <= set(want_sub), set(subs) - set(want_sub)


def test_parameters_are_declared_as_the_contract_says(ros):
    rig = ros.rig()
    for name, spec in C.parameters("rig").items():
        d = rig.describe_parameter(name)
        assert d.read_only == bool(spec.get("read_only", False)), name
        if "unit" in spec:
            assert f"[{spec['unit']}]" in d.description, name
        if "range" in spec and spec["type"] == "double":
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == tuple(map(float, spec["range"])), name
        if spec["default"] != "from params_file" and name != "realtime_factor":
            assert rig.get_parameter(name).value == spec["default"], name
    cfg = load_config()
    assert rig.get_parameter("transducer_resolution_N").value == cfg.instruments.transducer_resolution_N
    assert rig.get_parameter("encoder_counts_per_rev").value == cfg.instruments.encoder_counts_per_rev


# ------------------------------------------------------------------------ stream --

def test_1khz_stamps_strictly_increasing_without_gaps(ros):
    """Sim rate: every sample of a 0.4 s trial arrives once, stamped exactly 1 ms apart
    on the device clock (per-sample encoder topic, batch record and /clock agree)."""
    ros.rig(qos={"sensor_data": ros.DEEP, "clock": ros.DEEP}, mode="concentric", load_kg=0.2,
            plan_duration_s=0.4, plan_stim_duration_s=0.3)
    col = ros.record()
    stamps, clock = [], []
    ros.node.create_subscription(T("sensor_msgs/msg/JointState"), "/rig/encoder",
                                 lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), ros.DEEP)
    ros.node.create_subscription(T("rosgraph_msgs/msg/Clock"), "/clock",
                                 lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), ros.DEEP)
    # subscriptions must be matched before the trial starts (the rig is paused till then)
    assert ros.spin_until(lambda: ros.nodes[1].pub_encoder.get_subscription_count() > 0
                          and ros.nodes[1].pub_samples.get_subscription_count() > 0, 5.0)
    time.sleep(0.15)  # > the rig's subscriber-count refresh is done at the first tick
    tab, final = run_trial(ros, col)
    assert ros.spin_until(lambda: len(stamps) >= 400 and len(clock) >= 400, 5.0)
    n = 400
    assert final["status"] == "done" and final["plan"]["n_samples"] == n
    np.testing.assert_array_equal(tab["k"], np.arange(n))
    np.testing.assert_array_equal(np.diff(tab["k_device"]), np.ones(n - 1))
    core = simulate_trial(load_config(), "concentric", TrialPlan(0.0, 0.3, None, 0.4), load_kg=0.2)
    np.testing.assert_array_equal(tab["time_s"], core.time_s)  # t_k as the core has it
    s = np.array(stamps, dtype=np.int64)
    assert s.size == n  # the device clock stands still between trials in sim mode
    np.testing.assert_array_equal(np.diff(s), np.full(n - 1, 1_000_000))
    np.testing.assert_array_equal(s, tab["k_device"].astype(np.int64) * 1_000_000)
    np.testing.assert_array_equal(np.array(clock, dtype=np.int64), s)


def test_isometric_force_matches_core_simulation_within_resolution(ros):
    """Transducer force over ROS (no amplifier noise) = the core's whole-trial simulation
    within one ADC step: half a step of rounding plus the difference of two independent
    adaptive integrations (1 ms stepper vs compiled trial loop, rtol 1e-7: ~1e-4 N)."""
    cfg = load_config()
    L = 1.03 * cfg.rig.l_m0_m
    plan = TrialPlan(stim_on_s=0.1, stim_duration_s=0.4, release_s=None, duration_s=0.6)
    ref = simulate_trial(cfg, "isometric", plan, length_m=L)
    res = cfg.instruments.transducer_resolution_N

    ros.rig(mode="isometric", length_m=L, transducer_noise_sd_N=0.0, plan_stim_on_s=0.1,
            plan_stim_duration_s=0.4, plan_duration_s=0.6)
    col = ros.record()
    tab, final = run_trial(ros, col)
    np.testing.assert_array_equal(tab["stim"], ref.stim)
    err = np.abs(tab["force_N"] - ref.f_mtc_N)
    assert err.max() <= res, err.max()
    assert np.median(err) <= res / 2  # mostly just the rounding
    assert ref.f_mtc_N.max() > 20.0  # a real contraction, not a trivially flat record
    np.testing.assert_array_equal(tab["force_N"], tab["force_raw"] * res)
    assert np.all(tab["encoder_counts"] == 0)  # no reel in the isometric set-up
    assert final["mode"] == "isometric" and final["load_kg"] is None



def test_length_dependent_activation_set_on_the_rig_is_the_cores(ros):
    """activation_length_exponent k reaches the model: the isometric force over ROS at a
    short length (l_CE < l_CE,opt, so Eq. 1 is slowed by (l_CE/l_CE,opt)^-k) equals the
    core's simulation with the same extension within one ADC step, differs from k = 0 by
    far more, and the state and the record say which k ran. With Hatze's activation k is
    refused (the core allows it with Eq. 1 only) and the old value stays."""
    from hill_rig_ros.model import Extensions
    cfg = load_config()
    L = 0.92 * cfg.rig.l_m0_m
    plan = TrialPlan(stim_on_s=0.1, stim_duration_s=0.3, release_s=None, duration_s=0.5)
    ref_k = simulate_trial(cfg, "isometric", plan, length_m=L, extensions=Extensions(activation_length_exponent=1.5))
    ref_0 = simulate_trial(cfg, "isometric", plan, length_m=L)
    res = cfg.instruments.transducer_resolution_N

    rig = ros.rig(mode="isometric", length_m=L, transducer_noise_sd_N=0.0, activation_length_exponent=1.5,
                  plan_stim_on_s=0.1, plan_stim_duration_s=0.3, plan_duration_s=0.5)
    assert rig.state()["extensions"]["activation_length_exponent"] == 1.5
    col = ros.record()
    tab, final = run_trial(ros, col)
    assert np.abs(tab["force_N"] - ref_k.f_mtc_N).max() <= res
    assert np.abs(ref_k.f_mtc_N - ref_0.f_mtc_N).max() > 100 * res  # the extension does something
    assert final["extensions"]["activation_length_exponent"] == 1.5

    res_set = _set(rig, activation="hatze")
    assert not res_set.successful and "activation_length_exponent" in res_set.reason
    assert rig.get_parameter("activation").value == "zajac"
    assert rig.get_parameter("activation_length_exponent").value == 1.5

def test_isometric_noisy_force_equals_vectorised_instruments(ros):
    """With noise: the rig's per-sample readings (scalar path, reseeded per trial) are
    exactly what the instruments' vectorised path gives for the trial's true forces and
    its noise seed; the true forces follow the core's trial simulation."""
    cfg = load_config()
    plan = TrialPlan(stim_on_s=0.05, stim_duration_s=0.2, release_s=None, duration_s=0.3)
    ref = simulate_trial(cfg, "isometric", plan)
    ros.rig(mode="isometric", seed=7, publish_states=True, plan_stim_on_s=0.05,
            plan_stim_duration_s=0.2, plan_duration_s=0.3)
    col = ros.record()
    tab, final = run_trial(ros, col)
    assert final["config"]["noise_seed"] == noise_seed_for(7, 1)
    np.testing.assert_allclose(tab["f_mtc_N"], ref.f_mtc_N, rtol=0, atol=2e-3)

    class Truth:
        mode = "isometric"
        height_m = tab["height_m"]
        f_mtc_N = tab["f_mtc_N"]
    want = instrument_readings(Truth, cfg.instruments, seed=noise_seed_for(7, 1))
    np.testing.assert_array_equal(tab["force_N"], want["force_N"])
    np.testing.assert_array_equal(tab["force_raw"], want["force_raw"])
    assert np.std(tab["force_N"][:40]) > 0  # the noise is there (SD 0.01 N > 1/2 step)
    other = instrument_readings(Truth, cfg.instruments, seed=noise_seed_for(7, 2))
    assert not np.array_equal(other["force_raw"], want["force_raw"])  # seeds matter


@pytest.mark.parametrize("mode,load", [("concentric", 0.1), ("quick_release", 0.3)])
def test_encoder_5um_counts_sign_and_exact_timing(ros, mode, load):
    """Counts = round(height / 5 um) of the core's trial (positive: the load rises);
    position = counts * 5 um; the quick release happens on its tick, as in the core."""
    cfg = load_config()
    release = 0.15 if mode == "quick_release" else None
    plan = TrialPlan(stim_on_s=0.0, stim_duration_s=0.25, release_s=release, duration_s=0.3)
    ref = simulate_trial(cfg, mode, plan, load_kg=load)
    pos = []
    ros.rig(qos={"sensor_data": ros.DEEP}, mode=mode, load_kg=load, plan_stim_duration_s=0.25,
            plan_duration_s=0.3, plan_release_s=-1.0 if release is None else release,
            publish_states=True)
    ros.node.create_subscription(T("sensor_msgs/msg/JointState"), "/rig/encoder",
                                 lambda m: pos.append(m.position[0]), ros.DEEP)
    col = ros.record()
    assert ros.spin_until(lambda: ros.nodes[1].pub_encoder.get_subscription_count() > 0, 5.0)
    tab, final = run_trial(ros, col)
    # the rig's own true height, quantised to 5 um counts (start half-way between edges)
    np.testing.assert_array_equal(tab["encoder_counts"], np.floor(tab["height_m"] / RES_M + 0.5))
    # and the core's whole-trial simulation: two integrations agree to ~nm, so a count
    # may flip only where the height sits on an edge
    diff = np.abs(tab["encoder_counts"] - np.floor(ref.height_m / RES_M + 0.5))
    assert diff.max() <= 1 and np.mean(diff == 0) >= 0.99
    assert tab["encoder_counts"].max() > 100  # rose by more than 0.5 mm
    assert tab["encoder_counts"].min() >= 0
    assert ros.spin_until(lambda: len(pos) >= 300, 5.0)
    p = np.array(pos)
    np.testing.assert_allclose(p, tab["encoder_counts"] * RES_M, rtol=0, atol=1e-15)
    steps = np.unique(np.round(np.diff(p) / RES_M, 9))
    assert np.all(steps == np.round(steps))  # quantised in whole 5 um counts
    assert np.all(np.isnan(tab["force_N"]))  # no transducer in line
    phases = {0: "clamped", 1: "held", 2: "resting", 3: "free"}
    got = [phases[int(c)] for c in tab["phase"]]
    assert got == [p.value for p in ref.phase]
    if mode == "quick_release":
        assert final["release_time_s"] == pytest.approx(0.15, abs=1e-12)
        assert {"k": 150, "event": "release", "phase": "free"} in final["events"]
        np.testing.assert_array_equal(tab["time_s"], ref.time_s)
        assert np.all(tab["encoder_counts"][:151] == 0)


# ------------------------------------------------------------------------ verbs --

def test_trigger_and_reset_isometric(ros):
    ros.rig(mode="isometric")
    r = ros.trigger(True)
    assert r.success and "clamped" in r.message
    r = ros.trigger(False)
    assert not r.success
    assert r.message == "release refused: in isometric mode the MTC is clamped to the force transducer"
    assert ros.reset().success
    assert ros.nodes[1].diagnostics()["commands_rejected"] == 1


def test_trigger_and_reset_concentric(ros):
    rig = ros.rig(mode="concentric", load_kg=0.4)
    r = ros.trigger(False)
    assert not r.success and r.message == "release refused: nothing is held (the load is resting)"
    assert ros.trigger(True).success
    assert rig.state()["phase"] == "held" and rig.state()["held"]
    r = ros.trigger(False)
    assert r.success, r.message
    assert rig.state()["phase"] == "resting"  # no force: the load goes back on its support
    assert ros.trigger(True).success
    assert ros.reset().success
    assert rig.state()["phase"] == "resting" and not rig.state()["held"]


def test_trigger_and_reset_quick_release(ros):
    rig = ros.rig(mode="quick_release", load_kg=0.2)
    assert rig.state()["phase"] == "held"  # a quick-release trial starts held
    r = ros.trigger(False)
    assert r.success, r.message
    r = ros.trigger(False)
    assert not r.success and r.message.startswith("release refused: nothing is held")
    assert ros.reset().success
    assert rig.state()["phase"] == "held" and rig.state()["k"] == 0


def test_reset_aborts_a_running_trial_and_start_is_refused_meanwhile(ros):
    rig = ros.rig(realtime_factor=1.0, mode="concentric", plan_duration_s=30.0)
    col = ros.record()
    assert ros.start_trial().success
    assert ros.spin_until(lambda: rig.state()["status"] == "running", 5.0)
    r = ros.start_trial()
    assert not r.success and r.message == "trial 1 is running; call ~/reset to abort it first"
    r = ros.reset()
    assert r.success and r.message.startswith("trial aborted")
    assert ros.spin_until(lambda: col.final(1) is not None, 5.0)
    ab = col.final(1)
    assert ab["status"] == "aborted"
    now = rig.state()  # the rig ticks on (real time), trial time restarted at the reset
    assert now["k_device"] - now["k"] >= ab["k_device"] - 1


def test_live_commands_during_a_trial(ros):
    """Live STIM and release act at the next tick and are recorded as applied."""
    rig = ros.rig(realtime_factor=1.0, mode="quick_release", load_kg=0.1,
                  plan_stim_duration_s=0.0, plan_duration_s=0.6)
    col = ros.record()
    pub = C.publish_to(ros.node, "rig", "stimulation")
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    assert ros.start_trial().success
    assert ros.spin_until(lambda: rig.state()["status"] == "running", 5.0)
    pub.publish(T("std_msgs/msg/Float64")(data=0.8))
    assert ros.spin_until(lambda: rig.state()["stim"] == 0.8, 5.0)
    time.sleep(0.15)
    r = ros.trigger(False)
    assert r.success, r.message
    assert ros.spin_until(lambda: col.final(1) is not None, 5.0)
    tab = col.table(1)
    final = col.final(1)
    on = np.flatnonzero(tab["stim"] == 0.8)
    assert on.size > 100 and np.all(tab["stim"][on[0]:] == 0.8)
    assert np.all(tab["stim"][:on[0]] == 0.0)
    k_rel = int(round(final["release_time_s"] * 1000))
    assert k_rel > on[0]
    assert np.all(tab["phase"][:k_rel] == 1) and np.all(tab["phase"][k_rel:] == 3)


# -------------------------------------------------------------------- rejection --

def _set(rig, **kv):
    return rig.set_parameters_atomically([Parameter(k, value=v) for k, v in kv.items()])


def test_parameter_rejection_keeps_the_old_value(ros):
    rig = ros.rig(mode="concentric", load_kg=0.3)
    cases = [
        ({"load_kg": 0.0}, "load_kg = 0.0 kg refused: the load mass must be > 0 kg"),
        ({"load_kg": -1.0}, "Parameter load_kg out of range Min: 0.0, Max: 20.0, value: -1.0"),
        ({"variant": "springy"}, "variant = 'springy' refused: allowed values are none, "
         "parallel_damping, serial_damping_constant, serial_damping_force_dependent, external_damping"),
        ({"mode": "eccentric"}, "mode = 'eccentric' refused: allowed values are isometric, "
         "concentric, quick_release"),
        ({"realtime_factor": 5.0}, "Trying to set a read-only parameter: realtime_factor."),
        ({"plan.stim_on_s": 0.0005}, "plan refused: stim_on_s = 0.0005 s is not a whole "
         "number of 1 ms samples"),
    ]
    for change, reason in cases:
        before = {k: rig.get_parameter(k).value for k in change}
        res = _set(rig, **change)
        assert not res.successful, change
        assert res.reason == reason
        assert {k: rig.get_parameter(k).value for k in change} == before
    # the model's own range of MTC lengths (core: l_SEE0 + 0.4 .. 1.9 l_CE,opt)
    res = _set(rig, length_m=0.09)
    assert not res.successful
    assert res.reason.startswith("length_m refused: length_m = 0.09 is out of range; allowed: 0.051 <= length_m <= 0.0735 (m)")
    assert rig.get_parameter("length_m").value == 0.0
    # several at once: all or none
    res = _set(rig, load_kg=0.5, variant="nope")
    assert not res.successful and rig.get_parameter("load_kg").value == 0.3
    assert rig.state()["load_kg"] == 0.3
    assert rig.diagnostics()["params_rejected"] == len(cases)
    # a valid change is applied to the model
    assert _set(rig, load_kg=0.5, variant="serial_damping_force_dependent").successful
    assert rig.state()["load_kg"] == 0.5
    assert rig.state()["variant"] == "serial_damping_force_dependent"


def test_mode_change_refused_mid_trial(ros):
    rig = ros.rig(realtime_factor=1.0, mode="concentric", plan_duration_s=30.0)
    assert ros.start_trial().success
    assert ros.spin_until(lambda: rig.state()["status"] == "running", 5.0)
    for change in ({"mode": "isometric"}, {"load_kg": 0.8}):
        res = _set(rig, **change)
        assert not res.successful
        name = next(iter(change))
        assert res.reason == f"{name} cannot change while trial 1 is running (call ~/reset to abort it)"
    assert rig.get_parameter("mode").value == "concentric"
    assert _set(rig, **{"plan.duration_s": 2.0}).successful  # the next trial's plan: allowed
    ros.reset()
    assert _set(rig, mode="isometric").successful
    assert rig.state()["mode"] == "isometric" and rig.state()["phase"] == "clamped"


def test_params_file_and_overrides_at_start_up():
    """config/rig_node.yaml loads as a --params-file (nested plan.* keys), -p overrides it."""
    ctx = Context()
    path = os.path.join(os.path.dirname(__file__), "..", "config", "rig_node.yaml")
    rclpy.init(context=ctx, args=["rig_node", "--ros-args", "--params-file", path,
                                  "-p", "mode:=isometric", "-p", "plan.duration_s:=2.5"])
    try:
        rig = RigNode(context=ctx, start=False)
        assert rig.get_parameter("plan.duration_s").value == 2.5
        assert rig.get_parameter("plan.stim_duration_s").value == 1.0
        assert rig.state()["mode"] == "isometric" and rig.state()["phase"] == "clamped"
        rig.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_bad_start_up_parameter_is_refused_with_its_reason(ros):
    with pytest.raises(ValueError, match="variant = 'x' refused: allowed values are"):
        RigNode(context=ros.ctx, parameter_overrides=[Parameter("variant", value="x")])
    with pytest.raises(ValueError, match=r"length_m = 0.15 is out of range; allowed: 0.051 <= length_m <= 0.0735 \(m\)"):
        RigNode(context=ros.ctx, parameter_overrides=[Parameter("length_m", value=0.15)])


def test_bad_stimulation_rejected_counted_and_survived(ros):
    rig = ros.rig(realtime_factor=1.0, mode="isometric")
    diags = []
    ros.node.create_subscription(T("diagnostic_msgs/msg/DiagnosticArray"), "/diagnostics",
                                 lambda m: diags.append({kv.key: kv.value for kv in m.status[0].values}),
                                 C.qos("diagnostics"))
    pub = C.publish_to(ros.node, "rig", "stimulation")
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, 5.0)
    pub.publish(T("std_msgs/msg/Float64")(data=0.5))
    assert ros.spin_until(lambda: rig.state()["stim"] == 0.5, 5.0)
    for bad in (math.nan, math.inf, -math.inf, 1.5, -0.2):
        pub.publish(T("std_msgs/msg/Float64")(data=bad))
    assert ros.spin_until(lambda: rig.diagnostics()["stim_rejected"] == 5, 5.0)
    assert rig.state()["stim"] == 0.5  # the last good command stays
    assert ros.spin_until(lambda: diags and diags[-1]["stim_rejected"] == "5", 5.0)
    k = rig.diagnostics()["ticks"]
    assert ros.spin_until(lambda: rig.diagnostics()["ticks"] > k + 50, 5.0)  # still ticking
    assert rig.diagnostics()["loop_errors"] == 0
    # clamping policy
    assert _set(rig, stim_out_of_range="clamp").successful
    pub.publish(T("std_msgs/msg/Float64")(data=1.7))
    assert ros.spin_until(lambda: rig.diagnostics()["stim_clamped"] == 1, 5.0)
    assert rig.state()["stim"] == 1.0


# ------------------------------------------------------- QoS overrides, remapping --

def _rig_with_args(args):
    """A RigNode (not started) in a fresh Context initialised with ROS arguments."""
    ctx = Context()
    rclpy.init(context=ctx, args=["rig_node", "--ros-args", *args])
    return ctx, RigNode(context=ctx, start=False,
                        parameter_overrides=[Parameter("realtime_factor", value=0.0)])


def test_qos_of_the_1khz_streams_is_overridable_by_parameters():
    """rclpy's QoS overriding (qos_overrides.<topic>.publisher.<policy>, read-only) on the
    1 kHz sensor streams: a launch file or params file can make ~/encoder reliable and
    deeper; the contract's sensor-data QoS stays the default; ~/samples is not open to it."""
    p = "qos_overrides./rig/encoder.publisher."
    ctx, rig = _rig_with_args(["-p", p + "reliability:=reliable", "-p", p + "depth:=250"])
    try:
        q = rig.pub_encoder.qos_profile
        assert q.reliability == ReliabilityPolicy.RELIABLE and q.depth == 250
        d = C.qos("sensor_data")
        f = rig.pub_force.qos_profile
        assert (f.reliability, f.depth) == (d.reliability, d.depth)  # = the contract
        for topic in ("force", "force_raw", "encoder", "encoder_counts", "stimulation_applied"):
            assert rig.has_parameter(f"qos_overrides./rig/{topic}.publisher.depth"), topic
        assert not rig.has_parameter("qos_overrides./rig/samples.publisher.depth")
        assert rig.describe_parameter(p + "depth").read_only
    finally:
        rig.destroy_node()
        rclpy.shutdown(context=ctx)


def test_encoder_remapped_to_joint_states():
    """The documented remap (launch file joint_states:=true): ~/encoder appears as
    /joint_states with its type, and /rig/encoder is gone."""
    ctx, rig = _rig_with_args(["-r", "/rig/encoder:=/joint_states"])
    try:
        pubs = dict(rig.get_publisher_names_and_types_by_node("rig", "/"))
        assert pubs.get("/joint_states") == ["sensor_msgs/msg/JointState"]
        assert "/rig/encoder" not in pubs and "/rig/encoder_counts" in pubs
    finally:
        rig.destroy_node()
        rclpy.shutdown(context=ctx)
