"""DAgger with a privileged teacher: the learner drives, the teacher labels what it sees.

Each round drives ``steps_per_round`` steps of whole episodes. At every step the teacher (the
privileged expert, which reads the simulator's state) gives its action for the state the car is
in, and that label is stored with the learner's observation (the planner's contract, never the
privileged state). Who drives the step is switched, not blended: the teacher with probability
``beta`` (its executed action perturbed by temporally correlated noise, so that its own
rollouts visit recoverable mistakes; the label stays clean), else the learner. Round ``r`` has
``beta = beta_decay ** r``: round 0 is the teacher's alone (behaviour cloning), later rounds are
more and more the learner's. After each round the learner is fitted to the whole aggregated
dataset by weighted mean squared error (Ross et al., 2011; Roach's noisy teacher rollouts).

Pure logic: an episode source (``reset``/``step``/teacher callables) and the networks come in,
so it runs on any env and is tested without ROS.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from arl_planner.contract.config import Config, field
from arl_planner.rl.networks import Actor
from arl_planner.rl.replay_buffer import ReplayBuffer


@dataclass(frozen=True)
class DaggerConfig(Config):
    """How a DAgger run collects and fits (a model file's ``dagger:`` overrides these)."""

    rounds: int = field(default=12, ge=1, doc="collection rounds (round 0: the teacher alone)")
    steps_per_round: int = field(
        default=25_000, ge=1,
        doc="environment steps a round collects; its last episode is driven to its end")
    beta_decay: float = field(
        default=0.5, ge=0.0, le=1.0,
        doc="round r lets the teacher drive each step with probability beta_decay ** r")
    expert_noise: float = field(
        default=0.1, ge=0.0, le=1.0,
        doc="std of the correlated noise added to the teacher's executed steering and throttle "
            "(its label stays clean)")
    noise_correlation: float = field(
        default=0.9, ge=0.0, le=0.99,
        doc="AR(1) coefficient of that noise per 0.1 s step (0: white)")
    updates_per_round: int = field(default=8000, ge=1,
                                   doc="gradient steps of the learner after each round")
    batch_size: int = field(default=256, ge=1, doc="mini-batch of each gradient step")
    lr: float = field(default=1e-3, gt=0.0, doc="Adam learning rate of the learner")
    steering_weight: float = field(
        default=4.0, gt=0.0, doc="weight of the steering error against the throttle's")
    teacher_adopts_lane: bool = field(
        default=False,
        doc="when the car enters a lane the teacher had not chosen (the student or the noise "
            "drove it there), the teacher takes that lane as its choice instead of steering "
            "back to its own, which no observation shows")
    throttle_quantile: float | None = field(
        default=None, gt=0.0, le=0.95,
        doc="fit this quantile of the teacher's throttle (pinball loss) instead of its mean "
            "(squared error): below 0.5 the student brakes where the teacher brakes in a "
            "good share of the states that look alike to it, instead of averaging braking "
            "and cruising")
    max_episode_steps: int = field(
        default=3000, ge=1,
        doc="a collection episode is cut after this many steps (a learner that stands still)")
    ignore_inputs: tuple[str, ...] = field(
        default=(),
        doc="observation values the student may not read (names of ObservationLayout.names()), "
            "e.g. the applied command, which lets a clone copy its last action instead of "
            "reading the road (the copycat problem)")
    dataset_size: int = field(
        default=2_000_000, ge=1,
        doc="labelled states kept; once full, each new one replaces the oldest")

    def beta(self, round_index: int) -> float:
        """The teacher's share of the steps in round ``round_index``."""
        return float(self.beta_decay ** round_index)


@dataclass(frozen=True)
class Episode:
    """One collection episode: its outcome and who drove how much of it."""

    outcome: str | None
    """The env's outcome, None when the episode was cut at ``max_episode_steps``."""
    steps: int
    teacher_steps: int
    reward: float
    scenario: str


class CorrelatedNoise:
    """AR(1) Gaussian noise of stationary std ``std``: ``n' = rho n + sqrt(1 - rho^2) std e``."""

    def __init__(self, std: float, rho: float, rng: np.random.Generator) -> None:
        self.std, self.rho, self.rng = std, rho, rng
        self.value = np.zeros(2)

    def reset(self) -> None:
        """Start a new episode's noise, drawn from the stationary distribution."""
        self.value = self.rng.normal(0.0, self.std, 2)

    def __call__(self) -> np.ndarray:
        """The next value."""
        self.value = (self.rho * self.value
                      + np.sqrt(1.0 - self.rho ** 2) * self.rng.normal(0.0, self.std, 2))
        return self.value


def ignore_inputs(actor: Actor, names: tuple[str, ...], all_names: list[str]) -> None:
    """Cut ``actor`` off from the inputs ``names``: their first-layer weights are zeroed and
    their gradient masked, so they stay zero under Adam and the saved policy, an ordinary
    MLP, does not read them. Call it again on an actor loaded from a checkpoint.

    Raises:
        ValueError: Naming an input that is not one of ``all_names``.
    """
    unknown = [name for name in names if name not in all_names]
    if unknown:
        raise ValueError(f"ignore_inputs {unknown} are not observation values; expected names "
                         f"of {all_names}")
    if not names:
        return
    index = torch.tensor([all_names.index(name) for name in names])
    first = actor.layers[0]
    assert isinstance(first, nn.Linear)  # an Actor's layers are Linear
    weight = first.weight
    with torch.no_grad():
        weight.index_fill_(1, index, 0.0)
    weight.register_hook(  # type: ignore[no-untyped-call]
        lambda grad: grad.index_fill(1, index, 0.0))


Reset = Callable[[], tuple[np.ndarray, str]]
"""Start an episode; returns its first observation and its scenario's name."""
Step = Callable[[np.ndarray], tuple[np.ndarray, float, bool, bool, dict[str, Any]]]
"""Apply an action: ``(observation, reward, terminated, truncated, info)`` as gymnasium's."""
Act = Callable[[np.ndarray], np.ndarray]
"""An action in [-1, 1]^2 for an observation (the learner), or for the env's state (teacher)."""


def collect(config: DaggerConfig, beta: float, *, reset: Reset, step: Step,
            teacher: Callable[[], np.ndarray], learner: Act, dataset: ReplayBuffer,
            rng: np.random.Generator) -> list[Episode]:
    """Drive whole episodes until ``config.steps_per_round`` steps are labelled into
    ``dataset`` (observation, teacher's action, next observation, reward, terminated).

    ``teacher()`` is called at every step, before the step, whoever drives it (it labels the
    state the env is in, and a stateful teacher keeps following the episode).
    """
    noise = CorrelatedNoise(config.expert_noise, config.noise_correlation, rng)
    episodes: list[Episode] = []
    labelled = 0
    while labelled < config.steps_per_round:
        obs, scenario = reset()
        noise.reset()
        states: list[np.ndarray] = []
        labels: list[np.ndarray] = []
        rewards: list[tuple[np.ndarray, float, bool]] = []
        taught, total, outcome, done = 0, 0.0, None, False
        while not done and len(states) < config.max_episode_steps:
            label = np.clip(np.asarray(teacher(), np.float32), -1.0, 1.0)
            drive_teacher = rng.random() < beta
            if drive_teacher:
                action = np.clip(label + noise(), -1.0, 1.0)
                taught += 1
            else:
                action = np.clip(learner(obs), -1.0, 1.0)
            next_obs, reward, terminated, truncated, info = step(action)
            states.append(obs)
            labels.append(label)
            rewards.append((next_obs, float(reward), terminated))
            total += float(reward)
            obs, done = next_obs, terminated or truncated
            if done:
                outcome = info.get("outcome")
        n = len(states)
        dataset.add_batch(np.array(states, np.float32), np.array(labels, np.float32),
                          np.array([r[0] for r in rewards], np.float32),
                          np.array([r[1] for r in rewards], np.float32),
                          np.array([r[2] for r in rewards], np.float32))
        labelled += n
        episodes.append(Episode(outcome, n, taught, total, scenario))
    return episodes


def fit(actor: nn.Module, optimizer: torch.optim.Optimizer, dataset: ReplayBuffer,
        config: DaggerConfig, rng: np.random.Generator) -> dict[str, float]:
    """``config.updates_per_round`` Adam steps of the weighted squared error between the
    learner's actions and the teacher's labels (the throttle's pinball loss instead, with
    ``throttle_quantile``); returns the mean losses of the last tenth."""
    weights = torch.tensor([config.steering_weight, 1.0])
    for group in optimizer.param_groups:
        group["lr"] = config.lr
    tail = max(1, config.updates_per_round // 10)
    sums = torch.zeros(2)
    for update in range(config.updates_per_round):
        states, labels = dataset.sample(config.batch_size, rng)[:2]
        residual = labels - actor(states)
        errors = (residual ** 2).mean(dim=0)
        terms = errors
        if config.throttle_quantile is not None:
            tau, throttle = config.throttle_quantile, residual[:, 1]
            terms = torch.stack([errors[0],
                                 torch.maximum(tau * throttle, (tau - 1.0) * throttle).mean()])
        loss = (terms * weights).sum() / weights.sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if update >= config.updates_per_round - tail:
            sums += errors.detach()
    steering, throttle = (sums / tail).tolist()
    return {"steering_mse": steering, "throttle_mse": throttle}
