"""Topic and service names, types and QoS of the stack, loaded from ``msg_configs/topics.yaml``.

Pure data (no rclpy): the nodes turn a :class:`QosSpec` into an rclpy profile with
:func:`arl_planner.ros.ros_io.qos_profile`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from arl_planner.contract.config import ConfigError, config_dir, load_yaml

RELIABILITY = ("reliable", "best_effort")
DURABILITY = ("volatile", "transient_local")
HISTORY = ("keep_last", "keep_all")
REQUIRED_TOPICS = ("clock", "odom", "pose", "lidar", "side", "centerline", "checkpoints", "cmd",
                   "cmd_applied", "episode_step", "episode_outcome", "crash", "planner_status",
                   "markers", "road_markers", "bridge_status", "adapter_decisions",
                   "planner_observation")
REQUIRED_SERVICES = ("reset", "retrain", "planner_set_parameters")
FRAME_TOPICS = ("odom", "lidar", "side", "centerline", "checkpoints", "cmd_applied")
"""The topics whose messages, matched by stamp, make up one planner frame."""


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data. The policies are the rmw policy names in lower case, so
    :meth:`policy_names` gives the member names of rclpy's and rosbags' QoS enums alike."""

    reliability: str
    durability: str
    history: str
    depth: int

    def policy_names(self) -> dict[str, str]:
        """``{"reliability": "RELIABLE", "durability": "VOLATILE", "history": "KEEP_LAST"}``
        and so on: the enum member names of each policy."""
        return {"reliability": self.reliability.upper(), "durability": self.durability.upper(),
                "history": self.history.upper()}

    @classmethod
    def from_policy_names(cls, reliability: str, durability: str, history: str,
                          depth: int) -> QosSpec:
        """The spec of enum member names (the inverse of :meth:`policy_names`); a policy the
        stack does not use (SYSTEM_DEFAULT, ...) reads as the rmw default of its kind."""
        names = (reliability.lower(), durability.lower(), history.lower())
        defaults = ("reliable", "volatile", "keep_last")
        allowed = (RELIABILITY, DURABILITY, HISTORY)
        picked_reliability, picked_durability, picked_history = (
            n if n in ok else d for n, ok, d in zip(names, allowed, defaults, strict=True))
        return cls(picked_reliability, picked_durability, picked_history,
                   depth=max(int(depth), 1))


@dataclass(frozen=True)
class TopicSpec:
    """One topic: absolute name, ``pkg/msg/Type`` and QoS."""

    key: str
    name: str
    type: str
    qos: QosSpec


@dataclass(frozen=True)
class ServiceSpec:
    """One service: absolute name and ``pkg/srv/Type``."""

    key: str
    name: str
    type: str


@dataclass(frozen=True)
class Topics:
    """Every topic and service of the stack, by key (``topics.odom.name``...)."""

    topics: dict[str, TopicSpec]
    services: dict[str, ServiceSpec]

    def __getattr__(self, key: str) -> TopicSpec:
        topics: dict[str, TopicSpec] = self.__dict__.get("topics", {})
        if key in topics:
            return topics[key]
        raise AttributeError(f"no topic {key!r}; known: {sorted(topics)}")


def _choice(where: str, value: object, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ConfigError(f"{where}: got {value!r}, expected one of {list(allowed)}")
    return str(value)


def _name(where: str, value: object) -> str:
    if not isinstance(value, str) or not value.startswith("/") or " " in value:
        raise ConfigError(f"{where}: got {value!r}, expected an absolute name like '/arl/x'")
    return value


def _type(where: str, value: object, kind: str) -> str:
    parts = value.split("/") if isinstance(value, str) else []
    if len(parts) != 3 or parts[1] != kind or not all(parts):
        raise ConfigError(f"{where}: got {value!r}, expected '<package>/{kind}/<Name>'")
    return str(value)


def parse_topics(data: dict[str, Any], where: str) -> Topics:
    """Validate the mapping read from a topics YAML file.

    Raises:
        ConfigError: Naming the entry, the bad value and what was expected.
    """
    raw_topics, raw_services = data.get("topics"), data.get("services")
    if not isinstance(raw_topics, dict) or not isinstance(raw_services, dict):
        raise ConfigError(f"{where}: expected mappings 'topics' and 'services' at the top level")
    topics: dict[str, TopicSpec] = {}
    for key, entry in raw_topics.items():
        at = f"{where}: topics.{key}"
        if not isinstance(entry, dict) or set(entry) != {"name", "type", "qos"}:
            raise ConfigError(f"{at}: got {entry!r}, expected keys name, type, qos")
        qos = entry["qos"]
        if not isinstance(qos, dict) or set(qos) != {"reliability", "durability", "history",
                                                     "depth"}:
            raise ConfigError(f"{at}.qos: got {qos!r}, expected keys reliability, durability, "
                              "history, depth")
        depth = qos["depth"]
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ConfigError(f"{at}.qos.depth: got {depth!r}, expected an int >= 1")
        topics[key] = TopicSpec(key, _name(f"{at}.name", entry["name"]),
                                _type(f"{at}.type", entry["type"], "msg"),
                                QosSpec(_choice(f"{at}.qos.reliability", qos["reliability"],
                                                RELIABILITY),
                                        _choice(f"{at}.qos.durability", qos["durability"],
                                                DURABILITY),
                                        _choice(f"{at}.qos.history", qos["history"], HISTORY),
                                        depth))
    services: dict[str, ServiceSpec] = {}
    for key, entry in raw_services.items():
        at = f"{where}: services.{key}"
        if not isinstance(entry, dict) or set(entry) != {"name", "type"}:
            raise ConfigError(f"{at}: got {entry!r}, expected keys name, type")
        services[key] = ServiceSpec(key, _name(f"{at}.name", entry["name"]),
                                    _type(f"{at}.type", entry["type"], "srv"))
    for kind, have, need in (("topics", topics, REQUIRED_TOPICS),
                             ("services", services, REQUIRED_SERVICES)):
        missing = sorted(set(need) - set(have))
        if missing:
            raise ConfigError(f"{where}: {kind} {missing} are missing")
    return Topics(topics, services)


@lru_cache(maxsize=1)
def default_topics() -> Topics:
    """The stack's topics from ``msg_configs/topics.yaml`` (cached)."""
    path = config_dir() / "topics.yaml"
    return parse_topics(load_yaml(path), str(path))
