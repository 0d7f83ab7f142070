"""Traffic: MOBIL lane changes, per-vehicle IDM, ramps, and the ego as a road user."""

import numpy as np
import pytest

from arl_planner.rl.baseline import PurePursuitDriver
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.traffic import CHANGE_CLEARANCE, Obstacles
from arl_sim_bridge.world import World

NO_EGO = (np.zeros(0, int), np.zeros(0))


def _road(block: str, lanes: int = 2, **traffic):
    config = load_scenario("s1", {"map": {"n_blocks": 1, "block_types": [block], "lanes": lanes,
                                          "first_block_length": 200.0},
                                  "traffic": {"density": 0.0, **traffic}})
    return World(config, 0, np.random.default_rng(0))


def _none(world):
    return Obstacles(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0),
                     np.zeros(0, int), np.zeros(0), [])


def _stopped_car(world, lane, s):
    centers, headings = world.road.route_pose(np.array([lane]), np.array([s]))
    return Obstacles(centers, headings, np.array([4.5]), np.array([1.9]), np.array([lane]),
                     np.array([s]), ["broken_down"])


def _place(world, lanes, s, speed, desired):
    n = len(lanes)
    world.traffic.place(np.array(lanes), np.array(s, dtype=float),
                        speed=np.array(speed, dtype=float), active=np.ones(n, bool),
                        trigger_s=np.zeros(n), desired_speed=np.array(desired, dtype=float),
                        time_headway=1.5)


def _run(world, obstacles, steps, every=None):
    traffic = world.traffic
    for _ in range(steps):
        ego_progress = float(traffic.route_s.mean()) if len(traffic) else 0.0
        traffic.step(0.1, ego_progress, *NO_EGO, 0.0, obstacles)
        if every is not None:
            every(traffic)


def test_mobil_changes_lane_round_a_stopped_car_when_the_next_lane_is_free():
    world = _road("Straight")
    obstacles = _stopped_car(world, 0, 120.0)
    _place(world, [0], [20.0], [8.0], [8.0])
    _run(world, obstacles, 150)
    assert world.traffic.lane[0] == 1
    assert world.traffic.route_s[0] > 130.0           # it passed the car
    assert world.traffic.lateral[0] == 0.0            # and settled in its new lane


def test_mobil_waits_for_a_gap_and_never_cuts_in_too_close():
    world = _road("Straight")
    obstacles = _stopped_car(world, 0, 120.0)
    # Lane 1 holds a platoon beside and behind: no room until it has gone by.
    _place(world, [0, 1, 1, 1], [40.0, 42.0, 30.0, 18.0], [6.0, 6.0, 6.0, 6.0],
           [6.0, 7.0, 7.0, 7.0])
    starts, previous = [], dict(enumerate(world.traffic.lane))

    def check(traffic):
        for i, (ident, lane) in enumerate(zip(traffic.ids, traffic.lane, strict=True)):
            if lane != previous[ident]:                  # a change began this step
                others = np.flatnonzero((traffic.lane == lane) & (traffic.ids != ident))
                gaps = np.abs(traffic.route_s[others] - traffic.route_s[i])
                starts.append(gaps.min(initial=np.inf))
            previous[ident] = lane

    _run(world, obstacles, 300, check)
    assert starts, "the blocked car never changed lane"
    assert min(starts) > CHANGE_CLEARANCE
    assert world.traffic.ids[0] == 0 and world.traffic.route_s[0] > 125.0   # it got past


def test_mobil_refuses_a_change_that_makes_the_new_follower_brake_hard():
    world = _road("Straight", lane_change_min_gain=0.0)
    # The slow car ahead gives vehicle 0 a reason to change; the fast car coming up in lane 1
    # would have to brake far beyond 2 m/s^2.
    _place(world, [0, 0, 1], [50.0, 70.0, 35.0], [8.0, 2.0, 14.0], [8.0, 2.0, 14.0])
    world.traffic.step(0.1, 50.0, *NO_EGO, 0.0, _none(world))
    world.traffic.since_decision = 10.0
    world.traffic.step(0.1, 50.0, *NO_EGO, 0.0, _none(world))
    assert world.traffic.change_dir[0] == 0 and world.traffic.lane[0] == 0


def test_the_ego_is_a_vehicle_that_mobil_sees():
    world = _road("Straight")
    obstacles = _stopped_car(world, 0, 120.0)
    _place(world, [0], [60.0], [8.0], [8.0])
    # The ego sits in lane 1 right beside the car, at its speed: no change while it is there.
    for _ in range(40):
        s = float(world.traffic.route_s[0])
        world.traffic.step(0.1, s, np.array([1]), np.array([s + 1.0]), 8.0, obstacles)
    assert world.traffic.lane[0] == 0


def _level_pair_spread(**traffic):
    """How far apart two vehicles that start level in adjacent lanes are after 20 s [m]."""
    drawn = World(load_scenario("s5", {"traffic": traffic}), 100_000,
                  np.random.default_rng(0)).traffic
    pair = [np.argmin(drawn.desired_speed), np.argmax(drawn.desired_speed)]  # as drawn
    world = _road("Straight", **traffic)
    world.traffic.place(np.array([0, 1]), np.array([10.0, 10.0]), speed=np.zeros(2),
                        active=np.ones(2, bool), trigger_s=np.zeros(2),
                        desired_speed=drawn.desired_speed[pair],
                        time_headway=drawn.time_headway[pair])
    _run(world, _none(world), 200)
    return abs(float(np.diff(world.traffic.route_s)[0]))


def test_walls_dissolve():
    """Identical IDM drivers that start side by side stay so; ours drift apart."""
    assert _level_pair_spread(speed_spread=0.0, headway_spread=0.0) < 1e-9
    assert _level_pair_spread() > 2 * CHANGE_CLEARANCE


def test_per_vehicle_idm_parameters_spread_around_the_means():
    world = World(load_scenario("s5"), 100_000, np.random.default_rng(0))
    config, traffic = world.scenario.traffic, world.traffic
    mean = config.speed_kmh / 3.6
    assert traffic.desired_speed.min() >= mean * (1 - config.speed_spread)
    assert traffic.desired_speed.max() <= mean * (1 + config.speed_spread)
    assert traffic.desired_speed.std() > 0.05 * mean
    assert traffic.time_headway.std() > 0.05 * config.time_headway


def test_in_ramp_traffic_merges_before_its_lane_ends():
    world = _road("InRamp", ramp_density=0.0)
    traffic, k = world.traffic, world.road.lane_count
    assert len(traffic.ramp_end) == 1 and traffic.ramp_merges[0]
    start, end = traffic.ramp_start[0], traffic.ramp_end[0]
    _place(world, [k], [start + 5.0], [8.0], [8.0])
    merged = []
    _run(world, _none(world), 200, lambda t: merged.append(
        len(t) and t.lane[0] == k - 1 and t.route_s[0] < end))
    assert any(merged)


def test_out_ramp_traffic_leaves_by_the_side_road():
    world = _road("OutRamp", ramp_density=0.0)
    traffic, k = world.traffic, world.road.lane_count
    assert not traffic.ramp_merges[0]
    _place(world, [k], [traffic.ramp_start[0] + 5.0], [8.0], [8.0])
    _run(world, _none(world), 100)
    assert len(traffic) == 0


def test_ramp_lanes_get_traffic_at_their_density():
    config = load_scenario("s1", {"map": {"n_blocks": 4, "block_types": ["InRamp"]},
                                  "traffic": {"density": 0.0, "ramp_density": 1.0}})
    world = World(config, 1, np.random.default_rng(0))
    k = world.road.lane_count
    assert (world.traffic.lane == k).sum() >= 4 * 3   # >= 3 slots on each 40-60 m ramp lane


@pytest.mark.parametrize("seed", range(5))
def test_neighbour_lane_sees_the_ego_where_it_is_on_a_curve(seed):
    """Regression: a straddling ego was placed on the neighbour lane with its own coordinate."""
    config = load_scenario("s1", {"map": {"n_blocks": 1, "block_types": ["Curve"], "lanes": 3},
                                  "traffic": {"density": 0.0}})
    world = World(config, seed, np.random.default_rng(0))
    road = world.road
    curve = 1                                         # the block's arc edge
    lane_ids = road.lane_ids[curve]
    s = road.lanes.length[lane_ids[1]] * 0.7
    # The ego straddles lanes 1 and 2, 1.5 m right of lane 1's centre.
    position, heading = road.lanes.pose(lane_ids[[1]], np.array([s]), 1.5)
    world.ego.position, world.ego.heading = position[0], float(heading[0])
    local = world._localise(curve)
    lanes, route_s = world._ego_on_lanes(local)
    assert set(lanes.tolist()) == {1, 2}
    where, _ = road.route_pose(lanes, route_s)
    along = np.abs(np.einsum("ij,j->i", where - world.ego.position,
                             [np.cos(heading[0]), np.sin(heading[0])]))
    assert along.max() < 0.05                         # only the lateral offset differs


def test_the_ego_speed_limit_holds():
    world = World(load_scenario("s1"), 100_001, np.random.default_rng(1))
    top = 0.0
    for _ in range(300):
        result = world.step(np.array([0.0, 1.0]))
        top = max(top, world.ego.speed)
        if result.outcome:
            break
    assert world.scenario.ego.max_speed_kmh == 40.0
    assert top == pytest.approx(40.0 / 3.6)


def test_the_safety_horizon_truncates_a_parked_ego():
    world = World(load_scenario("s1"), 100_001, np.random.default_rng(1))
    assert world.scenario.episode.max_steps == 10_000
    for _ in range(10_000):
        result = world.step(np.array([0.0, -1.0]))
        if result.outcome:
            break
    assert result.outcome == "timeout" and result.truncated and world.steps == 10_000


def test_traffic_is_deterministic_per_seed():
    def run(seed):
        world = World(load_scenario("s5"), 100_002, np.random.default_rng(seed))
        driver = PurePursuitDriver()
        for _ in range(400):
            world.step(driver.act(world.frame()))
        return world.traffic.positions.copy()

    assert np.array_equal(run(7), run(7))


def test_no_traffic_spawns_inside_a_junction():
    config = load_scenario("s5", {"map": {"block_types": ["Intersection", "Roundabout"]}})
    world = World(config, 3, np.random.default_rng(0))
    road, traffic = world.road, world.traffic
    assert len(traffic) > 20
    for b in range(1, len(road.blocks)):
        span = road.junction_span(b)[traffic.lane]
        assert not ((traffic.route_s >= span[:, 0]) & (traffic.route_s < span[:, 1])).any()


def test_a_lane_change_never_swings_a_car_far_off_its_lane():
    """At a standstill a car waits in place; moving, it heads at most 15 degrees off the lane."""
    world = _road("Straight")
    obstacles = _stopped_car(world, 0, 40.0)
    _place(world, [0], [30.0], [0.0], [8.0])
    lane_heading = world.traffic.headings[0]
    swing = []
    _run(world, obstacles, 100, lambda t: swing.append(abs(t.headings[0] - lane_heading)))
    assert world.traffic.lane[0] == 1                       # it did change lane
    assert max(swing) <= np.deg2rad(15.0) + 1e-9


def test_objects_leave_a_lane_open_and_keep_out_of_junctions():
    config = load_scenario("objects", {"objects": {"broken_down_per_block": 1.0,
                                                   "cones_per_block": 1.0}})
    for seed in range(10):
        world = World(config, seed, np.random.default_rng(seed))
        road, obstacles = world.road, world.obstacles
        blocks = [b for b, block in enumerate(road.blocks) if block.junction is None][1:]
        assert len(obstacles.kinds) == 4 * len(blocks)      # a car and three cones each
        edges = np.clip((obstacles.route_s[:, None] >= road.offsets[1:, obstacles.lane].T)
                        .sum(axis=1), 0, len(road.route) - 1)
        block_of = np.array([road.route[e].block for e in edges])
        assert set(block_of.tolist()) == set(blocks)
        for b in blocks:
            assert len(set(obstacles.lane[block_of == b].tolist())) == 1
