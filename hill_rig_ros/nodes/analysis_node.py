"""Analysis node (``rig_analysis``): online velocity, acceleration and MTC force m (g + a)
of the load from the rig's encoder, as the paper derived them from its spline-smoothed
encoder record (Günther, Schmitt & Wank 2007, Sect. 2.1.1, Reinsch 1967).

A thin adapter: the estimate is ``hill_rig_ros.analysis.smoothing``'s online estimator,
fed with the encoder position (counts x 5 um) one 1 ms sample at a time; it answers for
the sample ``lag`` samples back (the stated lag of this node), and the node publishes
that estimate stamped with that sample's device stamp. The same smoother works offline
on recorded trials (the model lab uses it).

Inputs (parameter ``input``): ``encoder`` (default; /rig/encoder, sensor-data QoS) or
``samples`` (/rig/samples, the lossless batches, which also carry the trial and the
phase of every sample). /rig/state (latched) gives mode, load, g and the trial's phase
timeline. The force is valid only while the load moves (phase free): NaN while it rests
on its support or is held, and in isometric mode nothing is published (the transducer
measures the force there).
"""
from __future__ import annotations

import json
import math
import sys
from collections import deque
from typing import Any, Mapping

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ..protocol import rows_from_batch
from .interfaces import contract

NODE = "rig_analysis"
_FREE = "free"
_INITIAL_PHASE = {"isometric": "clamped", "concentric": "resting", "quick_release": "held"}


def make_estimator(sample_rate_hz: float, resolution_m: float):
    """The online estimator of hill_rig_ros.analysis.smoothing for an encoder record
    (adapter: the one place that knows the smoother's constructor)."""
    from ..analysis.smoothing import OnlineSmoother
    return OnlineSmoother(sample_rate_hz=sample_rate_hz, resolution_m=resolution_m)


def phase_at(k: int, mode: str, events: list[dict]) -> str:
    """Phase of trial sample k from the rig's event timeline (rig/state ``events``):
    the phase of the last phase-changing event at or before k."""
    ph = _INITIAL_PHASE.get(mode, "resting")
    for e in events:
        if e["k"] > k:
            break
        if "phase" in e:
            ph = e["phase"]
    return ph


class AnalysisNode(Node):
    """See module docstring. ``qos`` replaces contract QoS profiles by name;
    ``estimator_factory(sample_rate_hz, resolution_m)`` replaces the smoother."""

    def __init__(self, *, node_name: str = NODE, qos: Mapping[str, Any] | None = None,
                 estimator_factory=make_estimator, **kwargs):
        super().__init__(node_name, **kwargs)
        c = self._c = contract()
        spec = c.parameters(NODE)
        self.input = self.declare_parameter(
            "input", spec["input"]["default"],
            ParameterDescriptor(description=spec["input"]["desc"], read_only=True,
                                additional_constraints="one of: encoder, samples")).value
        self.rig = self.declare_parameter(
            "rig", spec["rig"]["default"],
            ParameterDescriptor(description=spec["rig"]["desc"], read_only=True)).value
        if self.input not in ("encoder", "samples"):
            raise ValueError(f"input = {self.input!r} refused: allowed values are encoder, samples")
        self._factory = estimator_factory
        self._est = None
        self.lag_samples = None
        self._state: dict | None = None
        self._trial = None          # trial the estimator currently runs on
        self._last_kd = None        # last device tick fed
        self._history: deque = deque(maxlen=4096)  # (k_device, k, position, phase) fed
        self.gaps = 0
        self.published = 0
        self._pub_v = c.create_publisher(self, NODE, "velocity", qos)
        self._pub_a = c.create_publisher(self, NODE, "acceleration", qos)
        self._pub_f = c.create_publisher(self, NODE, "force", qos)
        T = c.msg_type
        self._mv = T("geometry_msgs/msg/TwistStamped")()
        self._ma = T("geometry_msgs/msg/AccelStamped")()
        self._mf = T("geometry_msgs/msg/WrenchStamped")()
        for m, frame in ((self._mv, "load"), (self._ma, "load"), (self._mf, "load")):
            m.header.frame_id = frame
        c.subscribe_to(self, "rig", "state", self._on_state, namespace=self.rig, qos_overrides=qos)
        if self.input == "encoder":
            c.subscribe_to(self, "rig", "encoder", self._on_encoder, namespace=self.rig,
                           qos_overrides=qos)
        else:
            c.subscribe_to(self, "rig", "samples", self._on_samples, namespace=self.rig,
                           qos_overrides=qos)

    # ------------------------------------------------------------------- inputs --
    def _on_state(self, msg) -> None:
        s = json.loads(msg.data)
        first = self._state is None
        self._state = s
        if first or self._est is None:
            inst = s["config"]["instruments"]
            self._res = inst["reel_circumference_m"] / inst["encoder_counts_per_rev"]
            self._fs = inst["sample_rate_hz"]

    def _on_encoder(self, msg) -> None:
        s = self._state
        if s is None or s["mode"] == "isometric" or s.get("k_device0") is None:
            return
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        kd = (ns - s["epoch_ns"]) // 1_000_000
        k = kd - s["k_device0"]
        if k < 0:
            return  # before the current trial (or its start state not here yet)
        self._feed(s["trial"], kd, k, msg.position[0], None)

    def _on_samples(self, msg) -> None:
        s = self._state
        if s is None:
            return
        d = msg.layout.dim
        names, rows = rows_from_batch(d[1].label, d[0].size, d[1].size, msg.data)
        i = {n: names.index(n) for n in ("k_device", "trial", "k", "encoder_counts", "phase")}
        codes = {v: p for p, v in self._c.phase_codes.items()}
        for r in rows:
            if s["mode"] == "isometric":
                return
            self._feed(int(r[i["trial"]]), int(r[i["k_device"]]), int(r[i["k"]]),
                       r[i["encoder_counts"]] * self._res, codes[int(r[i["phase"]])])

    # --------------------------------------------------------------- estimation --
    def _feed(self, trial: int, kd: int, k: int, x: float, phase: str | None) -> None:
        if trial != self._trial or self._last_kd is None or kd != self._last_kd + 1:
            if self._trial == trial and self._last_kd is not None and kd > self._last_kd + 1:
                self.gaps += 1  # a lost sample: restart the estimate (no interpolation)
            elif self._last_kd is not None and kd <= self._last_kd and trial == self._trial:
                return  # duplicate / out of order
            self._est = self._factory(self._fs, self._res)
            self.lag_samples = int(self._est.lag_samples)
            self._history.clear()
            self._trial = trial
        self._last_kd = kd
        self._history.append((kd, k, phase))
        out = self._est.update(x)
        if out is None:
            return
        _, v, a = out
        lag = self.lag_samples
        if len(self._history) <= lag:
            return
        kd_e, k_e, ph = self._history[-1 - lag]
        self._publish(kd_e, k_e, ph, float(v), float(a))

    def _publish(self, kd: int, k: int, phase: str | None, v: float, a: float) -> None:
        s = self._state
        ns = s["epoch_ns"] + kd * 1_000_000
        sec, nsec = ns // 1_000_000_000, ns % 1_000_000_000
        if phase is None:
            phase = phase_at(k, s["mode"], s["events"]) if s["trial"] == self._trial else None
        m = s["load_kg"]
        g = s["config"]["g_m_per_s2"]
        f = m * (g + a) if (phase == _FREE and m is not None) else math.nan
        for msg in (self._mv, self._ma, self._mf):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        self._mv.twist.linear.z = v
        self._ma.accel.linear.z = a
        self._mf.wrench.force.x = f
        self._pub_v.publish(self._mv)
        self._pub_a.publish(self._ma)
        self._pub_f.publish(self._mf)
        self.published += 1


def main(args=None) -> int:
    """``analysis_node`` / ``ros2 run hill_rig_ros analysis_node [--ros-args -p input:=samples]``."""
    rclpy.init(args=args)
    node = None
    rc = 0
    try:
        node = AnalysisNode()
        node.get_logger().info(f"input {node.input} of {node.rig}; estimates lag the input "
                               "by the smoother's lag (see ~/velocity stamps)")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f"analysis_node: {exc}", file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
