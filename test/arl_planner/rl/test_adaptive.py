"""Unit tests of arl_planner.rl.adaptive on scripted episode sequences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from arl_planner.rl.adaptive import AdaptiveConfig, AdaptiveModule, TrainingRequest


def rules(requests: list[TrainingRequest]) -> list[tuple[str, int]]:
    return [(r.rule, r.updates) for r in requests]


def test_average_is_updated_the_authors_way() -> None:
    module = AdaptiveModule(100.0)
    module.observe_episode(60.0, "success", 10)
    assert module.average == 80.0
    module.observe_episode(120.0, "success", 10)
    assert module.average == 100.0
    with pytest.raises(AttributeError):
        module.average = 5.0  # type: ignore[misc]


def test_significant_drop_compares_with_the_average_before_the_update() -> None:
    module = AdaptiveModule(100.0)
    requests = module.observe_episode(19.0, "success", 10)
    assert rules(requests) == [("significant_drop", 10)]
    assert "19.000 < 0.2 x average 100.000 = 20.000" in requests[0].reason
    assert module.average == 59.5
    # 12 >= 0.2 * 59.5 = 11.9: no significant drop (but a subtle one, counted).
    assert rules(module.observe_episode(12.0, "success", 10)) == []


@pytest.mark.parametrize("outcome", ["crash_vehicle", "crash_object", "out_of_road"])
def test_failure_outcomes_trigger_the_significant_rule(outcome: str) -> None:
    requests = AdaptiveModule(100.0).observe_episode(150.0, outcome, 10)
    assert rules(requests) == [("significant_drop", 10)]
    assert outcome in requests[0].reason


def test_failure_rule_can_be_switched_off() -> None:
    module = AdaptiveModule(100.0, AdaptiveConfig(retrain_on_failure=False))
    assert module.observe_episode(150.0, "crash_vehicle", 10) == []


def test_one_request_when_low_reward_and_crash_coincide() -> None:
    requests = AdaptiveModule(100.0).observe_episode(-50.0, "crash_object", 10)
    assert rules(requests) == [("significant_drop", 10)]
    assert "< 0.2 x average" in requests[0].reason and "crash_object" in requests[0].reason


def test_three_subtle_drops_in_a_row_then_the_counter_resets() -> None:
    module = AdaptiveModule(100.0)
    fired = []
    for reward in (65.0, 45.0, 35.0):  # below 0.7 x the running average 100, 82.5, 63.75
        fired.append(rules(module.observe_episode(reward, "success", 10)))
    assert fired == [[], [], [("subtle_drop", 30)]]
    assert module.subtle_count == 0
    # The counter restarts: the next subtle drop is number one again.
    assert rules(module.observe_episode(0.6 * module.average, "success", 10)) == []
    assert module.subtle_count == 1


def test_a_good_episode_breaks_the_subtle_streak() -> None:
    module = AdaptiveModule(100.0)
    module.observe_episode(60.0, "success", 10)
    module.observe_episode(50.0, "success", 10)
    assert module.subtle_count == 2
    module.observe_episode(module.average, "success", 10)  # not below 0.7 x average
    assert module.subtle_count == 0
    module.observe_episode(0.5 * module.average, "success", 10)
    assert rules(module.observe_episode(0.5 * module.average, "success", 10)) == []


def test_batch_cycle_fires_once_per_crossed_multiple() -> None:
    module = AdaptiveModule(0.0)
    steps = [(4000, []), (4000, []), (2000, [("batch_cycle", 1000)]),  # 10 000 exactly
             (9999, []), (1, [("batch_cycle", 1000)]),  # 20 000
             (25_000, [("batch_cycle", 1000)] * 2)]  # 45 000 crosses 30 000 and 40 000
    for n, want in steps:
        assert rules(module.observe_episode(1.0, "success", n)) == want
    assert module.total_steps == 45_000
    reasons = [r.reason for r in module.observe_episode(1.0, "success", 15_000)]
    assert reasons == ["cumulative steps reached 50000 (now 60000)",
                       "cumulative steps reached 60000 (now 60000)"]


def test_all_rules_in_one_episode_come_in_rule_order() -> None:
    module = AdaptiveModule(100.0, AdaptiveConfig(subtle_drop_episodes=1, batch_every_steps=5))
    requests = module.observe_episode(-1.0, "out_of_road", 5)
    assert [r.rule for r in requests] == ["significant_drop", "subtle_drop", "batch_cycle"]


def test_negative_average_compares_literally() -> None:
    module = AdaptiveModule(-50.0)
    # 0.2 x -50 = -10 lies above the average: a reward better than the average still fires.
    assert rules(module.observe_episode(-20.0, "success", 10)) == [("significant_drop", 10)]
    assert module.average == -35.0
    # -5 >= 0.2 x -35 = -7 and >= 0.7 x -35 = -24.5: nothing fires.
    assert rules(module.observe_episode(-5.0, "success", 10)) == []


def test_state_round_trips_through_json() -> None:
    module = AdaptiveModule(100.0, AdaptiveConfig(batch_updates=500))
    for reward, steps in ((60.0, 4000), (50.0, 7000)):
        module.observe_episode(reward, "success", steps)
    state = json.loads(json.dumps(module.state_dict()))
    copy = AdaptiveModule.from_state(state)
    assert copy.state_dict() == module.state_dict()
    assert rules(copy.observe_episode(1.0, "success", 10)) == rules(
        module.observe_episode(1.0, "success", 10)
    )
    with pytest.raises(ValueError, match="adaptive state must have keys"):
        AdaptiveModule.from_state({"average": 1.0})


def test_numpy_rewards_are_accepted() -> None:
    module = AdaptiveModule(np.float32(10.0))
    module.observe_episode(np.float32(4.0), "timeout", 5)
    assert module.average == 7.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((float("nan"), "success", 1), "reward must be a finite number, got nan"),
        ((1.0, "crash", 1), "outcome must be one of .* got 'crash'"),
        ((1.0, "success", -1), "steps must be an int >= 0, got -1"),
    ],
)
def test_observe_refuses_bad_input(args: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        AdaptiveModule(1.0).observe_episode(*args)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"significant_drop_fraction": 0.0}, r"AdaptiveConfig.significant_drop_fraction: "
                                              r"got 0.0, expected > 0"),
        ({"subtle_drop_fraction": 1.5}, r"subtle_drop_fraction: got 1.5, expected <= 1"),
        ({"subtle_drop_episodes": 0}, "subtle_drop_episodes: got 0, expected >= 1"),
        ({"batch_every_steps": 2.5}, "batch_every_steps: got 2.5, expected an integer"),
        ({"retrain_on_failure": "yes"}, "retrain_on_failure: got 'yes', expected true or false"),
    ],
)
def test_config_validation(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        AdaptiveConfig(**overrides)


def test_training_average_must_be_finite() -> None:
    with pytest.raises(ValueError, match="train_avg_reward must be a finite number, got inf"):
        AdaptiveModule(float("inf"))


def test_one_absurd_episode_queues_a_bounded_number_of_batch_cycles() -> None:
    from arl_planner.rl.adaptive import MAX_BATCH_CYCLES

    module = AdaptiveModule(100.0)
    requests = module.observe_episode(100.0, "success", 100_000_000)
    cycles = [r for r in requests if r.rule == "batch_cycle"]
    assert len(cycles) == MAX_BATCH_CYCLES == 10
    assert cycles[-1].reason.endswith("9990 more multiples of 10000 crossed by this one episode "
                                      "are not queued")
