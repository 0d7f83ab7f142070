"""Topic and service names, types and QoS of the stack, and the coordinate frames its messages
name (with the sensors' mounting), loaded from ``msg_configs/topics.yaml``.

Pure data (no rclpy): the nodes turn a :class:`QosSpec` into an rclpy profile with
:func:`arl_planner.ros.ros_io.qos_profile`.

Namespaces: the names in topics.yaml are those of a stack in the root namespace. A stack in a
namespace (``--ros-args -r __ns:=/car1``, ``arl stack --namespace car1``) uses every name under
it, ``/car1/arl/ego/odom``, ``/car1/clock``, ``/car1/tf``, ``/car1/sim_bridge/reset``: every
node and tool turns a contract name into the name it uses with :func:`namespaced`, the one
place a namespace is applied. With no namespace the names are exactly topics.yaml's.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from arl_planner.contract.config import (
    Config,
    ConfigError,
    config_dir,
    field,
    from_dict,
    load_yaml,
)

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


_NAME = "/[^ ]*"
"""An absolute ROS name: a leading slash, no spaces."""
_FRAME = "[A-Za-z_][A-Za-z0-9_]*"
"""A frame id: no leading slash (tf2 refuses one), no spaces."""
SENSOR_TOPICS = ("lidar", "side")
"""The topics whose messages are stamped in a sensor's own frame."""


@dataclass(frozen=True)
class QosSpec(Config):
    """A QoS profile as plain data. The policies are the rmw policy names in lower case, so
    :meth:`policy_names` gives the member names of rclpy's and rosbags' QoS enums alike."""

    reliability: str = field(doc="reliability policy", choices=RELIABILITY)
    durability: str = field(doc="durability policy", choices=DURABILITY)
    history: str = field(doc="history policy", choices=HISTORY)
    depth: int = field(doc="history depth (used with keep_last)", ge=1)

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
class TopicSpec(Config):
    """One topic: absolute name, ``pkg/msg/Type`` and QoS."""

    key: str = field(doc="its key in topics.yaml", nonempty=True)
    name: str = field(doc="absolute name like '/arl/x'", pattern=_NAME)
    type: str = field(doc="'<package>/msg/<Name>'", pattern="[^/]+/msg/[^/]+")
    qos: QosSpec = field(doc="quality of service")


@dataclass(frozen=True)
class ServiceSpec(Config):
    """One service: absolute name and ``pkg/srv/Type``."""

    key: str = field(doc="its key in topics.yaml", nonempty=True)
    name: str = field(doc="absolute name like '/arl/x'", pattern=_NAME)
    type: str = field(doc="'<package>/srv/<Name>'", pattern="[^/]+/srv/[^/]+")


@dataclass(frozen=True)
class SensorFrame(Config):
    """A sensor's frame and its mounting on the car: ``base_link`` -> ``frame_id`` is a
    translation of ``height`` up, with no rotation (the simulator casts the sensor from the
    car's centre along its heading)."""

    key: str = field(doc="the key of the sensor's topic", choices=SENSOR_TOPICS)
    frame_id: str = field(doc="the frame its scans are stamped in", pattern=_FRAME)
    height: float = field(doc="height above base_link [m]", ge=0.0, le=10.0)


@dataclass(frozen=True)
class Frames(Config):
    """The coordinate frames of the stack (REP 105): ``map`` -> ``base_link`` (the odometry,
    ``/tf``) -> each sensor (``/tf_static``)."""

    map: str = field(doc="the fixed frame", pattern=_FRAME)
    base: str = field(doc="the car's frame, the odometry's child frame", pattern=_FRAME)
    sensors: dict[str, SensorFrame] = field(doc="sensor frames by topic key", key_field="key")

    def cross_check(self) -> None:
        """Every sensor has a frame, and no two frames share a name."""
        missing = sorted(set(SENSOR_TOPICS) - set(self.sensors))
        if missing:
            raise ConfigError(f"sensors {missing} have no frame")
        names = [self.map, self.base, *(s.frame_id for s in self.sensors.values())]
        if len(set(names)) != len(names):
            raise ConfigError(f"frame ids {names} are not all different")


@dataclass(frozen=True)
class Topics(Config):
    """Every topic and service of the stack, by key (``topics.odom.name``...), and its frames."""

    topics: dict[str, TopicSpec] = field(doc="topics by key", key_field="key")
    services: dict[str, ServiceSpec] = field(doc="services by key", key_field="key")
    frames: Frames = field(doc="coordinate frames and the sensors' mounting")

    def __getattr__(self, key: str) -> TopicSpec:
        topics: dict[str, TopicSpec] = self.__dict__.get("topics", {})
        if key in topics:
            return topics[key]
        raise AttributeError(f"no topic {key!r}; known: {sorted(topics)}")

    def cross_check(self) -> None:
        """The stack's topics and services are all there."""
        for kind, have, need in (("topics", self.topics, REQUIRED_TOPICS),
                                 ("services", self.services, REQUIRED_SERVICES)):
            missing = sorted(set(need) - set(have))
            if missing:
                raise ConfigError(f"{kind} {missing} are missing")


def parse_topics(data: dict[str, Any], where: str) -> Topics:
    """Validate the mapping read from a topics YAML file.

    Raises:
        ConfigError: Naming the entry, the bad value and what was expected.
    """
    return from_dict(Topics, data, where)


@lru_cache(maxsize=1)
def default_topics() -> Topics:
    """The stack's topics from ``msg_configs/topics.yaml`` (cached)."""
    path = config_dir() / "topics.yaml"
    return parse_topics(load_yaml(path), str(path))


# --- namespaces ----------------------------------------------------------------------------

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
"""One token of a ROS namespace (rmw: alphanumerics and underscores, not starting with a
digit)."""


def check_namespace(namespace: str) -> str:
    """The absolute form of a ROS namespace: ``car1`` and ``/car1/`` give ``/car1``,
    ``fleet/car1`` gives ``/fleet/car1``; the root namespace (``""`` or ``/``) gives ``""``.

    Raises:
        ValueError: For a namespace that is not a valid ROS namespace, naming the bad part.
    """
    text = namespace.strip()
    tokens = text.strip("/").split("/") if text.strip("/") else []
    bad = [t for t in tokens if not _TOKEN.fullmatch(t)]
    if bad or "//" in text:
        raise ValueError(f"namespace {namespace!r} is not a ROS namespace: expected tokens of "
                         f"letters, digits and underscores, not starting with a digit, "
                         f"separated by single '/'; bad {bad or ['//']!r}")
    return "".join(f"/{t}" for t in tokens)


def namespaced(name: str, namespace: str = "") -> str:
    """The name a stack in ``namespace`` uses for the contract's ``name`` (a topic or service
    name of topics.yaml, ``/tf``, ``/tf_static``...): ``/arl/cmd`` in ``car1`` is
    ``/car1/arl/cmd``. In the root namespace (``""``, ``/``: what ``Node.get_namespace()``
    gives by default) the name is returned unchanged.

    Raises:
        ValueError: If ``name`` is not absolute or ``namespace`` is not a ROS namespace.
    """
    if not name.startswith("/"):
        raise ValueError(f"name {name!r} is not absolute, expected a leading '/'")
    return check_namespace(namespace) + name


def relative_to(name: str, namespace: str) -> str:
    """The contract name of ``name`` in ``namespace`` (the inverse of :func:`namespaced`);
    a name outside ``namespace`` is returned as it is."""
    prefix = check_namespace(namespace)
    return name[len(prefix):] if prefix and name.startswith(prefix + "/") else name


def namespace_of(name: str, extra: Iterable[str] = ("/tf", "/tf_static")) -> str | None:
    """The namespace under which ``name`` is a stack topic (topics.yaml's, or ``extra``):
    ``/car1`` for ``/car1/arl/ego/odom``, ``""`` for ``/arl/ego/odom``; None for a name that
    is no stack topic under any namespace (``/rosout``)."""
    for known in (*(spec.name for spec in default_topics().topics.values()), *extra):
        prefix = name[:-len(known)] if name.endswith(known) else None
        if prefix is not None and (not prefix or _is_namespace(prefix)):
            return prefix
    return None


def recorded_namespace(names: Iterable[str], extra: Iterable[str] = ("/tf", "/tf_static")
                       ) -> str:
    """The namespace a recording's (or a graph's) stack topics lie under: the one that holds
    the most of ``names`` (:func:`namespace_of`); ``""`` when the plain names are there, or
    none at all."""
    found = Counter(ns for name in names if (ns := namespace_of(name, extra)) is not None)
    if not found or found[""] >= max(found.values()):
        return ""
    return found.most_common(1)[0][0]


class RecordedNames:
    """The contract names of a recording's topics (:func:`relative_to` its namespace), for the
    bag readers. Its namespace comes from the topics ``metadata.yaml`` lists, or, in a bag that
    was not finalised (none listed), from the first stack topic met (:func:`namespace_of`)."""

    def __init__(self, listed: Iterable[str] = ()) -> None:
        names = list(listed)
        self.namespace: str | None = recorded_namespace(names) if names else None
        """The recording's namespace (None while no stack topic has been met)."""
        self._known: dict[str, str] = {}  # once the namespace is known: topic -> contract name

    def contract(self, topic: str) -> str:
        """The contract name of recorded ``topic`` (a topic outside the namespace, as it
        is)."""
        known = self._known.get(topic)
        if known is not None:
            return known
        if self.namespace is None:
            self.namespace = namespace_of(topic)
        name = relative_to(topic, self.namespace or "")
        if self.namespace is not None:
            self._known[topic] = name
        return name

    def recorded(self, name: str) -> str:
        """The recorded name of contract ``name`` (the inverse of :meth:`contract`)."""
        return namespaced(name, self.namespace or "")


def _is_namespace(prefix: str) -> bool:
    try:
        return check_namespace(prefix) == prefix != ""
    except ValueError:
        return False
