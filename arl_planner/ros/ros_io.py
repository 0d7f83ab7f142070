"""Pure conversions between the stack's plain data and ROS 2 messages (no ``rclpy.init``).

A :class:`~arl_planner.contract.frame.Frame` becomes Odometry, two LaserScans, two Paths and a
Joy that share one header stamp, and back. Poses keep their yaw bit-exactly: the quaternion is
nudged by a few ulps until :func:`quaternion_yaw` gives the yaw back. LaserScan and Joy fields
are float32 by definition; the simulator produces scans and commands at that precision, so a
frame survives the round trip exactly.

Received messages are checked against the size caps of ``msg_configs/observation.yaml``
(:func:`check_size`) before anything in them is converted: a larger one is refused with
:class:`~arl_planner.contract.observation.MessageTooLarge`, naming the topic, the field, the
size and the cap.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any, TypedDict

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Odometry, Path
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Joy, LaserScan
from std_msgs.msg import Float32MultiArray, Header

from arl_planner.contract import frame as plain
from arl_planner.contract.observation import (
    MessageLimits,
    MessageTooLarge,
    ObservationError,
    message_limits,
)
from arl_planner.contract.topics import QosSpec, default_topics
from arl_planner.ros import path_wire

MAP_FRAME = default_topics().frames.map
BASE_FRAME = default_topics().frames.base
SENSOR_FRAMES = {key: sensor.frame_id for key, sensor in default_topics().frames.sensors.items()}
"""The frame each sensor's scans are stamped in, by topic key (the contract's ``frames``)."""
_NUDGES = (0, 1, -1, 2, -2, 3, -3, 4, -4)


class _PublisherOptions(TypedDict):
    event_callbacks: PublisherEventCallbacks


class _SubscriptionOptions(TypedDict):
    event_callbacks: SubscriptionEventCallbacks


HOT_PATH_PUB: _PublisherOptions = {
    "event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)}
HOT_PATH_SUB: _SubscriptionOptions = {
    "event_callbacks": SubscriptionEventCallbacks(use_default_callbacks=False)}
"""Keyword arguments of the bridge's and the planner's publishers and subscriptions: without
rclpy's default QoS-event handlers (incompatible-QoS and -type warnings). Each handler is a
waitable that the executor adds to its wait set on every wake-up, in Python: dropping them cuts
the CPU time per lockstep step of each node by about a quarter (bench/stack.py). QoS mismatches
with outside tools show in ``ros2 topic info -v``; every QoS of the stack is topics.yaml's."""

BURST_DEPTH = 1000
"""History depth of endpoints that must not drop a burst: the recorder's readers, the bag
player's writers (a recorded burst is replayed as one)."""


def qos_profile(spec: QosSpec, min_depth: int = 1) -> QoSProfile:
    """The rclpy QoS profile of a :class:`~arl_planner.contract.topics.QosSpec`, with a history
    of at least ``min_depth``."""
    names = spec.policy_names()
    return QoSProfile(depth=max(spec.depth, min_depth),
                      reliability=ReliabilityPolicy[names["reliability"]],
                      durability=DurabilityPolicy[names["durability"]],
                      history=HistoryPolicy[names["history"]])


def writer_profile(spec: QosSpec) -> QoSProfile:
    """A writer's profile that drops no burst for a reliable reader that lags (the recorder
    behind a lockstep bridge, a subscriber behind the bag player): volatile topics keep
    ``BURST_DEPTH`` samples; latched ones keep their own depth, which is what a late joiner
    receives (the latest few, not a thousand stale ones)."""
    return qos_profile(spec, min_depth=BURST_DEPTH if spec.durability == "volatile" else 1)


def qos_spec(profile: QoSProfile) -> QosSpec:
    """The :class:`~arl_planner.contract.topics.QosSpec` of an rclpy profile (the inverse of
    :func:`qos_profile` for the policies the stack uses)."""
    return QosSpec.from_policy_names(profile.reliability.name, profile.durability.name,
                                     profile.history.name, profile.depth)


@cache
def message_type(name: str) -> type:
    """The message class of ``pkg/msg/Type``.

    Raises:
        ValueError: If ``name`` is not of that form or the type is not installed.
    """
    package, kind, cls = ([*name.split("/"), "", ""])[:3]
    if kind != "msg" or not package or not cls or name.count("/") != 2:
        raise ValueError(f"message type {name!r} is malformed, expected 'pkg/msg/Type'")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), cls)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {name!r} is not installed here") from exc


def to_time(stamp_ns: int) -> Time:
    """builtin_interfaces/Time of a non-negative nanosecond stamp."""
    if stamp_ns < 0:
        raise ValueError(f"stamp {stamp_ns} ns is negative, expected >= 0")
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def from_time(stamp: Time) -> int:
    """Nanoseconds of a builtin_interfaces/Time.

    Raises:
        ValueError: For a stamp before 0 or with nanosec outside [0, 1e9) (the stack's stamps
            are sim time from 0 on), naming it.
    """
    return _stamp_ns(stamp.sec, stamp.nanosec)


def _stamp_ns(sec: int, nanosec: int) -> int:
    if sec < 0 or not 0 <= nanosec < 1_000_000_000:
        raise ValueError(f"stamp sec={sec} nanosec={nanosec} is invalid, expected "
                         f"sec >= 0 and nanosec in [0, 1e9)")
    return sec * 1_000_000_000 + nanosec


def header(stamp_ns: int, frame_id: str = MAP_FRAME) -> Header:
    """A std_msgs/Header."""
    return Header(stamp=to_time(stamp_ns), frame_id=frame_id)


def quaternion_yaw(q: Quaternion) -> float:
    """Yaw of a quaternion about z (``2 atan2(z, w)``; exact for quaternions from here)."""
    return 2.0 * math.atan2(q.z, q.w)


def _exact_zw(half: float, z0: float, w0: float) -> tuple[float, float]:
    # sin/cos/atan2 each round, so the plain quaternion can miss the yaw by an ulp or two;
    # a few ulps of z and w (|q| stays 1 to 1e-15) reach the exact value.
    for dz in _NUDGES:
        z = _ulps(z0, dz)
        for dw in _NUDGES:
            w = _ulps(w0, dw)
            if math.atan2(z, w) == half:
                return z, w
    return z0, w0


def yaw_quaternion(yaw: float) -> Quaternion:
    """A z-axis quaternion whose :func:`quaternion_yaw` is ``yaw`` bit for bit.

    Exact for yaw in (-2 pi, 2 pi]; outside that range the yaw comes back wrapped by 2 pi.
    """
    z, w = yaw_zw(np.array([yaw]))[0].tolist()  # the same numbers as a Path's poses
    return Quaternion(x=0.0, y=0.0, z=z, w=w)


def yaw_zw(yaws: np.ndarray) -> np.ndarray:
    """(N, 2) ``z, w`` of the quaternions :func:`yaw_quaternion` gives for ``yaws``: the
    vectorised sin and cos, and the ulp search only where they miss."""
    half = np.asarray(yaws, dtype=float).reshape(-1) / 2.0
    zw = np.column_stack([np.sin(half), np.cos(half)])
    for i, (h, z, w) in enumerate(zip(half.tolist(), *zw.T.tolist(), strict=True)):
        if math.atan2(z, w) != h:
            zw[i] = _exact_zw(h, z, w)
    return zw


def _ulps(value: float, n: int) -> float:
    for _ in range(abs(n)):
        value = math.nextafter(value, math.inf if n > 0 else -math.inf)
    return value


def pose_message(x: float, y: float, yaw: float) -> Pose:
    """A geometry_msgs/Pose at ``x, y`` with the yaw's exact quaternion."""
    return Pose(position=Point(x=float(x), y=float(y), z=0.0), orientation=yaw_quaternion(yaw))


def _pose_xyyaw(pose: Pose) -> tuple[float, float, float]:
    return pose.position.x, pose.position.y, quaternion_yaw(pose.orientation)


WIRE_KEYS = ("centerline", "checkpoints")
"""Frame parts that travel as serialised bytes (:mod:`arl_planner.ros.path_wire`): published with
``publish(bytes)``, subscribed with ``raw=True``."""


@dataclass
class FrameMessages:
    """The six messages of one frame, all stamped with the frame's stamp. The two Paths are
    serialised bytes when built here or received raw, or Path messages from anywhere else."""

    odom: Odometry
    lidar: LaserScan
    side: LaserScan
    centerline: Path | bytes
    checkpoints: Path | bytes
    cmd_applied: Joy


def stamp_of(msg: Any, key: str = "centerline") -> int:
    """The header stamp [ns] of a message, or of a serialised Path (bytes, see
    :data:`WIRE_KEYS`; ``key`` names its topic, for the size cap of bytes that only rclpy
    reads).

    Raises:
        ValueError: For a stamp before 0 or with nanosec outside [0, 1e9).
        ObservationError: If bytes are not a readable Path, or are too large to read
            (:class:`~arl_planner.contract.observation.MessageTooLarge`).
    """
    if isinstance(msg, Refused):
        raise ObservationError(f"a refused message has no stamp: {msg.reason}")
    if isinstance(msg, bytes):
        time = path_wire.header_time(msg)
        if time is not None:
            return _stamp_ns(*time)
        check_size(key, msg)  # before rclpy builds a message object of every pose
        return from_time(_read_path(msg).header.stamp)
    return from_time(msg.header.stamp)


# --- size caps -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Refused:
    """A received frame part refused by :func:`admit`, kept in the message's place: its frame
    still completes, and :func:`frame_from_messages` refuses it with this reason (the planner
    answers with the safe command), while the message itself is not held."""

    reason: str


def _topic(key: str) -> str:
    topics = default_topics().topics
    return topics[key].name if key in topics else (key or "a message")


def _cap(key: str, field: str, size: int, cap: int, unit: str = "") -> None:
    if size > cap:
        raise MessageTooLarge(_topic(key), field, size, cap, unit)


def _names(key: str, limits: MessageLimits, fields: dict[str, str]) -> None:
    for field, text in fields.items():
        _cap(key, field, len(text), limits.name_chars, "characters")


def _check_path_bytes(key: str, raw: bytes, limits: MessageLimits, cap: int) -> None:
    count = path_wire.pose_count(raw)
    if count is not None:
        _cap(key, "poses", count, cap)
    frame_id = path_wire.frame_id_bytes(raw)
    if frame_id is not None:
        _cap(key, "header.frame_id", frame_id, limits.name_chars, "bytes")
    _cap(key, "serialised size", len(raw), path_wire.max_size(cap, limits.name_chars), "bytes")


def _check_diagnostics(key: str, msg: DiagnosticArray, limits: MessageLimits) -> None:
    _cap(key, "status", len(msg.status), limits.diagnostic_statuses, "statuses")
    _cap(key, "values", sum(len(status.values) for status in msg.status),
         limits.diagnostic_values, "key/value pairs")
    for i, status in enumerate(msg.status):
        _names(key, limits, {f"status[{i}].name": status.name,
                             f"status[{i}].hardware_id": status.hardware_id})
        _cap(key, f"status[{i}].message", len(status.message), limits.text_chars, "characters")
        for kv in status.values:
            _cap(key, f"status[{i}] key", len(kv.key), limits.name_chars, "characters")
            _cap(key, f"status[{i}] value of {kv.key!r}", len(kv.value), limits.text_chars,
                 "characters")


def check_size(key: str, msg: Any) -> None:
    """Refuse ``msg``, received on topic ``key`` of topics.yaml (or a topic name), if any of
    its variable-size fields exceeds its cap (:func:`~arl_planner.contract.observation.
    message_limits`). Only sizes are read: nothing is converted, so this costs microseconds
    whatever the message holds. Types without a cap pass.

    Raises:
        MessageTooLarge: Naming the topic, the field, the size and the cap.
    """
    limits = message_limits()
    poses = {"checkpoints": limits.checkpoint_poses}.get(key, limits.centerline_poses)
    if isinstance(msg, bytes):  # a serialised Path (WIRE_KEYS)
        _check_path_bytes(key, msg, limits, poses)
        return
    head = getattr(msg, "header", None)
    if isinstance(head, Header):
        _names(key, limits, {"header.frame_id": head.frame_id})
    if isinstance(msg, LaserScan):
        ranges = {"side": limits.side_ranges}.get(key, limits.lidar_ranges)
        _cap(key, "ranges", len(msg.ranges), ranges)
        _cap(key, "intensities", len(msg.intensities), ranges)
    elif isinstance(msg, Path):
        _cap(key, "poses", len(msg.poses), poses)
    elif isinstance(msg, Joy):
        _cap(key, "axes", len(msg.axes), limits.command_axes)
        _cap(key, "buttons", len(msg.buttons), limits.joy_buttons)
    elif isinstance(msg, Odometry):
        _names(key, limits, {"child_frame_id": msg.child_frame_id})
    elif isinstance(msg, DiagnosticArray):
        _check_diagnostics(key, msg, limits)
    elif isinstance(msg, Float32MultiArray):
        _cap(key, "data", len(msg.data), limits.observation_values)
        _cap(key, "layout.dim", len(msg.layout.dim), limits.array_dims, "dimensions")
        _names(key, limits, {f"layout.dim[{i}].label": dim.label
                             for i, dim in enumerate(msg.layout.dim)})


def admit(key: str, msg: Any) -> Any:
    """``msg`` if it is within the caps of topic ``key`` (:func:`check_size`), else a
    :class:`Refused` holding the reason: what a node stores instead of an oversized message."""
    try:
        check_size(key, msg)
    except MessageTooLarge as exc:
        return Refused(str(exc))
    return msg


def _read_path(raw: bytes) -> Path:
    try:
        return deserialize_message(raw, Path)
    except RuntimeError as exc:  # rclpy's RMWError for malformed CDR
        raise ObservationError(f"a Path of {len(raw)} bytes cannot be read: {exc}") from exc


def scan_message(scan: plain.Scan, stamp_ns: int, frame_id: str = BASE_FRAME) -> LaserScan:
    """A sensor_msgs/LaserScan of a :class:`~arl_planner.contract.frame.Scan` (float32 fields)."""
    ranges = np.asarray(scan.ranges, dtype=np.float32)
    angle_max = scan.angle_min + scan.angle_increment * max(len(ranges) - 1, 0)
    # Rounded here, as DDS would round them, so in-process and received messages are equal.
    f32 = np.float32
    return LaserScan(header=header(stamp_ns, frame_id), angle_min=float(f32(scan.angle_min)),
                     angle_max=float(f32(angle_max)),
                     angle_increment=float(f32(scan.angle_increment)), range_min=0.0,
                     range_max=float(f32(scan.range_max)), ranges=ranges.tolist())


def path_bytes(poses: np.ndarray, stamp_ns: int) -> bytes:
    """The serialised nav_msgs/Path of (N, 3) ``x, y, yaw`` poses in ``map``: the bytes
    ``serialize_message(path_message(poses, stamp_ns))`` gives (with zero padding), built
    without message objects."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    return path_wire.encode_path(np.column_stack([poses[:, :2], yaw_zw(poses[:, 2])]), stamp_ns,
                                 MAP_FRAME)


def path_message(poses: np.ndarray, stamp_ns: int) -> Path:
    """A nav_msgs/Path of (N, 3) ``x, y, yaw`` poses in ``map``."""
    head = header(stamp_ns)
    return Path(header=head, poses=[PoseStamped(header=head, pose=pose_message(x, y, yaw))
                                    for x, y, yaw in np.asarray(poses, dtype=float).tolist()])


def joy_message(axes: Any, stamp_ns: int) -> Joy:
    """A sensor_msgs/Joy with ``axes = [steering, throttle]`` (float32)."""
    return Joy(header=header(stamp_ns, BASE_FRAME),
               axes=np.asarray(axes, dtype=np.float32).reshape(-1).tolist())


def frame_messages(frame: plain.Frame) -> FrameMessages:
    """The messages the bridge publishes for one frame."""
    stamp, odom = frame.stamp_ns, frame.odom
    msg = Odometry(header=header(stamp), child_frame_id=BASE_FRAME)
    msg.pose.pose = pose_message(odom.x, odom.y, odom.yaw)
    msg.twist.twist.linear.x = float(odom.speed)
    msg.twist.twist.angular.z = float(odom.yaw_rate)
    return FrameMessages(odom=msg,
                         lidar=scan_message(frame.lidar, stamp, SENSOR_FRAMES["lidar"]),
                         side=scan_message(frame.side, stamp, SENSOR_FRAMES["side"]),
                         centerline=path_bytes(frame.centerline, stamp),
                         checkpoints=path_bytes(frame.checkpoints, stamp),
                         cmd_applied=joy_message(frame.cmd_applied, stamp))


def pose_stamped(frame: plain.Frame) -> PoseStamped:
    """The ego pose of a frame as geometry_msgs/PoseStamped (for visualisation)."""
    return PoseStamped(header=header(frame.stamp_ns),
                       pose=pose_message(frame.odom.x, frame.odom.y, frame.odom.yaw))


def _scan(msg: LaserScan) -> plain.Scan:
    return plain.Scan(angle_min=float(msg.angle_min), angle_increment=float(msg.angle_increment),
                      range_max=float(msg.range_max),
                      ranges=np.asarray(msg.ranges, dtype=np.float32).astype(float))


def _path(msg: Path | bytes) -> np.ndarray:
    if isinstance(msg, bytes):
        decoded = path_wire.decode_path(msg)
        if decoded is not None:
            return decoded[1]
        msg = _read_path(msg)  # what the fast reader does not take (see decode_path)
    return np.array([_pose_xyyaw(p.pose) for p in msg.poses], dtype=float).reshape(-1, 3)


def frame_from_messages(msgs: FrameMessages) -> plain.Frame:
    """Rebuild the :class:`~arl_planner.contract.frame.Frame` from its six messages.

    Raises:
        ObservationError: If a message is over its size cap
            (:class:`~arl_planner.contract.observation.MessageTooLarge`, checked first, before
            anything is converted) or was refused on arrival (a :class:`Refused` part), the
            messages do not share one stamp, or a Path cannot be read.
    """
    names = ("odom", "lidar", "side", "centerline", "checkpoints", "cmd_applied")
    for name in names:
        part = getattr(msgs, name)
        if isinstance(part, Refused):
            raise ObservationError(part.reason)
        check_size(name, part)
    stamps = {name: stamp_of(getattr(msgs, name), name) for name in names}
    if len(set(stamps.values())) != 1:
        raise ObservationError(f"frame messages carry different stamps {stamps}, expected one")
    x, y, yaw = _pose_xyyaw(msgs.odom.pose.pose)
    twist = msgs.odom.twist.twist
    odom = plain.Odometry(x=x, y=y, yaw=yaw, speed=twist.linear.x, yaw_rate=twist.angular.z)
    return plain.Frame(stamp_ns=stamps["odom"], odom=odom, lidar=_scan(msgs.lidar),
                       side=_scan(msgs.side), centerline=_path(msgs.centerline),
                       checkpoints=_path(msgs.checkpoints),
                       cmd_applied=np.asarray(msgs.cmd_applied.axes, dtype=np.float32)
                       .astype(float))


# --- diagnostics ---------------------------------------------------------------------------

def _text(value: Any) -> str:
    if isinstance(value, float | np.floating):
        return repr(float(value))  # repr round-trips a float exactly
    return str(value)


def diagnostic_array(name: str, values: Mapping[str, Any], stamp_ns: int, *,
                     message: str = "", level: bytes = DiagnosticStatus.OK) -> DiagnosticArray:
    """A DiagnosticArray with one status ``name`` holding ``values`` as key/value strings."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id="arl",
                              values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])
    return DiagnosticArray(header=header(stamp_ns), status=[status])


def diagnostic_values(msg: DiagnosticArray, key: str = "") -> dict[str, str]:
    """The key/value pairs of every status of ``msg``, plus ``name``/``message`` of the first.

    Args:
        key: The topic's key in topics.yaml (or its name), for the reason of a refusal.

    Raises:
        MessageTooLarge: (a ValueError) If ``msg`` is over a cap (:func:`check_size`).
    """
    check_size(key, msg)
    out: dict[str, str] = {}
    for status in msg.status:
        out.update({kv.key: kv.value for kv in status.values})
    if msg.status:
        out.setdefault("name", msg.status[0].name)
        out.setdefault("message", msg.status[0].message)
    return out
