"""The observation contract: layout, normalisation and refusals."""

import dataclasses

import numpy as np
import pytest

from arl_planner.contract.frame import Frame, Odometry, Scan
from arl_planner.contract.observation import ObservationError, build_observation, default_layout

LAYOUT = default_layout()


def _frame(**changes):
    """A frame on a straight road along +x: ego at the origin, 2 lanes to its right."""
    centerline = np.column_stack([np.arange(0.0, 50.0, 2.0), np.zeros(25), np.zeros(25)])
    checkpoints = np.array([[0.0, -1.75, 0.0], [80.0, -1.75, 0.0],      # straight segment
                            [80.0, -1.75, 0.0], [120.0, 38.25, np.pi / 2]])  # left quarter turn
    frame = Frame(stamp_ns=0, odom=Odometry(x=0.0, y=0.0, yaw=0.0, speed=10.0, yaw_rate=0.2),
                  lidar=Scan(0.0, 2 * np.pi / 40, 50.0, np.full(40, 50.0)),
                  side=Scan(-np.pi / 2, np.pi, 50.0, np.array([5.25, 1.75])),
                  centerline=centerline, checkpoints=checkpoints,
                  cmd_applied=np.array([0.2, -0.4]))
    return dataclasses.replace(frame, **changes)


def test_layout_is_59_values_with_a_stable_hash():
    assert LAYOUT.size == 59
    assert len(LAYOUT.names()) == 59
    assert len(LAYOUT.layout_hash) == 16
    assert default_layout().layout_hash == LAYOUT.layout_hash


def test_normalisation_of_each_value():
    obs = build_observation(_frame())
    values = dict(zip(LAYOUT.names(), obs, strict=True))
    assert values["left_border"] == pytest.approx(1.75 / 18)
    assert values["right_border"] == pytest.approx(5.25 / 18)
    assert values["heading_error"] == pytest.approx(0.5)
    assert values["speed"] == pytest.approx(37.0 / 41.0)
    assert values["steering"] == pytest.approx(0.6)
    assert values["last_steering"] == pytest.approx(0.6)
    assert values["last_throttle"] == pytest.approx(0.3)
    assert values["yaw_rate"] == pytest.approx(0.2)
    assert values["lateral_offset"] == pytest.approx(0.5)
    # Checkpoint 0: 80 m ahead is clipped to 50 m; straight.
    assert values["checkpoint0.ahead"] == pytest.approx((50 * np.cos(np.arctan2(-1.75, 80)) / 50
                                                          + 1) / 2, abs=1e-6)
    assert values["checkpoint0.bend_radius"] == 0.0
    assert values["checkpoint0.turn_direction"] == 0.5
    assert values["checkpoint0.curve_angle"] == 0.5
    # Checkpoint 1: a 40 m radius left quarter turn.
    assert values["checkpoint1.bend_radius"] == pytest.approx(40.0 / 73.5)
    assert values["checkpoint1.turn_direction"] == 1.0
    assert values["checkpoint1.curve_angle"] == pytest.approx((90 / 135 + 1) / 2)
    assert all(values[f"lidar{i}"] == 1.0 for i in range(40))
    assert obs.dtype == np.float32 and np.all((obs >= 0) & (obs <= 1))


def test_heading_and_lateral_offset_signs():
    left_of_lane = _frame(odom=Odometry(x=0.0, y=1.0, yaw=0.3, speed=0.0, yaw_rate=0.0))
    values = dict(zip(LAYOUT.names(), build_observation(left_of_lane), strict=True))
    assert values["lateral_offset"] == pytest.approx((1.0 * 2 / 4.5 + 1) / 2)
    assert values["heading_error"] == pytest.approx(np.sin(0.3) / 2 + 0.5)


def test_lidar_hit_fraction():
    ranges = np.full(40, 50.0)
    ranges[3] = 12.5
    obs = build_observation(_frame(lidar=Scan(0.0, 2 * np.pi / 40, 50.0, ranges)))
    assert obs[19 + 3] == pytest.approx(0.25)


@pytest.mark.parametrize(("changes", "message"), [
    ({"lidar": Scan(0.0, 0.1, 50.0, np.full(39, 50.0))}, r"lidar ranges has shape \(39,\), "
                                                          r"expected \(40\)"),
    ({"lidar": Scan(0.0, 0.1, 50.0, np.full(40, np.nan))}, "lidar ranges holds non-finite"),
    ({"side": Scan(0.0, 0.1, 50.0, np.ones(3))}, r"side detector ranges has shape \(3,\)"),
    ({"centerline": np.zeros((0, 3))}, "centerline is empty"),
    ({"centerline": np.zeros((5, 2))}, r"centerline has shape \(5, 2\), expected \(N, 3\)"),
    ({"checkpoints": np.zeros((2, 3))}, r"checkpoints has shape \(2, 3\), expected \(4, 3\)"),
    ({"cmd_applied": np.array([0.0, np.nan])}, "applied command holds non-finite"),
    ({"odom": Odometry(np.nan, 0.0, 0.0, 0.0, 0.0)}, "odometry holds non-finite"),
])
def test_malformed_frames_are_refused(changes, message):
    with pytest.raises(ObservationError, match=message):
        build_observation(_frame(**changes))
