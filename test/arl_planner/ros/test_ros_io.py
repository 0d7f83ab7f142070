"""Frame <-> message conversions, without ROS initialisation."""

import math

import numpy as np
import pytest

from arl_planner.contract.observation import ObservationError, build_observation
from arl_planner.contract.topics import default_topics
from arl_planner.ros.ros_io import (
    diagnostic_array,
    diagnostic_values,
    frame_from_messages,
    frame_messages,
    from_time,
    qos_profile,
    quaternion_yaw,
    stamp_of,
    to_time,
    yaw_quaternion,
)
from arl_sim_bridge.env import ArlDrivingEnv
from arl_sim_bridge.markers import road_markers, traffic_markers


def _frames(scenario: str, steps: int) -> list:
    env = ArlDrivingEnv(scenario)
    env.reset(seed=3)
    frames = [env.last_frame()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = rng.uniform([-0.2, 0.0], [0.2, 1.0]).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        frames.append(env.last_frame())
        if terminated or truncated:
            break
    return frames


def _assert_frames_equal(a, b) -> None:
    assert a.stamp_ns == b.stamp_ns
    assert a.odom == b.odom
    for name in ("lidar", "side"):
        sa, sb = getattr(a, name), getattr(b, name)
        assert (sa.angle_min, sa.angle_increment, sa.range_max) == \
            (sb.angle_min, sb.angle_increment, sb.range_max)
        np.testing.assert_array_equal(sa.ranges, sb.ranges)
    for name in ("centerline", "checkpoints", "cmd_applied"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_yaw_survives_quaternion_exactly() -> None:
    rng = np.random.default_rng(1)
    for yaw in [0.0, -0.0, math.pi, -math.pi / 2, 1e-9, *rng.uniform(-6.2, 6.2, 2000)]:
        assert quaternion_yaw(yaw_quaternion(float(yaw))) == float(yaw)


def test_stamp_round_trip() -> None:
    for ns in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012):
        assert from_time(to_time(ns)) == ns
    with pytest.raises(ValueError, match="negative"):
        to_time(-1)


@pytest.mark.parametrize("scenario", ["straight", "s1"])
def test_frame_round_trip_is_exact(scenario: str) -> None:
    for frame in _frames(scenario, 30):
        back = frame_from_messages(frame_messages(frame))
        _assert_frames_equal(back, frame)
        np.testing.assert_array_equal(build_observation(back), build_observation(frame))


def test_messages_share_one_stamp_and_mismatch_is_refused() -> None:
    frame = _frames("straight", 3)[-1]
    msgs = frame_messages(frame)
    stamps = {stamp_of(m) for m in vars(msgs).values()}
    assert stamps == {frame.stamp_ns}
    msgs.lidar.header.stamp = to_time(frame.stamp_ns + 1)
    with pytest.raises(ObservationError, match="different stamps"):
        frame_from_messages(msgs)


def test_diagnostics_round_trip_values() -> None:
    msg = diagnostic_array("episode_step", {"reward": 0.1 + 0.2, "step": 3, "done": False}, 5)
    values = diagnostic_values(msg)
    assert float(values["reward"]) == 0.1 + 0.2
    assert values["step"] == "3" and values["done"] == "False" and values["name"] == "episode_step"


def test_markers_draw_lanes_edges_vehicles_and_objects() -> None:
    env = ArlDrivingEnv("objects")
    env.reset(seed=0)
    world = env.unwrapped.world
    road, traffic = road_markers(world, 0), traffic_markers(world, 0)
    for array in (road, traffic):  # each array first clears what its topic drew before
        assert array.markers[0].action == array.markers[0].DELETEALL
    assert {m.ns for m in road.markers[1:]} == {"lanes", "road_edges_left", "road_edges_right"}
    assert all(len(m.points) >= 2 for m in road.markers[1:])
    kinds = [m.ns for m in traffic.markers[1:]]
    assert kinds.count("vehicles") == len(world.others()[0]) and "objects" in kinds


def test_every_topic_has_a_valid_qos() -> None:
    topics = default_topics()
    for spec in topics.topics.values():
        assert qos_profile(spec.qos).depth == spec.qos.depth
    assert topics.cmd.name == "/arl/cmd"


def test_qos_specs_round_trip_through_rclpy_and_rosbags() -> None:
    from rclpy.qos import QoSProfile

    from arl_planner.bag.bag import rosbags_qos
    from arl_planner.contract.topics import QosSpec
    from arl_planner.ros.ros_io import qos_spec

    for spec in {s.qos for s in default_topics().topics.values()}:
        assert qos_spec(qos_profile(spec)) == spec
        bag = rosbags_qos(spec)
        assert (bag.reliability.name, bag.durability.name, bag.history.name, bag.depth) == (
            *spec.policy_names().values(), spec.depth)
    # Policies the stack does not use read as the rmw defaults of their kind.
    assert qos_spec(QoSProfile(depth=0)) == QosSpec("reliable", "volatile", "keep_last", 1)


def test_writer_profiles_keep_a_burst_on_volatile_topics_only() -> None:
    from arl_planner.ros import ros_io

    topics = default_topics()
    odom, road = topics.odom.qos, topics.road_markers.qos
    assert odom.durability == "volatile" and road.durability == "transient_local"
    assert ros_io.writer_profile(odom).depth == ros_io.BURST_DEPTH
    assert ros_io.writer_profile(road).depth == road.depth  # what a late joiner gets
    assert ros_io.writer_profile(odom).reliability == ros_io.qos_profile(odom).reliability
