"""The paper's adaptive module: after each episode, decide from its reward and outcome how many
extra TD3 updates to request, with the rules and the running average of the authors' code."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from numbers import Real
from typing import Any

from arl_planner.contract import outcomes
from arl_planner.contract.config import Config, field, from_dict

FAILURE_OUTCOMES = frozenset(outcomes.FAILURE_OUTCOMES)
"""Episode outcomes that count as failures (the significant-drop rule fires on them)."""
EPISODE_OUTCOMES = frozenset(outcomes.OUTCOMES)
"""Every outcome the bridge reports on /arl/episode/outcome."""
MAX_BATCH_CYCLES = 10
"""Batch-cycle requests one episode can queue: a real episode (at most the scenario's 10 000
steps) crosses one or two multiples; a report of 1e8 steps must not queue 10 000 sessions."""


@dataclass(frozen=True)
class AdaptiveConfig(Config):
    """Thresholds and sizes of the three retraining rules (defaults: the authors' code)."""

    significant_drop_fraction: float = field(
        default=0.2, gt=0.0, le=1.0,
        doc="Significant drop: episode reward < this fraction x the running average.")
    significant_drop_updates: int = field(
        default=10, ge=1, doc="TD3 updates requested on a significant drop or a failure.")
    subtle_drop_fraction: float = field(
        default=0.7, gt=0.0, le=1.0,
        doc="Subtle drop: episode reward < this fraction x the running average.")
    subtle_drop_episodes: int = field(
        default=3, ge=1, doc="Consecutive subtle drops needed before retraining.")
    subtle_drop_updates: int = field(
        default=30, ge=1,
        doc="TD3 updates requested after `subtle_drop_episodes` subtle drops in a row.")
    batch_every_steps: int = field(
        default=10_000, ge=1, doc="Batch cycle period, in cumulative environment steps.")
    batch_updates: int = field(
        default=1000, ge=1,
        doc="TD3 updates requested each time the cumulative steps cross a multiple of the "
            "period.")
    retrain_on_failure: bool = field(
        default=True,
        doc="Whether a crash or out-of-road outcome alone triggers the significant-drop "
            "updates.")


@dataclass(frozen=True)
class TrainingRequest:
    """A request for extra TD3 updates, produced by one rule."""

    rule: str
    """Which rule fired: "significant_drop", "subtle_drop" or "batch_cycle"."""
    updates: int
    """Number of TD3 updates to run."""
    reason: str
    """Human-readable explanation with the numbers that triggered the rule."""


class AdaptiveModule:
    """Online retraining rules of the paper, fed one finished episode at a time.

    The reference starts at the average episode reward of the offline training phase and after
    every episode becomes (average + episode reward) / 2, as in the authors' code. The rules
    compare literally, `reward < fraction * average`, as the authors did. With a positive
    average that means "below 20 % (70 %) of the average". With a negative average the
    threshold `fraction * average` lies *above* the average (0.2 x -50 = -10), so even rewards
    better than the average count as drops and the module retrains after most episodes; with
    a zero average every negative reward counts. We keep the literal comparison so results
    stay comparable with the paper's; a negative training average (e.g. dominated by -50
    crash penalties) therefore means frequent retraining.

    Args:
        train_avg_reward: average episode reward of the offline training phase.
        config: rule thresholds and sizes; `AdaptiveConfig()` when omitted.
    """

    def __init__(self, train_avg_reward: float, config: AdaptiveConfig | None = None) -> None:
        self.config = config if config is not None else AdaptiveConfig()
        self._average = _finite("train_avg_reward", train_avg_reward)
        self._subtle_count = 0
        self._total_steps = 0
        self._episodes = 0

    @property
    def average(self) -> float:
        """Current running average reward, the rules' reference."""
        return self._average

    @property
    def subtle_count(self) -> int:
        """Consecutive subtle drops seen since the subtle rule last fired or was interrupted."""
        return self._subtle_count

    @property
    def total_steps(self) -> int:
        """Cumulative environment steps of all observed episodes."""
        return self._total_steps

    @property
    def episodes(self) -> int:
        """Number of observed episodes."""
        return self._episodes

    def observe_episode(self, reward: float, outcome: str, steps: int) -> list[TrainingRequest]:
        """Apply the rules to one finished episode, then update the running average.

        Args:
            reward: the episode's total reward.
            outcome: one of `EPISODE_OUTCOMES`.
            steps: environment steps the episode took (>= 0).

        Returns:
            The requests that fired, in rule order (significant, subtle, then one batch-cycle
            request per multiple of `batch_every_steps` crossed, at most `MAX_BATCH_CYCLES`
            of them); empty when none fired.

        Raises:
            ValueError: for a non-finite reward, an unknown outcome or negative steps.
        """
        reward = _finite("reward", reward)
        if outcome not in EPISODE_OUTCOMES:
            raise ValueError(f"outcome must be one of {sorted(EPISODE_OUTCOMES)}, got {outcome!r}")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"steps must be an int >= 0, got {steps!r}")
        cfg = self.config
        average = self._average
        requests: list[TrainingRequest] = []

        significant = cfg.significant_drop_fraction * average
        reasons = []
        if reward < significant:
            reasons.append(f"episode reward {reward:.3f} < {cfg.significant_drop_fraction} x "
                           f"average {average:.3f} = {significant:.3f}")
        if cfg.retrain_on_failure and outcome in FAILURE_OUTCOMES:
            reasons.append(f"episode ended in {outcome} (reward {reward:.3f}, "
                           f"average {average:.3f})")
        if reasons:
            requests.append(TrainingRequest(
                "significant_drop", cfg.significant_drop_updates, "; ".join(reasons)
            ))

        subtle = cfg.subtle_drop_fraction * average
        self._subtle_count = self._subtle_count + 1 if reward < subtle else 0
        if self._subtle_count >= cfg.subtle_drop_episodes:
            requests.append(TrainingRequest(
                "subtle_drop", cfg.subtle_drop_updates,
                f"{self._subtle_count} episodes in a row below {cfg.subtle_drop_fraction} x "
                f"average (last: reward {reward:.3f} < {subtle:.3f}, average {average:.3f})",
            ))
            self._subtle_count = 0

        before, self._total_steps = self._total_steps, self._total_steps + steps
        period = cfg.batch_every_steps
        crossed = range(before // period + 1, self._total_steps // period + 1)
        queued = crossed[:MAX_BATCH_CYCLES]  # an absurd step count must not queue hours
        for multiple in queued:
            left = len(crossed) - len(queued) if multiple == queued[-1] else 0
            requests.append(TrainingRequest(
                "batch_cycle", cfg.batch_updates,
                f"cumulative steps reached {multiple * period} (now {self._total_steps})"
                + (f"; {left} more multiples of {period} crossed by this one episode are not "
                   "queued" if left else ""),
            ))

        self._average = (average + reward) / 2.0
        self._episodes += 1
        return requests

    def state_dict(self) -> dict[str, Any]:
        """The module's whole state as a JSON-able dict (config included)."""
        return {
            "config": asdict(self.config),
            "average": self._average,
            "subtle_count": self._subtle_count,
            "total_steps": self._total_steps,
            "episodes": self._episodes,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> AdaptiveModule:
        """Rebuild a module from `state_dict()` output.

        Args:
            state: the dict written by `state_dict`.

        Raises:
            ValueError: naming a missing or unknown key or an invalid value.
        """
        expected = {"config", "average", "subtle_count", "total_steps", "episodes"}
        if not isinstance(state, dict) or set(state) != expected:
            keys = sorted(state) if isinstance(state, dict) else state
            raise ValueError(f"adaptive state must have keys {sorted(expected)}, got {keys}")
        config = from_dict(AdaptiveConfig, state["config"], "adaptive state config")
        module = cls(state["average"], config)
        for key in ("subtle_count", "total_steps", "episodes"):
            value = state[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"adaptive state {key!r} must be an int >= 0, got {value!r}")
        module._subtle_count = state["subtle_count"]
        module._total_steps = state["total_steps"]
        module._episodes = state["episodes"]
        return module


def _finite(name: str, value: float) -> float:
    # numbers.Real admits numpy scalars (a reward summed in float32 is np.float32).
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)
