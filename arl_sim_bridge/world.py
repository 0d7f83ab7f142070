"""One episode's simulation: map, ego, traffic, objects, sensors, reward and termination.

The world lives in highway-env's frame (y down). :meth:`World.frame` converts what it publishes
to REP 103 (x forward, y left, counter-clockwise yaw) with :func:`to_rep103`, the one place
where the frames meet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from arl_planner.contract.frame import Frame, Odometry, Scan
from arl_sim_bridge.block_map import generate_map
from arl_sim_bridge.geometry import box_corners, boxes_overlap, ray_box_ranges
from arl_sim_bridge.junction_traffic import JunctionTraffic
from arl_sim_bridge.reward import RewardTerms, step_reward
from arl_sim_bridge.road_map import BlockMap
from arl_sim_bridge.scenario import ScenarioConfig, SensorConfig
from arl_sim_bridge.traffic import VEHICLE_LENGTH, VEHICLE_WIDTH, Traffic, place_obstacles

SPAWN_S = 5.0           # spawn this far into the first block [m]
LOCALISE_WINDOW = 2     # route edges searched on each side of the current one
STALL_SPEED = 0.5       # below this the ego counts as standing still [m/s]


def to_rep103(xy: np.ndarray, yaw: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Convert highway-env positions (y down) and headings (clockwise) to REP 103."""
    xy = np.asarray(xy, dtype=float)
    return xy * np.array([1.0, -1.0]), -np.asarray(yaw, dtype=float)


def _scan(angle_min: float, increment: float, range_max: float, ranges: np.ndarray) -> Scan:
    """A scan at LaserScan's float32 precision, so a frame survives its messages exactly."""
    f32 = np.float32
    return Scan(angle_min=float(f32(angle_min)), angle_increment=float(f32(increment)),
                range_max=float(f32(range_max)),
                ranges=np.asarray(ranges, dtype=f32).astype(float))


class EgoVehicle(Vehicle):
    """highway-env's kinematic bicycle with the scenario's size and speed limits, no reverse."""

    speed: float  # set by highway-env's Vehicle (untyped); declared for the type checker

    def __init__(self, position: np.ndarray, heading: float, *, length: float, width: float,
                 max_speed: float) -> None:
        super().__init__(None, position, heading, 0.0)
        self.LENGTH, self.WIDTH = length, width
        self.MAX_SPEED, self.MIN_SPEED = max_speed, 0.0

    def step(self, dt: float) -> None:
        """Integrate ``dt`` and keep the speed in ``[0, MAX_SPEED]`` (braking never reverses)."""
        super().step(dt)
        self.speed = min(max(self.speed, 0.0), self.MAX_SPEED)


@dataclass(frozen=True)
class Localisation:
    """Where the ego is on the route."""

    edge: int            # route edge index
    lane: int            # lane index on that edge (0 leftmost; may be a ramp lane)
    lane_id: int         # index into the map's LaneTable
    s: float             # longitudinal coordinate on the lane [m]
    lateral: float       # highway-env lateral offset from the lane centre (> 0 right) [m]
    left_border: float   # distance from the ego's centre to the road's left border [m]
    right_border: float  # ... and to its right border [m]
    route_s: float       # route coordinate on through lane min(lane, K - 1) [m]


@dataclass(frozen=True)
class StepResult:
    """What one control step produced."""

    reward: RewardTerms
    outcome: str | None      # a terminal or truncating outcome, else None
    terminated: bool
    truncated: bool


class World:
    """A scenario episode on one map seed, stepped at the policy rate.

    Args:
        scenario: The scenario configuration.
        map_seed: Seed of the road (maps depend only on it).
        rng: Generator for the episode's spawn lane, traffic and objects.
    """

    def __init__(self, scenario: ScenarioConfig, map_seed: int, rng: np.random.Generator) -> None:
        self.scenario = scenario
        self.road: BlockMap = generate_map(scenario.map, map_seed)
        self.dt = 1.0 / scenario.episode.policy_hz
        self.max_speed = scenario.ego.max_speed_kmh / 3.6
        self.spawn_lane = self._spawn_lane(rng)
        position, heading = self.road.spawn_pose(self.spawn_lane, SPAWN_S)
        ego = scenario.ego
        self.ego = EgoVehicle(position, heading, length=ego.length, width=ego.width,
                              max_speed=self.max_speed)
        self.traffic = Traffic(self.road, scenario.traffic, rng)
        self.obstacles = place_obstacles(self.road, scenario.objects, rng)
        self.crossing = JunctionTraffic(self.road, scenario.traffic, rng)
        self.steps = 0
        self.stalled = 0  # consecutive steps below STALL_SPEED
        self.command = np.zeros(2)
        self.yaw_rate = 0.0
        spawned = self._localise(0)
        if spawned is None:
            raise RuntimeError(f"map {map_seed}: the spawn point is on no lane")
        self.local: Localisation = spawned
        self.outcome: str | None = None
        self._checkpoint_cache: tuple[int, np.ndarray] = (-1, np.zeros((4, 3)))

    def _spawn_lane(self, rng: np.random.Generator) -> int:
        choice, n = self.scenario.spawn_lane, self.road.lane_count
        if choice == "random":
            return int(rng.integers(n))
        if choice == "middle":
            return n // 2
        if choice >= n:
            raise ValueError(f"spawn_lane {choice} does not exist on a {n}-lane map "
                             f"(expected 0..{n - 1}, 'random' or 'middle')")
        return int(choice)

    # --- localisation ----------------------------------------------------------------------

    def _localise(self, around: int) -> Localisation | None:
        """Find the ego's lane among the route edges near edge ``around``; None if off all."""
        road = self.road
        lo = max(0, around - LOCALISE_WINDOW)
        hi = min(len(road.route), around + LOCALISE_WINDOW + 1)
        ids = np.concatenate(road.lane_ids[lo:hi])
        s, lat = road.lanes.local(ids, self.ego.position)
        half = road.lanes.width[ids] / 2
        inside_s = (s >= 0) & (s <= road.lanes.length[ids])
        if not inside_s.any():
            return None
        score = np.where(inside_s, np.abs(lat), np.inf)
        best = int(np.argmin(score))
        lane_id = int(ids[best])
        edge = int(road.edge_of_lane[lane_id])
        k = lane_id - int(road.lane_ids[edge][0])
        from_left = k * road.lane_width + lat[best]
        n_lanes = len(road.route[edge].lanes)
        through = min(k, road.lane_count - 1)
        # A ramp lane runs beside the last through lane, so it shares that lane's coordinate.
        route_s = float(road.offsets[edge, through] + s[best])
        return Localisation(edge=edge, lane=k, lane_id=lane_id, s=float(s[best]),
                            lateral=float(lat[best]), left_border=float(from_left + half[best]),
                            right_border=float((n_lanes - 1) * road.lane_width + half[best]
                                               - from_left),
                            route_s=route_s)

    # --- stepping --------------------------------------------------------------------------

    def step(self, action: np.ndarray) -> StepResult:
        """Apply ``[steering, throttle]`` (already validated, in [-1, 1]) for one control step."""
        # Joy axes are float32: the world applies exactly what the message carries.
        previous_steering = float(self.command[0])
        self.command = np.asarray(action, dtype=np.float32).astype(float)
        ego_cfg = self.scenario.ego
        steering, throttle = self.command
        accel = throttle * (ego_cfg.max_acceleration if throttle > 0 else ego_cfg.max_braking)
        # REP 103 steers left for positive values; highway-env's heading turns clockwise.
        self.ego.action = {"steering": -steering * np.deg2rad(ego_cfg.max_steering_deg),
                           "acceleration": accel}
        previous_position, previous_heading = self.ego.position.copy(), self.ego.heading
        substep = self.dt / ego_cfg.physics_substeps
        for _ in range(ego_cfg.physics_substeps):
            self.ego.step(substep)
        self.yaw_rate = -(self.ego.heading - previous_heading) / self.dt
        self.steps += 1
        self.stalled = self.stalled + 1 if self.ego.speed < STALL_SPEED else 0

        local = self._localise(self.local.edge)
        ego_lanes, ego_s = self._ego_on_lanes(local)
        progress_s = (local or self.local).route_s
        self.traffic.step(self.dt, progress_s, ego_lanes, ego_s, self.ego.speed, self.obstacles,
                          stops=self.crossing.stop_points())
        outline = np.vstack([self.ego.position[None],
                             box_corners(self.ego.position[None], headings=[self.ego.heading],
                                         lengths=[self.ego.LENGTH],
                                         widths=[self.ego.WIDTH])[0]])
        self.crossing.step(self.dt, outline, self.ego.speed, progress_s,
                           self.traffic.lane, self.traffic.route_s, self.traffic.speed)
        outcome = self._outcome(local)
        progress, lateral, width = 0.0, 0.0, self.road.lane_width
        if local is not None:
            s_before, _ = self.road.lanes.local(np.array([local.lane_id]), previous_position)
            progress = local.s - float(s_before[0])
            lateral = local.lateral
        # Off the road the last localisation stays, so the final frame still has a route.
        self.local = local or self.local
        terms = step_reward(self.scenario.reward, progress=progress, lateral=lateral,
                            lane_width=width, speed=self.ego.speed, max_speed=self.max_speed,
                            outcome=outcome, steering_change=steering - previous_steering)
        self.outcome = outcome
        truncated = outcome == "timeout"
        return StepResult(terms, outcome, terminated=outcome is not None and not truncated,
                          truncated=truncated)

    def _ego_on_lanes(self, local: Localisation | None) -> tuple[np.ndarray, np.ndarray]:
        """Lanes the ego's body overlaps, with its route coordinate measured on each.

        A lane index of ``K`` is the ramp lane of a ramp edge. On a neighbouring lane the ego's
        coordinate is its projection onto that lane, not its own lane's coordinate: on a curve
        the two differ by the lanes' difference in radius.
        """
        if local is None:
            return np.zeros(0, dtype=int), np.zeros(0)
        road, k = self.road, local.lane
        reach = (road.lane_width - self.ego.WIDTH) / 2
        candidates = [k] + ([k - 1] if local.lateral < -reach else []) \
            + ([k + 1] if local.lateral > reach else [])
        lanes = np.array([x for x in candidates if 0 <= x < len(road.route[local.edge].lanes)],
                         dtype=int)
        s, _ = road.lanes.local(road.lane_ids[local.edge][lanes], self.ego.position)
        through = np.minimum(lanes, road.lane_count - 1)
        return lanes, road.offsets[local.edge, through] + s

    def route_completion(self) -> float:
        """Fraction of the route driven, on the ego's current lane index."""
        k = min(self.local.lane, self.road.lane_count - 1)
        return float(np.clip(self.local.route_s / self.road.total_length[k], 0.0, 1.0))

    def _outcome(self, local: Localisation | None) -> str | None:
        ego = self.ego
        mine = {"heading": ego.heading, "length": ego.LENGTH, "width": ego.WIDTH}
        positions, headings, _ = self.others()
        near = ((positions - ego.position) ** 2).sum(axis=1) < 100.0
        if near.any() and boxes_overlap(ego.position, **mine, centers=positions[near],
                                        headings=headings[near],
                                        lengths=np.full(near.sum(), VEHICLE_LENGTH),
                                        widths=np.full(near.sum(), VEHICLE_WIDTH)).any():
            return "crash_vehicle"
        obs = self.obstacles
        if len(obs.kinds) and boxes_overlap(ego.position, **mine, centers=obs.centers,
                                            headings=obs.headings, lengths=obs.lengths,
                                            widths=obs.widths).any():
            return "crash_object"
        half_width = ego.WIDTH / 2
        off_lanes = local is None or min(local.left_border, local.right_border) < half_width
        if off_lanes and not self._inside_junction(half_width):
            return "out_of_road"
        episode = self.scenario.episode
        timed_out = self.steps >= episode.max_steps or 0 < episode.max_stall_steps <= self.stalled
        if local is None:  # on a junction's open area, off every route lane: no success here
            return "timeout" if timed_out else None
        k = min(local.lane, self.road.lane_count - 1)
        if (local.route_s >= self.road.total_length[k] - self.scenario.reward.success_distance
                and local.lane < self.road.lane_count):
            return "success"
        return "timeout" if timed_out else None

    def _inside_junction(self, margin: float) -> bool:
        """Whether the ego, ``margin`` from its centre, is on a junction's open area.

        In MetaDrive a junction is covered by the lanes of every turn, so it is road all over;
        here its route lanes are the only lanes, and this stands in for the rest: the disc
        inside a 4-way or T junction's mouths, the ring of a roundabout.
        """
        block = self.road.blocks[self.road.route[self.local.edge].block]
        junction = block.junction
        if junction is None:
            return False
        distance = float(np.hypot(*(self.ego.position - junction.center)))
        if block.kind == "Roundabout":
            island = block.params["radius_inner"]
            ring = island + self.road.lane_count * self.road.lane_width
            return island + margin <= distance <= ring - margin
        return distance <= junction.mouth - margin

    # --- publishing ------------------------------------------------------------------------

    def frame(self) -> Frame:
        """The message contents of the current step, in REP 103."""
        ego, sensors = self.ego, self.scenario.sensors
        (x, y), rep103_yaw = to_rep103(ego.position, ego.heading)
        yaw = float(rep103_yaw)
        odom = Odometry(x=float(x), y=float(y), yaw=yaw, speed=float(ego.speed),
                        yaw_rate=float(self.yaw_rate))
        return Frame(stamp_ns=round(self.steps * self.dt * 1e9), odom=odom,
                     lidar=self._lidar(np.array([x, y]), yaw),
                     side=self._side(), centerline=self._centerline(sensors),
                     checkpoints=self._checkpoints(), cmd_applied=self.command.copy())

    def others(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every other vehicle's position (N, 2), heading (N,) and speed (N,), highway-env frame.

        The privileged view (the expert driver's): route traffic first, in ``traffic`` order,
        then the junctions' cross traffic.
        """
        traffic, crossing = self.traffic, self.crossing
        if len(crossing) == 0:
            return traffic.positions, traffic.headings, traffic.speed
        return (np.vstack([traffic.positions, crossing.positions]),
                np.concatenate([traffic.headings, crossing.headings]),
                np.concatenate([traffic.speed, crossing.speed]))

    def boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All vehicles' and objects' boxes (centres, headings, lengths, widths), REP 103."""
        positions, headings, _ = self.others()
        n, obstacles = len(positions), self.obstacles
        centers, headings = to_rep103(np.vstack([positions, obstacles.centers]),
                                      np.concatenate([headings, obstacles.headings]))
        lengths = np.concatenate([np.full(n, VEHICLE_LENGTH), obstacles.lengths])
        widths = np.concatenate([np.full(n, VEHICLE_WIDTH), obstacles.widths])
        return centers, headings, lengths, widths

    def _lidar(self, origin: np.ndarray, yaw: float) -> Scan:
        sensors = self.scenario.sensors
        beams, reach = sensors.lidar_beams, sensors.lidar_range
        centers, headings, lengths, widths = self.boxes()
        near = ((centers - origin) ** 2).sum(axis=1) < (reach + 5.0) ** 2
        increment = 2 * np.pi / beams
        angles = yaw + increment * np.arange(beams)
        ranges = ray_box_ranges(origin, angles=angles, max_range=reach, centers=centers[near],
                                headings=headings[near], lengths=lengths[near],
                                widths=widths[near])
        return _scan(0.0, increment, reach, ranges)

    def _side(self) -> Scan:
        reach = self.scenario.sensors.side_range
        ranges = np.clip([self.local.right_border, self.local.left_border], 0.0, reach)
        return _scan(-np.pi / 2, np.pi, reach, ranges)

    def _centerline(self, sensors: SensorConfig) -> np.ndarray:
        local = self.local
        # The reference lane, continued along the route (a ramp lane ends with its edge).
        chain = [int(self.road.lane_ids[local.edge][local.lane])]
        if local.lane < self.road.lane_count:
            chain += self.road.through_ids[local.edge + 1:, local.lane].tolist()
        lanes = self.road.lanes
        lengths = lanes.length[chain]
        start = local.s
        s = start + np.arange(0.0, sensors.centerline_length + 1e-9, sensors.centerline_spacing)
        ends = np.cumsum(lengths)
        s = s[s <= max(ends[-1], start)]
        which = np.minimum(np.searchsorted(ends, s, side="right"), len(chain) - 1)
        local_s = s - np.concatenate([[0.0], ends])[which]
        ids = np.asarray(chain)[which]
        xy, yaw = to_rep103(*lanes.pose(ids, local_s))
        return np.column_stack([xy, yaw])

    def _checkpoints(self) -> np.ndarray:
        edge = self.local.edge
        if self._checkpoint_cache[0] != edge:  # they change only when the edge does
            self._checkpoint_cache = (edge, self._segment_ends(edge))
        return self._checkpoint_cache[1].copy()

    def _segment_ends(self, edge: int) -> np.ndarray:
        """Start and end poses of the middle line of route edges ``edge`` and ``edge + 1``."""
        road = self.road
        nxt = min(edge + 1, len(road.route) - 1)
        mid = (road.lane_count - 1) / 2 * road.lane_width
        ids = road.through_ids[[edge, edge, nxt, nxt], 0]
        s = np.where([False, True, False, True], road.lanes.length[ids], 0.0)
        xy, yaw = to_rep103(*road.lanes.pose(ids, s, mid))
        return np.column_stack([xy, yaw])
