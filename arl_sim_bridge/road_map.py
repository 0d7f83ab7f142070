"""What a generated block map is (:mod:`arl_sim_bridge.block_map` draws one): its blocks, the
route's edges, its junctions and their crossings, and ``LaneTable``, the lanes' parameters in
arrays so that the hot paths (traffic, localisation, route sampling) evaluate many lanes at
once. Geometry is highway-env's world frame (y down, lane 0 leftmost)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from highway_env.road.road import RoadNetwork

# MetaDrive's block parameter ranges (docs/paper_notes.md; pg_space.py for the junctions).
SAMPLE_SPACING = 3.0               # the most distance between footprint samples [m]
Edge = tuple[AbstractLane, ...]  # lanes side by side, index 0 leftmost


@dataclass(frozen=True)
class RouteEdge:
    """One road segment of the route: a highway-env edge whose lanes run side by side.

    Attributes:
        start: Network node the lanes start at.
        end: Network node the lanes end at.
        lanes: The lanes, index 0 leftmost. Lanes ``0 .. through - 1`` continue into the next
            edge; a lane beyond them is a ramp's acceleration or deceleration lane.
        through: Number of lanes that continue (the map's lane count).
        block: Index of the block the edge belongs to (0 is the spawn block).
    """

    start: str
    end: str
    lanes: Edge
    through: int
    block: int


@dataclass(frozen=True)
class Crossing:
    """A path of cross traffic: from a non-route arm's stub through the junction to another's.

    Attributes:
        lanes: The lane chain, each lane starting where the previous one ends.
        entry: Path coordinate of the mouth where the path enters the junction [m].
        exit: Path coordinate of the mouth where it leaves the junction [m].
    """

    lanes: Edge
    entry: float
    exit: float


@dataclass(frozen=True)
class Junction:
    """What junction traffic needs to know about a 4-way, T or roundabout block.

    Attributes:
        center: (2,) centre of the junction, where the arms' centre lines meet.
        radius: Radius of the conflict area around ``center`` [m].
        heading: The route's heading on its approach arm.
        mouth: Distance from ``center`` to each arm's mouth [m].
        edges: The block's first ``edges`` route edges cross the junction (the rest is the
            exit straight); ``BlockMap.junction_span`` gives their route coordinates.
        crossings: Paths of cross traffic between the non-route arms.
    """

    center: np.ndarray
    radius: float
    heading: float
    mouth: float
    edges: int
    crossings: tuple[Crossing, ...]


@dataclass(frozen=True)
class Block:
    """A placed block: its type, drawn parameters, route edges, side roads and junction."""

    kind: str
    params: dict
    edges: tuple[RouteEdge, ...]
    side_lanes: tuple[AbstractLane, ...]
    junction: Junction | None = None


class LaneTable:
    """Vectorised geometry of a list of highway-env straight and circular lanes."""

    def __init__(self, lanes: list[AbstractLane]) -> None:
        n = len(lanes)
        self.circular = np.array([isinstance(lane, CircularLane) for lane in lanes])
        self.length = np.array([lane.length for lane in lanes], dtype=float)
        self.width = np.array([lane.width for lane in lanes], dtype=float)
        self.start = np.zeros((n, 2))
        self.direction = np.zeros((n, 2))
        self.heading = np.zeros(n)
        self.center = np.zeros((n, 2))
        self.radius = np.ones(n)
        self.phase0 = np.zeros(n)
        self.turn = np.ones(n)  # highway-env's CircularLane.direction: +1 clockwise
        for i, lane in enumerate(lanes):
            if isinstance(lane, CircularLane):
                self.center[i], self.radius[i] = lane.center, lane.radius
                self.phase0[i], self.turn[i] = lane.start_phase, lane.direction
            elif isinstance(lane, StraightLane):
                self.start[i], self.direction[i] = lane.start, lane.direction
                self.heading[i] = lane.heading
            else:
                raise TypeError(f"lane {i} is a {type(lane).__name__}, expected straight or "
                                "circular")
        self.lateral = np.stack([-self.direction[:, 1], self.direction[:, 0]], axis=1)

        # One row per lane, gathered with a single fancy index on the hot paths.
        self._params = np.column_stack([self.start, self.direction, self.center, self.radius,
                                        self.phase0, self.turn, self.heading, self.circular])

    def pose(self, ids: np.ndarray, s: np.ndarray, lat: np.ndarray | float = 0.0
             ) -> tuple[np.ndarray, np.ndarray]:
        """World positions (N, 2) and headings (N,) at ``s``, ``lat`` on lanes ``ids``."""
        p = self._params[ids]
        radius, turn = p[:, 6], p[:, 8]
        phi = turn * s / radius + p[:, 7]
        reach = radius - lat * turn
        circular = p[:, 10] > 0
        x = np.where(circular, p[:, 4] + reach * np.cos(phi),
                     p[:, 0] + s * p[:, 2] - lat * p[:, 3])
        y = np.where(circular, p[:, 5] + reach * np.sin(phi),
                     p[:, 1] + s * p[:, 3] + lat * p[:, 2])
        heading = np.where(circular, phi + turn * (np.pi / 2), p[:, 9])
        return np.column_stack([x, y]), heading

    def local(self, ids: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitudinal and lateral coordinates of one world ``point`` (2,) on lanes ``ids``."""
        delta = point - self.start[ids]
        s_straight = np.einsum("ij,ij->i", delta, self.direction[ids])
        l_straight = np.einsum("ij,ij->i", delta, self.lateral[ids])
        rel = point - self.center[ids]
        phase0, turn, radius = self.phase0[ids], self.turn[ids], self.radius[ids]
        phi = np.arctan2(rel[:, 1], rel[:, 0])
        dphi = (phi - phase0 + np.pi) % (2 * np.pi) - np.pi
        s_arc = turn * dphi * radius
        l_arc = turn * (radius - np.hypot(rel[:, 0], rel[:, 1]))
        circ = self.circular[ids]
        return np.where(circ, s_arc, s_straight), np.where(circ, l_arc, l_straight)


class BlockMap:
    """A generated road: highway-env network, route edges and vectorised lane tables.

    Attributes:
        seed: The map seed.
        lane_count: Lanes of every route edge (ramp lanes come on top).
        lane_width: Width of every lane [m].
        blocks: The placed blocks, spawn block first.
        route: All route edges in driving order.
        network: The highway-env ``RoadNetwork`` holding route and side lanes.
        lanes: ``LaneTable`` over every route lane; ``lane_ids[e][k]`` indexes it.
        offsets: (E + 1, lane_count) route coordinate at the start of edge ``e`` on lane ``k``.
    """

    def __init__(self, seed: int, lane_count: int, lane_width: float,
                 blocks: list[Block]) -> None:
        self.seed, self.lane_count, self.lane_width = seed, lane_count, lane_width
        self.blocks = tuple(blocks)
        self.route = tuple(edge for block in blocks for edge in block.edges)
        self.network = RoadNetwork()
        flat: list[AbstractLane] = []
        self.lane_ids: list[np.ndarray] = []
        for edge in self.route:
            self.lane_ids.append(np.arange(len(flat), len(flat) + len(edge.lanes)))
            for lane in edge.lanes:
                self.network.add_lane(edge.start, edge.end, lane)
                flat.append(lane)
        for b, block in enumerate(blocks):
            for i, lane in enumerate(block.side_lanes):
                self.network.add_lane(f"b{b}_side{i}_a", f"b{b}_side{i}_b", lane)
        self.lanes = LaneTable(flat)
        self.edge_of_lane = np.concatenate([np.full(len(ids), e)
                                            for e, ids in enumerate(self.lane_ids)])
        self.through_ids = np.array([ids[:lane_count] for ids in self.lane_ids])  # (E, K)
        # Block b's edges are route[first_edge[b]:first_edge[b + 1]].
        self.first_edge = np.cumsum([0] + [len(block.edges) for block in blocks])
        lengths = self.lanes.length[self.through_ids]
        self.offsets = np.vstack([np.zeros(lane_count), np.cumsum(lengths, axis=0)])

    @property
    def total_length(self) -> np.ndarray:
        """Route length per lane index (K,) [m]."""
        return self.offsets[-1]

    def route_pose(self, lane: np.ndarray, route_s: np.ndarray,
                   lateral: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World positions (N, 2) and headings (N,) of route coordinates on through lanes."""
        offsets = self.offsets[:, lane]                            # (E + 1, N)
        edge = np.clip((route_s[None, :] >= offsets[1:]).sum(axis=0), 0, len(self.route) - 1)
        ids = self.through_ids[edge, lane]
        s = route_s - offsets[edge, np.arange(len(lane))]
        return self.lanes.pose(ids, s, lateral)

    def spawn_pose(self, lane: int, s: float = 5.0) -> tuple[np.ndarray, float]:
        """Position and heading of the spawn point on ``lane`` of the first edge."""
        position, heading = self.lanes.pose(self.through_ids[0, [lane]], np.array([s]))
        return position[0], float(heading[0])

    def junction_span(self, b: int) -> np.ndarray:
        """Route coordinates (K, 2) where the route enters and leaves block ``b``'s junction."""
        junction = self.blocks[b].junction
        if junction is None:
            raise ValueError(f"block {b} is a {self.blocks[b].kind}, not a junction")
        first = self.first_edge[b]
        return np.column_stack([self.offsets[first], self.offsets[first + junction.edges]])

    def footprint(self) -> np.ndarray:
        """Sample points (M, 2) on every route and side lane, for plotting and overlap checks."""
        return np.vstack([sample_lanes(block_lanes(b)) for b in self.blocks])


def block_lanes(block: Block) -> list[AbstractLane]:
    """Every lane of ``block``: its route edges' and its side lanes."""
    return [lane for edge in block.edges for lane in edge.lanes] + list(block.side_lanes)


def sample_lanes(lanes: list[AbstractLane]) -> np.ndarray:
    """Points every ``SAMPLE_SPACING`` or less along each lane's centre, ends included."""
    table = LaneTable(lanes)
    counts = np.maximum(2, (table.length / SAMPLE_SPACING).astype(int) + 1)
    ids = np.repeat(np.arange(len(lanes)), counts)
    step = np.arange(len(ids)) - (np.cumsum(counts) - counts)[ids]
    return table.pose(ids, step / (counts[ids] - 1) * table.length[ids])[0]
