"""Evaluation metrics: Wilson intervals, outcome rates, smoothness."""

import numpy as np
import pytest

from arl_planner.rl.metrics import EpisodeRecord, rolling_success, summarise, wilson_interval


def test_wilson_interval_known_values():
    low, high = wilson_interval(9, 10)
    assert (low, high) == pytest.approx((0.5958, 0.9821), abs=1e-4)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def _episode(outcome, steering, reward=1.0, speed=5.0, completion=0.5):
    steering = np.asarray(steering, dtype=float)
    return EpisodeRecord(outcome, reward, completion, steering, np.full(len(steering), speed))


def test_summary_rates_and_smoothness():
    episodes = [_episode("success", [0.0, 0.1, 0.3], reward=10.0, completion=1.0),
                _episode("crash_vehicle", [0.0, 0.0, 0.0, 0.0], reward=-50.0),
                _episode("out_of_road", [0.5, -0.5], reward=-40.0, speed=2.0)]
    summary = summarise(episodes, dt=0.1)
    assert summary["episodes"] == 3
    assert summary["outcomes"]["success"]["rate"] == pytest.approx(1 / 3)
    assert summary["outcomes"]["timeout"]["count"] == 0
    assert summary["outcomes"]["crash_object"]["ci95"][0] == 0.0
    # |Δ|: [0.1, 0.2], [0, 0, 0], [1.0] -> mean 1.3 / 6
    assert summary["steering_delta_mean"] == pytest.approx(1.3 / 6)
    # second differences: [0.1], [0, 0] -> rms over dt² = sqrt(0.01 / 3) / 0.01
    assert summary["steering_jerk_rms"] == pytest.approx(np.sqrt(0.01 / 3) / 0.01)
    assert summary["reward_mean"] == pytest.approx(-80 / 3)
    assert summary["speed_mean"] == pytest.approx((3 * 5 + 4 * 5 + 2 * 2) / 9)
    assert summary["route_completion_mean"] == pytest.approx(2 / 3)


def test_unknown_outcome_is_refused():
    with pytest.raises(ValueError, match="outcome 'crash' is unknown"):
        _episode("crash", [0.0])


def test_empty_summary():
    assert summarise([])["episodes"] == 0


def _steps(episode, steering, speed):
    return [{"episode": episode, "step": str(i + 1), "steering": repr(a), "speed": repr(v),
             "previous_stamp_ns": str(i * 100_000_000)}
            for i, (a, v) in enumerate(zip(steering, speed, strict=True))]


def _outcome(episode, steps, **values):
    return {"episode": episode, "steps": str(steps), "outcome": "success", "reward": "1.5",
            "route_completion": "1.0", "map_seed": "7", **values}


def test_episode_builder_joins_reports_in_any_order():
    from arl_planner.rl.metrics import EpisodeBuilder

    builder = EpisodeBuilder()
    builder.outcome(_outcome("0", 2, reward=repr(0.1 + 0.2)))  # the outcome may come first
    assert not builder.complete
    for i, values in enumerate(reversed(_steps("0", [0.1, -0.2], [3.0, 3.5]))):
        builder.step(values, (2 - i) * 100_000_000)
    assert builder.complete
    for values in _steps("1", [0.3], [1.0]):
        builder.step(values, 100_000_000)
    (record,) = builder.records()
    assert record.reward == 0.1 + 0.2 and record.map_seed == 7 and record.steps == 2
    assert record.steering.tolist() == [0.1, -0.2] and record.speed.tolist() == [3.0, 3.5]
    assert builder.incomplete == [1] and builder.dt == 0.1


def test_episode_builder_refuses_an_episode_with_lost_step_reports():
    from arl_planner.rl.metrics import EpisodeBuilder

    builder = EpisodeBuilder()
    builder.step(_steps("0", [0.3], [1.0])[0], 100_000_000)
    builder.outcome(_outcome("0", 3))
    assert not builder.complete
    with pytest.raises(ValueError, match="ended after 3 steps but 1 of its step reports"):
        builder.records()


def test_rolling_success():
    outcomes = ["success", "crash_vehicle", "success", "success", "out_of_road"]
    np.testing.assert_allclose(rolling_success(outcomes, 2), [1, 0.5, 0.5, 1, 0.5])
    np.testing.assert_allclose(rolling_success(outcomes, 10), [1, 0.5, 2 / 3, 0.75, 0.6])
    assert rolling_success([], 3).shape == (0,)
    with pytest.raises(ValueError, match="window must be positive, got 0"):
        rolling_success(outcomes, 0)


def test_the_builder_keeps_no_steps_of_finished_episodes() -> None:
    from arl_planner.rl.metrics import EpisodeBuilder

    builder = EpisodeBuilder()
    for episode in range(50):
        outcome = {"episode": str(episode), "outcome": "success", "reward": "1.0",
                   "route_completion": "1.0", "steps": "20", "map_seed": str(episode)}
        if episode % 2:
            builder.outcome(outcome)  # the outcome may come before its last step reports
        for step in range(1, 21):
            builder.step({"episode": str(episode), "step": str(step), "steering": "0.1",
                          "speed": "5.0", "previous_stamp_ns": "0"}, 100_000_000)
        if not episode % 2:
            builder.outcome(outcome)
        assert not builder._steps, episode  # summarised into its record as it finished
    records = builder.records()
    assert [r.map_seed for r in records] == list(range(50)) and all(r.steps == 20 for r in records)
    assert builder.complete and builder.incomplete == []
