"""/tf and /tf_static as raw tf2_msgs/TFMessage CDR, without tf2_msgs: from the odometry, from
the contract's sensor frames, and back."""

from __future__ import annotations

import math

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore

from arl_planner.contract.config import ConfigError, config_dir, load_yaml
from arl_planner.contract.topics import default_topics, parse_topics
from arl_planner.ros import ros_io, transforms
from arl_sim_bridge.stepper import Stepper

STORE = get_typestore(Stores.ROS2_JAZZY)
FRAMES = default_topics().frames


def _odometry(frame: str = "map", child: str = "base_link") -> Odometry:
    msg = Odometry(header=ros_io.header(12_345_600_000, frame), child_frame_id=child)
    msg.pose.pose = ros_io.pose_message(101.25, -7.5, 0.3)
    msg.pose.pose.position.z = 0.5
    msg.twist.twist.linear.x = 9.0
    return msg


@pytest.mark.parametrize(("frame", "child"), [("map", "base_link"), ("m", "b"),
                                              ("odom_frame", "")])
def test_tf_from_the_odometry_decodes_as_tf2_msgs(frame: str, child: str) -> None:
    msg = _odometry(frame, child)
    raw = bytes(serialize_message(msg))
    tf = STORE.deserialize_cdr(transforms.tf_from_odometry(raw), transforms.TF_TYPE)
    (t,) = tf.transforms
    assert (t.header.stamp.sec, t.header.stamp.nanosec) == (12, 345_600_000)
    assert (t.header.frame_id, t.child_frame_id) == (frame, child)
    v, q = t.transform.translation, t.transform.rotation
    assert (v.x, v.y, v.z) == (101.25, -7.5, 0.5)
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, msg.pose.pose.orientation.z,
                                    msg.pose.pose.orientation.w)
    assert math.isclose(2 * math.atan2(q.z, q.w), 0.3)
    # The bridge's path (a message object) gives the same bytes.
    assert transforms.tf_from_odometry_message(msg) == transforms.tf_from_odometry(raw)
    with pytest.raises(ValueError):
        transforms.tf_from_odometry(raw[:40])
    with pytest.raises(ValueError, match="not little-endian CDR"):
        transforms.tf_from_odometry(b"\x00\x00\x00\x00" + raw[4:])


def test_the_frame_messages_name_the_contract_frames() -> None:
    msgs = ros_io.frame_messages(Stepper("straight", seed=0).frame)
    assert (msgs.odom.header.frame_id, msgs.odom.child_frame_id) == (FRAMES.map, FRAMES.base)
    assert msgs.lidar.header.frame_id == FRAMES.sensors["lidar"].frame_id == "lidar"
    assert msgs.side.header.frame_id == FRAMES.sensors["side"].frame_id == "side_detector"


def test_tf_static_mounts_each_sensor_on_base_link() -> None:
    (only,) = {transforms.static_transforms()}  # the same bytes each time
    got = transforms.read_transforms(only)
    assert [(t["parent"], t["child"]) for t in got] == [
        (FRAMES.base, s.frame_id) for s in FRAMES.sensors.values()]
    for t, sensor in zip(got, FRAMES.sensors.values(), strict=True):
        assert t["xyz"] == (0.0, 0.0, sensor.height) and t["xyzw"] == (0.0, 0.0, 0.0, 1.0)
        assert t["stamp_ns"] == 0
    assert transforms.read_transforms(transforms.static_transforms(5_000_000_123))[0][
        "stamp_ns"] == 5_000_000_123
    with pytest.raises(ValueError, match="not a tf2_msgs/msg/TFMessage"):
        transforms.read_transforms(b"\x00\x01\x00\x00\xff\xff\xff\xff")


@pytest.mark.parametrize(("edit", "message"), [
    (lambda f: f["sensors"].pop("side"), r"sensors \['side'\] have no frame"),
    (lambda f: f["sensors"]["side"].update(frame_id="lidar"), "are not all different"),
    (lambda f: f["sensors"]["lidar"].update(frame_id="/lidar"), "frame_id: got '/lidar'"),
    (lambda f: f["sensors"]["lidar"].update(height=-1.0), "height: got -1.0, expected >= 0"),
    (lambda f: f["sensors"].update(radar={"frame_id": "radar", "height": 1.0}),
     "expected one of"),
])
def test_bad_frames_are_refused(edit, message) -> None:
    raw = load_yaml(config_dir() / "topics.yaml")
    edit(raw["frames"])
    with pytest.raises(ConfigError, match=message):
        parse_topics(raw, "t.yaml")
