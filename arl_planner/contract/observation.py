"""The observation contract: one pure function from a :class:`Frame` to the policy's input.

The gymnasium env and the planner node both call :func:`build_observation`, so a policy trained
offline sees on ROS exactly what it saw in training. Layout and normalisation come from
``msg_configs/observation.yaml``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from arl_planner.contract.command import COMMAND_SIZE
from arl_planner.contract.config import ConfigError, config_dir, load_yaml
from arl_planner.contract.frame import Frame

EGO_FIELDS = ("left_border", "right_border", "heading_error", "speed", "steering",
              "last_steering", "last_throttle", "yaw_rate", "lateral_offset")
CHECKPOINT_FIELDS = ("ahead", "right", "bend_radius", "turn_direction", "curve_angle")
SIDE_RANGES = 2
"""The side detector's ranges: ``[right, left]``."""


class ObservationError(ValueError):
    """A frame cannot be turned into an observation; the message says which input and why."""


class MessageTooLarge(ObservationError):
    """A received message exceeds a cap of :class:`MessageLimits`; it is refused unconverted.

    Its text names the topic, the field, the size and the cap, but no content, so it stays one
    short line whatever the message held; ``topic`` and ``field`` let a node throttle its log
    per cause.
    """

    def __init__(self, topic: str, field: str, size: int, cap: int, unit: str = "") -> None:
        self.topic, self.field, self.size, self.cap = topic, field, size, cap
        what = f"{size} {unit}".rstrip()
        super().__init__(f"{topic} {field}: {what}, more than its cap of {cap}; refused "
                         "before conversion")


@dataclass(frozen=True)
class ObservationLayout:
    """Sizes and normalisation constants of the observation (``msg_configs/observation.yaml``)."""

    checkpoints: int
    lidar_beams: int
    border_distance: float
    max_speed_kmh: float
    yaw_rate: float
    lateral_width: float
    navi_distance: float
    bend_radius: float
    curve_angle_deg: float
    lidar_range: float
    layout_hash: str

    @property
    def size(self) -> int:
        """Number of values in the observation vector."""
        return len(EGO_FIELDS) + self.checkpoints * len(CHECKPOINT_FIELDS) + self.lidar_beams

    def names(self) -> list[str]:
        """Name of every observation value, in order."""
        nav = [f"checkpoint{j}.{n}" for j in range(self.checkpoints) for n in CHECKPOINT_FIELDS]
        return [*EGO_FIELDS, *nav, *(f"lidar{i}" for i in range(self.lidar_beams))]


@lru_cache(maxsize=1)
def default_layout() -> ObservationLayout:
    """Load the layout from ``msg_configs/observation.yaml`` (cached)."""
    path = config_dir() / "observation.yaml"
    data = load_yaml(path)
    try:
        layout, norm = data["layout"], data["normalisation"]
        order_ok = (tuple(layout["ego"]) == EGO_FIELDS
                    and tuple(layout["checkpoint"]) == CHECKPOINT_FIELDS)
        canonical = json.dumps({"layout": layout, "normalisation": norm}, sort_keys=True)
        result = ObservationLayout(
            checkpoints=int(layout["checkpoints"]), lidar_beams=int(layout["lidar_beams"]),
            layout_hash=hashlib.sha256(canonical.encode()).hexdigest()[:16],
            **{k: float(norm[k]) for k in ("border_distance", "max_speed_kmh", "yaw_rate",
                                            "lateral_width", "navi_distance", "bend_radius",
                                            "curve_angle_deg", "lidar_range")})
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed observation layout: {exc!r}") from exc
    if not order_ok:
        raise ConfigError(f"{path}: layout.ego / layout.checkpoint must list {EGO_FIELDS} "
                          f"and {CHECKPOINT_FIELDS} in this order")
    return result


@dataclass(frozen=True)
class MessageLimits:
    """The most each variable-size field of a received message may hold (see ``limits`` in
    ``msg_configs/observation.yaml``). Fields the layout fixes are capped at that size."""

    lidar_ranges: int
    side_ranges: int
    checkpoint_poses: int
    command_axes: int
    observation_values: int
    centerline_poses: int
    joy_buttons: int
    name_chars: int
    text_chars: int
    diagnostic_statuses: int
    diagnostic_values: int
    array_dims: int


LIMIT_KEYS = ("centerline_poses", "joy_buttons", "name_chars", "text_chars",
              "diagnostic_statuses", "diagnostic_values", "array_dims")
"""The caps ``msg_configs/observation.yaml`` sets under ``limits`` (each an int >= 1, but
joy_buttons >= 0)."""


def parse_limits(data: object, layout: ObservationLayout, where: str) -> MessageLimits:
    """The :class:`MessageLimits` of a ``limits`` mapping and the layout.

    Raises:
        ConfigError: Naming a missing, unknown or invalid cap.
    """
    if not isinstance(data, dict) or set(data) != set(LIMIT_KEYS):
        keys = sorted(data) if isinstance(data, dict) else data
        raise ConfigError(f"{where}: limits has {keys!r}, expected the keys {list(LIMIT_KEYS)}")
    for key in LIMIT_KEYS:
        value, low = data[key], 0 if key == "joy_buttons" else 1
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(f"{where}: limits.{key} is {value!r}, expected an int >= {low}")
    return MessageLimits(lidar_ranges=layout.lidar_beams, side_ranges=SIDE_RANGES,
                         checkpoint_poses=2 * layout.checkpoints, command_axes=COMMAND_SIZE,
                         observation_values=layout.size,
                         **{key: int(data[key]) for key in LIMIT_KEYS})


@lru_cache(maxsize=1)
def message_limits() -> MessageLimits:
    """The caps of received messages, from ``msg_configs/observation.yaml`` (cached)."""
    path = config_dir() / "observation.yaml"
    return parse_limits(load_yaml(path).get("limits"), default_layout(), str(path))


def _check(name: str, values: npt.ArrayLike,
           shape: tuple[int | None, ...]) -> npt.NDArray[np.float64]:
    array = np.asarray(values, dtype=float)
    if array.ndim != len(shape) or not all(s is None or a == s
                                           for a, s in zip(array.shape, shape, strict=True)):
        expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ObservationError(f"{name} has shape {array.shape}, expected {expected}")
    if not np.isfinite(array).all():
        raise ObservationError(f"{name} holds non-finite values: {array.ravel()[:8]}")
    return array


def build_observation(frame: Frame,
                      layout: ObservationLayout | None = None) -> npt.NDArray[np.float32]:
    """Turn one frame into the observation vector (float32, values in [0, 1]).

    Args:
        frame: Message contents of one step.
        layout: Sizes and normalisation; the default is ``msg_configs/observation.yaml``.

    Raises:
        ObservationError: If an input has the wrong size or non-finite values.
    """
    layout = layout or default_layout()
    odom = frame.odom
    x, y, yaw, speed, yaw_rate = _check(
        "odometry", [odom.x, odom.y, odom.yaw, odom.speed, odom.yaw_rate], (5,)).tolist()
    right_border, left_border = _check("side detector ranges", frame.side.ranges,
                                        (SIDE_RANGES,)).tolist()
    lidar = _check("lidar ranges", frame.lidar.ranges, (layout.lidar_beams,))
    centerline = _check("centerline", frame.centerline, (None, 3))
    if len(centerline) == 0:
        raise ObservationError("centerline is empty, expected at least one pose")
    checkpoints = _check("checkpoints", frame.checkpoints, (2 * layout.checkpoints, 3))
    steer, throttle = _check("applied command", frame.cmd_applied, (2,)).tolist()

    ref_x, ref_y, ref_yaw = centerline[0].tolist()
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    lateral = -(x - ref_x) * math.sin(ref_yaw) + (y - ref_y) * math.cos(ref_yaw)
    ego = [left_border / layout.border_distance, right_border / layout.border_distance,
           math.sin(yaw - ref_yaw) / 2 + 0.5,
           (speed * 3.6 + 1) / (layout.max_speed_kmh + 1),
           (steer + 1) / 2, (steer + 1) / 2, (throttle + 1) / 2,
           abs(yaw_rate) / layout.yaw_rate,
           (lateral * 2 / layout.lateral_width + 1) / 2]

    nav = []
    for (sx, sy, syaw), (ex, ey, eyaw) in zip(checkpoints[0::2].tolist(),
                                              checkpoints[1::2].tolist(), strict=True):
        vec_x, vec_y = ex - x, ey - y
        dist = math.hypot(vec_x, vec_y)
        scale = min(dist, layout.navi_distance) / max(dist, 1e-9)
        ahead = (vec_x * cos_yaw + vec_y * sin_yaw) * scale
        left = (vec_y * cos_yaw - vec_x * sin_yaw) * scale
        angle = (eyaw - syaw + math.pi) % (2 * math.pi) - math.pi
        curved = abs(angle) > 1e-6
        # A circular arc of angle a and chord c has radius c / (2 sin(a / 2)).
        radius = math.hypot(ex - sx, ey - sy) / (2 * abs(math.sin(angle / 2))) if curved else 0.0
        direction = math.copysign(1.0, angle) if curved else 0.0
        nav += [(ahead / layout.navi_distance + 1) / 2, (-left / layout.navi_distance + 1) / 2,
                radius / layout.bend_radius, (direction + 1) / 2,
                (math.degrees(abs(angle)) / layout.curve_angle_deg + 1) / 2]

    obs: npt.NDArray[np.float64] = np.concatenate([ego, nav, lidar / layout.lidar_range])
    return np.clip(obs, 0.0, 1.0).astype(np.float32)
