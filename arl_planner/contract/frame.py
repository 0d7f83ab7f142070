"""Plain-data mirrors of the standard messages a planner frame is built from.

The simulator produces these directly (no DDS) and the planner node fills them from received
messages, so both feed :func:`arl_planner.contract.observation.build_observation` identical
data. All poses are in the ``map`` frame, REP 103 (x forward, y left, yaw counter-clockwise),
SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Odometry:
    """The part of nav_msgs/Odometry the planner uses."""

    x: float
    y: float
    yaw: float
    speed: float       # twist.linear.x in base_link [m/s]
    yaw_rate: float    # twist.angular.z [rad/s]


@dataclass(frozen=True)
class Scan:
    """The part of sensor_msgs/LaserScan the planner uses."""

    angle_min: float
    angle_increment: float
    range_max: float
    ranges: np.ndarray  # (n,) metres


@dataclass(frozen=True)
class Frame:
    """Everything published for one simulation step (one observation).

    Attributes:
        stamp_ns: Simulation time of the step [ns]; every message of the frame carries it.
        odom: Ego odometry.
        lidar: 360 degree lidar scan, first beam along the heading, counter-clockwise.
        side: Side detector: ``ranges[0]`` right border, ``ranges[1]`` left border
            (angle_min = -pi/2, increment pi), measured across the road.
        centerline: (M, 3) poses ``x, y, yaw`` of the reference lane, starting at the ego's
            projection onto it.
        checkpoints: (4, 3) poses: start and end of the current route segment's middle line,
            then start and end of the next one.
        cmd_applied: The ``[steering, throttle]`` command last applied by the simulator.
    """

    stamp_ns: int
    odom: Odometry
    lidar: Scan
    side: Scan
    centerline: np.ndarray
    checkpoints: np.ndarray
    cmd_applied: np.ndarray
