"""Cross traffic at junctions: paths of its own, yielding at the conflict area, stop points."""

import numpy as np
import pytest

from arl_sim_bridge.block_map import generate_map
from arl_sim_bridge.junction_traffic import GAP_TIME, JunctionTraffic
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.traffic import VEHICLE_LENGTH, Traffic, place_obstacles

FAR = np.array([-1e4, 0.0])
NOBODY = (np.zeros(0, dtype=int), np.zeros(0), np.zeros(0))   # no route traffic


def _config(kind, density):
    return load_scenario("s1", {"map": {"block_types": [kind], "n_blocks": 1},
                                "traffic": {"density": density, "lane_change": False}})


def _traffic(kind="Intersection", density=0.5, seed=0, rng=0):
    config = _config(kind, density)
    road = generate_map(config.map, seed)
    return road, JunctionTraffic(road, config.traffic, np.random.default_rng(rng))


def _step(traffic, steps, ego=FAR, ego_speed=0.0, others=NOBODY, progress=1e9):
    for _ in range(steps):
        traffic.step(0.1, np.atleast_2d(ego), ego_speed, progress, *others)


def _before_mouth(traffic):
    return traffic.s < traffic.entry[traffic.path]


def _in_junction(traffic):
    half = VEHICLE_LENGTH / 2
    return (traffic.s + half > traffic.entry[traffic.path]) \
        & (traffic.s - half < traffic.exit[traffic.path])


def _lane_at(crossing, s):
    for lane in crossing.lanes[:-1]:
        if s < lane.length:
            return lane, s
        s -= lane.length
    return crossing.lanes[-1], s


@pytest.mark.parametrize("kind", ["Intersection", "Roundabout"])
def test_vehicles_follow_their_path_and_leave(kind):
    road, traffic = _traffic(kind)
    crossings = road.blocks[1].junction.crossings
    spacing = traffic.config.slot_spacing
    slots = sum(int(((x + VEHICLE_LENGTH / 2 < c.entry) | (x - VEHICLE_LENGTH / 2 > c.exit)).sum())
                for c in crossings
                for x in [np.arange(spacing / 2, sum(lane.length for lane in c.lanes), spacing)])
    assert len(traffic) == int(0.5 * slots) > 0
    assert not _in_junction(traffic).any()  # none spawns inside
    trigger = road.offsets[1].min() - traffic.config.trigger_distance
    _step(traffic, 5, progress=trigger - 1.0)  # the ego is not yet near the block
    assert not traffic.active.any() and not traffic.speed.any()
    for _ in range(400):
        _step(traffic, 1)
        for path, s, position in zip(traffic.path, traffic.s, traffic.positions, strict=True):
            lane, local = _lane_at(crossings[path], s)
            assert np.allclose(lane.position(local, 0.0), position, atol=1e-6)
        order = np.lexsort((traffic.s, traffic.path))
        same = traffic.path[order][1:] == traffic.path[order][:-1]
        assert (np.diff(traffic.s[order])[same] > VEHICLE_LENGTH).all()
    assert len(traffic) == 0


def test_a_crossing_vehicle_waits_while_the_ego_is_inside_and_goes_once_clear():
    road, traffic = _traffic(density=1.0)
    junction = road.blocks[1].junction
    waiting = _before_mouth(traffic)
    inside = road.junction_span(1).mean()                # the ego's route coordinate
    _step(traffic, 200, ego=junction.center, progress=inside)
    assert not _in_junction(traffic).any()
    stopped = _before_mouth(traffic)
    assert stopped.sum() == waiting.sum() and not traffic.speed[stopped].any()
    assert (traffic.entry[traffic.path] - traffic.s)[stopped].min() > VEHICLE_LENGTH / 2
    _step(traffic, 40)
    assert _in_junction(traffic).any()


def test_crossing_vehicles_wait_for_a_vehicle_due_in_the_area_not_for_one_leaving():
    road, traffic = _traffic(density=1.0)
    start, end = road.junction_span(1)[0]
    speed = 20.0 / GAP_TIME  # 10 m from the junction at 6.7 m/s: due in 1.5 s
    coming = (np.zeros(1, dtype=int), np.array([start - 10.0]), np.array([speed]))
    _step(traffic, 150, others=coming)
    assert not _in_junction(traffic).any()
    leaving = (np.zeros(1, dtype=int), np.array([end + 10.0]), np.array([speed]))
    _step(traffic, 40, others=leaving)
    assert _in_junction(traffic).any()


def test_a_road_user_beside_a_junction_but_not_taking_it_holds_nobody_up():
    road, traffic = _traffic(density=1.0)
    traffic.active[:] = True
    entered = False
    junction = road.blocks[1].junction
    # Just outside the junction and driving towards it in space, far before it on the route.
    near = junction.center - (junction.radius + 3.0) * np.array([np.cos(junction.heading),
                                                                 np.sin(junction.heading)])
    for _ in range(100):
        _step(traffic, 1, ego=near, ego_speed=8.0, progress=-1e3)
        entered |= bool(_in_junction(traffic).any())
    assert entered


def test_stop_points_stand_at_the_mouth_while_a_crossing_vehicle_is_inside():
    road, traffic = _traffic(density=1.0)
    lanes, route_s = traffic.stop_points()
    assert len(lanes) == 0
    seen = False
    for _ in range(300):
        _step(traffic, 1)
        lanes, route_s = traffic.stop_points()
        assert bool(len(lanes)) == _in_junction(traffic).any()
        if len(lanes):
            seen = True
            assert lanes.tolist() == list(range(road.lane_count))
            assert np.allclose(route_s, road.junction_span(1)[:, 0])
    assert seen


def test_a_crossing_vehicle_brakes_for_the_ego_in_its_lane():
    road, traffic = _traffic(density=1.0)
    _step(traffic, 60)  # some are in the junction now
    inside = np.flatnonzero(_in_junction(traffic))
    target = inside[np.argmin(traffic.s[inside])]
    crossing = road.blocks[1].junction.crossings[traffic.path[target]]
    lane, local = _lane_at(crossing, traffic.s[target] + 12.0)
    ego = np.asarray(lane.position(local, 0.0))
    path = traffic.path[target]
    for _ in range(100):
        _step(traffic, 1, ego=ego)
        ahead = (traffic.path == path) & (np.linalg.norm(traffic.positions - ego, axis=1) < 30)
        assert (np.linalg.norm(traffic.positions[ahead] - ego, axis=1) > VEHICLE_LENGTH).all()
    assert (traffic.speed[traffic.path == path] < 0.5).any()


def test_a_crossing_vehicle_brakes_for_the_ego_nose_in_its_lane():
    """The ego's centre beside the lane, its front corner over it: that is in the way."""
    road, traffic = _traffic(density=1.0)
    _step(traffic, 60)
    inside = np.flatnonzero(_in_junction(traffic))
    target = inside[np.argmin(traffic.s[inside])]
    crossing = road.blocks[1].junction.crossings[traffic.path[target]]
    lane, local = _lane_at(crossing, traffic.s[target] + 12.0)
    outline = np.array([lane.position(local, 3.0), lane.position(local, 0.5)])
    path = traffic.path[target]
    for _ in range(100):
        _step(traffic, 1, ego=outline)
    assert (traffic.speed[traffic.path == path] < 0.5).any()


def test_cross_traffic_is_deterministic():
    def run(rng):
        _, traffic = _traffic("Roundabout", rng=rng)
        _step(traffic, 50, ego=np.array([60.0, 5.0]), ego_speed=5.0)
        return traffic.positions.copy(), traffic.speed.copy()
    a, b, c = run(3), run(3), run(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert a[0].shape != c[0].shape or not np.array_equal(a[0], c[0])


def test_no_cross_traffic_without_crossings():
    for kind in ("Straight", "TInterSection"):
        _, traffic = _traffic(kind, density=1.0)
        assert len(traffic) == 0 and traffic.positions.shape == (0, 2)
        _step(traffic, 1)
        assert [len(x) for x in traffic.stop_points()] == [0, 0]


@pytest.mark.parametrize("seed", range(3))
def test_route_traffic_and_crossing_vehicles_take_turns(seed):
    road, crossing = _traffic(density=1.0, seed=seed)
    route = Traffic(road, _config("Intersection", 0.0).traffic, np.random.default_rng(0))
    start, end = road.junction_span(1)[0]
    route.place(np.zeros(1, dtype=int), np.array([start - 60.0]), speed=np.array([8.0]),
                active=np.ones(1, dtype=bool), trigger_s=np.zeros(1), desired_speed=8.0,
                time_headway=1.5)
    objects = place_obstacles(road, load_scenario("s1").objects, np.random.default_rng(0))
    waited = passed = False
    for _ in range(600):
        stops = crossing.stop_points()
        route.step(0.1, 1e9, np.zeros(0, dtype=int), np.zeros(0), 0.0, objects, stops=stops)
        crossing.step(0.1, FAR[None], 0.0, 1e9, route.lane, route.route_s, route.speed)
        if len(route):
            in_junction = start <= route.route_s[0] <= end
            assert not (in_junction and _in_junction(crossing).any())
            waited |= bool(len(stops[0])) and route.speed[0] == 0.0
            passed |= route.route_s[0] > end
    assert waited and passed and len(crossing) == 0


@pytest.mark.parametrize("kind", ["Intersection", "Roundabout"])
def test_parked_vehicles_stand_on_their_paths(kind):
    """Before they are triggered too, wherever along their path they were placed."""
    road, traffic = _traffic(kind, density=1.0)
    crossings = road.blocks[1].junction.crossings
    assert (traffic.s > crossings[0].lanes[0].length).any()   # some beyond the first lane
    for path, s, position in zip(traffic.path, traffic.s, traffic.positions, strict=True):
        lane, local = _lane_at(crossings[path], s)
        assert np.allclose(lane.position(local, 0.0), position, atol=1e-6)
