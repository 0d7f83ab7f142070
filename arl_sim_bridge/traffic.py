"""IDM traffic with MOBIL lane changes along the route's lanes, vectorised over all vehicles.

Vehicles follow their lane through the route with highway-env's ``IDMVehicle`` longitudinal
model (its acceleration limits and exponent; jam distance from the scenario) and change lanes
with MOBIL, as highway-env's ``IDMVehicle`` and MetaDrive's IDM policy do. Each vehicle draws its
own desired speed and time gap around the scenario's means, so vehicles side by side drift
apart instead of driving as a wall. As in MetaDrive's trigger mode, each block but the spawn
block gets ``density`` of its 10 m slots filled, and its vehicles stand still until the ego
comes within ``trigger_distance`` of the block, or until a driving vehicle comes within
``WAKE_DISTANCE`` behind them; from then on they drive. MOBIL runs only for vehicles within
``mobil_radius`` of the ego, the part of the road that matters. Ramp lanes carry traffic too:
vehicles on an in-ramp's acceleration lane merge before it ends (its end is a standing leader),
and vehicles on an out-ramp's deceleration lane leave by the side road.

Every vehicle is a lane index (``0 .. K - 1`` through lanes; ``K`` is a ramp lane, which runs
beside lane ``K - 1`` and shares its route coordinate), a route coordinate and a lateral offset
from its lane's centre (non-zero during a lane change). Leaders and followers are found by one
sort of every road user per lane (vehicles, the ego, objects, lane ends), so a step costs
O(N log N).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from arl_sim_bridge.road_map import BlockMap
from arl_sim_bridge.scenario import ObjectConfig, TrafficConfig

VEHICLE_LENGTH = IDMVehicle.LENGTH
VEHICLE_WIDTH = IDMVehicle.WIDTH
BROKEN_DOWN_SIZE = (4.5, 1.9)
CONE_SIZE = (0.4, 0.4)
WAKE_DISTANCE = 50.0
CHANGE_CLEARANCE = VEHICLE_LENGTH + 1.0  # a lane change needs this much room, centre to centre
MAX_CHANGE_ANGLE = np.deg2rad(15.0)      # a lane change heads at most this far off the lane
CRAWL = 0.5                              # sideways speed of a lane change at a standstill [m/s]
_LANE_KEY = 1e7                          # sort key: lane * _LANE_KEY + route coordinate
EGO, STATIC = -1, -2                     # owners of road-user entries that are not traffic


def idm_acceleration(speed: np.ndarray, desired_speed: np.ndarray, time_headway: np.ndarray,
                     min_gap: float, gap: np.ndarray, leader_speed: np.ndarray) -> np.ndarray:
    """highway-env's IDM acceleration; ``gap`` is centre to centre, ``inf`` without a leader."""
    comfort, braking = IDMVehicle.COMFORT_ACC_MAX, -IDMVehicle.COMFORT_ACC_MIN
    free = 1.0 - (speed / desired_speed) ** IDMVehicle.DELTA
    wanted = (min_gap + speed * time_headway
              + speed * (speed - leader_speed) / (2 * np.sqrt(comfort * braking)))
    interaction = (np.maximum(wanted, 0.0) / np.maximum(gap, 0.1)) ** 2
    acc = comfort * (free - interaction)  # never above comfort, so only the floor binds
    return np.maximum(acc, -IDMVehicle.ACC_MAX)


def draw_drivers(config: TrafficConfig, rng: np.random.Generator, n: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Each of ``n`` vehicles' desired speed [m/s] and time gap [s], around the means."""
    speed = config.speed_kmh / 3.6 * (1 + config.speed_spread * rng.uniform(-1, 1, n))
    return speed, config.time_headway * (1 + config.headway_spread * rng.uniform(-1, 1, n))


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


@dataclass(frozen=True)
class RoadUsers:
    """Everyone on the lanes, sorted by lane then route coordinate (one entry per lane used)."""

    key: np.ndarray     # lane * _LANE_KEY + route_s, ascending
    s: np.ndarray
    speed: np.ndarray
    owner: np.ndarray   # traffic index, EGO or STATIC

    def around(self, lane: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the first user ahead of and the last user behind ``s`` on ``lane``.

        -1 where there is none. A user exactly at ``s`` counts as neither.
        """
        query = lane * _LANE_KEY + s
        ahead = np.searchsorted(self.key, query, side="right")
        behind = np.searchsorted(self.key, query, side="left") - 1
        n = len(self.key)
        ahead_ok = (ahead < n) & (self.key[np.minimum(ahead, n - 1)] < (lane + 1) * _LANE_KEY)
        behind_ok = (behind >= 0) & (self.key[np.maximum(behind, 0)] >= lane * _LANE_KEY)
        return np.where(ahead_ok, ahead, -1), np.where(behind_ok, behind, -1)


class Traffic:
    """State and stepping of all traffic vehicles of one episode.

    Attributes:
        lane: (N,) lane index of each vehicle (``K`` on a ramp lane).
        route_s: (N,) route coordinate along lane ``min(lane, K - 1)`` [m].
        lateral: (N,) offset from the lane centre, > 0 right (highway-env) [m].
        speed: (N,) [m/s].
        active: (N,) whether the vehicle has been triggered.
        desired_speed, time_headway: (N,) each vehicle's IDM parameters.
        ids: (N,) a number per vehicle that stays with it for the episode.
        positions, headings: (N, 2), (N,) in highway-env's frame, updated every step.
    """

    def __init__(self, road: BlockMap, config: TrafficConfig, rng: np.random.Generator) -> None:
        self.road, self.config = road, config
        k = road.lane_count
        # Ramp lanes: (start, end) on lane K - 1's coordinate, and whether the lane ends there.
        ramps = [(road.offsets[e, k - 1], road.offsets[e + 1, k - 1],
                  road.blocks[edge.block].kind == "InRamp")
                 for e, edge in enumerate(road.route) if len(edge.lanes) > k]
        self.ramp_start = np.array([r[0] for r in ramps], dtype=float)
        self.ramp_end = np.array([r[1] for r in ramps], dtype=float)
        self.ramp_merges = np.array([r[2] for r in ramps], dtype=bool)
        # (J, K, 2): where the route crosses each junction, per lane (no lane changes there).
        self.junctions = np.array([road.junction_span(b) for b, block in enumerate(road.blocks)
                                   if block.junction is not None]).reshape(-1, k, 2)
        lanes, coords, triggers = [], [], []
        for b, block in enumerate(road.blocks[1:], start=1):  # none on the spawn block
            first, last = road.route.index(block.edges[0]), road.route.index(block.edges[-1])
            # As in MetaDrive, none inside a junction either.
            inside = road.junction_span(b) if block.junction is not None else np.zeros((k, 2))
            slots = [(lane, x) for lane in range(k)
                     for x in np.arange(road.offsets[first, lane] + config.slot_spacing / 2,
                                        road.offsets[last + 1, lane], config.slot_spacing)
                     if not inside[lane, 0] <= x < inside[lane, 1]]
            count = int(np.floor(config.density * len(slots)))
            ramp_slots = [(k, x) for start, end in zip(self.ramp_start, self.ramp_end, strict=True)
                          if road.offsets[first, k - 1] <= start < road.offsets[last + 1, k - 1]
                          for x in np.arange(start + config.slot_spacing / 2, end - 5.0,
                                             config.slot_spacing)]
            ramp_count = int(np.floor(config.ramp_density * len(ramp_slots)))
            for pool, n in ((slots, count), (ramp_slots, ramp_count)):
                for i in np.sort(rng.choice(len(pool), size=n, replace=False)):
                    lanes.append(pool[i][0])
                    coords.append(pool[i][1])
                    triggers.append(road.offsets[first].min())
        n = len(lanes)
        desired_speed, time_headway = draw_drivers(config, rng, n)
        self.place(np.array(lanes, dtype=int), np.array(coords, dtype=float),
                   speed=np.zeros(n), active=np.zeros(n, dtype=bool),
                   trigger_s=np.array(triggers, dtype=float) - config.trigger_distance,
                   desired_speed=desired_speed, time_headway=time_headway)

    def place(self, lane: np.ndarray, route_s: np.ndarray, *, speed: np.ndarray,
              active: np.ndarray, trigger_s: np.ndarray, desired_speed: np.ndarray | float,
              time_headway: np.ndarray | float) -> None:
        """Set every vehicle's state at once (vehicles start centred in their lane)."""
        n = len(lane)
        self.lane, self.route_s = np.asarray(lane, dtype=int), np.asarray(route_s, dtype=float)
        self.speed, self.active = np.asarray(speed, dtype=float), np.asarray(active, dtype=bool)
        self.trigger_s = np.asarray(trigger_s, dtype=float)
        self.desired_speed = np.broadcast_to(desired_speed, (n,)).astype(float)
        self.time_headway = np.broadcast_to(time_headway, (n,)).astype(float)
        self.lateral = np.zeros(n)
        self.change_dir = np.zeros(n, dtype=int)  # direction of a lane change under way
        self.since_decision = 0.0                 # MOBIL decides once a lane_change_interval
        self.ids = np.arange(n)
        self._update_poses()

    def __len__(self) -> int:
        return len(self.lane)

    def _update_poses(self) -> None:
        k, width = self.road.lane_count, self.road.lane_width
        ramp = self.lane >= k
        self.positions, headings = self.road.route_pose(np.minimum(self.lane, k - 1),
                                                        self.route_s,
                                                        self.lateral + ramp * width)
        swing = np.arctan2(self._lateral_rate(), self.speed)
        self.headings = headings + np.clip(swing, -MAX_CHANGE_ANGLE, MAX_CHANGE_ANGLE)

    # --- road users ------------------------------------------------------------------------

    def occupied_lanes(self) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle index and lane of every lane a vehicle's body overlaps (mid-change: two)."""
        reach = (self.road.lane_width - VEHICLE_WIDTH) / 2
        n = np.arange(len(self))
        over = np.abs(self.lateral) > reach
        other = self.lane[over] + np.sign(self.lateral[over]).astype(int)
        return np.concatenate([n, n[over]]), np.concatenate([self.lane, other])

    def _road_users(self, ego_lanes: np.ndarray, ego_route_s: np.ndarray, ego_speed: float,
                    stops: tuple[np.ndarray, np.ndarray]) -> tuple[RoadUsers, np.ndarray]:
        """Everyone sorted per lane, and where each vehicle's own entries went in that order."""
        owner, lane = self.occupied_lanes()
        k = self.road.lane_count
        # A lane change on a curve keeps the arc fraction, so both coordinates agree.
        s = self._coordinate_on(lane, owner)
        ends = self.ramp_end[self.ramp_merges]
        lane = np.concatenate([lane, ego_lanes, stops[0], np.full(len(ends), k)])
        s = np.concatenate([s, ego_route_s, stops[1], ends])
        speed = np.concatenate([self.speed[owner], np.full(len(ego_lanes), ego_speed),
                                np.zeros(len(stops[0]) + len(ends))])
        owner = np.concatenate([owner, np.full(len(ego_lanes), EGO),
                                np.full(len(stops[0]) + len(ends), STATIC)])
        order = np.argsort(lane * _LANE_KEY + s, kind="stable")
        users = RoadUsers(key=(lane * _LANE_KEY + s)[order], s=s[order], speed=speed[order],
                          owner=owner[order])
        position = np.empty(len(order), dtype=int)
        position[order] = np.arange(len(order))
        return users, position[:len(lane) - len(ego_lanes) - len(stops[0]) - len(ends)]

    def _coordinate_on(self, lane: np.ndarray, vehicle: np.ndarray) -> np.ndarray:
        """Route coordinate of ``vehicle`` measured along ``lane`` (same edge, same fraction)."""
        road, k = self.road, self.road.lane_count
        own = np.minimum(self.lane[vehicle], k - 1)
        target = np.minimum(lane, k - 1)
        s = self.route_s[vehicle]
        if not (own != target).any():
            return s
        offsets = road.offsets
        edge = np.clip((s[None, :] >= offsets[1:, own]).sum(axis=0), 0, len(road.route) - 1)
        start, length = offsets[edge, own], offsets[edge + 1, own] - offsets[edge, own]
        fraction = (s - start) / length
        return offsets[edge, target] + fraction * (offsets[edge + 1, target]
                                                   - offsets[edge, target])

    # --- stepping --------------------------------------------------------------------------

    def step(self, dt: float, ego_progress: float, ego_lanes: np.ndarray,
             ego_route_s: np.ndarray, ego_speed: float, obstacles: Obstacles,
             stops: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Advance every triggered vehicle by ``dt``: MOBIL near the ego, IDM for all.

        Args:
            dt: Time step [s].
            ego_progress: Route coordinate of the ego, for triggering and MOBIL's radius.
            ego_lanes: Lanes the ego's body occupies (a leader and follower there).
            ego_route_s: Route coordinate of the ego on each of ``ego_lanes``.
            ego_speed: Ego speed [m/s].
            obstacles: Static objects, standing leaders on their lane.
            stops: Extra standing leaders ``(lanes, route_s)``, e.g. a junction in use.
        """
        if len(self) == 0:
            return
        stops = (np.concatenate([obstacles.lane, stops[0]]) if stops else obstacles.lane,
                 np.concatenate([obstacles.route_s, stops[1]]) if stops else obstacles.route_s)
        self.active |= ego_progress >= self.trigger_s
        users, mine = self._road_users(ego_lanes, ego_route_s, ego_speed, stops)
        acc = self._follow(users, mine)  # also wakes leaders
        self.since_decision += dt
        due = self.since_decision >= self.config.lane_change_interval - 1e-9
        if self.config.lane_change and due:
            self.since_decision = 0.0
            self._mobil(users, mine, acc, ego_progress)
        self._move_laterally(dt)
        speed = np.where(self.active, np.maximum(self.speed + acc * dt, 0.0), 0.0)
        self.route_s = self.route_s + (self.speed + speed) / 2 * dt
        self.speed = speed
        k = self.road.lane_count
        on_route = self.route_s < self.road.total_length[np.minimum(self.lane, k - 1)]
        self._remove(~on_route | ((self.lane >= k) & ~self._on_ramp()))
        self._update_poses()

    def _on_ramp(self) -> np.ndarray:
        """Whether each vehicle's coordinate lies on a ramp lane (which ends at ramp_end)."""
        inside = ((self.route_s[:, None] >= self.ramp_start[None, :] - 1.0)
                  & (self.route_s[:, None] < self.ramp_end[None, :]))
        return cast(np.ndarray, inside.any(axis=1))  # along an axis of a 2-D array: an array

    def _remove(self, gone: np.ndarray) -> None:
        if not gone.any():
            return
        keep = ~gone
        for name in ("lane", "route_s", "lateral", "speed", "active", "trigger_s",
                     "desired_speed", "time_headway", "change_dir", "ids"):
            setattr(self, name, getattr(self, name)[keep])

    def _idm(self, vehicle: np.ndarray, speed: np.ndarray, gap: np.ndarray,
             leader_speed: np.ndarray, has_leader: np.ndarray) -> np.ndarray:
        """IDM acceleration of ``vehicle`` (traffic indices) at ``speed`` behind a leader."""
        return idm_acceleration(speed, self.desired_speed[vehicle], self.time_headway[vehicle],
                                self.config.min_gap, np.where(has_leader, gap, np.inf),
                                leader_speed)

    def _ahead(self, users: RoadUsers, entry: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gap to, speed of and presence of the user right ahead of each entry (same lane)."""
        nxt = np.minimum(entry + 1, len(users.key) - 1)
        lane_end = (np.floor(users.key[entry] / _LANE_KEY) + 1) * _LANE_KEY
        has = (entry + 1 < len(users.key)) & (users.key[nxt] < lane_end)
        # Centre to centre, as highway-env's IDMVehicle measures it (its jam distance includes
        # a car length).
        return users.s[nxt] - users.s[entry], users.speed[nxt], has

    def _follow(self, users: RoadUsers, mine: np.ndarray) -> np.ndarray:
        """IDM behind the leader on every lane a vehicle occupies (the lowest one wins)."""
        owner = users.owner[mine]
        gap, leader_speed, has = self._ahead(users, mine)
        leader = users.owner[np.minimum(mine + 1, len(users.key) - 1)]
        woken = leader[has & self.active[owner] & (gap < WAKE_DISTANCE) & (leader >= 0)]
        self.active[woken] = True
        acc = np.full(len(self), np.inf)
        np.minimum.at(acc, owner, self._idm(owner, self.speed[owner], gap, leader_speed, has))
        return acc

    def _mobil(self, users: RoadUsers, mine: np.ndarray, acc: np.ndarray,
               ego_progress: float) -> None:
        """Start MOBIL lane changes (highway-env's rule) for settled vehicles near the ego.

        Not in a junction, nor just before one.

        Every vehicle near the ego decides on the same tick, once a ``lane_change_interval``
        (highway-env's ``LANE_CHANGE_DELAY``, which it keeps per vehicle).
        """
        config, k = self.config, self.road.lane_count
        span = self.junctions[:, np.minimum(self.lane, k - 1)]        # (J, N, 2)
        in_junction = ((self.route_s >= span[..., 0] - CHANGE_CLEARANCE)
                       & (self.route_s < span[..., 1])).any(axis=0)
        ready = (self.active & (self.change_dir == 0) & ~in_junction
                 & (np.abs(self.route_s - ego_progress) < config.mobil_radius))
        candidates = np.flatnonzero(ready)
        if len(candidates) == 0:
            return
        own_entry = mine[candidates]  # the first len(self) entries are each vehicle's own lane
        best_gain = np.full(len(candidates), -np.inf)
        best_dir = np.zeros(len(candidates), dtype=int)
        _, old_follower = users.around(self.lane[candidates], users.s[own_entry])
        for direction in (-1, 1):
            target = self.lane[candidates] + direction
            # Never onto a ramp lane (it ends or leaves the route), never off the road.
            valid = (target >= 0) & (target < k)
            target = np.clip(target, 0, k - 1)
            s = self._coordinate_on(target, candidates)
            ahead, behind = users.around(target, s)
            gap_ahead = np.where(ahead >= 0, users.s[ahead] - s, np.inf)
            gap_behind = np.where(behind >= 0, s - users.s[behind], np.inf)
            valid &= (gap_ahead > CHANGE_CLEARANCE) & (gap_behind > CHANGE_CLEARANCE)
            v = self.speed[candidates]
            lead_speed = np.where(ahead >= 0, users.speed[ahead], 0.0)
            mine_new = self._idm(candidates, v, gap_ahead, lead_speed, ahead >= 0)
            # The new follower (traffic or the ego, which MOBIL sees as a vehicle) must not be
            # made to brake harder than the safe limit.
            follower = np.where(behind >= 0, users.owner[behind], STATIC)
            moving = follower >= EGO
            # The ego is judged with the candidate's own IDM parameters.
            as_idm = np.where(follower >= 0, follower, candidates)
            f_speed = np.where(behind >= 0, users.speed[behind], 0.0)
            f_new = self._idm(as_idm, f_speed, gap_behind, v, np.ones_like(valid))
            f_old = self._idm(as_idm, f_speed, gap_behind + gap_ahead, lead_speed, ahead >= 0)
            valid &= ~moving | (f_new >= -config.lane_change_max_braking)
            gain = mine_new - acc[candidates]
            if config.politeness > 0:
                gain += config.politeness * (np.where(moving, f_new - f_old, 0.0)
                                             + self._old_follower_gain(users, old_follower,
                                                                       own_entry))
            better = valid & (gain > config.lane_change_min_gain) & (gain > best_gain)
            best_gain = np.where(better, gain, best_gain)
            best_dir = np.where(better, direction, best_dir)
        go = best_dir != 0
        vehicles, direction = candidates[go], best_dir[go]
        if len(vehicles) == 0:
            return
        self.route_s[vehicles] = self._coordinate_on(self.lane[vehicles] + direction, vehicles)
        self.lane[vehicles] += direction
        self.lateral[vehicles] = -direction * self.road.lane_width
        self.change_dir[vehicles] = direction

    def _old_follower_gain(self, users: RoadUsers, follower: np.ndarray, own: np.ndarray
                           ) -> np.ndarray:
        """Acceleration gained by the follower a vehicle leaves behind (MOBIL's politeness)."""
        is_vehicle = (follower >= 0) & (users.owner[np.maximum(follower, 0)] >= 0)
        who = np.where(is_vehicle, users.owner[np.maximum(follower, 0)], 0)
        f_speed = users.speed[np.maximum(follower, 0)]
        gap_me = users.s[own] - users.s[np.maximum(follower, 0)]
        gap_next, next_speed, has_next = self._ahead(users, own)
        before = self._idm(who, f_speed, gap_me, users.speed[own], np.ones(len(own), bool))
        after = self._idm(who, f_speed, gap_me + gap_next, next_speed, has_next)
        return np.where(is_vehicle, after - before, 0.0)

    def _lateral_rate(self) -> np.ndarray:
        """Sideways speed of each vehicle [m/s]: one lane per ``lane_change_duration``, slower
        where that would head more than ``MAX_CHANGE_ANGLE`` off the lane, and at least
        ``CRAWL`` (a car that stopped mid-change edges over; its box turns no further)."""
        rate = np.minimum(self.road.lane_width / self.config.lane_change_duration,
                          np.maximum(self.speed * np.tan(MAX_CHANGE_ANGLE), CRAWL))
        return self.change_dir * rate

    def _move_laterally(self, dt: float) -> None:
        """Move changing vehicles towards their new lane's centre."""
        changing = self.change_dir != 0
        if not changing.any():
            return
        lateral = self.lateral + self._lateral_rate() * dt
        done = changing & (np.sign(lateral) == self.change_dir)
        self.lateral = np.where(done, 0.0, np.where(changing, lateral, self.lateral))
        self.change_dir = np.where(done, 0, self.change_dir)


def place_obstacles(road: BlockMap, config: ObjectConfig, rng: np.random.Generator) -> Obstacles:
    """Place broken-down cars and cone groups on a random through lane of blocks 1..n.

    Not in junction blocks; both of a block's objects block the same lane, so another lane
    stays open.
    """
    rows: list[tuple[int, float, float, tuple[float, float], str]] = []  # lane, s, lat, size
    for block in road.blocks[1:]:
        if block.junction is not None:
            continue
        first = road.route.index(block.edges[0])
        last = road.route.index(block.edges[-1])
        k = None  # the block's lane, drawn with its first object
        for kind, probability in (("broken_down", config.broken_down_per_block),
                                  ("cones", config.cones_per_block)):
            if rng.random() >= probability:
                continue
            k = int(rng.integers(road.lane_count)) if k is None else k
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
