"""Reward terms on hand-made trajectories."""

import pytest

from arl_sim_bridge.reward import lateral_factor, step_reward
from arl_sim_bridge.scenario import load_scenario

REWARD = load_scenario("s1").reward
LATERAL = load_scenario("s1", {"reward": {"lateral": True}}).reward


def _trajectory(config, steps):
    """Sum the rewards of (progress, lateral, speed, outcome) steps."""
    return [step_reward(config, progress=p, lateral=lat, lane_width=3.5, speed=v,
                        max_speed=80 / 3.6, outcome=o) for p, lat, v, o in steps]


def test_dense_reward_is_progress_plus_speed():
    (terms,) = _trajectory(REWARD, [(2.0, 1.0, 10.0, None)])
    assert terms.driving == pytest.approx(2.0)  # lateral factor off
    assert terms.speed == pytest.approx(0.1 * 10.0 / (80 / 3.6))
    assert terms.total == pytest.approx(terms.driving + terms.speed)


def test_lateral_factor_scales_progress():
    centre, half, edge = _trajectory(LATERAL, [(2.0, 0.0, 0.0, None), (2.0, 0.875, 0.0, None),
                                               (2.0, -1.75, 0.0, None)])
    assert centre.driving == pytest.approx(2.0)
    assert half.driving == pytest.approx(1.0)
    assert edge.driving == 0.0
    assert lateral_factor(5.0, 3.5) == 0.0


def test_backwards_driving_is_penalised():
    (terms,) = _trajectory(REWARD, [(-1.0, 0.0, 0.0, None)])
    assert terms.total == pytest.approx(-1.0)


@pytest.mark.parametrize(("outcome", "value"), [("success", 10.0), ("out_of_road", -50.0),
                                                 ("crash_vehicle", -50.0),
                                                 ("crash_object", -50.0)])
def test_terminal_rewards_replace_the_dense_reward(outcome, value):
    (terms,) = _trajectory(REWARD, [(3.0, 0.0, 20.0, outcome)])
    assert terms.total == value
    assert terms.terminal == value


def test_timeout_keeps_the_dense_reward():
    (terms,) = _trajectory(REWARD, [(3.0, 0.0, 0.0, "timeout")])
    assert terms.total == pytest.approx(3.0)


def test_a_trajectory_sums_up():
    steps = [(1.0, 0.0, 5.0, None)] * 9 + [(1.0, 0.0, 5.0, "success")]
    total = sum(t.total for t in _trajectory(REWARD, steps))
    assert total == pytest.approx(9 * (1.0 + 0.1 * 5.0 / (80 / 3.6)) + 10.0)


def test_configured_terminal_rewards_are_used():
    custom = load_scenario("s1", {"reward": {"crash_vehicle": -5.0}}).reward
    (terms,) = _trajectory(custom, [(0.0, 0.0, 0.0, "crash_vehicle")])
    assert terms.total == -5.0


def test_unknown_outcome_is_refused():
    with pytest.raises(ValueError, match="unknown outcome 'crashed'"):
        _trajectory(REWARD, [(0.0, 0.0, 0.0, "crashed")])


def test_the_steering_rate_term_is_off_by_default_and_costs_each_change_when_on():
    assert REWARD.steering_rate == 0.0
    (terms,) = [step_reward(REWARD, progress=1.0, lateral=0.0, lane_width=3.5, speed=0.0,
                            max_speed=10.0, outcome=None, steering_change=1.5)]
    assert terms.smoothness == 0.0 and terms.total == pytest.approx(1.0)
    smooth = load_scenario("s1", {"reward": {"steering_rate": 0.5}}).reward
    dense, crash = (step_reward(smooth, progress=1.0, lateral=0.0, lane_width=3.5, speed=0.0,
                                max_speed=10.0, outcome=o, steering_change=-0.4)
                    for o in (None, "crash_vehicle"))
    assert dense.smoothness == pytest.approx(-0.2) and dense.total == pytest.approx(0.8)
    assert crash.total == -50.0  # a terminal reward still replaces the dense one


def test_the_world_charges_the_change_between_applied_commands():
    from arl_sim_bridge.env import ArlDrivingEnv

    env = ArlDrivingEnv("straight", overrides={"reward": {"steering_rate": 1.0}})
    env.reset(seed=0)
    charged = [env.step([steer, 0.2])[4]["reward_terms"]["smoothness"]
               for steer in (0.1, -0.1, -0.1, 0.3)]
    assert charged == pytest.approx([-0.1, -0.2, 0.0, -0.4], abs=1e-6)
