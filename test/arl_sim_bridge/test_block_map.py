"""Block maps: determinism, lane continuity across joints, no overlaps, vectorised geometry."""

import numpy as np
import pytest

from arl_sim_bridge.block_map import (
    LANE_WIDTHS,
    OVERLAP_MARGIN,
    draw_block_type,
    generate_map,
)
from arl_sim_bridge.road_map import LaneTable
from arl_sim_bridge.scenario import BLOCK_TYPES, load_scenario

MAP = load_scenario("s5").map  # 7 blocks, random lanes: the hardest layout search


def _lane_points(road, edge, k, s):
    lane = road.route[edge].lanes[k]
    return np.asarray(lane.position(s, 0.0)), lane.heading_at(s)


@pytest.mark.parametrize("seed", range(60))
def test_lanes_continue_across_every_joint(seed):
    road = generate_map(MAP, seed)
    assert len(road.blocks) == MAP.n_blocks + 1
    for e in range(len(road.route) - 1):
        for k in range(road.lane_count):
            end, heading_end = _lane_points(road, e, k, road.route[e].lanes[k].length)
            start, heading_start = _lane_points(road, e + 1, k, 0.0)
            assert np.allclose(end, start, atol=1e-6), (seed, e, k)
            assert np.isclose(np.cos(heading_end - heading_start), 1.0, atol=1e-9)
        assert all(lane.width == road.lane_width for lane in road.route[e].lanes)


@pytest.mark.parametrize("seed", range(40))
def test_blocks_do_not_overlap(seed):
    road = generate_map(MAP, seed)
    blocks = road.blocks
    lanes = [[x for edge in b.edges for x in edge.lanes] + list(b.side_lanes) for b in blocks]
    samples = [np.vstack([np.asarray(lane.position(s, 0.0)) for lane in block_lanes
                          for s in np.linspace(0, lane.length, 20)]) for block_lanes in lanes]
    for i in range(len(blocks)):
        for j in range(i + 2, len(blocks)):  # neighbours share a joint
            d = np.linalg.norm(samples[i][:, None] - samples[j][None], axis=2).min()
            assert d >= road.lane_width + OVERLAP_MARGIN - 1e-6, (seed, i, j, d)


def test_maps_depend_only_on_the_seed():
    a, b, c = generate_map(MAP, 7), generate_map(MAP, 7), generate_map(MAP, 8)
    assert [blk.kind for blk in a.blocks] == [blk.kind for blk in b.blocks]
    assert np.array_equal(a.footprint(), b.footprint())
    assert not np.array_equal(a.footprint()[:50], c.footprint()[:50]) or \
        a.lane_count != c.lane_count or a.blocks != c.blocks


def test_lane_count_and_width_options():
    fixed = load_scenario("s3").map
    assert {generate_map(fixed, s).lane_count for s in range(10)} == {3}
    counts = {generate_map(MAP, s).lane_count for s in range(30)}
    assert counts == {2, 3}
    random_width = load_scenario("s1", {"map": {"lane_width": "random"}}).map
    widths = [generate_map(random_width, s).lane_width for s in range(20)]
    assert all(LANE_WIDTHS[0] <= w <= LANE_WIDTHS[1] for w in widths)
    assert len(set(widths)) > 1


def test_block_types_follow_metadrive_probabilities():
    rng = np.random.default_rng(0)
    draws = [draw_block_type(MAP, rng) for _ in range(6000)]
    freq = {k: draws.count(k) / len(draws) for k in MAP.block_types}
    expected = {"Curve": 0.3, "Straight": 0.1, "InRamp": 0.1, "OutRamp": 0.1,
                "Intersection": 0.15, "TInterSection": 0.15, "Roundabout": 0.1}
    assert freq == pytest.approx(expected, abs=0.02)
    ramps = load_scenario("s5", {"map": {"block_types": ["Curve", "InRamp"]}}).map
    draws = [draw_block_type(ramps, rng) for _ in range(3000)]
    assert draws.count("Curve") / len(draws) == pytest.approx(0.75, abs=0.03)  # renormalised


def test_every_block_type_is_generated():
    kinds = {b.kind for s in range(30) for b in generate_map(MAP, s).blocks}
    assert kinds == {"First", *BLOCK_TYPES}


def test_lane_table_matches_highway_env_lanes():
    road = generate_map(MAP, 3)
    lanes = [lane for edge in road.route for lane in edge.lanes]
    table = LaneTable(lanes)
    rng = np.random.default_rng(1)
    ids = np.arange(len(lanes))
    s = rng.uniform(0, 1, len(lanes)) * table.length
    lat = rng.uniform(-2, 2, len(lanes))
    expected = np.array([lanes[i].position(s[i], lat[i]) for i in ids])
    positions, table_headings = table.pose(ids, s, lat)
    assert np.allclose(positions, expected)
    headings = np.array([lanes[i].heading_at(s[i]) for i in ids])
    assert np.allclose(np.cos(table_headings - headings), 1.0)
    for i in ids:
        got_s, got_lat = table.local(np.array([i]), expected[i])
        assert (got_s[0], got_lat[0]) == pytest.approx(lanes[i].local_coordinates(expected[i]))


def test_bad_seed_is_refused():
    with pytest.raises(ValueError, match="map seed -1"):
        generate_map(MAP, -1)
