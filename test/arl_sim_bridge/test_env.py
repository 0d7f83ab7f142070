"""The gymnasium env: SB3 compatibility, determinism, refusals and rendering."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.env_checker import check_env

import arl_sim_bridge  # noqa: F401  (registers ArlDriving-v0)
from arl_sim_bridge.env import EVAL_SEED_START, TRAIN_SEEDS, ArlDrivingEnv


def test_passes_sb3_check_env():
    check_env(ArlDrivingEnv("s1"), warn=True, skip_render_check=True)


def test_registered_with_gymnasium():
    env = gym.make("ArlDriving-v0", scenario="s2")
    obs, info = env.reset(seed=0)
    assert obs.shape == (59,) and obs.dtype == np.float32
    assert info["map_seed"] < TRAIN_SEEDS


def _rollout(seed, steps=120):
    env = ArlDrivingEnv("s2")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    trace = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-0.3, 1.0, 2))
        trace.append(np.append(obs, reward))
        if terminated or truncated:
            obs, _ = env.reset()
    return trace


def test_same_seed_same_trajectory():
    a, b, c = _rollout(5), _rollout(5), _rollout(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_observations_stay_in_bounds_on_every_scenario():
    for name in ("s1", "s2", "s3", "s4", "s5", "objects"):
        env = ArlDrivingEnv(name)
        obs, _ = env.reset(seed=1)
        for _ in range(60):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs), name
            if terminated or truncated:
                break


def test_held_out_map_seeds():
    env = ArlDrivingEnv("s1", map_seeds=range(EVAL_SEED_START, EVAL_SEED_START + 10))
    _, info = env.reset(seed=0)
    assert EVAL_SEED_START <= info["map_seed"] < EVAL_SEED_START + 10
    _, info = env.reset(options={"map_seed": 42})
    assert info["map_seed"] == 42


@pytest.mark.parametrize(("action", "message"), [
    ([np.nan, 0.0], "not finite"),
    ([0.0, np.inf], "not finite"),
    ([1.5, 0.0], "out of range"),
    ([0.0, -1.01], "out of range"),
    ([0.0], "expected 2"),
    ([0.0, 0.0, 0.0], "expected 2"),
])
def test_bad_actions_are_refused(action, message):
    env = ArlDrivingEnv("s1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)
    env.step([0.0, 0.0])  # the env is still usable


def test_step_after_the_end_or_before_reset():
    env = ArlDrivingEnv("straight", overrides={"episode": {"max_steps": 1}})
    with pytest.raises(RuntimeError, match="before reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0)
    env.step([0.0, 0.0])
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step([0.0, 0.0])


def test_rgb_array_frames():
    env = ArlDrivingEnv("s1", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0  # not a blank image


def test_trains_with_sb3_unchanged():
    env = ArlDrivingEnv("straight")
    model = TD3("MlpPolicy", env, learning_starts=64, batch_size=32, seed=0,
                policy_kwargs={"net_arch": [32, 32]})
    model.learn(total_timesteps=200)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)
