"""nav_msgs/Path in its serialised (CDR) form, vectorised with numpy.

A frame carries two Paths (the centerline's 26 poses and the 4 checkpoints). Built as rclpy
messages they cost ~30 Python objects each way per pose list (about 0.3 ms to build on the
bridge and 0.4 ms to deserialise on the planner, per frame); here they are written and read as
bytes, which rclpy publishes (``publish(bytes)``) and delivers (``raw=True`` subscriptions) as
they are. The bytes are those ``rclpy.serialization.serialize_message`` gives for the same
Path, but with zeros in the alignment padding where it leaves whatever was in memory
(test/arl_planner/ros/test_path_wire.py pins it), so every other ROS 2 node, recorder or viewer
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
MAX_STAMP_NS = 2**31 * 1_000_000_000
"""builtin_interfaces/Time holds int32 seconds."""


def _align(n: int, to: int) -> int:
    return -(-n // to) * to


def _geometry(header_len: int, pose_frame_len: int) -> tuple[int, int, int, int]:
    """For frame ids of ``header_len`` / ``pose_frame_len`` bytes (NUL included): the payload
    offsets of pose 0's header and of its doubles, the offset of a later pose's doubles from
    its (8-aligned) header, and the size of a later pose."""
    first = _align(12 + header_len, 4) + 4  # after the Path header and the pose count
    to_doubles = _align(12 + pose_frame_len, 8)
    return first, _align(first + 12 + pose_frame_len, 8), to_doubles, to_doubles + _DOUBLES


def _size(header_len: int, pose_frame_len: int, n: int) -> int:
    """The payload's size [bytes] with ``n`` poses; arithmetic only, so a bogus count costs
    nothing."""
    first, first_doubles, _, stride = _geometry(header_len, pose_frame_len)
    return first if n == 0 else first_doubles + _DOUBLES + stride * (n - 1)


def _layout(header_len: int, pose_frame_len: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Payload offsets of each pose's header and of its doubles (``n`` >= 1)."""
    first, first_doubles, to_doubles, stride = _geometry(header_len, pose_frame_len)
    rest = first_doubles + _DOUBLES + stride * np.arange(n - 1)  # 8-aligned, all one size
    return (np.concatenate([[first], rest]),
            np.concatenate([[first_doubles], rest + to_doubles]))


def encode_path(xyzw: np.ndarray, stamp_ns: int, frame_id: str) -> bytes:
    """The CDR bytes of a Path whose header and every pose's header are ``stamp_ns`` and
    ``frame_id``, with poses ``xyzw`` = (N, 4) position x, y and orientation z, w (position z
    and orientation x, y are 0).

    Raises:
        ValueError: If ``xyzw`` is not (N, 4) or ``stamp_ns`` does not fit a ROS Time.
    """
    xyzw = np.asarray(xyzw, dtype=np.float64)
    if xyzw.ndim != 2 or xyzw.shape[1] != 4:
        raise ValueError(f"poses of shape {xyzw.shape}, expected (N, 4): x, y, qz, qw")
    if not 0 <= stamp_ns < MAX_STAMP_NS:
        raise ValueError(f"stamp {stamp_ns} ns, expected 0 <= stamp < 2**31 s")
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    name = frame_id.encode() + b"\0"
    head = struct.pack("<iII", sec, nanosec, len(name)) + name
    out = bytearray(_OFFSET + _size(len(name), len(name), len(xyzw)))
    out[:_OFFSET] = ENCAPSULATION
    out[_OFFSET:_OFFSET + len(head)] = head
    count_at = _OFFSET + _align(len(head), 4)
    out[count_at:count_at + 4] = struct.pack("<I", len(xyzw))
    if len(xyzw):
        heads, doubles = _layout(len(name), len(name), len(xyzw))
        buf = np.frombuffer(out, dtype=np.uint8)
        buf[(_OFFSET + heads)[:, None] + np.arange(len(head))] = np.frombuffer(head, np.uint8)
        values = np.zeros((len(xyzw), 7))
        values[:, [0, 1, 5, 6]] = xyzw
        buf[(_OFFSET + doubles)[:, None] + _DOUBLE_BYTES] = values.astype("<f8").view(np.uint8)
    return bytes(out)


def decode_path(raw: bytes) -> tuple[int, np.ndarray] | None:
    """``(stamp_ns, (N, 3) x, y, yaw)`` of little-endian Path bytes whose poses all have frame
    ids of one length (what every publisher of this stack writes); None for anything else
    (another encoding, pose frame ids of several lengths, a size that does not add up, a stamp
    out of range), which the caller then hands to rclpy. Yaw is ``2 atan2(z, w)``, as
    :func:`arl_planner.ros.ros_io.quaternion_yaw` computes it."""
    if len(raw) < _OFFSET + 16 or raw[:2] != ENCAPSULATION[:2]:
        return None
    sec, nanosec, header_len = struct.unpack_from("<iII", raw, _OFFSET)
    count_at = _OFFSET + _align(12 + header_len, 4)
    if count_at + 4 > len(raw) or sec < 0 or nanosec >= 1_000_000_000:
        return None
    (n,) = struct.unpack_from("<I", raw, count_at)
    pose_frame_len = 0
    if n:
        if count_at + 16 > len(raw):
            return None
        (pose_frame_len,) = struct.unpack_from("<I", raw, count_at + 12)
    if len(raw) != _OFFSET + _size(header_len, pose_frame_len, n):  # before any allocation
        return None
    stamp = sec * 1_000_000_000 + nanosec
    if n == 0:
        return stamp, np.zeros((0, 3))
    heads, doubles = _layout(header_len, pose_frame_len, n)
    buf = np.frombuffer(raw, dtype=np.uint8)
    lengths = buf[(_OFFSET + heads + 8)[:, None] + np.arange(4)].view("<u4").ravel()
    if np.any(lengths != pose_frame_len):
        return None
    values = buf[(_OFFSET + doubles)[:, None] + _DOUBLE_BYTES].view("<f8").reshape(-1, 7)
    yaw = [2.0 * math.atan2(z, w) for z, w in values[:, 5:7].tolist()]
    return stamp, np.column_stack([values[:, 0], values[:, 1], np.array(yaw, dtype=float)])


def header_time(raw: bytes) -> tuple[int, int] | None:
    """``(sec, nanosec)`` of the header stamp of little-endian CDR bytes of a message that
    starts with a std_msgs/Header, as written (not checked); None for another encoding or too
    few bytes."""
    if len(raw) < _OFFSET + 8 or raw[:2] != ENCAPSULATION[:2]:
        return None
    sec, nanosec = struct.unpack_from("<iI", raw, _OFFSET)
    return sec, nanosec


def stamp_ns(raw: bytes) -> int | None:
    """The header stamp of little-endian CDR bytes of a message that starts with a
    std_msgs/Header; None for another encoding, too few bytes (rclpy then reads them) or a
    stamp before 0 or with nanosec outside [0, 1e9)."""
    time = header_time(raw)
    if time is None or time[0] < 0 or not 0 <= time[1] < 1_000_000_000:
        return None
    return time[0] * 1_000_000_000 + time[1]


def pose_count(raw: bytes) -> int | None:
    """The pose count a little-endian Path says it holds (not checked against its size; a
    lie costs nothing here); None for another encoding or too few bytes."""
    if len(raw) < _OFFSET + 12 or raw[:2] != ENCAPSULATION[:2]:
        return None
    (header_len,) = struct.unpack_from("<I", raw, _OFFSET + 8)
    count_at = _OFFSET + _align(12 + header_len, 4)
    if count_at + 4 > len(raw):
        return None
    (n,) = struct.unpack_from("<I", raw, count_at)
    return int(n)


def frame_id_bytes(raw: bytes) -> int | None:
    """The length [bytes] of the header's frame id of little-endian CDR bytes of a message that
    starts with a std_msgs/Header, NUL excluded; None for another encoding or too few bytes."""
    if len(raw) < _OFFSET + 12 or raw[:2] != ENCAPSULATION[:2]:
        return None
    (header_len,) = struct.unpack_from("<I", raw, _OFFSET + 8)
    return max(int(header_len) - 1, 0)


def max_size(poses: int, frame_id_len: int) -> int:
    """The most bytes (encapsulation included) a Path of at most ``poses`` poses takes when
    every frame id (the Path's and each pose's) has at most ``frame_id_len`` bytes, in either
    byte order: the bound a reader checks before it converts anything."""
    header = 12 + frame_id_len + 1 + 3 + 4  # stamp, frame id + NUL, padding, pose count
    pose = 3 + 12 + frame_id_len + 1 + 7 + _DOUBLES  # padding, header, padding, doubles
    return _OFFSET + header + poses * pose
