"""The privileged expert: it drives scenarios, overtakes by gap acceptance, yields to crossing
traffic, keeps to the top speed; and ``arl eval --policy expert|baseline``."""

import json

import numpy as np
import pytest

from arl_planner.apps.cli import main
from arl_planner.apps.evaluation import make_driver
from arl_sim_bridge.env import EVAL_SEED_START
from arl_sim_bridge.expert import ExpertDriver, Idm
from arl_sim_bridge.geometry import boxes_overlap
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.traffic import VEHICLE_LENGTH, VEHICLE_WIDTH, Obstacles
from arl_sim_bridge.world import World

OBSTACLE_S = 60.0   # route coordinate of the broken-down car in lane 0


def _straight_world(**ego):
    """Two lanes, one long straight, no traffic; the ego starts in lane 0 (the left one)."""
    config = load_scenario("s1", {"map": {"n_blocks": 1, "block_types": ["Straight"], "lanes": 2,
                                          "first_block_length": 150.0},
                                  "traffic": {"density": 0.0, "lane_change": False},
                                  "spawn_lane": 0, **({"ego": ego} if ego else {})})
    return World(config, 0, np.random.default_rng(0))


def _block_lane_zero(world, s=OBSTACLE_S):
    """A broken-down car on lane 0 at route coordinate ``s``."""
    centers, headings = world.road.route_pose(np.array([0]), np.array([s]))
    world.obstacles = Obstacles(centers, headings, np.array([4.5]), np.array([1.9]),
                                np.array([0]), np.array([s]), ["broken_down"])


def _place(world, lane, s, speed):
    """Traffic in ``lane`` at route coordinates ``s``, driving at ``speed`` and wanting it."""
    n = len(s)
    world.traffic.place(np.full(n, lane), np.asarray(s, dtype=float), speed=np.full(n, speed),
                        active=np.ones(n, bool), trigger_s=np.zeros(n),
                        desired_speed=np.full(n, speed), time_headway=1.5)


def _over_lane_one(world):
    """Whether the ego's body overlaps lane 1 (to the right of lane 0: lateral > 0)."""
    reach = (world.road.lane_width - world.ego.WIDTH) / 2
    return world.local.lane == 1 or world.local.lateral > reach


def _drive(world, driver, steps, every=None):
    for _ in range(steps):
        result = world.step(driver.act(world))
        if every is not None:
            every(world)
        if result.outcome is not None:
            return result.outcome
    return None


@pytest.mark.parametrize("episode", range(3))
def test_the_expert_finishes_held_out_s1_maps(episode):
    world = World(load_scenario("s1"), EVAL_SEED_START + episode,
                  np.random.default_rng(episode))
    assert _drive(world, ExpertDriver(), 3000) == "success"


def test_it_changes_lane_to_pass_a_stopped_car_when_the_next_lane_is_free():
    world = _straight_world()
    _block_lane_zero(world)
    speeds = []
    outcome = _drive(world, ExpertDriver(), 600, lambda w: speeds.append(w.ego.speed))
    assert outcome == "success"
    assert min(speeds[20:]) > 4.0   # it went round without stopping


def test_it_waits_while_the_next_lane_is_taken_beside_it():
    world = _straight_world()
    _block_lane_zero(world)
    # A slow queue in lane 1 from level with the ego to beyond the broken-down car: no room to
    # get in until it has gone by.
    _place(world, 1, np.arange(0.0, OBSTACLE_S + 10.0, 12.0), 2.0)
    close, speeds = [], []

    def watch(w):
        speeds.append(w.ego.speed)
        bumper = np.abs(w.traffic.route_s - w.local.route_s) - (VEHICLE_LENGTH + w.ego.LENGTH) / 2
        close.append(_over_lane_one(w) and bumper.min(initial=np.inf) < 1.0)

    assert _drive(world, ExpertDriver(), 1500, watch) == "success"
    assert not any(close)            # never beside or right behind or ahead of a queued car
    assert min(speeds) < 2.5         # it waited behind the broken-down car


def test_it_lets_a_faster_car_in_the_next_lane_pass_first():
    """Standing behind a broken-down car, the ego would make a car coming up fast in the next
    lane brake hard (gap acceptance): it waits until that car has gone by."""
    world = _straight_world()
    ego_s = world.local.route_s
    _block_lane_zero(world, ego_s + 15.0)   # about where the expert stops behind it
    _place(world, 1, [ego_s - 20.0], 8.0)
    early = []

    def watch(w):
        behind = len(w.traffic) and w.traffic.route_s[0] < w.local.route_s
        early.append(bool(behind) and _over_lane_one(w))

    assert _drive(world, ExpertDriver(), 600, watch) == "success"
    assert not any(early)


def test_it_yields_to_a_vehicle_crossing_its_path():
    """A vehicle off the route lanes (``World.others`` beyond the traffic) crosses the road
    right where an ego keeping its speed would be at that moment; the expert lets it pass."""
    world = _straight_world()
    world.ego.speed = world.max_speed
    crossing_s, speed = 55.0, 4.0
    point, heading = world.road.route_pose(np.array([0]), np.array([crossing_s]))
    across = heading[0] + np.pi / 2          # highway-env's frame: +90 deg is to the right
    direction = np.array([np.cos(across), np.sin(across)])
    arrival = (crossing_s - world.local.route_s) / world.max_speed
    clock = {"t": 0.0}

    def crossing():  # at ``point`` (lane 0's centre) exactly when a steady ego would be
        return (point[0] + direction * speed * (clock["t"] - arrival))[None]

    world.others = lambda: (crossing(), np.array([across]), np.array([speed]))
    hits, ego = [], world.ego

    def watch(w):
        clock["t"] += w.dt
        hits.append(bool(boxes_overlap(ego.position, heading=ego.heading, length=ego.LENGTH,
                                       width=ego.WIDTH, centers=crossing(),
                                       headings=np.array([across]),
                                       lengths=np.array([VEHICLE_LENGTH]),
                                       widths=np.array([VEHICLE_WIDTH]))[0]))

    assert _drive(world, ExpertDriver(), 600, watch) == "success"
    assert not any(hits)


@pytest.mark.parametrize("adopt", [False, True])
def test_a_labeller_adopts_the_lane_a_student_drove_into(adopt):
    world, expert = _straight_world(), ExpertDriver()
    for _ in range(15):  # the expert drives a while in lane 0, then a student swerves right
        world.step(expert.act(world))
    while world.local.lane == 0:
        expert.act(world)  # labels what the student does not follow
        world.step(np.array([-0.3, 0.3]))
        if adopt and world.local.lane == 1:
            expert.adopt_lane(world)
    lanes = []
    _drive(world, expert, 40, lambda w: lanes.append(w.local.lane))
    # The adopted lane is kept; else the expert steers back to the one it had chosen.
    assert lanes[-1] == (1 if adopt else 0)


def test_it_never_drives_faster_than_the_top_speed():
    world = _straight_world(max_speed_kmh=25.0)
    world.ego.MAX_SPEED = np.inf   # the expert alone keeps to the limit, not the simulator
    speeds = []
    assert _drive(world, ExpertDriver(), 600, lambda w: speeds.append(w.ego.speed)) == "success"
    assert max(speeds) <= world.max_speed * (1 + 1e-3)
    assert max(speeds) > 0.9 * world.max_speed


def test_it_refuses_anything_but_a_world():
    with pytest.raises(TypeError, match="Frame"):
        ExpertDriver().act(_straight_world().frame())


@pytest.mark.parametrize(("make", "message"), [
    (lambda: ExpertDriver(min_lookahead=0.0), "ExpertDriver.min_lookahead: got 0.0, expected"),
    (lambda: ExpertDriver(horizon=float("nan")), "ExpertDriver.horizon: got nan, expected"),
    (lambda: Idm(jam_gap=-1.0), "Idm.jam_gap: got -1.0, expected"),
    (lambda: ExpertDriver(idm="idm"), "ExpertDriver.idm: got 'idm', expected"),
])
def test_bad_parameters_are_refused_by_name(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_arl_eval_with_the_expert_writes_a_report(tmp_path, capsys):
    path = tmp_path / "report.json"
    code = main(["eval", "--policy", "expert", "--scenarios", "straight", "--episodes", "2",
                 "--json", str(path), "--quiet"])
    assert code == 0
    report = json.loads(path.read_text())
    assert report["policy"] == "expert" and report["driver"] == "privileged expert"
    result = report["scenarios"]["straight"]
    assert result["episodes"] == 2
    success = result["outcomes"]["success"]
    assert success["count"] == 2 and success["rate"] == 1.0
    assert 0.0 < success["ci95"][0] < 1.0 == success["ci95"][1]
    assert 0 < result["steps_mean"] < 300
    assert "straight" in capsys.readouterr().out


@pytest.mark.parametrize("policy", ["baseline", "expert"])
def test_rule_based_drivers_cannot_be_evaluated_adaptively(policy, capsys):
    assert main(["eval", "--policy", policy, "--scenarios", "straight", "--episodes", "1",
                 "--adaptive", "--quiet"]) == 2
    assert f"policy {policy!r}" in capsys.readouterr().err


def test_the_baseline_drives_from_the_frames():
    driver = make_driver("baseline")
    world = _straight_world()

    class Env:  # what the driver reads of the env: its frames only
        def last_frame(self):
            return world.frame()

    action = driver.act(Env(), None)
    assert action.shape == (2,) and action[1] > 0   # standing still on a clear road: go
