"""IDM traffic along the route's lanes, vectorised over all vehicles.

Vehicles follow their lane through the route with highway-env's ``IDMVehicle`` longitudinal
model (its acceleration limits and exponent; desired speed, time gap and jam distance from the
scenario). As in MetaDrive's trigger mode, each block but the spawn block gets ``density`` of
its 10 m slots filled, and its vehicles stand still until the ego comes within
``trigger_distance`` of the block, or until a driving vehicle comes within ``WAKE_DISTANCE``
behind them; from then on they drive. Waking vehicles in a wave ahead of the traffic keeps
parked vehicles from blocking the road for ever, and starting from rest keeps a queue from
running into them. Vehicles leave cleanly at the end of the map. Leaders are found by sorting
route coordinates per lane, so a step costs O(N log N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from arl_sim_bridge.block_map import BlockMap
from arl_sim_bridge.scenario import ObjectConfig, TrafficConfig

VEHICLE_LENGTH = IDMVehicle.LENGTH
VEHICLE_WIDTH = IDMVehicle.WIDTH
BROKEN_DOWN_SIZE = (4.5, 1.9)
CONE_SIZE = (0.4, 0.4)
WAKE_DISTANCE = 50.0


@dataclass
class Obstacles:
    """Static objects: oriented boxes with the lane they block (for IDM leaders)."""

    centers: np.ndarray    # (M, 2) highway-env frame
    headings: np.ndarray   # (M,)
    lengths: np.ndarray
    widths: np.ndarray
    lane: np.ndarray       # (M,) through-lane index
    route_s: np.ndarray    # (M,) route coordinate on that lane
    kinds: list[str]


class Traffic:
    """State and stepping of all traffic vehicles of one episode.

    Attributes:
        lane: (N,) through-lane index of each vehicle.
        route_s: (N,) route coordinate along that lane [m].
        speed: (N,) [m/s].
        active: (N,) whether the vehicle has been triggered.
        positions, headings: (N, 2), (N,) in highway-env's frame, updated every step.
    """

    def __init__(self, road: BlockMap, config: TrafficConfig, rng: np.random.Generator) -> None:
        self.road, self.config = road, config
        self.target_speed = config.speed_kmh / 3.6
        lanes, coords, triggers = [], [], []
        for block in road.blocks[1:]:  # as in MetaDrive, none on the spawn block
            first, last = road.route.index(block.edges[0]), road.route.index(block.edges[-1])
            slots = [(k, x) for k in range(road.lane_count)
                     for x in np.arange(road.offsets[first, k] + config.slot_spacing / 2,
                                        road.offsets[last + 1, k], config.slot_spacing)]
            count = int(np.floor(config.density * len(slots)))
            for i in np.sort(rng.choice(len(slots), size=count, replace=False)):
                lanes.append(slots[i][0])
                coords.append(slots[i][1])
                triggers.append(road.offsets[first].min())
        self.lane = np.array(lanes, dtype=int)
        self.route_s = np.array(coords, dtype=float)
        self.trigger_s = np.array(triggers, dtype=float) - config.trigger_distance
        self.speed = np.zeros(len(self.lane))
        self.active = np.zeros(len(self.lane), dtype=bool)
        self._update_poses()

    def __len__(self) -> int:
        return len(self.lane)

    def _update_poses(self) -> None:
        self.positions, self.headings = self.road.route_pose(self.lane, self.route_s)

    def step(self, dt: float, ego_progress: float, ego_lanes: np.ndarray,
             ego_route_s: np.ndarray, ego_speed: float, obstacles: Obstacles) -> None:
        """Advance every triggered vehicle by ``dt`` with IDM behind its leader.

        Args:
            dt: Time step [s].
            ego_progress: Route coordinate of the ego, for triggering.
            ego_lanes: Through lanes the ego's body occupies (IDM treats it as a leader there).
            ego_route_s: Route coordinate of the ego on each of ``ego_lanes``.
            ego_speed: Ego speed [m/s].
            obstacles: Static objects, also leaders on their lane.
        """
        if len(self) == 0:
            return
        self.active |= ego_progress >= self.trigger_s
        acc = self._idm(ego_lanes, ego_route_s, ego_speed, obstacles)  # also wakes leaders
        speed = np.where(self.active, np.maximum(self.speed + acc * dt, 0.0), 0.0)
        self.route_s = self.route_s + (self.speed + speed) / 2 * dt
        self.speed = speed
        keep = self.route_s < self.road.total_length[self.lane]
        if not keep.all():
            self.lane, self.route_s = self.lane[keep], self.route_s[keep]
            self.speed, self.active = self.speed[keep], self.active[keep]
            self.trigger_s = self.trigger_s[keep]
        self._update_poses()

    def _idm(self, ego_lanes: np.ndarray, ego_route_s: np.ndarray, ego_speed: float,
             obstacles: Obstacles) -> np.ndarray:
        n = len(self)
        lane = np.concatenate([self.lane, ego_lanes, obstacles.lane])
        s = np.concatenate([self.route_s, ego_route_s, obstacles.route_s])
        v = np.concatenate([self.speed, np.full(len(ego_lanes), ego_speed),
                            np.zeros(len(obstacles.lane))])
        order = np.lexsort((s, lane))
        nxt = np.empty(len(lane), dtype=int)
        nxt[order[:-1]] = order[1:]
        nxt[order[-1]] = order[-1]
        mine = np.arange(n)
        leader = nxt[mine]
        has_leader = (leader != mine) & (lane[leader] == lane[mine])
        # Centre to centre, as highway-env's IDMVehicle measures it (its jam distance includes
        # a car length).
        gap = np.maximum(s[leader] - s[mine], 0.1)
        woken = leader[has_leader & self.active & (gap < WAKE_DISTANCE) & (leader < n)]
        self.active[woken] = True
        comfort = IDMVehicle.COMFORT_ACC_MAX
        free = 1.0 - (self.speed / self.target_speed) ** IDMVehicle.DELTA
        dv = self.speed - v[leader]
        wanted = (self.config.min_gap + self.speed * self.config.time_headway
                  + self.speed * dv / (2 * np.sqrt(comfort * -IDMVehicle.COMFORT_ACC_MIN)))
        interaction = np.where(has_leader, (np.maximum(wanted, 0.0) / gap) ** 2, 0.0)
        return np.clip(comfort * (free - interaction), -IDMVehicle.ACC_MAX, IDMVehicle.ACC_MAX)


def place_obstacles(road: BlockMap, config: ObjectConfig, rng: np.random.Generator) -> Obstacles:
    """Place broken-down cars and cone groups on random through lanes of blocks 1..n."""
    rows: list[tuple[int, float, float, tuple[float, float], str]] = []  # lane, s, lat, size
    for block in road.blocks[1:]:
        first = road.route.index(block.edges[0])
        last = road.route.index(block.edges[-1])
        for kind, probability in (("broken_down", config.broken_down_per_block),
                                  ("cones", config.cones_per_block)):
            if rng.random() >= probability:
                continue
            k = int(rng.integers(road.lane_count))
            s = float(rng.uniform(road.offsets[first, k] + 5, road.offsets[last + 1, k] - 5))
            if kind == "broken_down":
                rows.append((k, s, 0.0, BROKEN_DOWN_SIZE, kind))
            else:  # a triangle of three cones across the lane
                rows += [(k, s + ds, lat, CONE_SIZE, kind)
                         for ds, lat in ((0.0, 0.0), (1.5, -0.8), (1.5, 0.8))]
    lane = np.array([r[0] for r in rows], dtype=int)
    route_s = np.array([r[1] for r in rows], dtype=float)
    centers, headings = road.route_pose(lane, route_s, np.array([r[2] for r in rows]))
    size = np.array([r[3] for r in rows], dtype=float).reshape(-1, 2)
    return Obstacles(centers=centers, headings=headings, lengths=size[:, 0], widths=size[:, 1],
                     lane=lane, route_s=route_s, kinds=[r[4] for r in rows])
