"""What the expert sees of the world: the boxes of other vehicles and objects with their
predicted poses, the route's lanes as corridors around the ego, the gaps ahead and behind in
each, and the junctions that cross traffic is in or due at (:mod:`arl_sim_bridge.expert`
decides from them). Privileged: it reads the simulator's state, not the published topics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arl_sim_bridge.road_map import BlockMap
from arl_sim_bridge.traffic import VEHICLE_LENGTH, VEHICLE_WIDTH
from arl_sim_bridge.world import World

SPACING = 1.0          # distance between corridor samples [m]
BEHIND = 40.0          # corridor length behind the ego, where followers are looked for [m]
FREE_GAP = np.inf      # the gap of an empty lane


def wrap(angle: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Boxes:
    """Other vehicles and static objects near the ego, and where each will be.

    ``future`` (T, N, 2) and ``future_heading`` (T, N) are the constant-velocity predictions at
    the driver's prediction times: route traffic keeps its speed and lateral speed relative to
    its lane (so it follows curves), any other vehicle keeps its velocity, objects stay.
    ``free`` marks the vehicles off the route's lanes (cross traffic).
    """

    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    future: np.ndarray
    future_heading: np.ndarray
    free: np.ndarray

    @staticmethod
    def near(world: World, radius: float, times: np.ndarray) -> Boxes:
        """Every vehicle (:meth:`World.others`) and object within ``radius`` of the ego."""
        xy, heading, speed = world.others()
        road, objects = world.road, world.obstacles
        n_route = len(world.traffic)  # others() lists the route traffic first
        near = np.flatnonzero(((xy - world.ego.position) ** 2).sum(axis=1) < radius ** 2)
        close = ((objects.centers - world.ego.position) ** 2).sum(axis=1) < radius ** 2
        centers, object_headings = objects.centers[close], objects.headings[close]
        route, free = near[near < n_route], near[near >= n_route]
        t = times[:, None]
        # Route traffic: constant speed along its lane (a ramp lane is beside lane K - 1); a
        # vehicle drifting towards its lane's centre (changing lanes) stops there.
        lane = np.minimum(world.traffic.lane[route], road.lane_count - 1)
        shift = (world.traffic.lane[route] - lane) * road.lane_width
        s = world.traffic.route_s[route]
        centre, centre_heading = road.route_pose(lane, s, shift)
        normal = np.column_stack([-np.sin(centre_heading), np.cos(centre_heading)])
        lateral = ((xy[route] - centre) * normal).sum(axis=1)
        slip = wrap(heading[route] - centre_heading)
        along = s + speed[route] * np.cos(slip) * t
        drift = speed[route] * np.sin(slip)
        across = np.where(lateral * drift < 0,
                          np.sign(lateral) * np.maximum(np.abs(lateral) - np.abs(drift) * t, 0.0),
                          lateral + drift * t)
        shape = along.shape
        route_future, route_heading = road.route_pose(np.broadcast_to(lane, shape).ravel(),
                                                      along.ravel(), (shift + across).ravel())
        # Other vehicles: constant velocity; objects: where they are.
        direction = np.column_stack([np.cos(heading[free]), np.sin(heading[free])])
        free_future = xy[free] + speed[free, None] * direction * t[..., None]
        steps, m = len(times), len(centers)
        return Boxes(
            xy=np.vstack([xy[route], xy[free], centers]),
            heading=np.concatenate([heading[route], heading[free], object_headings]),
            speed=np.concatenate([speed[route], speed[free], np.zeros(m)]),
            half_length=np.concatenate([np.full(len(near), VEHICLE_LENGTH / 2),
                                        objects.lengths[close] / 2]),
            half_width=np.concatenate([np.full(len(near), VEHICLE_WIDTH / 2),
                                       objects.widths[close] / 2]),
            future=np.concatenate([route_future.reshape(*shape, 2), free_future,
                                   np.broadcast_to(centers, (steps, m, 2))], axis=1),
            future_heading=np.concatenate([route_heading.reshape(shape),
                                           np.broadcast_to(heading[free], (steps, len(free))),
                                           np.broadcast_to(object_headings, (steps, m))],
                                          axis=1),
            free=np.concatenate([np.zeros(len(route), bool), np.ones(len(free), bool),
                                 np.zeros(m, bool)]))


@dataclass(frozen=True)
class Body:
    """The ego's half extents and the lateral clearance it keeps this step [m]."""

    half_length: float
    half_width: float
    margin: float


@dataclass(frozen=True)
class LaneView:
    """The ego and the boxes seen along one lane's centre line.

    Attributes:
        d: Distances along the lane from the ego's projection, ``-BEHIND`` .. ahead [m].
        xy, heading: Centre line samples at ``d`` (headings unwrapped).
        curvature: The centre line's curvature at ``d`` (> 0 clockwise) [1/m].
        rear, offset, heading_error: The ego's rear axle (which moves along the heading): its
            distance along the lane [m], lateral offset from the centre line [m] and heading
            minus the lane's [rad].
        along, lateral: Every box's centre in the lane's coordinates (from the ego) [m].
        half_along, half_across: Every box's half extents along and across the lane [m].
        speed_along: Every box's speed along the lane [m/s].
    """

    d: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    rear: float
    offset: float
    heading_error: float
    along: np.ndarray
    lateral: np.ndarray
    half_along: np.ndarray
    half_across: np.ndarray
    speed_along: np.ndarray

    @staticmethod
    def of(world: World, lane: int, ahead: float, boxes: Boxes) -> LaneView:
        """Sample ``lane`` (``lane_count``: a ramp lane) around the ego, project ``boxes``."""
        road, ego, edge = world.road, world.ego, world.local.edge
        through = min(lane, road.lane_count - 1)   # a ramp lane runs beside the last one
        shift = (lane - through) * road.lane_width
        s, _ = road.lanes.local(road.through_ids[edge, [through]], ego.position)
        d = np.arange(-BEHIND, ahead + SPACING, SPACING)
        xy, heading = road.route_pose(np.full(len(d), through),
                                      road.offsets[edge, through] + s[0] + d, shift)
        heading = np.unwrap(heading)
        axle = ego.position - ego.LENGTH / 2 * np.array([np.cos(ego.heading),
                                                         np.sin(ego.heading)])
        j = int(np.argmin(((xy - axle) ** 2).sum(axis=1)))
        axle_delta = axle - xy[j]
        nearest = np.argmin(((boxes.xy[:, None, :] - xy[None]) ** 2).sum(axis=2), axis=1) \
            if len(boxes.xy) else np.zeros(0, dtype=int)
        delta = boxes.xy - xy[nearest]
        tangent = np.column_stack([np.cos(heading[nearest]), np.sin(heading[nearest])])
        relative = boxes.heading - heading[nearest]
        cos, sin = np.abs(np.cos(relative)), np.abs(np.sin(relative))
        return LaneView(
            d=d, xy=xy, heading=heading,
            curvature=np.gradient(heading, SPACING),
            rear=float(d[j] + axle_delta @ [np.cos(heading[j]), np.sin(heading[j])]),
            offset=float(axle_delta @ [-np.sin(heading[j]), np.cos(heading[j])]),
            heading_error=float(wrap(ego.heading - heading[j])),
            along=d[nearest] + (delta * tangent).sum(axis=1),
            lateral=delta[:, 1] * tangent[:, 0] - delta[:, 0] * tangent[:, 1],
            half_along=boxes.half_length * cos + boxes.half_width * sin,
            half_across=boxes.half_length * sin + boxes.half_width * cos,
            speed_along=boxes.speed * np.cos(relative))

    def pursuit(self, lookahead: float, lead: float) -> float:
        """Rear-axle path curvature that steers onto the centre line: pure pursuit of the point
        ``lookahead`` ahead in the lane's frame, on top of the line's own curvature ``lead``
        metres ahead of the axle (linearised: ``-2 e / L^2 - 2 e' / L``)."""
        alpha = np.arctan2(-self.offset, lookahead) - self.heading_error
        bend = np.interp(self.rear + lead, self.d, self.curvature)
        return float(bend + 2.0 * np.sin(alpha) / np.hypot(lookahead, self.offset))

    def blocking(self, offset: np.ndarray, body: Body) -> np.ndarray:
        """Boxes that the ego's body overlaps when it drives at ``offset`` (at ``d``).

        The ego's lateral band is taken over the whole stretch where it is beside a box, so a
        box is missed neither while the ego swings in front of it nor behind it.
        """
        reach = self.half_along + body.half_length
        ends = np.stack([np.interp(self.along - reach, self.d, offset),
                         np.interp(self.along + reach, self.d, offset)])
        width = self.half_across + body.half_width + body.margin
        return (self.lateral + width > ends.min(axis=0)) \
            & (self.lateral - width < ends.max(axis=0)) & (self.along < self.d[-1])


@dataclass(frozen=True)
class Gaps:
    """Nearest boxes ahead and behind in a corridor: bumper gaps [m] and speeds along it."""

    ahead: float
    ahead_speed: float
    behind: float
    behind_speed: float

    @staticmethod
    def of(view: LaneView, blocking: np.ndarray, body: Body) -> Gaps:
        """The nearest of the ``blocking`` boxes on each side of the ego."""
        bumper = np.abs(view.along) - view.half_along - body.half_length
        front, back = blocking & (view.along > 0), blocking & (view.along <= 0)
        i = np.flatnonzero(front)[np.argmin(view.along[front])] if front.any() else None
        j = np.flatnonzero(back)[np.argmax(view.along[back])] if back.any() else None
        return Gaps(FREE_GAP if i is None else float(bumper[i]),
                    0.0 if i is None else float(max(view.speed_along[i], 0.0)),
                    FREE_GAP if j is None else float(bumper[j]),
                    0.0 if j is None else float(max(view.speed_along[j], 0.0)))


@dataclass(frozen=True)
class Junctions:
    """The map's junctions: conflict discs and where the route enters and leaves them."""

    center: np.ndarray   # (J, 2)
    radius: np.ndarray   # (J,)
    span: np.ndarray     # (J, K, 2) route coordinates in and out, per through lane

    @staticmethod
    def of(road: BlockMap) -> Junctions:
        junctions = {b: block.junction for b, block in enumerate(road.blocks)
                     if block.junction is not None}
        return Junctions(
            center=np.array([j.center for j in junctions.values()]).reshape(-1, 2),
            radius=np.array([j.radius for j in junctions.values()]),
            span=np.array([road.junction_span(b) for b in junctions]).reshape(
                -1, road.lane_count, 2))

    def busy(self, boxes: Boxes) -> np.ndarray:
        """(J,) whether moving cross traffic is in each junction's disc or predicted there (one
        standing there is the corridor's business: waiting for it could wait for ever)."""
        moving = boxes.free & (boxes.speed > 0.1)
        where = np.concatenate([boxes.xy[moving][None], boxes.future[:, moving]])
        inside = ((where[:, :, None] - self.center[None, None]) ** 2).sum(axis=3) \
            < self.radius ** 2                                                  # (T+1, N, J)
        return inside.any(axis=(0, 1))

    def within(self, lane: int, route_s: float, ahead: float) -> np.ndarray:
        """(J,) whether ``route_s .. route_s + ahead`` on ``lane`` touches each junction."""
        span = self.span[:, lane]
        return (span[:, 0] < route_s + ahead) & (span[:, 1] > route_s)

    def wait_at(self, lane: int, front: float, stopping: float, busy: np.ndarray) -> float:
        """Distance from the ego's front (route coordinate on ``lane``) to the entry of the next
        junction it can still stop for (more than ``stopping`` metres on), if that one is
        ``busy``; else inf."""
        to_entry = self.span[:, lane, 0] - front
        ahead = np.flatnonzero(to_entry > stopping)
        if len(ahead) == 0:
            return np.inf
        j = ahead[np.argmin(to_entry[ahead])]
        return float(to_entry[j]) if busy[j] else np.inf


def meets(xy: np.ndarray, heading: np.ndarray, boxes: Boxes, body: Body) -> np.ndarray:
    """(T, N) whether the ego at poses ``xy`` (T, 2), ``heading`` (T,) overlaps each box's
    predicted pose at the same time (box extents projected on the ego's axes, plus margin)."""
    relative = boxes.future - xy[:, None, :]                                    # (T, N, 2)
    cos, sin = np.cos(heading)[:, None], np.sin(heading)[:, None]
    lon = relative[..., 0] * cos + relative[..., 1] * sin
    lat = relative[..., 1] * cos - relative[..., 0] * sin
    turn = boxes.future_heading - heading[:, None]
    c, s = np.abs(np.cos(turn)), np.abs(np.sin(turn))
    return ((np.abs(lon) < boxes.half_length * c + boxes.half_width * s + body.half_length)
            & (np.abs(lat) < boxes.half_length * s + boxes.half_width * c + body.half_width
               + body.margin))
