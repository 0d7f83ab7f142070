"""nav_msgs/Path in its serialised (CDR) form, vectorised with numpy.

A frame carries two Paths (the centerline's 26 poses and the 4 checkpoints). Built as rclpy
messages they cost ~30 Python objects each way per pose list (about 0.3 ms to build on the
bridge and 0.4 ms to deserialise on the planner, per frame); here they are written and read as
bytes, which rclpy publishes (``publish(bytes)``) and delivers (``raw=True`` subscriptions) as
they are. The bytes are those ``rclpy.serialization.serialize_message`` gives for the same
Path, but with zeros in the alignment padding where it leaves whatever was in memory
(test/arl_planner/test_path_wire.py pins it), so every other ROS 2 node, recorder or viewer
sees an ordinary Path.

Layout (CDR, little-endian; alignment counted from the end of the 4-byte encapsulation
header): the Path's header (``int32 sec, uint32 nanosec, uint32 len, frame_id + NUL``), the
pose count (uint32), then per PoseStamped its header (same form) and, 8-aligned, seven float64
(position x, y, z, orientation x, y, z, w).
"""

from __future__ import annotations

import math
import struct

import numpy as np

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little-endian: what rmw_fastrtps writes and reads
_OFFSET = len(ENCAPSULATION)
_DOUBLES = 7 * 8
_DOUBLE_BYTES = np.arange(_DOUBLES)


def _align(n: int, to: int) -> int:
    return -(-n // to) * to


def _layout(header_len: int, pose_frame_len: int, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Payload offsets of each pose's header and of its doubles, and the payload's size, for
    frame ids of ``header_len`` / ``pose_frame_len`` bytes (NUL included)."""
    first = _align(12 + header_len, 4) + 4  # after the Path header and the pose count
    if n == 0:
        return np.zeros(0, int), np.zeros(0, int), first
    to_doubles = _align(12 + pose_frame_len, 8)  # from an 8-aligned pose header
    first_doubles = _align(first + 12 + pose_frame_len, 8)
    second = first_doubles + _DOUBLES  # 8-aligned: every later pose has the same size
    stride = to_doubles + _DOUBLES
    rest = second + stride * np.arange(n - 1)
    heads = np.concatenate([[first], rest])
    doubles = np.concatenate([[first_doubles], rest + to_doubles])
    return heads, doubles, int(second + stride * (n - 1))


def encode_path(xyzw: np.ndarray, stamp_ns: int, frame_id: str) -> bytes:
    """The CDR bytes of a Path whose header and every pose's header are ``stamp_ns`` and
    ``frame_id``, with poses ``xyzw`` = (N, 4) position x, y and orientation z, w (position z
    and orientation x, y are 0)."""
    xyzw = np.asarray(xyzw, dtype=np.float64).reshape(-1, 4)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    name = frame_id.encode() + b"\0"
    head = struct.pack("<iII", sec, nanosec, len(name)) + name
    heads, doubles, size = _layout(len(name), len(name), len(xyzw))
    out = bytearray(_OFFSET + size)
    out[:_OFFSET] = ENCAPSULATION
    out[_OFFSET:_OFFSET + len(head)] = head
    count_at = _OFFSET + _align(len(head), 4)
    out[count_at:count_at + 4] = struct.pack("<I", len(xyzw))
    buf = np.frombuffer(out, dtype=np.uint8)
    buf[(_OFFSET + heads)[:, None] + np.arange(len(head))] = np.frombuffer(head, np.uint8)
    values = np.zeros((len(xyzw), 7))
    values[:, [0, 1, 5, 6]] = xyzw
    buf[(_OFFSET + doubles)[:, None] + _DOUBLE_BYTES] = values.astype("<f8").view(np.uint8)
    return bytes(out)


def decode_path(raw: bytes) -> tuple[int, np.ndarray] | None:
    """``(stamp_ns, (N, 3) x, y, yaw)`` of Path bytes whose poses all have frame ids of one
    length (what every publisher of this stack writes); None for any other layout, which the
    caller then deserialises the slow way. Yaw is ``2 atan2(z, w)``, as
    :func:`arl_planner.ros_io.quaternion_yaw` computes it."""
    if len(raw) < _OFFSET + 16 or raw[:2] != ENCAPSULATION[:2]:
        return None
    sec, nanosec, header_len = struct.unpack_from("<iII", raw, _OFFSET)
    count_at = _OFFSET + _align(12 + header_len, 4)
    if count_at + 4 > len(raw):
        return None
    (n,) = struct.unpack_from("<I", raw, count_at)
    pose_frame_len = 0
    if n:
        if count_at + 16 > len(raw):
            return None
        (pose_frame_len,) = struct.unpack_from("<I", raw, count_at + 12)
    heads, doubles, size = _layout(header_len, pose_frame_len, n)
    if len(raw) != _OFFSET + size or sec < 0:
        return None
    buf = np.frombuffer(raw, dtype=np.uint8)
    lengths = buf[(_OFFSET + heads + 8)[:, None] + np.arange(4)].view("<u4").ravel()
    if np.any(lengths != pose_frame_len):
        return None
    values = buf[(_OFFSET + doubles)[:, None] + _DOUBLE_BYTES].view("<f8").reshape(-1, 7)
    yaw = [2.0 * math.atan2(z, w) for z, w in values[:, 5:7].tolist()]
    poses = np.column_stack([values[:, 0], values[:, 1], np.array(yaw, dtype=float)])
    return sec * 1_000_000_000 + nanosec, poses.reshape(-1, 3)


def stamp_ns(raw: bytes) -> int:
    """The header stamp of serialised stamped-message bytes (every std_msgs/Header-first type).

    Raises:
        ValueError: If ``raw`` is too short or not little-endian CDR.
    """
    if len(raw) < _OFFSET + 8 or raw[:2] != ENCAPSULATION[:2]:
        raise ValueError(f"{len(raw)} bytes starting {raw[:4]!r} are not a little-endian CDR "
                         "message with a header")
    sec, nanosec = struct.unpack_from("<iI", raw, _OFFSET)
    return sec * 1_000_000_000 + nanosec
