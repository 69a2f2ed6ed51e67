"""The ROS interface contract of hill_rig_ros, loaded from ``msg_defs/interfaces.yaml``.

The YAML file is the single source of every topic, service and parameter name, ROS type,
QoS profile and batch column layout; the nodes create their endpoints through
:class:`Contract` and the tests compare the running graph against it.

Importing this module does not import rclpy (tests of the contract run without ROS);
``qos()`` and ``msg_type()`` import rclpy / the message packages when called.
"""
from __future__ import annotations

import functools
import importlib
import os
from pathlib import Path
from typing import Any, Mapping

from ..resources import load_yaml, share_file

__all__ = ["Contract", "contract", "contract_path", "resolve", "sample_columns"]

_FORMAT = "hill-rig-interfaces/1"
_ENV = "HILL_RIG_MSG_DEFS"


def contract_path() -> Path:
    """Where ``interfaces.yaml`` is: $HILL_RIG_MSG_DEFS (a file), the source tree, the
    ament index share directory, or <sys.prefix>/share/hill_rig_ros/msg_defs."""
    env = os.environ.get(_ENV)
    if env:
        p = Path(env)
        if not p.is_file():
            raise FileNotFoundError(f"{_ENV}={env!r} is not a file")
        return p
    return share_file("msg_defs/interfaces.yaml")


_QOS_KEYS = {"reliability": ("reliable", "best_effort"),
             "durability": ("volatile", "transient_local"),
             "history": ("keep_last", "keep_all")}


class Contract:
    """Parsed ``interfaces.yaml``: nodes, endpoints, QoS profiles, batch columns."""

    def __init__(self, data: Mapping[str, Any], source: str = "<dict>"):
        if data.get("format") != _FORMAT:
            raise ValueError(f"{source}: format = {data.get('format')!r}; allowed: {_FORMAT!r}")
        self.source = source
        self.data = data
        self.qos_profiles: dict[str, dict] = dict(data["qos_profiles"])
        for name, prof in self.qos_profiles.items():
            for key, allowed in _QOS_KEYS.items():
                if prof.get(key) not in allowed:
                    raise ValueError(f"{source}: qos_profiles.{name}.{key} = {prof.get(key)!r}; "
                                     f"allowed: {', '.join(allowed)}")
            if not isinstance(prof.get("depth"), int) or prof["depth"] < 1:
                raise ValueError(f"{source}: qos_profiles.{name}.depth must be an integer >= 1")
        self.nodes: dict[str, dict] = dict(data["nodes"])
        self.sample_columns: tuple[str, ...] = tuple(c["name"] for c in data["sample_columns"])
        self.state_columns: tuple[str, ...] = tuple(c["name"] for c in data["state_columns"])
        self.phase_codes: dict[str, int] = dict(data["phase_codes"])
        for node, spec in self.nodes.items():
            for kind in ("publishers", "subscriptions", "services"):
                for key, ep in (spec.get(kind) or {}).items():
                    if "qos" in ep and ep["qos"] not in self.qos_profiles:
                        raise ValueError(f"{source}: nodes.{node}.{kind}.{key}.qos = "
                                         f"{ep['qos']!r} is not a declared profile")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Contract":
        p = Path(path) if path is not None else contract_path()
        return cls(load_yaml(p, what="interface contract"), str(p))

    # -- lookups ----------------------------------------------------------------------
    def endpoint(self, node: str, kind: str, key: str) -> dict:
        """The contract entry ``nodes.<node>.<kind>.<key>`` (kind: publishers,
        subscriptions, services)."""
        try:
            return self.nodes[node][kind][key]
        except KeyError:
            raise KeyError(f"{self.source}: no nodes.{node}.{kind}.{key}") from None

    def topic(self, node: str, kind: str, key: str) -> str:
        ep = self.endpoint(node, kind, key)
        return ep.get("topic") or ep["name"]

    def parameters(self, node: str) -> dict:
        return dict(self.nodes[node].get("parameters") or {})

    def qos(self, name: str, overrides: Mapping[str, Any] | None = None):
        """An rclpy QoSProfile for profile ``name``; ``overrides[name]`` (a QoSProfile)
        replaces it, so callers can pass QoS in without editing the contract."""
        if overrides and name in overrides:
            return overrides[name]
        from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                               ReliabilityPolicy)
        p = self.qos_profiles[name]
        return QoSProfile(
            reliability=(ReliabilityPolicy.RELIABLE if p["reliability"] == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if p["durability"] == "transient_local"
                        else DurabilityPolicy.VOLATILE),
            history=(HistoryPolicy.KEEP_LAST if p["history"] == "keep_last"
                     else HistoryPolicy.KEEP_ALL),
            depth=p["depth"])

    @staticmethod
    @functools.lru_cache(maxsize=None)
    def msg_type(type_name: str):
        """'geometry_msgs/msg/WrenchStamped' -> the Python message / service class."""
        pkg, kind, name = type_name.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)

    # -- endpoint factories (rclpy) ------------------------------------------------------
    def create_publisher(self, node, node_key: str, key: str, qos_overrides=None, **kwargs):
        """Publisher ``key`` of node ``node_key``; ``kwargs`` go to rclpy's
        create_publisher (e.g. ``qos_overriding_options``)."""
        ep = self.endpoint(node_key, "publishers", key)
        return node.create_publisher(self.msg_type(ep["type"]), ep["topic"],
                                     self.qos(ep["qos"], qos_overrides), **kwargs)

    def create_subscription(self, node, node_key: str, key: str, callback, qos_overrides=None,
                            **kwargs):
        ep = self.endpoint(node_key, "subscriptions", key)
        return node.create_subscription(self.msg_type(ep["type"]), ep["topic"], callback,
                                        self.qos(ep["qos"], qos_overrides), **kwargs)

    def create_service(self, node, node_key: str, key: str, callback, **kwargs):
        ep = self.endpoint(node_key, "services", key)
        return node.create_service(self.msg_type(ep["type"]), ep["name"], callback, **kwargs)

    def create_client(self, node, node_key: str, key: str, *, namespace: str = "/rig", **kwargs):
        """A client for service ``key`` of node ``node_key`` running as ``namespace``
        (its fully qualified node name, e.g. '/rig')."""
        ep = self.endpoint(node_key, "services", key)
        return node.create_client(self.msg_type(ep["type"]),
                                  resolve(ep["name"], namespace), **kwargs)

    def subscribe_to(self, node, node_key: str, key: str, callback, *, namespace: str = "/rig",
                     qos_overrides=None, **kwargs):
        """Subscribe to publisher ``key`` of node ``node_key`` (fully qualified node name
        ``namespace``) with the contract's type and QoS."""
        ep = self.endpoint(node_key, "publishers", key)
        return node.create_subscription(self.msg_type(ep["type"]),
                                        resolve(ep["topic"], namespace), callback,
                                        self.qos(ep["qos"], qos_overrides), **kwargs)

    def publish_to(self, node, node_key: str, key: str, *, namespace: str = "/rig",
                   qos_overrides=None):
        """A publisher onto subscription ``key`` of node ``node_key``."""
        ep = self.endpoint(node_key, "subscriptions", key)
        return node.create_publisher(self.msg_type(ep["type"]), resolve(ep["topic"], namespace),
                                     self.qos(ep["qos"], qos_overrides))


def resolve(name: str, node_fqn: str) -> str:
    """Expand a private name '~/x' against a node's fully qualified name ('/rig')."""
    if name.startswith("~/"):
        return node_fqn.rstrip("/") + "/" + name[2:]
    return name


@functools.lru_cache(maxsize=None)
def contract() -> Contract:
    """The contract found by :func:`contract_path` (cached)."""
    return Contract.load()


def sample_columns(with_states: bool = False) -> tuple[str, ...]:
    c = contract()
    return c.sample_columns + (c.state_columns if with_states else ())

