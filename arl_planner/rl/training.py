"""The paper's off-policy training loop (random warm-up, noisy actor, train after each episode)
and deterministic evaluation, for any gymnasium env with a bounded Box action space."""

from __future__ import annotations

import base64
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from arl_planner.rl.replay_buffer import ReplayBuffer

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


def _generator_state(rng: np.random.Generator) -> Mapping[str, Any]:
    return rng.bit_generator.state


def _set_generator_state(rng: np.random.Generator, state: Any, what: str) -> None:
    try:
        rng.bit_generator.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"the saved {what} RNG state is not a {type(rng.bit_generator).__name__}"
                         f" state: {exc}") from exc


class TrainingLoop:
    """The paper's off-policy training loop, resumable exactly between episodes.

    Steps 0 .. start_timesteps-1 take uniformly random actions and do not train; later steps
    take the actor's action plus Gaussian noise (std `expl_noise` x half the action range),
    clipped to the bounds. Every transition goes to `buffer`, with `done` = terminated (a time
    limit does not cut the bootstrap). After each episode that ends once warm-up is over, the
    agent trains for as many iterations as the episode had steps (the authors' schedule);
    with `train_every_episode=False` it trains one iteration after every post-warm-up step
    (Fujimoto's later schedule) instead.

    `state_dict` between episodes (in `run`'s `checkpoint` hook) holds the counters, the
    results so far and every random state the loop draws from: its own exploration noise, the
    action-space sampler, the env's generator (map draws, spawn lanes, traffic), the buffer's
    sampler and torch's CPU generator (the update's target-policy noise). With the agent and
    buffer saved at the same moment, a new loop that loads it continues the run exactly as if
    it had never stopped.

    Torch is not seeded here: seed it before building the agent for reproducible weights
    and target-policy noise.

    Args:
        env: training env; its `np_random` must be the only generator its episodes draw from.
        agent: the agent to train (e.g. `TD3`).
        buffer: replay buffer sized for the env's observation and action.
        total_steps: environment steps to take in all.
        start_timesteps: random warm-up steps.
        expl_noise: exploration noise std as a fraction of half the action range.
        seed: seeds the first env reset, the action-space sampler and the exploration noise.
        train_every_episode: the authors' per-episode schedule (True) or per-step (False).
        eval_env: separate env for periodic deterministic evaluation.
        eval_freq: evaluate every this many steps (needs `eval_env`); None never. Every
            evaluation replays the same episodes (reset seeds `seed + 10000 + i`), so the
            curve compares policies, not episode draws.
        eval_episodes: episodes per evaluation.

    Raises:
        ValueError: for non-positive step counts, negative noise, an unbounded action space,
            or an evaluation schedule without a separate eval env.
    """

    def __init__(
        self,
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
    ) -> None:
        if total_steps <= 0 or start_timesteps < 0:
            raise ValueError(f"need total_steps > 0 and start_timesteps >= 0, got {total_steps} "
                             f"and {start_timesteps}")
        if not (math.isfinite(expl_noise) and expl_noise >= 0):
            raise ValueError(f"expl_noise must be finite and >= 0, got {expl_noise}")
        if eval_freq is not None and (eval_env is None or eval_env is env or eval_freq <= 0):
            raise ValueError(f"eval_freq={eval_freq} needs eval_freq > 0 and an eval_env that is "
                             f"not the training env")
        self.env, self.agent, self.buffer = env, agent, buffer
        self.total_steps, self.start_timesteps = total_steps, start_timesteps
        self.seed, self.train_every_episode = seed, train_every_episode
        self.eval_env, self.eval_freq, self.eval_episodes = eval_env, eval_freq, eval_episodes
        self.low, self.high = _box_bounds(env)
        self.noise_std = expl_noise * (self.high - self.low) / 2
        self.rng = np.random.default_rng(seed)
        env.action_space.seed(seed)
        self.result = TrainingResult()
        """What the loop observed so far (restored by `load_state_dict`)."""
        self._resumed = False

    def _generators(self) -> dict[str, np.random.Generator]:
        return {"exploration": self.rng, "action_space": self.env.action_space.np_random,
                "env": self.env.np_random, "buffer": self.buffer.rng}

    def state_dict(self) -> dict[str, Any]:
        """The loop's counters, results and random states, as JSON-serialisable values.

        Valid between episodes (in `run`'s `checkpoint` hook, or after `run` returned because
        a callback stopped it): the next episode has not been drawn yet.
        """
        result = self.result
        return {
            "total_steps": result.total_steps,
            "episode_rewards": result.episode_rewards,
            "episode_steps": result.episode_steps,
            "evaluations": [[e.total_steps, e.avg_reward, e.avg_steps]
                            for e in result.evaluations],
            "rng": {name: _generator_state(g) for name, g in self._generators().items()},
            "torch_rng": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue from a `state_dict`: the next `run` starts the episode it would have drawn.

        Raises:
            ValueError: naming the entry that is missing or malformed.
        """
        try:
            total = state["total_steps"]
            rewards, steps = list(state["episode_rewards"]), list(state["episode_steps"])
            evaluations = [Evaluation(int(t), float(r), float(n))
                           for t, r, n in state["evaluations"]]
            generators, torch_rng = dict(state["rng"]), base64.b64decode(state["torch_rng"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"training loop state lacks or mangles an entry: {exc!r}") from exc
        if isinstance(total, bool) or not isinstance(total, int) or not 0 <= total <= (
                self.total_steps):
            raise ValueError(f"training loop state: total_steps {total!r}, expected an int in "
                             f"[0, {self.total_steps}]")
        if len(rewards) != len(steps) or sum(steps) > total:
            raise ValueError(f"training loop state: {len(rewards)} episode rewards, "
                             f"{len(steps)} episode lengths summing to {sum(steps)} of {total} "
                             f"steps")
        for name, generator in self._generators().items():
            if name not in generators:
                raise ValueError(f"training loop state has no {name!r} RNG state")
            _set_generator_state(generator, generators[name], name)
        torch.set_rng_state(torch.from_numpy(np.frombuffer(torch_rng, np.uint8).copy()))
        self.result = TrainingResult(total, [float(r) for r in rewards],
                                     [int(n) for n in steps], evaluations)
        self._resumed = True

    def run(
        self,
        callback: Callable[[TrainingEpisode], bool | None] | None = None,
        eval_callback: Callable[[Evaluation], None] | None = None,
        checkpoint: Callable[[TrainingLoop], None] | None = None,
    ) -> TrainingResult:
        """Train until `total_steps` (or until `callback` returns False).

        Args:
            callback: called with each finished episode's `TrainingEpisode`; returning False
                stops training after that episode.
            eval_callback: called with each periodic `Evaluation` as soon as it is done.
            checkpoint: called with the loop after each episode's training and callback, before
                the next episode is drawn: where `state_dict` may be saved.

        Returns:
            The `TrainingResult` with every episode's reward and length and the evaluations.
        """
        env, agent, buffer, result = self.env, self.agent, self.buffer, self.result
        state, _ = env.reset() if self._resumed else env.reset(seed=self.seed)
        episode_reward, episode_steps = 0.0, 0
        for t in range(result.total_steps, self.total_steps):
            if t < self.start_timesteps:
                action = env.action_space.sample()
            else:
                noise = self.rng.normal(0.0, self.noise_std).astype(np.float32)
                action = np.clip(agent.select_action(state) + noise, self.low, self.high)
            next_state, reward, terminated, truncated, info = env.step(action)
            buffer.add(state, action, next_state, float(reward), terminated)
            state = next_state
            episode_reward += float(reward)
            episode_steps += 1
            result.total_steps = t + 1

            if not self.train_every_episode and t >= self.start_timesteps:
                agent.train(buffer, 1)
            if self.eval_freq is not None and (t + 1) % self.eval_freq == 0:
                assert self.eval_env is not None  # __init__ refuses eval_freq without eval_env
                avg_reward, avg_steps = evaluate_policy(
                    agent, self.eval_env, self.eval_episodes, self.seed + _EVAL_SEED
                )
                result.evaluations.append(Evaluation(t + 1, avg_reward, avg_steps))
                if eval_callback is not None:
                    eval_callback(result.evaluations[-1])

            if terminated or truncated:
                stats = None
                if self.train_every_episode and t >= self.start_timesteps:
                    stats = agent.train(buffer, episode_steps)
                record = TrainingEpisode(
                    episode=len(result.episode_rewards), total_steps=t + 1,
                    steps=episode_steps, reward=episode_reward, terminated=bool(terminated),
                    truncated=bool(truncated), info=dict(info), train_stats=stats,
                )
                result.episode_rewards.append(episode_reward)
                result.episode_steps.append(episode_steps)
                if callback is not None and callback(record) is False:
                    break
                if checkpoint is not None:
                    checkpoint(self)
                state, _ = env.reset()
                episode_reward, episode_steps = 0.0, 0
        self._resumed = True  # a later run() goes on from the next episode
        return result


def run_training(
    env: gym.Env[Any, Any],
    agent: OffPolicyAgent,
    buffer: ReplayBuffer,
    *,
    callback: Callable[[TrainingEpisode], bool | None] | None = None,
    eval_callback: Callable[[Evaluation], None] | None = None,
    **settings: Any,
) -> TrainingResult:
    """Train an off-policy agent the way the paper's authors did, in one go: a `TrainingLoop`
    built from `settings` (its keyword arguments) and run with the callbacks."""
    return TrainingLoop(env, agent, buffer, **settings).run(callback, eval_callback)
