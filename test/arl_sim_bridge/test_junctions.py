"""Junction blocks (4-way, T, roundabout): continuity, exits, checkpoints, localisation."""

from itertools import pairwise

import numpy as np
import pytest
from highway_env.road.lane import LineType, StraightLane

from arl_sim_bridge.block_map import EXIT_LENGTH, EXITS, generate_map
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.world import World

JUNCTIONS = ("Intersection", "TInterSection", "Roundabout")
TURN_DEG = {"right": -90.0, "straight": 0.0, "left": 90.0}  # yaw change in REP 103


def _config(kinds, n_blocks=4, **map_fields):
    return load_scenario("s1", {"map": {"block_types": list(kinds), "n_blocks": n_blocks,
                                        **map_fields},
                                "traffic": {"density": 0.0}})


def _meets(a, b):
    """Lane ``b`` starts where lane ``a`` ends, in position and heading."""
    end, start = np.asarray(a.position(a.length, 0.0)), np.asarray(b.position(0.0, 0.0))
    turn = a.heading_at(a.length) - b.heading_at(0.0)
    return np.allclose(end, start, atol=1e-6) and np.isclose(np.cos(turn), 1.0, atol=1e-12)


def _junctions(road):
    return [(b, block) for b, block in enumerate(road.blocks) if block.junction is not None]


@pytest.mark.parametrize("kind", JUNCTIONS)
def test_route_and_crossing_lanes_continue_through_junctions(kind):
    for seed in range(12):
        road = generate_map(_config([kind]).map, seed)
        assert [b.kind for b in road.blocks[1:]] == [kind] * 4
        for e in range(len(road.route) - 1):
            assert len(road.route[e].lanes) == road.lane_count
            assert all(_meets(road.route[e].lanes[k], road.route[e + 1].lanes[k])
                       for k in range(road.lane_count)), (seed, e)
        for _, block in _junctions(road):
            assert isinstance(block.edges[-1].lanes[0], StraightLane)  # any block may follow
            assert block.edges[-1].lanes[0].length == pytest.approx(EXIT_LENGTH)
            for crossing in block.junction.crossings:
                lanes = crossing.lanes
                assert all(_meets(a, b) for a, b in pairwise(lanes))
                total = sum(lane.length for lane in lanes)
                assert 0 < crossing.entry < crossing.exit < total


def test_crossings_join_the_non_route_arms():
    road = generate_map(_config(["Intersection"]).map, 0)
    k = road.lane_count
    for _, block in _junctions(road):
        junction = block.junction
        assert len(junction.crossings) == 2 * k  # both ways between the two other arms
        for crossing in junction.crossings:
            for s in (crossing.entry, crossing.exit):  # each mouth is on the junction's edge
                lane, local = _at(crossing, s)
                offset = np.linalg.norm(lane.position(local, 0.0) - junction.center)
                assert junction.mouth <= offset <= np.hypot(junction.mouth, k * road.lane_width)
    t_road = generate_map(_config(["TInterSection"]).map, 0)
    assert all(not block.junction.crossings for _, block in _junctions(t_road))


def _at(crossing, s):
    for lane in crossing.lanes:
        if s <= lane.length + 1e-9:
            return lane, s
        s -= lane.length
    raise AssertionError("beyond the path")


def test_exits_follow_checkpoints_and_drawn_headings():
    seen = set()
    for kind in JUNCTIONS:
        for seed in range(6):
            world = World(_config([kind], n_blocks=3), seed, np.random.default_rng(0))
            road = world.road
            for b, block in _junctions(road):
                first = road.first_edge[b]
                last = first + block.junction.edges - 1
                approach, through = world._segment_ends(first), world._segment_ends(last)
                # The junction's last checkpoint is where the exit straight starts.
                assert np.allclose(through[1, :2], through[2, :2], atol=1e-6)
                assert np.cos(through[1, 2] - through[2, 2]) == pytest.approx(1.0)
                mid = (road.lane_count - 1) / 2 * road.lane_width
                exit_start = road.route[last + 1].lanes[0].position(0.0, mid)
                assert np.allclose(through[2, :2], exit_start * [1, -1], atol=1e-6)
                turn = np.rad2deg((through[2, 2] - approach[0, 2] + np.pi) % (2 * np.pi) - np.pi)
                assert turn == pytest.approx(TURN_DEG[block.params["exit"]], abs=1e-6)
                seen.add((kind, block.params["exit"]))
    assert seen == {(kind, turn) for kind in JUNCTIONS for turn in EXITS}


@pytest.mark.parametrize("kind", JUNCTIONS)
def test_the_ego_on_the_route_through_a_junction_is_on_the_road(kind):
    world = World(_config([kind], n_blocks=2), 1, np.random.default_rng(0))
    road, width, k = world.road, world.road.lane_width, world.road.lane_count
    b, block = _junctions(road)[0]
    for e in range(road.first_edge[b], road.first_edge[b + 1]):  # junction edges and the exit
        for lane_index in range(k):
            lane = road.route[e].lanes[lane_index]
            world.ego.position = np.asarray(lane.position(lane.length / 2, 0.5))
            local = world._localise(e)
            assert (local.edge, local.lane) == (e, lane_index)
            assert local.left_border == pytest.approx(lane_index * width + width / 2 + 0.5)
            assert local.left_border + local.right_border == pytest.approx(k * width)
    # On a stub of the crossing road the ego is off the route's road.
    stub = block.side_lanes[0]
    world.ego.position = np.asarray(stub.position(stub.length / 2, 0.0))
    local = world._localise(road.first_edge[b])
    assert local is None or min(local.left_border, local.right_border) < 0


def test_junction_lanes_paint_only_the_road_borders():
    road = generate_map(_config(JUNCTIONS).map, 3)
    for b, block in _junctions(road):
        for edge in block.edges[:block.junction.edges]:
            inner = [t for lane in edge.lanes for t in lane.line_types][1:-1]
            assert set(inner) == {LineType.NONE}, (b, block.kind)


@pytest.mark.parametrize("kind", JUNCTIONS)
def test_maps_of_one_junction_type_generate(kind):
    for seed in range(3):
        road = generate_map(_config([kind], n_blocks=6, lanes=3).map, seed)
        assert [b.kind for b in road.blocks[1:]] == [kind] * 6


def test_junction_maps_are_deterministic():
    config = _config(JUNCTIONS, n_blocks=5).map
    a, b = generate_map(config, 11), generate_map(config, 11)
    assert [x.params for x in a.blocks] == [y.params for y in b.blocks]
    assert np.array_equal(a.footprint(), b.footprint())
    for (_, x), (_, y) in zip(_junctions(a), _junctions(b), strict=True):
        assert np.array_equal(x.junction.center, y.junction.center)
        assert [c.lanes[1].position(1.0, 0.0).tolist() for c in x.junction.crossings] == \
            [c.lanes[1].position(1.0, 0.0).tolist() for c in y.junction.crossings]


def test_exits_and_missing_arms_are_drawn_uniformly():
    config = _config(JUNCTIONS, n_blocks=6).map
    draws = {kind: [] for kind in JUNCTIONS}
    for seed in range(40):
        for block in generate_map(config, seed).blocks[1:]:
            draws[block.kind].append(block.params)
    for kind in JUNCTIONS:
        exits = [p["exit"] for p in draws[kind]]
        assert set(exits) == set(EXITS)
        assert max(exits.count(x) for x in EXITS) < 2 * min(exits.count(x) for x in EXITS)
    assert all(p["exit"] != p["missing"] for p in draws["TInterSection"])
    assert {p["missing"] for p in draws["TInterSection"]} == set(EXITS)


def test_junction_span_is_the_junction_edges():
    road = generate_map(_config(["Roundabout"], n_blocks=1).map, 0)
    span = road.junction_span(1)
    assert np.allclose(span[:, 0], road.offsets[1])
    assert np.allclose(span[:, 1], road.offsets[-1] - EXIT_LENGTH)
    with pytest.raises(ValueError, match="block 0 is a First"):
        road.junction_span(0)
