"""A learning test that really learns: TD3 with the authors' hyper-parameters (smaller networks
and batch, for CI) swings Pendulum-v1 up within 10k environment steps; plus fast checks of the
training loop's schedule, evaluations and refusals."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3, TD3Config
from arl_planner.rl.training import TrainingEpisode, TrainingResult, evaluate_policy, run_training

TOTAL_STEPS = 10_000
START_TIMESTEPS = 1_000
RANDOM_RETURN = -1200.0  # about what uniformly random actions score on Pendulum-v1
LEARNED_RETURN = -400.0


@pytest.mark.learning
def test_td3_learns_pendulum() -> None:
    torch.set_num_threads(2)
    torch.manual_seed(0)
    env, eval_env = gym.make("Pendulum-v1"), gym.make("Pendulum-v1")
    state_dim = env.observation_space.shape[0]
    action_dim = env.action_space.shape[0]
    max_action = float(env.action_space.high[0])
    config = TD3Config(hidden=(64, 64), batch_size=256)  # the rest: the authors' values
    agent = TD3(state_dim, action_dim, max_action, config)
    buffer = ReplayBuffer(state_dim, action_dim, TOTAL_STEPS, seed=0)
    episodes: list[TrainingEpisode] = []

    start = time.perf_counter()
    result = run_training(env, agent, buffer, total_steps=TOTAL_STEPS,
                          start_timesteps=START_TIMESTEPS, expl_noise=config.expl_noise, seed=0,
                          callback=episodes.append)
    elapsed = time.perf_counter() - start

    assert result.total_steps == TOTAL_STEPS and len(buffer) == TOTAL_STEPS
    assert len(episodes) == TOTAL_STEPS // 200  # Pendulum's 200-step time limit
    # The authors' schedule: as many updates after an episode as it had steps, after warm-up.
    trained = [e for e in episodes if e.train_stats is not None]
    assert all(e.train_stats["updates"] == e.steps for e in trained)
    assert len(trained) == (TOTAL_STEPS - START_TIMESTEPS) // 200
    assert agent.total_it == TOTAL_STEPS - START_TIMESTEPS

    avg_return, avg_steps = evaluate_policy(agent, eval_env, n_episodes=5, seed=1234)
    assert avg_steps == 200
    assert avg_return > LEARNED_RETURN, (
        f"average return {avg_return:.0f} after {TOTAL_STEPS} steps ({elapsed:.0f} s), "
        f"expected > {LEARNED_RETURN} (random is about {RANDOM_RETURN})"
    )


def small_setup(steps: int) -> tuple[gym.Env, TD3, ReplayBuffer]:
    torch.manual_seed(0)
    env = gym.make("Pendulum-v1")
    agent = TD3(3, 1, 2.0, TD3Config(hidden=(16, 16), batch_size=32))
    return env, agent, ReplayBuffer(3, 1, steps, seed=0)


def test_per_step_schedule_evaluations_and_time_limits() -> None:
    env, agent, buffer = small_setup(450)
    result = run_training(env, agent, buffer, total_steps=450, start_timesteps=200,
                          expl_noise=0.1, seed=0, train_every_episode=False,
                          eval_env=gym.make("Pendulum-v1"), eval_freq=200, eval_episodes=1)
    assert agent.total_it == 250  # one update per step from step 200 on
    assert [e.total_steps for e in result.evaluations] == [200, 400]
    assert all(e.avg_steps == 200 for e in result.evaluations)
    assert result.episode_steps == [200, 200]  # the third episode is unfinished
    # Pendulum only truncates: a time limit must not cut the bootstrap.
    assert np.all(buffer.not_done[:450] == 1.0)
    assert np.all(np.abs(buffer.action[:450]) <= 2.0)
    assert result.train_avg_reward == pytest.approx(np.mean(result.episode_rewards))


def test_callback_can_stop_training() -> None:
    env, agent, buffer = small_setup(1000)
    result = run_training(env, agent, buffer, total_steps=1000, start_timesteps=100,
                          expl_noise=0.1, seed=0, callback=lambda record: False)
    assert result.total_steps == 200 and len(result.episode_rewards) == 1
    assert agent.total_it == 200  # the episode's own steps, trained before the callback


def test_training_refusals() -> None:
    env, agent, buffer = small_setup(10)
    with pytest.raises(ValueError, match="needs eval_freq > 0 and an eval_env"):
        run_training(env, agent, buffer, total_steps=10, start_timesteps=0, expl_noise=0.1,
                     seed=0, eval_env=env, eval_freq=5)
    with pytest.raises(ValueError, match="expl_noise must be finite and >= 0, got -1"):
        run_training(env, agent, buffer, total_steps=10, start_timesteps=0, expl_noise=-1,
                     seed=0)
    with pytest.raises(ValueError, match="no training episode finished"):
        _ = TrainingResult().train_avg_reward
    with pytest.raises(ValueError, match="bounded Box"):
        evaluate_policy(agent, gym.make("CartPole-v1"), n_episodes=1, seed=0)
