"""The paper's off-policy training loop (random warm-up, noisy actor, train after each episode)
and deterministic evaluation, for any gymnasium env with a bounded Box action space."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from arl_planner.replay_buffer import ReplayBuffer

_EVAL_SEED = 10_000
"""Offset of the evaluation episodes' reset seeds from the training seed."""


class OffPolicyAgent(Protocol):
    """What the loop needs from an agent (`TD3` is one)."""

    def select_action(self, state: np.ndarray) -> np.ndarray:
        """Deterministic action for one state."""
        ...

    def train(self, replay_buffer: ReplayBuffer, iterations: int) -> dict[str, float]:
        """Run `iterations` updates on mini-batches of `replay_buffer`."""
        ...


@dataclass(frozen=True)
class TrainingEpisode:
    """One finished training episode, as passed to the loop's callback."""

    episode: int
    """0-based episode index."""
    total_steps: int
    """Environment steps so far, this episode's included."""
    steps: int
    """Steps of this episode."""
    reward: float
    """Total reward of this episode."""
    terminated: bool
    """The episode reached a terminal state (success, crash, ...)."""
    truncated: bool
    """The episode hit a time limit."""
    info: dict[str, Any]
    """The env's info dict of the episode's last step (outcome details)."""
    train_stats: dict[str, float] | None
    """Stats of the updates run after this episode, None when none ran."""


@dataclass(frozen=True)
class Evaluation:
    """Result of one periodic evaluation."""

    total_steps: int
    """Training steps done when it ran."""
    avg_reward: float
    """Average episode reward of the deterministic policy."""
    avg_steps: float
    """Average episode length."""


@dataclass
class TrainingResult:
    """Everything `run_training` observed."""

    total_steps: int = 0
    """Environment steps taken."""
    episode_rewards: list[float] = field(default_factory=list)
    """Reward of every finished training episode (exploration noise included)."""
    episode_steps: list[int] = field(default_factory=list)
    """Length of every finished training episode."""
    evaluations: list[Evaluation] = field(default_factory=list)
    """Periodic evaluations, in order."""

    @property
    def train_avg_reward(self) -> float:
        """Average reward over all finished training episodes: the adaptive module's starting
        threshold ("average episode reward of the offline training phase").

        Raises:
            ValueError: if no episode finished.
        """
        if not self.episode_rewards:
            raise ValueError("no training episode finished, so there is no average reward")
        return float(np.mean(self.episode_rewards))


def _box_bounds(env: gym.Env[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or not (
        np.isfinite(space.low).all() and np.isfinite(space.high).all()
    ):
        raise ValueError(f"the env's action space must be a bounded Box, got {space}")
    return space.low.astype(np.float32), space.high.astype(np.float32)


def evaluate_policy(
    agent: OffPolicyAgent, env: gym.Env[Any, Any], n_episodes: int, seed: int
) -> tuple[float, float]:
    """Run the deterministic policy (no exploration noise) for whole episodes.

    Args:
        agent: provides `select_action`.
        env: evaluation env; episode i is reset with seed `seed + i`, so calls with the same
            seed see the same episodes.
        n_episodes: number of episodes (> 0).
        seed: base reset seed.

    Returns:
        (average episode reward, average episode length).
    """
    if n_episodes <= 0:
        raise ValueError(f"n_episodes must be positive, got {n_episodes}")
    low, high = _box_bounds(env)
    rewards, lengths = [], []
    for i in range(n_episodes):
        state, _ = env.reset(seed=seed + i)
        total, steps, done = 0.0, 0, False
        while not done:
            action = np.clip(agent.select_action(state), low, high)
            state, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            steps += 1
            done = terminated or truncated
        rewards.append(total)
        lengths.append(steps)
    return float(np.mean(rewards)), float(np.mean(lengths))


def run_training(
    env: gym.Env[Any, Any],
    agent: OffPolicyAgent,
    buffer: ReplayBuffer,
    *,
    total_steps: int,
    start_timesteps: int,
    expl_noise: float,
    seed: int,
    train_every_episode: bool = True,
    eval_env: gym.Env[Any, Any] | None = None,
    eval_freq: int | None = None,
    eval_episodes: int = 10,
    callback: Callable[[TrainingEpisode], bool | None] | None = None,
    eval_callback: Callable[[Evaluation], None] | None = None,
) -> TrainingResult:
    """Train an off-policy agent the way the paper's authors did.

    Steps 0 .. start_timesteps-1 take uniformly random actions and do not train; later steps
    take the actor's action plus Gaussian noise (std `expl_noise` x half the action range),
    clipped to the bounds. Every transition goes to `buffer`, with `done` = terminated (a time
    limit does not cut the bootstrap). After each episode that ends once warm-up is over, the
    agent trains for as many iterations as the episode had steps (the authors' schedule);
    with `train_every_episode=False` it trains one iteration after every post-warm-up step
    (Fujimoto's later schedule) instead.

    Torch is not seeded here: seed it before building the agent for reproducible weights
    and target-policy noise.

    Args:
        env: training env.
        agent: the agent to train (e.g. `TD3`).
        buffer: replay buffer sized for the env's observation and action.
        total_steps: environment steps to take.
        start_timesteps: random warm-up steps.
        expl_noise: exploration noise std as a fraction of half the action range.
        seed: seeds the first env reset, the action-space sampler and the exploration noise.
        train_every_episode: the authors' per-episode schedule (True) or per-step (False).
        eval_env: separate env for periodic deterministic evaluation.
        eval_freq: evaluate every this many steps (needs `eval_env`); None never. Every
            evaluation replays the same episodes (reset seeds `seed + 10000 + i`), so the
            curve compares policies, not episode draws.
        eval_episodes: episodes per evaluation.
        callback: called with each finished episode's `TrainingEpisode`; returning False stops
            training after that episode.
        eval_callback: called with each periodic `Evaluation` as soon as it is done.

    Returns:
        The `TrainingResult` with every episode's reward and length and the evaluations.

    Raises:
        ValueError: for non-positive step counts, negative noise, an unbounded action space,
            or an evaluation schedule without a separate eval env.
    """
    if total_steps <= 0 or start_timesteps < 0:
        raise ValueError(f"need total_steps > 0 and start_timesteps >= 0, got {total_steps} "
                         f"and {start_timesteps}")
    if not (math.isfinite(expl_noise) and expl_noise >= 0):
        raise ValueError(f"expl_noise must be finite and >= 0, got {expl_noise}")
    if eval_freq is not None and (eval_env is None or eval_env is env or eval_freq <= 0):
        raise ValueError(f"eval_freq={eval_freq} needs eval_freq > 0 and an eval_env that is not "
                         f"the training env")
    low, high = _box_bounds(env)
    noise_std = expl_noise * (high - low) / 2
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)

    result = TrainingResult()
    state, _ = env.reset(seed=seed)
    episode_reward, episode_steps = 0.0, 0
    for t in range(total_steps):
        if t < start_timesteps:
            action = env.action_space.sample()
        else:
            action = agent.select_action(state) + rng.normal(0.0, noise_std).astype(np.float32)
            action = np.clip(action, low, high)
        next_state, reward, terminated, truncated, info = env.step(action)
        buffer.add(state, action, next_state, float(reward), terminated)
        state = next_state
        episode_reward += float(reward)
        episode_steps += 1
        result.total_steps = t + 1

        if not train_every_episode and t >= start_timesteps:
            agent.train(buffer, 1)
        if eval_freq is not None and eval_env is not None and (t + 1) % eval_freq == 0:
            avg_reward, avg_steps = evaluate_policy(
                agent, eval_env, eval_episodes, seed + _EVAL_SEED
            )
            result.evaluations.append(Evaluation(t + 1, avg_reward, avg_steps))
            if eval_callback is not None:
                eval_callback(result.evaluations[-1])

        if terminated or truncated:
            stats = None
            if train_every_episode and t >= start_timesteps:
                stats = agent.train(buffer, episode_steps)
            record = TrainingEpisode(
                episode=len(result.episode_rewards), total_steps=t + 1, steps=episode_steps,
                reward=episode_reward, terminated=bool(terminated), truncated=bool(truncated),
                info=dict(info), train_stats=stats,
            )
            result.episode_rewards.append(episode_reward)
            result.episode_steps.append(episode_steps)
            state, _ = env.reset()
            episode_reward, episode_steps = 0.0, 0
            if callback is not None and callback(record) is False:
                break
    return result
