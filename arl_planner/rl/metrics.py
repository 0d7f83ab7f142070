"""Episode metrics shared by live evaluation (``arl eval``) and bag evaluation (``arl bag eval``).

Both build :class:`EpisodeRecord` objects, one per episode, and call :func:`summarise`, so the
numbers from a bag equal those reported live for the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from arl_planner.contract.outcomes import OUTCOMES

WILSON_Z = 1.959963984540054  # two-sided 95 %


@dataclass
class EpisodeRecord:
    """What one episode did.

    Attributes:
        outcome: One of ``success``, ``crash_vehicle``, ``crash_object``, ``out_of_road``,
            ``timeout``.
        reward: Total episode reward.
        route_completion: Fraction of the route driven at the end, in [0, 1].
        steering: Applied steering command per step, in [-1, 1].
        speed: Ego speed per step [m/s].
        map_seed: The map the episode ran on.
    """

    outcome: str
    reward: float
    route_completion: float
    steering: np.ndarray = field(repr=False)
    speed: np.ndarray = field(repr=False)
    map_seed: int = -1

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome {self.outcome!r} is unknown, expected one of {OUTCOMES}")
        self.steering = np.asarray(self.steering, dtype=float)
        self.speed = np.asarray(self.speed, dtype=float)

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return len(self.steering)


def wilson_interval(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``(0, 1)`` when ``n`` is 0)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def rolling_success(outcomes: list[str], window: int) -> npt.NDArray[np.float64]:
    """Success rate over the last ``window`` episodes (fewer at the start), per episode."""
    if window <= 0:
        raise ValueError(f"window must be positive, got {window}")
    wins: npt.NDArray[np.float64] = np.cumsum([o == "success" for o in outcomes], dtype=float)
    ends = np.arange(1, len(wins) + 1)
    starts = np.maximum(ends - window, 0)
    before: npt.NDArray[np.float64] = np.concatenate([[0.0], wins])[starts]
    return (wins - before) / (ends - starts)


def summarise(episodes: list[EpisodeRecord], dt: float = 0.1) -> dict[str, Any]:
    """Aggregate metrics over episodes.

    Returns outcome rates with 95 % Wilson intervals, reward, steering smoothness (mean
    |Δ steering| per step and the RMS steering jerk, its second difference over dt²), speed and
    route completion. Steering and speed are per-step means over all episodes' steps.
    """
    n = len(episodes)
    rates = {}
    for outcome in OUTCOMES:
        count = sum(e.outcome == outcome for e in episodes)
        low, high = wilson_interval(count, n)
        rates[outcome] = {"count": count, "rate": count / n if n else 0.0,
                          "ci95": [round(low, 4), round(high, 4)]}
    deltas = [np.abs(np.diff(e.steering)) for e in episodes if e.steps > 1]
    jerks = [np.diff(e.steering, 2) / dt ** 2 for e in episodes if e.steps > 2]
    rewards = np.array([e.reward for e in episodes], dtype=float)
    speeds = np.concatenate([e.speed for e in episodes]) if n else np.zeros(0)
    return {
        "episodes": n,
        "outcomes": rates,
        "reward_mean": float(rewards.mean()) if n else 0.0,
        "reward_std": float(rewards.std()) if n else 0.0,
        "steering_delta_mean": float(np.concatenate(deltas).mean()) if deltas else 0.0,
        "steering_jerk_rms": float(np.sqrt(np.mean(np.concatenate(jerks) ** 2))) if jerks
        else 0.0,
        "speed_mean": float(speeds.mean()) if len(speeds) else 0.0,
        "route_completion_mean": float(np.mean([e.route_completion for e in episodes]))
        if n else 0.0,
        "steps_mean": float(np.mean([e.steps for e in episodes])) if n else 0.0,
    }


class EpisodeBuilder:
    """Builds :class:`EpisodeRecord` objects from the bridge's reports, as strings.

    Fed the values of ``/arl/episode/step`` (each carries the applied steering and the speed)
    and ``/arl/episode/outcome``, in any order, live (``arl stack``) or from a bag
    (``arl bag eval``); so both report the same numbers for the same run.
    """

    def __init__(self) -> None:
        self._steps: dict[int, dict[int, tuple[float, float]]] = {}
        """Step reports of the episodes not yet complete (a finished one is summarised into
        its record and its steps dropped, so memory does not grow with the run's length)."""
        self._outcomes: dict[int, dict[str, str]] = {}
        self._records: dict[int, EpisodeRecord] = {}
        self.dt: float | None = None
        """Control period [s], from the stamps of the step reports."""

    def step(self, values: dict[str, str], stamp_ns: int) -> None:
        """One ``/arl/episode/step`` report, stamped ``stamp_ns``."""
        episode = int(values["episode"])
        if episode in self._records:
            return  # a repeated report of a finished episode
        self._steps.setdefault(episode, {})[int(values["step"])] = (
            float(values["steering"]), float(values["speed"]))
        if self.dt is None:
            self.dt = (stamp_ns - int(values["previous_stamp_ns"])) / 1e9
        self._finish(episode)

    def outcome(self, values: dict[str, str]) -> None:
        """One ``/arl/episode/outcome`` report."""
        episode = int(values["episode"])
        self._outcomes[episode] = values
        self._finish(episode)

    def _finish(self, episode: int, *, strict: bool = False) -> None:
        values = self._outcomes.get(episode)
        if values is None:
            return
        steps = self._steps.get(episode, {})
        expected = int(values["steps"])
        if sorted(steps) != list(range(1, expected + 1)):
            if strict:
                raise ValueError(f"episode {episode} ended after {expected} steps but "
                                 f"{len(steps)} of its step reports are here; messages were "
                                 "lost")
            return
        steering, speed = zip(*(steps[i] for i in range(1, expected + 1)), strict=True)
        self._records[episode] = EpisodeRecord(
            values["outcome"], float(values["reward"]), float(values["route_completion"]),
            np.array(steering), np.array(speed), map_seed=int(values["map_seed"]))
        del self._steps[episode]

    def records(self) -> list[EpisodeRecord]:
        """The records of the episodes that have an outcome, in episode order.

        Raises:
            ValueError: If an episode's step reports are incomplete (messages were lost).
        """
        for episode in sorted(set(self._outcomes) - set(self._records)):
            self._finish(episode, strict=True)
        return [self._records[episode] for episode in sorted(self._outcomes)]

    @property
    def complete(self) -> bool:
        """Whether every episode with an outcome has all its step reports (they travel on
        another topic, so the last one may arrive after the outcome)."""
        return all(episode in self._records or len(self._steps.get(episode, {}))
                   >= int(values["steps"]) for episode, values in self._outcomes.items())

    @property
    def finished(self) -> list[int]:
        """Episodes that have an outcome, in the order of :meth:`records`."""
        return sorted(self._outcomes)

    @property
    def incomplete(self) -> list[int]:
        """Episodes with step reports but no outcome (a run cut short)."""
        return sorted(set(self._steps) - set(self._outcomes))  # finished ones are dropped
