"""``/tf`` and ``/tf_static`` of the stack, as raw CDR ``tf2_msgs/msg/TFMessage`` bytes, without
``tf2_msgs`` (which the pip wheels do not have) and without rclpy.

The frames are the contract's (``frames`` in ``msg_configs/topics.yaml``): ``/tf`` holds one
transform per odometry message, ``map`` -> ``base_link`` at its pose and stamp; ``/tf_static``
holds ``base_link`` -> each sensor frame at its mounting. The messages are built with the
message classes of rosbags' Jazzy typestore (the same definitions the bags' schemas come from)
and serialised by it. One code path for every user: the bridge publishes these bytes where
``tf2_msgs`` imports (a full ROS install), the recorder and offline recordings write them to
bags where it does not, and the Foxglove node serves them live.
"""

from __future__ import annotations

import struct
from functools import cache
from typing import Any, Final

from rosbags.typesys import Stores, get_typestore

from arl_planner.contract.topics import QosSpec, default_topics

TF: Final = "/tf"
TF_STATIC: Final = "/tf_static"
TF_TYPE: Final = "tf2_msgs/msg/TFMessage"
TF_QOS: Final = {
    TF: QosSpec(reliability="reliable", durability="volatile", history="keep_last", depth=100),
    TF_STATIC: QosSpec(reliability="reliable", durability="transient_local",
                       history="keep_last", depth=1)}
"""The QoS tf2's own publishers offer."""


@cache
def _store() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


def tf2_importable() -> bool:
    """Whether ``tf2_msgs`` can be imported here (a full ROS install), so that ``/tf`` can be
    published and subscribed over ROS."""
    from arl_planner.ros import ros_io  # rclpy: only when asked

    try:
        ros_io.message_type(TF_TYPE)
    except ValueError:
        return False
    return True


def _transform(sec: int, nanosec: int, parent: str, child: str,
               xyz: tuple[float, float, float],
               xyzw: tuple[float, float, float, float]) -> Any:
    t = _store().types
    return t["geometry_msgs/msg/TransformStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=sec, nanosec=nanosec), frame_id=parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=t["geometry_msgs/msg/Quaternion"](x=xyzw[0], y=xyzw[1], z=xyzw[2],
                                                       w=xyzw[3])))


def _serialise(transforms: list[Any]) -> bytes:
    msg = _store().types[TF_TYPE](transforms=transforms)
    return bytes(_store().serialize_cdr(msg, TF_TYPE))


def tf_message(sec: int, nanosec: int, parent: str, child: str,
               xyz: tuple[float, float, float],
               xyzw: tuple[float, float, float, float]) -> bytes:
    """A ``TFMessage`` (CDR) of one transform ``parent`` -> ``child`` stamped ``sec.nanosec``."""
    return _serialise([_transform(sec, nanosec, parent, child, xyz, xyzw)])


def _odometry_pose(raw: bytes) -> tuple[int, int, bytes, bytes, tuple[float, ...]]:
    """Stamp, frame, child frame and pose (x y z, qx qy qz qw) of a raw ``nav_msgs/Odometry``:
    read straight from its CDR (its header, child frame id and pose come first), without
    decoding the covariances and the twist.

    Raises:
        ValueError: If ``raw`` is not a little-endian CDR Odometry.
    """
    if len(raw) < 4 or raw[1] != 1:
        raise ValueError("not an Odometry message: not little-endian CDR")
    at = 4

    def take(fmt: str) -> tuple[Any, ...]:
        nonlocal at
        at += -(at - 4) % struct.calcsize("<" + fmt[-1])  # CDR aligns from after the header
        values = struct.unpack_from("<" + fmt, raw, at)
        at += struct.calcsize("<" + fmt)
        return values

    def string() -> bytes:
        nonlocal at
        (n,) = take("I")
        if n < 1 or at + n > len(raw):
            raise ValueError("not an Odometry message: a string runs past the message")
        text = raw[at:at + n - 1]
        at += n
        return text

    try:
        sec, nanosec = take("iI")
        frame, child = string(), string()
        pose = take("7d")
    except struct.error as exc:
        raise ValueError(f"not an Odometry message: {exc}") from exc
    return sec, nanosec, frame, child, pose


def tf_from_odometry(raw: bytes) -> bytes:
    """The ``/tf`` message of a raw ``nav_msgs/Odometry`` (CDR): one transform, the odometry's
    frame -> its child frame, at its pose and stamp.

    Raises:
        ValueError: If ``raw`` is not a little-endian CDR Odometry (or its frame ids are not
            UTF-8).
    """
    sec, nanosec, frame, child, pose = _odometry_pose(raw)
    try:
        parent_id, child_id = frame.decode(), child.decode()
    except UnicodeDecodeError as exc:
        raise ValueError(f"not an Odometry message: a frame id is not UTF-8 ({exc})") from exc
    x, y, z, qx, qy, qz, qw = pose
    return tf_message(sec, nanosec, parent_id, child_id, (x, y, z), (qx, qy, qz, qw))


def static_transforms(stamp_ns: int = 0) -> bytes:
    """The ``/tf_static`` message: ``base_link`` -> each sensor frame at its mounting (the
    contract's ``frames``), stamped ``stamp_ns`` (0: a static transform holds at every time)."""
    frames = default_topics().frames
    sec, nanosec = divmod(stamp_ns, 10**9)
    return _serialise([_transform(sec, nanosec, frames.base, sensor.frame_id,
                                  (0.0, 0.0, sensor.height), (0.0, 0.0, 0.0, 1.0))
                       for sensor in frames.sensors.values()])


def read_transforms(raw: bytes) -> list[dict[str, Any]]:
    """The transforms of a raw ``TFMessage`` (CDR), as plain values: ``stamp_ns``, ``parent``,
    ``child``, ``xyz`` and ``xyzw`` (for tests and tools; no tf2_msgs needed).

    Raises:
        ValueError: If ``raw`` does not decode as a ``TFMessage``.
    """
    try:
        msg = _store().deserialize_cdr(raw, TF_TYPE)
    except Exception as exc:  # rosbags raises several kinds for bad CDR
        raise ValueError(f"not a {TF_TYPE}: {type(exc).__name__} {exc}") from exc
    out = []
    for t in msg.transforms:
        v, q = t.transform.translation, t.transform.rotation
        out.append({"stamp_ns": t.header.stamp.sec * 10**9 + t.header.stamp.nanosec,
                    "parent": t.header.frame_id, "child": t.child_frame_id,
                    "xyz": (v.x, v.y, v.z), "xyzw": (q.x, q.y, q.z, q.w)})
    return out


def tf_from_odometry_message(msg: Any) -> bytes:
    """:func:`tf_from_odometry` of an Odometry message object (rclpy's, or rosbags')."""
    stamp, pose = msg.header.stamp, msg.pose.pose
    p, q = pose.position, pose.orientation
    return tf_message(stamp.sec, stamp.nanosec, msg.header.frame_id, msg.child_frame_id,
                      (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
