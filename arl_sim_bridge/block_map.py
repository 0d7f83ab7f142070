"""Procedural block roads in the manner of MetaDrive's PG maps, on highway-env lanes.

A map is a straight spawn block followed by ``n_blocks`` blocks drawn at random (Straight, Curve,
In-ramp, Out-ramp) with MetaDrive's parameter ranges. Blocks never overlap: a block that would
is redrawn, and after ``max_block_retries`` failures the previous block is redrawn too (MetaDrive's
backtracking search). Everything depends only on the seed.

Geometry lives in highway-env's world frame (y down, lane 0 is the leftmost lane, lateral offsets
grow to the right). ``LaneTable`` mirrors the lanes' parameters in arrays so that the hot paths
(traffic, localisation, route sampling) evaluate many lanes at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from arl_sim_bridge.scenario import MapConfig

# MetaDrive's block parameter ranges (PAPER_NOTES.md).
STRAIGHT_LENGTH = (40.0, 80.0)
CURVE_LENGTH = (40.0, 80.0)
CURVE_RADIUS = (25.0, 60.0)
CURVE_ANGLE_DEG = (45.0, 135.0)
RAMP_LANE_LENGTH = (40.0, 60.0)   # the acceleration / deceleration lane
RAMP_ROAD_LENGTH = (20.0, 40.0)   # the plain road before an out-ramp / after an in-ramp
RAMP_APPROACH = 40.0              # length of the side road drawn beside a ramp lane
RAMP_ANGLE = np.deg2rad(12.0)
LANE_COUNTS = (2, 3)
LANE_WIDTHS = (3.0, 4.5)
OVERLAP_MARGIN = 2.0              # clearance between non-adjacent blocks beyond a lane width
SAMPLE_SPACING = 3.0
JOINT_RADIUS = 25.0               # around a joint, blocks may touch their predecessor
MAX_SEARCH_STEPS = 2000


class MapError(RuntimeError):
    """No valid map exists for the requested parameters (the search ran out of tries)."""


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
    lanes: tuple[AbstractLane, ...]
    through: int
    block: int


@dataclass(frozen=True)
class Block:
    """A placed block: its type, drawn parameters, route edges and side roads (ramps)."""

    kind: str
    params: dict
    edges: tuple[RouteEdge, ...]
    side_lanes: tuple[AbstractLane, ...]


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

    def footprint(self) -> np.ndarray:
        """Sample points (M, 2) on every route and side lane, for plotting and overlap checks."""
        return np.vstack([_sample_lanes(list(b.edges), list(b.side_lanes)) for b in self.blocks])


# --- generation ---------------------------------------------------------------------------

@dataclass
class _Cursor:
    """Pose of lane 0's centre at a block joint (highway-env frame)."""

    position: np.ndarray
    heading: float

    @property
    def right(self) -> np.ndarray:
        return np.array([-np.sin(self.heading), np.cos(self.heading)])

    @property
    def forward(self) -> np.ndarray:
        return np.array([np.cos(self.heading), np.sin(self.heading)])


def _line_types(k: int, n_lanes: int, through: int) -> tuple[str, str]:
    left = LineType.CONTINUOUS if k == 0 else LineType.NONE
    if k == n_lanes - 1:
        right = LineType.CONTINUOUS
    else:
        right = LineType.STRIPED if k < through else LineType.NONE
    return left, right


def _straight_edge(cursor: _Cursor, length: float, n_lanes: int, through: int,
                   width: float) -> tuple[AbstractLane, ...]:
    lanes = []
    for k in range(n_lanes):
        start = cursor.position + k * width * cursor.right
        lanes.append(StraightLane(start, start + length * cursor.forward, width=width,
                                  line_types=_line_types(k, n_lanes, through), speed_limit=30))
    return tuple(lanes)


def _curve_edge(cursor: _Cursor, radius: float, angle: float, left: bool, n_lanes: int,
                width: float) -> tuple[AbstractLane, ...]:
    # Visual left turns decrease the heading in highway-env's y-down frame.
    sign = -1.0 if left else 1.0
    center = cursor.position + sign * radius * cursor.right
    offset = cursor.position - center
    phase0 = float(np.arctan2(offset[1], offset[0]))
    lanes = []
    for k in range(n_lanes):
        r = radius + k * width if left else radius - k * width
        lanes.append(CircularLane(center, r, phase0, phase0 + sign * angle, clockwise=not left,
                                  width=width, line_types=_line_types(k, n_lanes, n_lanes),
                                  speed_limit=30))
    return tuple(lanes)


def _end_cursor(lanes: tuple[AbstractLane, ...]) -> _Cursor:
    lane0 = lanes[0]
    return _Cursor(np.asarray(lane0.position(lane0.length, 0.0), dtype=float),
                   float(lane0.heading_at(lane0.length)))


def _draw_block(kind: str, rng: np.random.Generator, cursor: _Cursor, n: int, width: float,
                index: int) -> Block:
    """Draw one block's parameters and build its lanes at ``cursor``."""
    edges: list[tuple[AbstractLane, ...]] = []
    side: list[AbstractLane] = []
    params: dict
    if kind == "Straight":
        params = {"length": float(rng.uniform(*STRAIGHT_LENGTH))}
        edges.append(_straight_edge(cursor, params["length"], n, n, width))
    elif kind == "Curve":
        params = {"radius": float(rng.uniform(*CURVE_RADIUS)),
                  "angle_deg": float(rng.uniform(*CURVE_ANGLE_DEG)),
                  "left": bool(rng.random() < 0.5),
                  "length": float(rng.uniform(*CURVE_LENGTH))}
        curve = _curve_edge(cursor, params["radius"], np.deg2rad(params["angle_deg"]),
                            params["left"], n, width)
        edges += [curve, _straight_edge(_end_cursor(curve), params["length"], n, n, width)]
    elif kind in ("InRamp", "OutRamp"):
        params = {"lane_length": float(rng.uniform(*RAMP_LANE_LENGTH)),
                  "road_length": float(rng.uniform(*RAMP_ROAD_LENGTH))}
        if kind == "OutRamp":
            plain = _straight_edge(cursor, params["road_length"], n, n, width)
            ramp = _straight_edge(_end_cursor(plain), params["lane_length"], n + 1, n, width)
            edges += [plain, ramp]
        else:
            ramp = _straight_edge(cursor, params["lane_length"], n + 1, n, width)
            edges += [ramp, _straight_edge(_end_cursor(ramp), params["road_length"], n, n,
                                           width)]
        side.append(_side_road(ramp[n], width, leaving=kind == "OutRamp"))
    else:
        raise ValueError(f"unknown block type {kind!r}")
    route = tuple(RouteEdge(f"b{index}_{i}", f"b{index}_{i + 1}", lanes, n, index)
                  for i, lanes in enumerate(edges))
    return Block(kind, params, route, tuple(side))


def _side_road(ramp_lane: StraightLane, width: float, *, leaving: bool) -> StraightLane:
    """The ramp's own road, angled away to the right of the acceleration/deceleration lane."""
    heading = ramp_lane.heading + (RAMP_ANGLE if leaving else -RAMP_ANGLE)
    direction = np.array([np.cos(heading), np.sin(heading)])
    lines = (LineType.CONTINUOUS, LineType.CONTINUOUS)
    if leaving:
        start = ramp_lane.end
        return StraightLane(start, start + RAMP_APPROACH * direction, width=width,
                            line_types=lines, speed_limit=30)
    end = ramp_lane.start
    return StraightLane(end - RAMP_APPROACH * direction, end, width=width, line_types=lines,
                        speed_limit=30)


def _sample_lanes(edges: list[RouteEdge], side: list[AbstractLane]) -> np.ndarray:
    points = []
    for lane in [lane for edge in edges for lane in edge.lanes] + side:
        s = np.linspace(0.0, lane.length, max(2, int(lane.length / SAMPLE_SPACING) + 1))
        points += [lane.position(x, 0.0) for x in s]
    return np.asarray(points, dtype=float)


def _overlaps(candidate: np.ndarray, samples: list[np.ndarray], joint: np.ndarray,
              clearance: float) -> bool:
    """Whether a candidate block's sample points come closer than ``clearance`` to the map.

    At the joint the candidate legitimately touches its predecessor, so pairs of points that
    both lie within ``JOINT_RADIUS`` of the joint are left out of that one comparison.
    """
    def too_close(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2) < clearance ** 2

    if len(samples) > 1 and too_close(candidate, np.vstack(samples[:-1])).any():
        return True
    previous = samples[-1]
    near_joint = (((candidate - joint) ** 2).sum(axis=1) < JOINT_RADIUS ** 2)[:, None] \
        & (((previous - joint) ** 2).sum(axis=1) < JOINT_RADIUS ** 2)[None, :]
    return bool((too_close(candidate, previous) & ~near_joint).any())


def draw_block_type(config: MapConfig, rng: np.random.Generator) -> str:
    """Draw a block type with the configured probabilities, renormalised over the types."""
    weights = np.array([config.block_probabilities[k] for k in config.block_types], dtype=float)
    return str(config.block_types[rng.choice(len(weights), p=weights / weights.sum())])


def generate_map(config: MapConfig, seed: int) -> BlockMap:
    """Generate the map for ``seed``: deterministic, non-overlapping, continuous lanes.

    Raises:
        MapError: If the backtracking search finds no layout within its step budget.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"map seed {seed!r} is invalid, expected a non-negative integer")
    rng = np.random.default_rng(int(seed))
    n = int(rng.integers(LANE_COUNTS[0], LANE_COUNTS[1] + 1)) if config.lanes == "random" \
        else int(config.lanes)
    width = float(rng.uniform(*LANE_WIDTHS)) if config.lane_width == "random" \
        else float(config.lane_width)
    start = _Cursor(np.zeros(2), 0.0)
    first_lanes = _straight_edge(start, config.first_block_length, n, n, width)
    blocks = [Block("First", {"length": config.first_block_length},
                    (RouteEdge("b0_0", "b0_1", first_lanes, n, 0),), ())]
    samples = [_sample_lanes(list(blocks[0].edges), [])]
    failures = [0]  # failures[i]: failed draws for the block after blocks[i]
    clearance = width + OVERLAP_MARGIN
    for _ in range(MAX_SEARCH_STEPS):
        if len(blocks) == config.n_blocks + 1:
            return BlockMap(int(seed), n, width, blocks)
        cursor = _end_cursor(blocks[-1].edges[-1].lanes)
        candidate = _draw_block(draw_block_type(config, rng), rng, cursor, n, width, len(blocks))
        points = _sample_lanes(list(candidate.edges), list(candidate.side_lanes))
        if not _overlaps(points, samples, cursor.position, clearance):
            blocks.append(candidate)
            samples.append(points)
            failures.append(0)
            continue
        failures[-1] += 1
        if failures[-1] >= config.max_block_retries and len(blocks) > 1:
            blocks.pop()
            samples.pop()
            failures.pop()
    raise MapError(f"no non-overlapping map with {config.n_blocks} blocks found for seed {seed} "
                   f"within {MAX_SEARCH_STEPS} draws")
