"""A hand-written driver over the same frames the policy sees: pure pursuit plus a lidar brake.

It is the reference point for learned policies, a way to check that a scenario is drivable,
and the demo's driver when no policy is given. It reads only a :class:`Frame`, so it runs in
the env and on ROS alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from arl_planner.contract.frame import Frame


@dataclass(frozen=True)
class PurePursuitDriver:
    """Steer towards a point on the centerline ahead; brake for anything in front.

    Attributes:
        lookahead: Distance to the pursuit point [m].
        cruise_speed: Speed to hold on a clear road [m/s].
        max_steering_rad: Steering angle at command 1, for converting curvature.
        wheelbase: Effective wheelbase of the bicycle model [m].
        brake_distance: Brake if a beam within +-20 degrees of the heading hits closer [m].
    """

    lookahead: float = 8.0
    cruise_speed: float = 10.0
    max_steering_rad: float = np.deg2rad(40.0)
    wheelbase: float = 2.25
    brake_distance: float = 12.0

    def act(self, frame: Frame) -> npt.NDArray[np.float64]:
        """Return ``[steering, throttle]`` in [-1, 1] for one frame."""
        odom = frame.odom
        path = frame.centerline[:, :2]
        dist = np.hypot(path[:, 0] - odom.x, path[:, 1] - odom.y)
        target = path[min(int(np.searchsorted(dist, self.lookahead)), len(path) - 1)] \
            if dist[-1] >= self.lookahead else path[-1]
        dx, dy = target[0] - odom.x, target[1] - odom.y
        local_y = -dx * np.sin(odom.yaw) + dy * np.cos(odom.yaw)
        curvature = 2.0 * local_y / max(dx * dx + dy * dy, 1e-6)
        steering = np.arctan(curvature * self.wheelbase) / self.max_steering_rad

        lidar = frame.lidar
        angles = lidar.angle_min + lidar.angle_increment * np.arange(len(lidar.ranges))
        ahead = np.abs((angles + np.pi) % (2 * np.pi) - np.pi) < np.deg2rad(20.0)
        blocked = bool(np.any(lidar.ranges[ahead] < self.brake_distance))
        throttle = -1.0 if blocked else float(np.clip((self.cruise_speed - odom.speed) / 3.0,
                                                      -1.0, 1.0))
        return np.clip(np.array([steering, throttle], dtype=np.float64), -1.0, 1.0)
