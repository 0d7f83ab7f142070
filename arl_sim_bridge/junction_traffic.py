"""Cross traffic at junctions: IDM vehicles on paths of their own that yield at the junction.

Every junction block's crossings (block_map: lane chains from one non-route arm through the
junction to another non-route arm) carry vehicles that never join the route. As the route
traffic does, each junction gets ``density`` of its crossings' 10 m slots filled (outside the
junction itself), and its vehicles stand still until the ego comes within ``trigger_distance``
of the block. They drive with highway-env's IDM behind the vehicle ahead on their path and
leave at its end.

Yielding, in the manner of MetaDrive's IDM traffic (which brakes for whatever is in its path):

- A crossing vehicle stops before its path enters the junction while the ego or a route vehicle
  is inside the junction (its route coordinate within the junction's span) or due there within
  ``GAP_TIME``, unless it is too close to stop comfortably (it is committed and goes).
- Inside, it brakes for the ego when the ego stands in its lane ahead.
- The route traffic yields to crossing vehicles in the junction: :meth:`JunctionTraffic.
  stop_points` gives standing leaders at the junction's mouth on every route lane.

Crossing paths never cut one another (they run side by side or around the ring in different
sections), so crossing vehicles do not yield to one another. The cost of a step is a few dozen
array operations over the crossing vehicles, and nothing while none of them is triggered.

In a world step: ``traffic.step(..., stops=junction_traffic.stop_points())``, then
``junction_traffic.step(dt, ego.position, ego.speed, progress, traffic.lane, traffic.route_s,
traffic.speed)``; crash checks, the lidar and drawing take ``positions`` and ``headings`` of
both (crossing vehicles have ``traffic.VEHICLE_LENGTH`` x ``VEHICLE_WIDTH`` boxes).
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from arl_sim_bridge.road_map import BlockMap, LaneTable
from arl_sim_bridge.scenario import TrafficConfig
from arl_sim_bridge.traffic import VEHICLE_LENGTH, VEHICLE_WIDTH, draw_drivers, idm_acceleration

GAP_TIME = 3.0          # a crossing vehicle waits while someone is due in the area this soon [s]
_STOP_DISTANCE = 1 / (-2 * IDMVehicle.COMFORT_ACC_MIN)  # comfortable stop: speed ** 2 times it
_STATE = ("path", "s", "lane", "speed", "active", "trigger_s", "desired_speed", "time_headway",
          "junction", "mouth_in", "mouth_out", "end")


class JunctionTraffic:
    """State and stepping of the cross traffic of one episode.

    Args:
        road: The map; its junction blocks' crossings are the vehicles' paths.
        config: The scenario's traffic settings (density, slots, IDM, trigger distance).
        rng: Generator for the slots filled and the per-vehicle IDM parameters.

    Attributes:
        path: (N,) index of each vehicle's crossing (junction blocks in map order).
        s: (N,) coordinate along that path [m].
        lane: (N,) the lane of the path it is on (an index into ``lanes``).
        speed: (N,) [m/s].
        active: (N,) whether the vehicle has been triggered.
        desired_speed, time_headway: (N,) each vehicle's IDM parameters.
        positions, headings: (N, 2), (N,) in highway-env's frame, updated every step.
    """

    def __init__(self, road: BlockMap, config: TrafficConfig, rng: np.random.Generator) -> None:
        self.config = config
        junctions = [(b, block.junction) for b, block in enumerate(road.blocks)
                     if block.junction is not None]
        crossings = [(j, c) for j, (_, junction) in enumerate(junctions)
                     for c in junction.crossings]
        # Per junction: conflict area, the side the route leaves by, trigger, stop points.
        self.center = np.array([junction.center for _, junction in junctions]).reshape(-1, 2)
        self.radius = np.array([junction.radius for _, junction in junctions])
        self._watch_radius2 = (self.radius + VEHICLE_LENGTH) ** 2  # the ego near the area
        # (J, K, 2): where the route enters and leaves each junction, per lane.
        self.span = np.array([road.junction_span(b) for b, _ in junctions]
                             ).reshape(-1, road.lane_count, 2)
        trigger = np.array([road.offsets[road.first_edge[b]].min() for b, _ in junctions])
        # Per path and per lane of every path (one table): where lanes start and what follows.
        self.lanes = LaneTable([lane for _, c in crossings for lane in c.lanes])
        counts = np.array([len(c.lanes) for _, c in crossings], dtype=int)
        first = np.cumsum(counts) - counts
        last = first + counts - 1
        starts = np.cumsum(self.lanes.length) - self.lanes.length  # along all paths in a row
        self.lane_start = starts - np.repeat(starts[first], counts)  # along the lane's own path
        self.next_lane = np.arange(len(starts)) + 1
        self.next_lane[last] = last  # a path's last lane has none
        self.lane_end = self.lane_start + self.lanes.length
        self.path_junction = np.array([j for j, _ in crossings], dtype=int)
        self.entry = np.array([c.entry for _, c in crossings], dtype=float)
        self.exit = np.array([c.exit for _, c in crossings], dtype=float)
        self.path_length = self.lane_start[last] + self.lanes.length[last]

        paths, coords = [], []
        for j in range(len(junctions)):
            slots = [(p, x) for p in np.flatnonzero(self.path_junction == j)
                     for x in np.arange(config.slot_spacing / 2, self.path_length[p],
                                        config.slot_spacing)
                     if x + VEHICLE_LENGTH / 2 < self.entry[p]
                     or x - VEHICLE_LENGTH / 2 > self.exit[p]]
            count = int(np.floor(config.density * len(slots)))
            for i in np.sort(rng.choice(len(slots), size=count, replace=False)):
                paths.append(slots[i][0])
                coords.append(slots[i][1])
        n = len(paths)
        self.path = np.array(paths, dtype=int)
        self.s = np.array(coords, dtype=float)
        self.lane = first[self.path]
        # The path's data per vehicle, so that a step indexes nothing by path.
        self.junction = self.path_junction[self.path]
        self.mouth_in, self.mouth_out = self.entry[self.path], self.exit[self.path]
        self.end = self.path_length[self.path]
        self.speed = np.zeros(n)
        self.active = np.zeros(n, dtype=bool)
        self.trigger_s = trigger[self.junction] - config.trigger_distance
        self.desired_speed, self.time_headway = draw_drivers(config, rng, n)
        self._occupied = np.zeros(len(junctions), dtype=bool)  # a crossing vehicle is inside
        self._update_poses()

    def __len__(self) -> int:
        return len(self.path)

    # --- stepping --------------------------------------------------------------------------

    def step(self, dt: float, ego_outline: np.ndarray, ego_speed: float, ego_route_s: float,
             route_lanes: np.ndarray, route_s: np.ndarray, route_speeds: np.ndarray) -> None:
        """Advance every triggered vehicle by ``dt``, yielding as the module describes.

        Args:
            dt: Time step [s].
            ego_outline: (P, 2) points of the ego's body, centre first (e.g. its centre and
                corners), highway-env frame.
            ego_speed: Ego speed [m/s].
            ego_route_s: Route coordinate of the ego (its progress), for triggering and
                yielding.
            route_lanes: (M,) lanes of the route traffic (``Traffic.lane``).
            route_s: (M,) their route coordinates.
            route_speeds: (M,) their speeds [m/s].
        """
        if len(self) == 0:
            return
        self.active |= ego_route_s >= self.trigger_s
        if not self.active.any():
            return
        gap, leader_speed = self._vehicle_ahead()
        # Wait at the mouth while the junction is busy, unless too close to stop comfortably.
        to_mouth = self.mouth_in - self.s
        stopping = to_mouth - self.config.min_gap >= self.speed ** 2 * _STOP_DISTANCE
        wait = (to_mouth > 0) & (to_mouth < gap) & stopping
        if wait.any():
            k = self.span.shape[1]
            wait &= self._busy(np.concatenate([[0], np.minimum(route_lanes, k - 1)]),
                               np.concatenate([[ego_route_s], route_s]),
                               np.concatenate([[ego_speed], route_speeds]))[self.junction]
            gap = np.where(wait, to_mouth, gap)
            leader_speed = np.where(wait, 0.0, leader_speed)
        # On its way through, brake for the ego where it stands in the lane ahead.
        ego_in = ((self.center - ego_outline[0]) ** 2).sum(axis=1) < self._watch_radius2
        watch = np.flatnonzero(ego_in[self.junction] & ~stopping & (self.s < self.mouth_out))
        if len(watch):
            ego_gap = np.min([self._gap_to(point, watch) for point in ego_outline], axis=0)
            blocked = ego_gap < gap[watch]
            gap[watch] = np.where(blocked, ego_gap, gap[watch])
            leader_speed[watch] = np.where(blocked, 0.0, leader_speed[watch])  # it may cross
        acc = idm_acceleration(self.speed, self.desired_speed, self.time_headway,
                               self.config.min_gap, gap, leader_speed)
        speed = np.where(self.active, np.maximum(self.speed + acc * dt, 0.0), 0.0)
        self.s = self.s + (self.speed + speed) / 2 * dt
        self.speed = speed
        keep = self.s < self.end
        if not keep.all():
            for name in _STATE:
                setattr(self, name, getattr(self, name)[keep])
        self._update_poses()
        half = VEHICLE_LENGTH / 2
        self._occupied[:] = False
        self._occupied[self.junction[(self.s + half > self.mouth_in)
                                     & (self.s - half < self.mouth_out)]] = True

    def _vehicle_ahead(self) -> tuple[np.ndarray, np.ndarray]:
        """Gap to and speed of the vehicle ahead on the same path (``inf`` and 0 if none).

        Vehicles are kept in (path, s) order: they are placed so, nobody overtakes on a path,
        and leaving keeps the order. So a vehicle's leader is the next one, if on its path.
        """
        gap, speed = np.full(len(self), np.inf), np.zeros(len(self))
        same = self.path[1:] == self.path[:-1]
        gap[:-1] = np.where(same, self.s[1:] - self.s[:-1], np.inf)
        speed[:-1] = np.where(same, self.speed[1:], 0.0)
        return gap, speed

    def _busy(self, lanes: np.ndarray, route_s: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """(J,) whether any road user on the route is in a junction or due there soon.

        Measured along the route, so a road user that passes close to a junction without
        taking it (a curve beside it, say) never holds its cross traffic up.
        """
        half = VEHICLE_LENGTH / 2
        start, end = self.span[:, lanes, 0], self.span[:, lanes, 1]           # (J, M)
        inside = (route_s + half >= start) & (route_s - half <= end)
        due = (route_s < start) & (start - route_s - half <= GAP_TIME * speeds)
        return (inside | due).any(axis=1)

    def _gap_to(self, point: np.ndarray, vehicles: np.ndarray) -> np.ndarray:
        """Distance along their path from ``vehicles`` to ``point`` where it lies in their lane
        or the next one (where their body would pass over it), else ``inf``."""
        lane = self.lane[vehicles]
        ids = np.concatenate([lane, self.next_lane[lane]])
        s, lat = self.lanes.local(ids, point)
        along = s + self.lane_start[ids] - np.tile(self.s[vehicles], 2)
        real = np.concatenate([np.ones(len(lane), dtype=bool), ids[len(lane):] != lane])
        over = np.abs(lat) < VEHICLE_WIDTH / 2 + 0.3
        seen = real & (s >= 0) & (s <= self.lanes.length[ids]) & over & (along > 0)
        return np.where(seen, along, np.inf).reshape(2, -1).min(axis=0)

    def _update_poses(self) -> None:
        while (on := self.s >= self.lane_end[self.lane]).any():  # onto the path's next lane
            self.lane = np.where(on, self.next_lane[self.lane], self.lane)
        self.positions, self.headings = self.lanes.pose(self.lane,
                                                        self.s - self.lane_start[self.lane])

    def stop_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Standing leaders ``(lane, route_s)`` for the route traffic, for the current state.

        While a crossing vehicle's body is in a junction (as of the last step), every route
        lane gets a standing leader at the mouth where the route enters that junction
        (``Traffic.step``'s ``stops``); a route vehicle already past it drives on.
        """
        route_s = self.span[self._occupied, :, 0]
        return np.tile(np.arange(route_s.shape[1]), len(route_s)), route_s.ravel()
