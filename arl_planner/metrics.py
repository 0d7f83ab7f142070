"""Episode metrics shared by live evaluation (``arl eval``) and bag evaluation (``arl bag eval``).

Both build :class:`EpisodeRecord` objects, one per episode, and call :func:`summarise`, so the
numbers from a bag equal those reported live for the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arl_sim_bridge.reward import OUTCOMES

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


def summarise(episodes: list[EpisodeRecord], dt: float = 0.1) -> dict:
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
