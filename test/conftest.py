"""Shared pytest configuration: markers, a headless SDL for rendering, and the check of a
bag's transforms that the offline and the DDS recordings share."""

import os
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def pytest_configure(config):
    config.addinivalue_line("markers", "learning: trains a policy and checks that it learned")
    config.addinivalue_line("markers", "ros: runs real ROS 2 nodes over DDS")


@pytest.fixture
def check_transforms() -> Callable[[Path], int]:
    """:func:`_check_transforms`."""
    return _check_transforms


def _check_transforms(bag: Path) -> int:
    """The bag's /tf holds one map -> base_link transform per odometry message, at its stamp
    and pose, and /tf_static the sensors' mounting once, before any other transform, both as
    tf2_msgs/TFMessage; returns the number of /tf messages."""
    from arl_planner.bag.bag import decode
    from arl_planner.bag.bag_read import iter_messages, open_bag
    from arl_planner.contract.topics import default_topics
    from arl_planner.ros import ros_io
    from arl_planner.ros.transforms import TF, TF_STATIC, TF_TYPE, read_transforms

    scan = open_bag(bag)
    odom_topic, frames = default_topics().odom.name, default_topics().frames
    poses: dict[int, tuple] = {}
    tfs: list[dict] = []
    statics: list[list[dict]] = []
    for topic, _, raw in iter_messages(scan):
        if topic == odom_topic:
            odom = decode(scan.types[topic], raw)
            p, q = odom.pose.pose.position, odom.pose.pose.orientation
            poses[ros_io.from_time(odom.header.stamp)] = ((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
        elif topic == TF:
            assert statics, "/tf_static comes first"
            (transform,) = read_transforms(raw)
            tfs.append(transform)
        elif topic == TF_STATIC:
            statics.append(read_transforms(raw))
    assert scan.types[TF] == scan.types[TF_STATIC] == TF_TYPE
    assert scan.counts[TF] == scan.counts[odom_topic] and len(statics) == 1
    assert {t["stamp_ns"] for t in tfs} == set(poses)
    for t in tfs:
        assert (t["parent"], t["child"]) == (frames.map, frames.base)
        assert (t["xyz"], t["xyzw"]) == poses[t["stamp_ns"]]
    assert [(t["parent"], t["child"], t["xyz"]) for t in statics[0]] == [
        (frames.base, s.frame_id, (0.0, 0.0, s.height)) for s in frames.sensors.values()]
    return len(tfs)
