"""The world: REP 103 frames, and every termination caused on purpose."""

import numpy as np
import pytest

from arl_planner.rl.baseline import PurePursuitDriver
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.traffic import Obstacles
from arl_sim_bridge.world import World, to_rep103

STRAIGHT = load_scenario("straight")   # 2 lanes, no traffic, spawn in lane 0
S1 = load_scenario("s1")


def _world(config=STRAIGHT, map_seed=0, seed=0):
    return World(config, map_seed, np.random.default_rng(seed))


def _drive(world, action, limit=2000):
    for _ in range(limit):
        result = world.step(np.asarray(action, dtype=float))
        if result.outcome is not None:
            return result
    raise AssertionError("the episode did not end")


def test_to_rep103_flips_y_and_heading():
    xy, yaw = to_rep103(np.array([[3.0, 4.0]]), np.array([0.5]))
    assert np.array_equal(xy, [[3.0, -4.0]])
    assert np.array_equal(yaw, [-0.5])


def test_positive_steering_turns_left_in_rep103():
    world = _world()
    world.ego.speed = 10.0
    before = world.frame().odom
    for _ in range(5):
        world.step(np.array([0.5, 0.0]))
    after = world.frame().odom
    assert after.yaw > before.yaw          # counter-clockwise
    assert after.y > before.y              # towards +y, the driver's left
    assert after.yaw_rate > 0
    assert after.x > before.x


def test_lane_zero_is_the_left_lane_in_rep103():
    road = _world().road
    left = to_rep103(road.route[0].lanes[0].position(10.0, 0.0), 0.0)[0]
    right = to_rep103(road.route[0].lanes[1].position(10.0, 0.0), 0.0)[0]
    assert left[1] > right[1]


def test_frame_contents():
    world = _world(S1, map_seed=3)
    frame = world.frame()
    sensors = S1.sensors
    assert frame.lidar.ranges.shape == (sensors.lidar_beams,)
    assert np.all((frame.lidar.ranges >= 0) & (frame.lidar.ranges <= sensors.lidar_range))
    assert frame.side.ranges.shape == (2,)
    assert frame.side.ranges.sum() == pytest.approx(world.road.lane_count * world.road.lane_width)
    assert frame.centerline.shape[1] == 3 and len(frame.centerline) > 10
    spacing = np.linalg.norm(np.diff(frame.centerline[:, :2], axis=0), axis=1)
    assert np.allclose(spacing, sensors.centerline_spacing, atol=1e-3)  # chords on curves
    assert frame.checkpoints.shape == (4, 3)
    # The centerline starts at the ego's projection onto its lane.
    assert np.hypot(frame.centerline[0, 0] - frame.odom.x,
                    frame.centerline[0, 1] - frame.odom.y) < 1e-6


def test_lidar_sees_a_vehicle_ahead():
    world = _world()
    world.obstacles = _obstacle_ahead(world, distance=20.0, size=(4.0, 2.0))
    frame = world.frame()
    # Beams start at the ego's centre; the box's rear face is half its length nearer.
    assert frame.lidar.ranges[0] == pytest.approx(20.0 - 2.0, abs=1e-6)
    assert frame.lidar.ranges[len(frame.lidar.ranges) // 2] == frame.lidar.range_max


def _obstacle_ahead(world, distance, size=(4.5, 1.9)):
    position = world.ego.position + distance * np.array([np.cos(world.ego.heading),
                                                         np.sin(world.ego.heading)])
    lane = world.local.lane
    return Obstacles(centers=position[None], headings=np.array([world.ego.heading]),
                     lengths=np.array([size[0]]), widths=np.array([size[1]]),
                     lane=np.array([lane]), route_s=np.array([world.local.route_s + distance]),
                     kinds=["broken_down"])


def test_driving_off_the_road_is_out_of_road():
    result = _drive(_world(), [1.0, 0.5])
    assert result.outcome == "out_of_road"
    assert result.terminated and not result.truncated
    assert result.reward.total == STRAIGHT.reward.out_of_road


def test_ramming_a_vehicle_is_crash_vehicle():
    world = _world()
    world.traffic.place(np.array([world.local.lane]), np.array([world.local.route_s + 15.0]),
                        speed=np.zeros(1), active=np.zeros(1, dtype=bool),
                        trigger_s=np.array([np.inf]),   # parked: it never starts
                        desired_speed=8.0, time_headway=1.5)
    result = _drive(world, [0.0, 1.0])
    assert result.outcome == "crash_vehicle"
    assert result.reward.total == STRAIGHT.reward.crash_vehicle


def test_hitting_an_object_is_crash_object():
    world = _world()
    world.obstacles = _obstacle_ahead(world, distance=12.0)
    result = _drive(world, [0.0, 1.0])
    assert result.outcome == "crash_object"


def test_reaching_the_end_is_success():
    world = _world()
    driver = PurePursuitDriver()
    for _ in range(1000):
        result = world.step(driver.act(world.frame()))
        if result.outcome:
            break
    assert result.outcome == "success"
    assert result.reward.total == STRAIGHT.reward.success
    assert world.route_completion() > 0.9


def test_running_out_of_time_is_a_timeout():
    config = load_scenario("straight", {"episode": {"max_steps": 7}})
    result = _drive(_world(config), [0.0, 0.0])
    assert result.outcome == "timeout"
    assert result.truncated and not result.terminated
    assert result.reward.terminal == 0.0


def test_traffic_moves_once_triggered_and_leaves_at_the_end():
    config = load_scenario("s1", {"map": {"n_blocks": 2}, "traffic": {"density": 0.3}})
    world = _world(config, map_seed=5)
    n = len(world.traffic)
    assert n > 0 and not world.traffic.active.any()
    world.traffic.step(0.1, 1e9, np.zeros(0, int), np.zeros(0), 0.0, world.obstacles)
    assert world.traffic.active.all()
    for _ in range(2000):
        world.traffic.step(0.1, 1e9, np.zeros(0, int), np.zeros(0), 0.0, world.obstacles)
    assert len(world.traffic) == 0


def test_idm_stops_behind_a_broken_down_car():
    world = _world(load_scenario("s1", {"map": {"n_blocks": 3},
                                        "traffic": {"density": 0.0, "lane_change": False}}))
    centers, headings = world.road.route_pose(np.array([0]), np.array([100.0]))
    world.obstacles = Obstacles(centers=centers, headings=headings, lengths=np.array([4.5]),
                                widths=np.array([1.9]), lane=np.array([0]),
                                route_s=np.array([100.0]), kinds=["broken_down"])
    traffic = world.traffic
    traffic.place(np.array([0]), np.array([40.0]), speed=np.array([8.0]),
                  active=np.array([True]), trigger_s=np.array([0.0]), desired_speed=8.0,
                  time_headway=1.5)
    for _ in range(400):
        traffic.step(0.1, 0.0, np.zeros(0, int), np.zeros(0), 0.0, world.obstacles)
    gap = 100.0 - traffic.route_s[0]   # centre to centre, as highway-env's IDM measures it
    assert S1.traffic.min_gap - 1.0 < gap <= S1.traffic.min_gap + 1.0
    assert traffic.speed[0] < 0.2


def test_standing_still_times_out_when_asked():
    config = load_scenario("straight", {"episode": {"max_stall_steps": 20}})
    world = _world(config)
    result = _drive(world, [0.0, -1.0])
    assert result.outcome == "timeout" and result.truncated
    assert world.steps == 20
    moving = _world(config)
    moving.ego.speed = 5.0
    for _ in range(30):  # rolling along the lane is not a stall
        assert moving.step(np.array([0.0, 0.0])).outcome is None


def _junction_world(kind):
    config = load_scenario("s1", {"map": {"n_blocks": 1, "block_types": [kind], "lanes": 2},
                                  "traffic": {"density": 0.0}})
    world = _world(config, map_seed=1)
    road, block = world.road, world.road.blocks[1]
    first = int(road.first_edge[1])
    position, _ = road.lanes.pose(road.lane_ids[first][[0]], np.array([1.0]))
    world.ego.position = position[0]                       # just inside the junction
    world.local = world._localise(first)
    assert road.route[world.local.edge].block == 1
    return world, block


@pytest.mark.parametrize("kind", ["Intersection", "TInterSection"])
def test_a_junction_is_road_all_over_its_open_area(kind):
    world, block = _junction_world(kind)
    world.ego.position = block.junction.center.copy()      # off the route lanes of a turn too
    assert world._inside_junction(world.ego.WIDTH / 2)
    world.ego.position = block.junction.center + np.array([block.junction.mouth + 3.0, 0.0])
    assert not world._inside_junction(world.ego.WIDTH / 2)


def test_a_roundabout_island_is_not_road():
    world, block = _junction_world("Roundabout")
    world.ego.position = block.junction.center.copy()
    assert not world._inside_junction(world.ego.WIDTH / 2)
    ring = block.params["radius_inner"] + world.road.lane_width
    world.ego.position = block.junction.center + np.array([ring, 0.0])
    assert world._inside_junction(world.ego.WIDTH / 2)


def test_cross_traffic_is_seen_and_can_be_hit():
    config = load_scenario("s5", {"map": {"block_types": ["Intersection"]}})
    world = _world(config, map_seed=2)
    crossing = world.crossing
    assert len(crossing) > 0
    centers, _, _, _ = world.boxes()
    assert len(centers) == len(world.traffic) + len(crossing) + len(world.obstacles.kinds)
    world.ego.position = crossing.positions[0].copy()          # right on a crossing car
    world.ego.heading = float(crossing.headings[0])
    assert world._outcome(world._localise(world.local.edge)) == "crash_vehicle"
