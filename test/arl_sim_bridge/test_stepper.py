"""The bridge's episode loop: sanitising, sim clock across episodes, parity with the env."""

import numpy as np

from arl_planner.contract.observation import build_observation
from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv
from arl_sim_bridge.stepper import SAFE_COMMAND, Stepper, sanitize_command


def test_sanitize_clamps_or_rejects_with_a_reason() -> None:
    cmd, reason = sanitize_command([0.1, 0.2])
    assert reason is None and cmd.tolist() == [0.1, 0.2]
    cmd, reason = sanitize_command([2.0, -3.0])
    assert cmd.tolist() == [1.0, -1.0] and "clamped" in reason
    for bad in ([float("nan"), 0.0], [0.1], [0.1, 0.2, 0.3], []):
        cmd, reason = sanitize_command(bad)
        np.testing.assert_array_equal(cmd, SAFE_COMMAND)
        assert "safe stop" in reason and "expected" in reason


def test_stepper_reproduces_the_env_and_its_clock_never_repeats() -> None:
    stepper = Stepper("straight", 4)
    env = ArlDrivingEnv("straight")
    env.reset(seed=4)
    stamps = [stepper.frame.stamp_ns]
    outcomes = []
    for _ in range(2):
        while True:
            report = stepper.step(np.array([0.3, 1.0]))
            _, reward, *_ = env.step([0.3, 1.0])
            assert report.step["reward"] == reward
            np.testing.assert_array_equal(report.frame.lidar.ranges, env.last_frame().lidar.ranges)
            stamps.append(report.frame.stamp_ns)
            assert report.step["previous_stamp_ns"] == stamps[-2]
            if report.outcome:
                outcomes.append(report.outcome)
                assert (report.crash is not None) == (report.outcome["outcome"] != "success")
                break
        env.reset()
        stamps.append(stepper.reset().stamp_ns)
    assert stamps == sorted(set(stamps))
    assert [o["episode"] for o in outcomes] == [0, 1] and stepper.episodes == 2


def test_a_huge_command_is_named_not_printed() -> None:
    cmd, why = sanitize_command(np.arange(100_000.0))
    np.testing.assert_array_equal(cmd, SAFE_COMMAND)
    assert why.startswith("command [0.0, 1.0, 2.0, 3.0, ...] (100000 values) has 100000 values")
    assert len(why) < 200


def test_a_reset_mid_episode_starts_the_next_episode_number() -> None:
    stepper = Stepper("straight", 4)
    assert stepper.step(np.array([0.0, 0.5])).step["episode"] == 0
    stepper.reset()  # ~/reset: the cut episode keeps 0, without an outcome
    assert stepper.step(np.array([0.0, 0.5])).step["episode"] == 1
    stepper.reset()
    stepper.reset()  # a reset before any step still numbers a new episode
    assert stepper.step(np.array([0.0, 0.5])).step["episode"] == 3


def test_held_out_episodes_are_arl_evals():
    stepper = Stepper("straight", 3, held_out=True)
    env = ArlDrivingEnv("straight")
    for n in range(3):
        obs, _ = env.reset(seed=3 + n, options={"map_seed": EVAL_SEED_START + n})
        assert stepper.env.world is not None and stepper.env.world.road.seed == EVAL_SEED_START + n
        np.testing.assert_array_equal(build_observation(stepper.frame), obs)
        while not stepper.done:
            stepper.step(np.array([0.0, 1.0]))
        stepper.reset()
