"""Reward and termination, as the paper's code ran them (docs/paper_notes.md).

Dense: ``driving * progress * lateral_factor + speed * v / v_max - steering_rate * |Δsteering|``
(the last term is not the paper's: 0 unless a model asks for smooth steering); a terminal
outcome's reward replaces the dense one.
"""

from __future__ import annotations

from dataclasses import dataclass

from arl_planner.contract.outcomes import OUTCOMES
from arl_sim_bridge.scenario import RewardConfig


@dataclass(frozen=True)
class RewardTerms:
    """One step's reward and the terms it is made of."""

    progress: float        # metres gained along the reference lane
    lateral_factor: float  # 1 without the lateral reward
    driving: float
    speed: float
    smoothness: float      # -steering_rate * |Δsteering| (0 when the term is off)
    terminal: float
    total: float


def lateral_factor(lateral: float, lane_width: float) -> float:
    """``clip(1 - 2|lateral| / lane_width, 0, 1)``: 1 on the lane centre, 0 at its edge."""
    return min(max(1.0 - 2.0 * abs(lateral) / lane_width, 0.0), 1.0)


def step_reward(config: RewardConfig, *, progress: float, lateral: float, lane_width: float,
                speed: float, max_speed: float, outcome: str | None,
                steering_change: float = 0.0) -> RewardTerms:
    """Compute one step's reward.

    Args:
        config: Reward coefficients and terminal rewards.
        progress: Longitudinal progress along the reference lane this step [m].
        lateral: Lateral offset from the lane centre [m].
        lane_width: Width of that lane [m].
        speed: Ego speed [m/s].
        max_speed: Ego top speed [m/s].
        outcome: The terminal outcome reached this step, or None. A timeout is not terminal
            for the reward: it keeps the dense reward (the episode is truncated, not failed).
        steering_change: This step's steering command less the previous step's (in [-2, 2]).
    """
    factor = lateral_factor(lateral, lane_width) if config.lateral else 1.0
    driving = config.driving * progress * factor
    speed_term = config.speed * speed / max_speed
    smoothness = -config.steering_rate * abs(steering_change)
    if outcome is None or outcome == "timeout":
        return RewardTerms(progress, factor, driving, speed_term, smoothness, 0.0,
                           driving + speed_term + smoothness)
    if outcome not in OUTCOMES:
        raise ValueError(f"unknown outcome {outcome!r}, expected one of {OUTCOMES}")
    terminal = float(getattr(config, outcome))
    return RewardTerms(progress, factor, driving, speed_term, smoothness, terminal, terminal)
