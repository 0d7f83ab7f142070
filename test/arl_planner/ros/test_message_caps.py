"""Size caps of received messages: one place (msg_configs/observation.yaml ``limits`` and the
layout), checked before anything is converted, the refusal naming topic, field, size and cap."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Joy, LaserScan
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, MultiArrayLayout

from arl_planner.contract.config import ConfigError
from arl_planner.contract.observation import (
    LIMIT_KEYS,
    MessageTooLarge,
    ObservationError,
    default_layout,
    message_limits,
    parse_limits,
)
from arl_planner.ros import path_wire, ros_io
from arl_sim_bridge.env import ArlDrivingEnv

STAMP = 7_000_000_000


@pytest.fixture(scope="module")
def frame():
    env = ArlDrivingEnv("straight")
    env.reset(seed=0)
    return replace(env.last_frame(), stamp_ns=STAMP)


def many_poses(n: int, stamp_ns: int = STAMP) -> bytes:
    """The CDR bytes of a Path of ``n`` poses (all zero), built without an (n, 56) index: the
    poses after the first are one repeated block."""
    still = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)  # x, y, qz, qw: at the origin, yaw 0
    two = path_wire.encode_path(still[:2], stamp_ns, ros_io.MAP_FRAME)
    stride = len(path_wire.encode_path(still, stamp_ns, ros_io.MAP_FRAME)) - len(two)
    raw = bytearray(two[:-stride] + two[-stride:] * (n - 1))
    count_at = 4 + 16  # encapsulation, stamp, frame id "map" + NUL
    raw[count_at:count_at + 4] = n.to_bytes(4, "little")
    return bytes(raw)


def test_caps_come_from_the_layout_and_the_yaml() -> None:
    layout, limits = default_layout(), message_limits()
    assert (limits.lidar_ranges, limits.side_ranges, limits.checkpoint_poses,
            limits.command_axes, limits.observation_values) == (
        layout.lidar_beams, 2, 2 * layout.checkpoints, 2, layout.size)
    assert limits.centerline_poses >= 26  # what the simulator publishes
    good = dict.fromkeys(LIMIT_KEYS, 8)
    assert parse_limits(good, layout, "x").name_chars == 8
    for bad, message in (({**good, "name_chars": 0}, "limits.name_chars is 0"),
                         ({**good, "text_chars": True}, "limits.text_chars is True"),
                         ({k: v for k, v in good.items() if k != "array_dims"}, "expected the"),
                         (None, "limits has None")):
        with pytest.raises(ConfigError, match=message):
            parse_limits(bad, layout, "x")


def test_many_poses_builds_a_readable_path() -> None:
    raw = many_poses(5)
    assert deserialize_message(raw, Path) == ros_io.path_message(np.zeros((5, 3)), STAMP)
    assert path_wire.pose_count(raw) == 5 and path_wire.frame_id_bytes(raw) == 3
    assert len(raw) <= path_wire.max_size(5, 3)
    for n, frame_id in ((0, "map"), (1, ""), (26, "a" * 40)):
        msg = ros_io.path_message(np.zeros((n, 3)), STAMP)
        for pose in msg.poses:
            pose.header.frame_id = frame_id
        assert len(serialize_message(msg)) <= path_wire.max_size(n, max(3, len(frame_id)))


def test_a_good_frame_passes_every_cap(frame) -> None:
    msgs = ros_io.frame_messages(frame)
    for key in ("odom", "lidar", "side", "centerline", "checkpoints", "cmd_applied"):
        ros_io.check_size(key, getattr(msgs, key))
        assert ros_io.admit(key, getattr(msgs, key)) is getattr(msgs, key)
    ros_io.frame_from_messages(msgs)
    start = time.perf_counter()
    for _ in range(200):
        for key in ("odom", "lidar", "side", "centerline", "checkpoints", "cmd_applied"):
            ros_io.check_size(key, getattr(msgs, key))
    assert (time.perf_counter() - start) / 200 < 1e-3  # microseconds a frame, not a millisecond


@pytest.mark.parametrize(("key", "change", "reason"), [
    ("lidar", lambda m: setattr(m.lidar, "ranges", [1.0] * 41),
     "/arl/lidar/scan ranges: 41, more than its cap of 40"),
    ("lidar", lambda m: setattr(m.lidar, "intensities", [1.0] * 100),
     "/arl/lidar/scan intensities: 100, more than its cap of 40"),
    ("side", lambda m: setattr(m.side, "ranges", [1.0] * 3),
     "/arl/side_detector/scan ranges: 3, more than its cap of 2"),
    ("cmd_applied", lambda m: setattr(m.cmd_applied, "axes", [0.0] * 100_000),
     "/arl/ego/cmd_applied axes: 100000, more than its cap of 2"),
    ("cmd_applied", lambda m: setattr(m.cmd_applied, "buttons", [1] * 33),
     "/arl/ego/cmd_applied buttons: 33, more than its cap of 32"),
    ("odom", lambda m: setattr(m.odom, "child_frame_id", "x" * 257),
     "/arl/ego/odom child_frame_id: 257 characters, more than its cap of 256"),
    ("odom", lambda m: setattr(m.odom.header, "frame_id", "x" * 1000),
     "/arl/ego/odom header.frame_id: 1000 characters"),
])
def test_an_oversized_frame_part_is_refused_by_name(frame, key, change, reason) -> None:
    msgs = ros_io.frame_messages(frame)
    change(msgs)
    with pytest.raises(MessageTooLarge, match=reason) as info:
        ros_io.check_size(key, getattr(msgs, key))
    assert info.value.topic.startswith("/arl/") and info.value.size > info.value.cap
    assert len(str(info.value)) < 200  # names the size, shows none of the content
    with pytest.raises(ObservationError, match=reason):
        ros_io.frame_from_messages(msgs)
    refused = ros_io.admit(key, getattr(msgs, key))
    assert isinstance(refused, ros_io.Refused) and reason in refused.reason
    with pytest.raises(ObservationError, match=reason):  # held in its place, refused again
        ros_io.frame_from_messages(replace(msgs, **{key: refused}))


def test_a_million_pose_path_is_refused_before_it_is_read(frame, monkeypatch) -> None:
    raw = many_poses(1_000_000)
    assert len(raw) > 70_000_000
    assert ros_io.stamp_of(raw) == STAMP  # the header alone, O(1)

    def no_reading(*_args, **_kwargs):
        raise AssertionError("the Path was converted before its size was checked")

    monkeypatch.setattr(path_wire, "decode_path", no_reading)
    monkeypatch.setattr(ros_io, "deserialize_message", no_reading)
    msgs = replace(ros_io.frame_messages(frame), centerline=raw)
    with pytest.raises(MessageTooLarge,
                       match="/arl/route/centerline poses: 1000000, more than its cap of 4096"):
        ros_io.frame_from_messages(msgs)
    big_endian = b"\x00\x00\x00\x00" + raw[4:]  # only rclpy reads these: bounded by bytes
    with pytest.raises(MessageTooLarge, match=r"serialised size: \d+ bytes, more than its cap"):
        ros_io.stamp_of(big_endian, "centerline")
    with pytest.raises(MessageTooLarge, match="/arl/route/checkpoints poses: 5, more than its "
                                              "cap of 4"):
        ros_io.check_size("checkpoints", many_poses(5))
    message = ros_io.path_message(np.zeros((5, 3)), STAMP)
    with pytest.raises(MessageTooLarge, match="/arl/route/checkpoints poses: 5"):
        ros_io.check_size("checkpoints", message)


def test_a_path_stamped_before_zero_is_refused_as_bytes_too() -> None:
    raw = bytearray(path_wire.encode_path(np.zeros((2, 4)), STAMP, "map"))
    raw[4:8] = (-5).to_bytes(4, "little", signed=True)
    assert path_wire.stamp_ns(bytes(raw)) is None and path_wire.header_time(bytes(raw))[0] == -5
    with pytest.raises(ValueError, match="sec=-5"):
        ros_io.stamp_of(bytes(raw))
    raw[4:12] = (1).to_bytes(4, "little") + (2_000_000_000).to_bytes(4, "little")
    with pytest.raises(ValueError, match="nanosec=2000000000"):
        ros_io.stamp_of(bytes(raw))


def test_diagnostics_are_capped_before_they_are_read() -> None:
    ok = ros_io.diagnostic_array("episode_step", {"reward": 1.0, "terminated": False}, STAMP)
    assert ros_io.diagnostic_values(ok, "episode_step")["reward"] == "1.0"
    huge_value = ros_io.diagnostic_array("episode_step", {"reward": "9" * 20_000}, STAMP)
    with pytest.raises(MessageTooLarge, match="/arl/episode/step status\\[0\\] value of "
                                              "'reward': 20000 characters"):
        ros_io.diagnostic_values(huge_value, "episode_step")
    many = DiagnosticArray(status=[DiagnosticStatus(values=[KeyValue(key=str(i), value="")
                                                            for i in range(2000)])])
    with pytest.raises(MessageTooLarge, match="values: 2000 key/value pairs, more than its cap "
                                              "of 1024"):
        ros_io.diagnostic_values(many, "episode_outcome")
    with pytest.raises(MessageTooLarge, match="status: 65 statuses"):
        ros_io.diagnostic_values(DiagnosticArray(status=[DiagnosticStatus()] * 65), "crash")
    with pytest.raises(ValueError, match=r"a message status\[0\]\.name: 300 characters"):
        ros_io.diagnostic_values(DiagnosticArray(status=[DiagnosticStatus(name="n" * 300)]))


def test_observation_arrays_and_other_types() -> None:
    size = default_layout().size
    ros_io.check_size("planner_observation", Float32MultiArray(data=[0.5] * size))
    with pytest.raises(MessageTooLarge, match=f"data: {size + 1}, more than its cap of {size}"):
        ros_io.check_size("planner_observation", Float32MultiArray(data=[0.5] * (size + 1)))
    dims = [MultiArrayDimension(label="x")] * 9
    with pytest.raises(MessageTooLarge, match=r"layout\.dim: 9 dimensions"):
        ros_io.check_size("planner_observation",
                          Float32MultiArray(layout=MultiArrayLayout(dim=dims)))
    ros_io.check_size("/anything", Odometry())  # a topic name names it too
    ros_io.check_size("cmd", Joy(axes=[0.0, 1.0]))
    with pytest.raises(MessageTooLarge, match="/arl/cmd axes: 3"):
        ros_io.check_size("cmd", Joy(axes=[0.0, 1.0, 2.0]))
    ros_io.check_size("lidar", LaserScan())
