"""Paths as bytes (arl_planner/ros/path_wire.py) against rclpy's own serialisation."""

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from arl_planner.contract.observation import ObservationError
from arl_planner.ros import ros_io
from arl_planner.ros.path_wire import decode_path, encode_path, stamp_ns

STAMP = 123_456_789_012


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.normal(0, 300, n), rng.normal(0, 300, n),
                            rng.uniform(-np.pi, np.pi, n)]).reshape(-1, 3)


def _xyzw(poses: np.ndarray) -> np.ndarray:
    quats = [ros_io.yaw_quaternion(yaw) for yaw in poses[:, 2]]
    return np.column_stack([poses[:, :2], [q.z for q in quats], [q.w for q in quats]])


@pytest.mark.parametrize("n", [0, 1, 2, 3, 26])
@pytest.mark.parametrize("frame_id", ["map", "", "odom", "a_longer_frame"])
def test_encoding_is_rclpys_serialisation(n: int, frame_id: str) -> None:
    poses = _poses(n)
    msg = ros_io.path_message(poses, STAMP)
    msg.header.frame_id = frame_id  # the Path's and every pose's (one shared Header)
    ours = encode_path(_xyzw(poses), STAMP, frame_id)
    theirs = serialize_message(msg)
    # Same size and same message; only the padding differs (rclpy leaves it uninitialised).
    assert len(ours) == len(theirs) and deserialize_message(ours, Path) == msg
    stamp, back = decode_path(theirs)
    assert stamp == STAMP and np.array_equal(back, poses)  # yaw bit for bit


def test_path_bytes_round_trip_through_the_frame_reader() -> None:
    poses = _poses(26, seed=1)
    raw = ros_io.path_bytes(poses, STAMP)
    assert deserialize_message(raw, Path) == ros_io.path_message(poses, STAMP)
    assert stamp_ns(raw) == STAMP and ros_io.stamp_of(raw) == STAMP
    assert np.array_equal(ros_io._path(raw), poses)


def test_other_layouts_are_read_the_slow_way_and_garbage_is_refused() -> None:
    poses = _poses(4, seed=2)
    msg = ros_io.path_message(poses, STAMP)
    msg.poses[2].header = Header(stamp=ros_io.to_time(STAMP), frame_id="somewhere_else")
    # (path_message shares one Header object between the Path and its poses)
    raw = serialize_message(msg)
    assert decode_path(raw) is None
    assert np.array_equal(ros_io._path(raw), poses)
    count_at = 4 + 16  # after the encapsulation and the Path's header with frame id "map"
    bogus_count = raw[:count_at] + (2**32 - 1).to_bytes(4, "little") + raw[count_at + 4:]
    for bad in (b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 40, raw[:-8],
                bogus_count):  # a count of 4 billion poses is refused before any allocation
        assert decode_path(bad) is None
        with pytest.raises(ObservationError, match="cannot be read"):
            ros_io._path(bad)
    assert stamp_ns(b"\x00\x00\x00\x00" + raw[4:]) is None  # not little-endian: rclpy's turn
    with pytest.raises(ObservationError, match="cannot be read"):
        ros_io.stamp_of(b"\x00\x00")


def test_encoding_refuses_bad_poses_and_stamps() -> None:
    with pytest.raises(ValueError, match=r"shape \(3, 3\), expected \(N, 4\)"):
        encode_path(np.zeros((3, 3)), STAMP, "map")
    for stamp in (-1, 2**31 * 10**9):
        with pytest.raises(ValueError, match=r"expected 0 <= stamp < 2\*\*31 s"):
            encode_path(np.zeros((1, 4)), stamp, "map")
