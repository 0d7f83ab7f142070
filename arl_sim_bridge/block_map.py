"""Procedural block roads in the manner of MetaDrive's PG maps, on highway-env lanes.

A map is a straight spawn block followed by ``n_blocks`` blocks drawn at random (Straight, Curve,
In-ramp, Out-ramp, 4-way intersection, T-intersection, roundabout) with MetaDrive's parameter
ranges. Blocks never overlap: a block that would is redrawn, and after ``max_block_retries``
failures the previous block is redrawn too (MetaDrive's backtracking search). Everything depends
only on the seed.

Geometry lives in highway-env's world frame (y down, lane 0 is the leftmost lane, lateral offsets
grow to the right). What a generated map is (its route, junctions and the ``LaneTable`` that
mirrors the lanes in arrays for the hot paths) lives in :mod:`arl_sim_bridge.road_map`.

Junctions. The route's roads are one-directional, and the route crosses a junction from its
approach arm (arm 0) to an exit arm drawn from the seed (1 right, 2 straight, 3 left; for a
roundabout the 1st, 2nd and 3rd exit): its K lanes run through side by side and go on along a
35 m exit straight. The other arms are two-way stubs of the crossing road, drawn as side lanes,
and *crossings* (lane chains from one non-route arm through the junction to another) carry cross
traffic. Every arm's centre line passes through the junction's centre, at a distance ``mouth``
from it; lane k of an arm lies (k + 1/2) w right of it, in its direction of travel.

- 4-way and T: the crossing road's centre line is R + K w beyond the approach's mouth (R = 10 m
  corner radius), which leaves room for its 2 K lanes. Going straight is 2 (R + K w) long, a
  right turn is a quarter circle of radius R + (K - k - 1/2) w for lane k, a left turn one of
  R + (K + k + 1/2) w (around the far corner, beyond the crossing road's opposing lanes).
- Roundabout: an entry arc turning right (radius_exit on the rightmost lane), a ring turning
  left (radius_inner + w / 2 on lane 0, so radius_inner is the island's border) and an exit arc
  mirroring the entry. With both radii drawn and the arms through the centre, the entry angle
  follows from the geometry (MetaDrive fixes it at 60 deg and lets its ring's radius vary).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import permutations
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane

from arl_sim_bridge.road_map import (
    Block,
    BlockMap,
    Crossing,
    Edge,
    Junction,
    RouteEdge,
    block_lanes,
    sample_lanes,
)
from arl_sim_bridge.scenario import MapConfig

# MetaDrive's block parameter ranges (docs/paper_notes.md; pg_space.py for the junctions).
STRAIGHT_LENGTH = (40.0, 80.0)
CURVE_LENGTH = (40.0, 80.0)
CURVE_RADIUS = (25.0, 60.0)
CURVE_ANGLE_DEG = (45.0, 135.0)
RAMP_LANE_LENGTH = (40.0, 60.0)   # the acceleration / deceleration lane
RAMP_ROAD_LENGTH = (20.0, 40.0)   # the plain road before an out-ramp / after an in-ramp
RAMP_APPROACH = 40.0              # length of the side road drawn beside a ramp lane
RAMP_ANGLE = np.deg2rad(12.0)
CORNER_RADIUS = 10.0              # INTERSECTION / T_INTERSECTION radius: the kerb at a corner
EXIT_LENGTH = 35.0                # EXIT_PART_LENGTH: a junction's exit straight and arm stubs
ROUNDABOUT_EXIT_RADIUS = (5.0, 15.0)    # radius_exit: the entry and exit arcs
ROUNDABOUT_INNER_RADIUS = (15.0, 45.0)  # radius_inner: the ring's inner border
EXITS = ("right", "straight", "left")   # arms 1, 2, 3 (MetaDrive's Goal + 1); arm 0 approaches
MAX_ARC = np.deg2rad(135.0)       # longer arcs are split, so an edge's chord defines its curve
LANE_COUNTS = (2, 3)
LANE_WIDTHS = (3.0, 4.5)
OVERLAP_MARGIN = 2.0              # clearance between non-adjacent blocks beyond a lane width
JOINT_RADIUS = 25.0               # around a joint, blocks may touch their predecessor
SEARCH_STEPS_PER_BLOCK = 400     # the backtracking search's budget of draws, per block

# Painted lines of an edge: (left border, between lanes, right border).
Lines = tuple[str, str, str]
ROAD_LINES = (LineType.CONTINUOUS, LineType.STRIPED, LineType.CONTINUOUS)
OPEN_LINES = (LineType.NONE, LineType.NONE, LineType.NONE)    # across a junction
KERB_RIGHT = (LineType.NONE, LineType.NONE, LineType.CONTINUOUS)
KERB_LEFT = (LineType.CONTINUOUS, LineType.NONE, LineType.NONE)


class MapError(RuntimeError):
    """No valid map exists for the requested parameters (the search ran out of tries)."""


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


def _line_types(k: int, n_lanes: int, lines: Lines) -> tuple[str, str]:
    left = lines[0] if k == 0 else LineType.NONE
    return left, lines[2] if k == n_lanes - 1 else lines[1]


def _straight_edge(cursor: _Cursor, length: float, n_lanes: int, width: float,
                   lines: Lines = ROAD_LINES) -> Edge:
    lanes = []
    for k in range(n_lanes):
        start = cursor.position + k * width * cursor.right
        lanes.append(StraightLane(start, start + length * cursor.forward, width=width,
                                  line_types=_line_types(k, n_lanes, lines), speed_limit=30))
    return tuple(lanes)


def _curve_edge(cursor: _Cursor, radius: float, angle: float, left: bool, n_lanes: int,
                width: float, lines: Lines = ROAD_LINES) -> Edge:
    """Concentric arcs turning by ``angle``; ``radius`` is lane 0's."""
    # Visual left turns decrease the heading in highway-env's y-down frame.
    sign = -1.0 if left else 1.0
    center = cursor.position + sign * radius * cursor.right
    offset = cursor.position - center
    phase0 = float(np.arctan2(offset[1], offset[0]))
    lanes = []
    for k in range(n_lanes):
        r = radius + k * width if left else radius - k * width
        lanes.append(CircularLane(center, r, phase0, phase0 + sign * angle, clockwise=not left,
                                  width=width, line_types=_line_types(k, n_lanes, lines),
                                  speed_limit=30))
    return tuple(lanes)


def _arc_edges(cursor: _Cursor, radius: float, angle: float, left: bool, n_lanes: int,
               width: float, lines: Lines) -> list[Edge]:
    """``_curve_edge`` split into equal pieces of at most ``MAX_ARC``."""
    pieces = int(np.ceil(angle / MAX_ARC - 1e-9))
    edges = [_curve_edge(cursor, radius, angle / pieces, left, n_lanes, width, lines)]
    for _ in range(pieces - 1):
        edges.append(_curve_edge(_end_cursor(edges[-1]), radius, angle / pieces, left, n_lanes,
                                 width, lines))
    return edges


def _end_cursor(lanes: Edge) -> _Cursor:
    lane0 = lanes[0]
    return _Cursor(np.asarray(lane0.position(lane0.length, 0.0), dtype=float),
                   float(lane0.heading_at(lane0.length)))


# ``connect(start, turn)``: a junction's edges from an arm's incoming lanes (lane 0 at ``start``)
# to the arm ``turn`` places further round (1 right, 2 straight on, 3 left).
Connect = Callable[[_Cursor, int], list[Edge]]


@dataclass(frozen=True)
class _Hub:
    """A junction's arms: arm j points away from ``center`` at ``heading + (2 - j) 90 deg``."""

    center: np.ndarray
    heading: float   # the route's approach heading
    mouth: float     # distance from the centre to each arm's mouth
    width: float

    def cursor(self, arm: int, incoming: bool, out: float = 0.0) -> _Cursor:
        """Lane 0 of the arm's incoming or outgoing lanes, ``out`` metres beyond its mouth."""
        axis = _Cursor(self.center, self.heading + (2 - arm) * np.pi / 2)
        mouth = self.center + (self.mouth + out) * axis.forward
        if incoming:
            return _Cursor(mouth - 0.5 * self.width * axis.right, axis.heading + np.pi)
        return _Cursor(mouth + 0.5 * self.width * axis.right, axis.heading)


def _junction(cursor: _Cursor, n: int, width: float, *, mouth: float, radius: float,
              arms: tuple[int, ...], exit_arm: int, connect: Connect
              ) -> tuple[list[Edge], list[AbstractLane], Junction]:
    """Route edges, side lanes and junction record of a junction entered at ``cursor``."""
    hub = _Hub(cursor.position - 0.5 * width * cursor.right + mouth * cursor.forward,
               cursor.heading, mouth, width)
    through = connect(cursor, exit_arm)
    others = [a for a in arms if a != exit_arm]
    stub_in = {a: _straight_edge(hub.cursor(a, True, EXIT_LENGTH), EXIT_LENGTH, n, width)
               for a in others}
    stub_out = {a: _straight_edge(hub.cursor(a, False), EXIT_LENGTH, n, width) for a in others}
    side = [lane for a in others for lane in stub_in[a] + stub_out[a]]
    crossings = []
    for a, b in permutations(others, 2):
        middle = connect(hub.cursor(a, True), (b - a) % 4)
        side += [lane for edge in middle for lane in edge]
        for k in range(n):
            lanes = (stub_in[a][k], *(edge[k] for edge in middle), stub_out[b][k])
            crossings.append(Crossing(lanes, EXIT_LENGTH,
                                      sum(lane.length for lane in lanes) - EXIT_LENGTH))
    edges = [*through, _straight_edge(_end_cursor(through[-1]), EXIT_LENGTH, n, width)]
    return edges, side, Junction(hub.center, radius, cursor.heading, mouth, len(through),
                                 tuple(crossings))


# --- the block types: each draws its parameters, then builds (params, edges, side, junction)

Built = tuple[dict, list[Edge], list[AbstractLane], Junction | None]
Builder = Callable[[np.random.Generator, _Cursor, int, float], Built]


def _straight(rng: np.random.Generator, cursor: _Cursor, n: int, width: float) -> Built:
    params = {"length": float(rng.uniform(*STRAIGHT_LENGTH))}
    return params, [_straight_edge(cursor, params["length"], n, width)], [], None


def _curve(rng: np.random.Generator, cursor: _Cursor, n: int, width: float) -> Built:
    params: dict[str, Any] = {"radius": float(rng.uniform(*CURVE_RADIUS)),
                              "angle_deg": float(rng.uniform(*CURVE_ANGLE_DEG)),
                              "left": bool(rng.random() < 0.5),
                              "length": float(rng.uniform(*CURVE_LENGTH))}
    curve = _curve_edge(cursor, params["radius"], np.deg2rad(params["angle_deg"]),
                        params["left"], n, width)
    straight = _straight_edge(_end_cursor(curve), params["length"], n, width)
    return params, [curve, straight], [], None


def _ramp(leaving: bool) -> Builder:
    def build(rng: np.random.Generator, cursor: _Cursor, n: int, width: float) -> Built:
        params = {"lane_length": float(rng.uniform(*RAMP_LANE_LENGTH)),
                  "road_length": float(rng.uniform(*RAMP_ROAD_LENGTH))}
        if leaving:
            plain = _straight_edge(cursor, params["road_length"], n, width)
            ramp = _straight_edge(_end_cursor(plain), params["lane_length"], n + 1, width)
            edges = [plain, ramp]
        else:
            ramp = _straight_edge(cursor, params["lane_length"], n + 1, width)
            edges = [ramp, _straight_edge(_end_cursor(ramp), params["road_length"], n, width)]
        return params, edges, [_side_road(ramp[n], width, leaving=leaving)], None
    return build


def _intersection_connect(n: int, width: float) -> Connect:
    """4-way and T: straight across, or a quarter turn around a corner."""
    def connect(start: _Cursor, turn: int) -> list[Edge]:
        if turn == 2:
            return [_straight_edge(start, 2 * (CORNER_RADIUS + n * width), n, width, OPEN_LINES)]
        if turn == 1:
            return [_curve_edge(start, CORNER_RADIUS + (n - 0.5) * width, np.pi / 2, False, n,
                                width, KERB_RIGHT)]
        return [_curve_edge(start, CORNER_RADIUS + (n + 0.5) * width, np.pi / 2, True, n, width,
                            OPEN_LINES)]
    return connect


def _intersection(t_shaped: bool) -> Builder:
    def build(rng: np.random.Generator, cursor: _Cursor, n: int, width: float) -> Built:
        params: dict = {"radius": CORNER_RADIUS}
        arms: tuple[int, ...] = (1, 2, 3)
        if t_shaped:
            missing = int(rng.integers(1, 4))  # MetaDrive's t_intersection_type 0..2, plus one
            params["missing"] = EXITS[missing - 1]
            arms = tuple(a for a in arms if a != missing)
        exit_arm = arms[int(rng.integers(len(arms)))]
        params["exit"] = EXITS[exit_arm - 1]
        mouth = CORNER_RADIUS + n * width
        return params, *_junction(cursor, n, width, mouth=mouth, radius=mouth, arms=arms,
                                  exit_arm=exit_arm, connect=_intersection_connect(n, width))
    return build


def _roundabout(rng: np.random.Generator, cursor: _Cursor, n: int, width: float) -> Built:
    r_exit = float(rng.uniform(*ROUNDABOUT_EXIT_RADIUS))
    r_inner = float(rng.uniform(*ROUNDABOUT_INNER_RADIUS))
    exit_arm = int(rng.integers(1, 4))
    # The entry arcs' centre lies ``near`` right of the approach's centre line and ``far`` from
    # the ring's centre, which the arms' centre lines pass through.
    near = (n - 0.5) * width + r_exit
    far = near + r_inner
    alpha = float(np.arccos(near / far))
    ring = r_inner + width / 2
    arc = r_exit + (n - 1) * width

    def ring_angle(turn: int) -> float:  # around the ring to the arm ``turn`` places on
        return turn * np.pi / 2 - np.pi + 2 * alpha

    def connect(start: _Cursor, turn: int) -> list[Edge]:
        entry = _curve_edge(start, arc, alpha, False, n, width, KERB_RIGHT)
        around = _arc_edges(_end_cursor(entry), ring, ring_angle(turn), True, n, width, KERB_LEFT)
        return [entry, *around, _curve_edge(_end_cursor(around[-1]), arc, alpha, False, n, width,
                                            KERB_RIGHT)]

    mouth = float(np.sqrt(far ** 2 - near ** 2))
    edges, side, junction = _junction(cursor, n, width, mouth=mouth,
                                      radius=max(mouth, r_inner + n * width), arms=(1, 2, 3),
                                      exit_arm=exit_arm, connect=connect)
    # The rest of the ring, from the route's exit back to its entry.
    rest = _arc_edges(_end_cursor(edges[-3]), ring, 2 * np.pi - ring_angle(exit_arm), True, n,
                      width, KERB_LEFT)
    params = {"radius_exit": r_exit, "radius_inner": r_inner,
              "entry_angle_deg": float(np.rad2deg(alpha)), "exit": EXITS[exit_arm - 1]}
    return params, edges, side + [lane for edge in rest for lane in edge], junction


_BUILDERS: dict[str, Builder] = {
    "Straight": _straight, "Curve": _curve, "InRamp": _ramp(leaving=False),
    "OutRamp": _ramp(leaving=True), "Intersection": _intersection(t_shaped=False),
    "TInterSection": _intersection(t_shaped=True), "Roundabout": _roundabout}


def _draw_block(kind: str, rng: np.random.Generator, cursor: _Cursor, n: int, width: float,
                index: int) -> Block:
    """Draw one block's parameters and build its lanes at ``cursor``."""
    if kind not in _BUILDERS:
        raise ValueError(f"unknown block type {kind!r}, expected one of {sorted(_BUILDERS)}")
    params, edges, side, junction = _BUILDERS[kind](rng, cursor, n, width)
    route = tuple(RouteEdge(f"b{index}_{i}", f"b{index}_{i + 1}", lanes, n, index)
                  for i, lanes in enumerate(edges))
    return Block(kind, params, route, tuple(side), junction)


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


_NEIGHBOURS = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)])


def _close_pairs(a: np.ndarray, b: np.ndarray, clearance: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``i, j`` of the point pairs ``a[i], b[j]`` closer than ``clearance``.

    Only points in neighbouring cells of a ``clearance`` grid are compared.
    """
    def key(cells: np.ndarray) -> np.ndarray:
        return cells[..., 0] * (1 << 32) + cells[..., 1]

    around_a = key(np.floor(a / clearance).astype(np.int64)[:, None, :] + _NEIGHBOURS)
    key_b = key(np.floor(b / clearance).astype(np.int64))
    ia = np.flatnonzero(np.isin(around_a, key_b).any(axis=1))
    ib = np.flatnonzero(np.isin(key_b, around_a[ia]))
    i, j = np.nonzero(((a[ia, None, :] - b[None, ib, :]) ** 2).sum(axis=2) < clearance ** 2)
    return ia[i], ib[j]


def _overlaps(candidate: np.ndarray, samples: list[np.ndarray], joint: np.ndarray,
              clearance: float) -> bool:
    """Whether a candidate block's sample points come closer than ``clearance`` to the map.

    At the joint the candidate legitimately touches its predecessor, so pairs of points that
    both lie within ``JOINT_RADIUS`` of the joint are left out of that one comparison.
    """
    if len(samples) > 1 and len(_close_pairs(candidate, np.vstack(samples[:-1]), clearance)[0]):
        return True
    i, j = _close_pairs(candidate, samples[-1], clearance)
    near_joint = (((candidate[i] - joint) ** 2).sum(axis=1) < JOINT_RADIUS ** 2) \
        & (((samples[-1][j] - joint) ** 2).sum(axis=1) < JOINT_RADIUS ** 2)
    return bool((~near_joint).any())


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
    first_lanes = _straight_edge(start, config.first_block_length, n, width)
    blocks = [Block("First", {"length": config.first_block_length},
                    (RouteEdge("b0_0", "b0_1", first_lanes, n, 0),), ())]
    samples = [sample_lanes(list(first_lanes))]
    failures = [0]  # failures[i]: failed draws for the block after blocks[i]
    clearance = width + OVERLAP_MARGIN
    budget = SEARCH_STEPS_PER_BLOCK * max(config.n_blocks, 5)
    for _ in range(budget):
        if len(blocks) == config.n_blocks + 1:
            return BlockMap(int(seed), n, width, blocks)
        cursor = _end_cursor(blocks[-1].edges[-1].lanes)
        candidate = _draw_block(draw_block_type(config, rng), rng, cursor, n, width, len(blocks))
        points = sample_lanes(block_lanes(candidate))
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
                   f"within {budget} draws")
