"""Scenario configuration: ``msg_configs/sim.yaml`` defaults merged with a scenario file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from arl_planner.contract.config import (
    Config,
    ConfigError,
    config_dir,
    field,
    from_dict,
    load_yaml,
    merge,
    named_file,
)

BLOCK_TYPES = ("Straight", "Curve", "InRamp", "OutRamp", "Intersection", "TInterSection",
               "Roundabout")


@dataclass(frozen=True)
class MapConfig(Config):
    """The procedural road."""

    n_blocks: int = field(doc="blocks after the straight spawn block", ge=1, le=30)
    block_types: tuple[str, ...] = field(doc="block types to draw from", choices=BLOCK_TYPES,
                                         nonempty=True)
    block_probabilities: dict[str, float] = field(doc="draw weight per block type", ge=0.0)
    lanes: int | Literal["random"] = field(doc="lane count, 2..3, or random", ge=1, le=4)
    lane_width: float | Literal["random"] = field(doc="lane width [m] or random",
                                                  ge=2.5, le=5.0)
    first_block_length: float = field(doc="length of the straight spawn block [m]",
                                      ge=10.0, le=200.0)
    max_block_retries: int = field(doc="tries per block before backtracking", ge=1)


@dataclass(frozen=True)
class TrafficConfig(Config):
    """IDM traffic."""

    density: float = field(doc="fraction of spawn slots filled", ge=0.0, le=1.0)
    slot_spacing: float = field(doc="distance between spawn slots [m]", ge=6.0)
    speed_kmh: float = field(doc="IDM desired speed [km/h]", gt=0.0, le=200.0)
    speed_spread: float = field(doc="per-vehicle desired speed spread (fraction)", ge=0.0,
                                le=0.9)
    time_headway: float = field(doc="IDM desired time gap [s]", gt=0.0)
    headway_spread: float = field(doc="per-vehicle time gap spread (fraction)", ge=0.0, le=0.9)
    min_gap: float = field(doc="IDM jam distance [m]", ge=0.0)
    trigger_distance: float = field(doc="a block's vehicles start when the ego is this close "
                                    "to the block [m]", ge=0.0)
    ramp_density: float = field(doc="fraction of ramp-lane spawn slots filled", ge=0.0, le=1.0)
    lane_change: bool = field(doc="MOBIL lane changes on or off")
    politeness: float = field(doc="MOBIL politeness", ge=0.0, le=1.0)
    lane_change_min_gain: float = field(doc="MOBIL acceleration threshold [m/s^2]", ge=0.0)
    lane_change_max_braking: float = field(doc="safe braking imposed on the new follower "
                                           "[m/s^2]", gt=0.0)
    lane_change_interval: float = field(doc="time between MOBIL decisions [s]", gt=0.0)
    lane_change_duration: float = field(doc="time to move across one lane [s]", gt=0.0)
    mobil_radius: float = field(doc="MOBIL runs for vehicles this close to the ego [m]", gt=0.0)


@dataclass(frozen=True)
class ObjectConfig(Config):
    """Static objects that make a crash with an object possible."""

    broken_down_per_block: float = field(doc="probability of a broken-down car per block",
                                         ge=0.0, le=1.0)
    cones_per_block: float = field(doc="probability of a group of cones per block",
                                   ge=0.0, le=1.0)


@dataclass(frozen=True)
class EgoConfig(Config):
    """The controlled car."""

    max_speed_kmh: float = field(doc="top speed [km/h]", gt=0.0, le=300.0)
    max_steering_deg: float = field(doc="steering angle at |steering| = 1 [deg]", gt=0.0, le=60.0)
    max_acceleration: float = field(doc="acceleration at throttle +1 [m/s^2]", gt=0.0)
    max_braking: float = field(doc="deceleration at throttle -1 [m/s^2]", gt=0.0)
    length: float = field(doc="body length [m]", gt=0.0)
    width: float = field(doc="body width [m]", gt=0.0)
    physics_substeps: int = field(doc="integration steps per control step", ge=1, le=20)


@dataclass(frozen=True)
class SensorConfig(Config):
    """Lidar, side detector and route publishing."""

    lidar_beams: int = field(doc="lidar beams over 360 degrees", ge=4, le=720)
    lidar_range: float = field(doc="lidar range [m]", gt=0.0)
    side_range: float = field(doc="side detector range [m]", gt=0.0)
    centerline_length: float = field(doc="length of the published centerline [m]", gt=0.0)
    centerline_spacing: float = field(doc="spacing of centerline poses [m]", gt=0.0)


@dataclass(frozen=True)
class RewardConfig(Config):
    """Reward terms (docs/paper_notes.md: dense reward, terminal rewards replace it)."""

    driving: float = field(doc="c1: reward per metre of progress")
    speed: float = field(doc="c2: reward times v / v_max")
    lateral: bool = field(doc="multiply the driving term by the lateral factor")
    steering_rate: float = field(doc="penalty per unit of |Δsteering| a step (0: off)", ge=0.0)
    success: float = field(doc="terminal reward on success")
    out_of_road: float = field(doc="terminal reward when leaving the road")
    crash_vehicle: float = field(doc="terminal reward on a crash with a vehicle")
    crash_object: float = field(doc="terminal reward on a crash with an object")
    success_distance: float = field(doc="success within this distance of the route end [m]",
                                    gt=0.0)


@dataclass(frozen=True)
class EpisodeConfig(Config):
    """Episode length and control rate."""

    max_steps: int = field(doc="steps before a timeout", ge=1)
    max_stall_steps: int = field(doc="time out after this many steps standing still (0 off)",
                                 ge=0)
    policy_hz: float = field(doc="control rate [Hz]", gt=0.0, le=100.0)


@dataclass(frozen=True)
class ScenarioConfig(Config):
    """A whole scenario: map, traffic, objects, ego, sensors, reward and episode settings."""

    name: str = field(doc="scenario name")
    description: str = field(doc="one line for humans")
    map: MapConfig = field(doc="the procedural road")
    traffic: TrafficConfig = field(doc="IDM traffic")
    objects: ObjectConfig = field(doc="static objects")
    spawn_lane: int | Literal["random", "middle"] = field(doc="spawn lane", ge=0)
    ego: EgoConfig = field(doc="the controlled car")
    sensors: SensorConfig = field(doc="sensors")
    reward: RewardConfig = field(doc="reward terms")
    episode: EpisodeConfig = field(doc="episode settings")

    def cross_check(self) -> None:
        """Every block type that can be drawn has a positive weight."""
        for kind in self.map.block_types:
            weight = self.map.block_probabilities.get(kind)
            if weight is None or weight <= 0:
                raise ConfigError(
                    f"scenario {self.name}: map.block_probabilities.{kind} is {weight!r}, "
                    "expected a positive number for every type in map.block_types")


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> ScenarioConfig:
    """Load a scenario by name or path, on top of the defaults in ``msg_configs/sim.yaml``.

    Args:
        name_or_path: ``s1`` .. ``s5``, another file in ``msg_configs/scenarios``, or a path.
        overrides: Optional nested mapping applied last (e.g. ``{"reward": {"lateral": True}}``).

    Raises:
        ConfigError: Naming the file, the field, the bad value and the allowed values.
    """
    path = named_file("scenarios", name_or_path, "scenario")
    data = merge(load_yaml(config_dir() / "sim.yaml"), load_yaml(path))
    if overrides:
        data = merge(data, overrides)
    return from_dict(ScenarioConfig, data, path.name)
