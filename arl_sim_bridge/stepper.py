"""The bridge's episode loop as plain logic: an :class:`ArlDrivingEnv` with a sim clock that
runs on across episodes, command sanitising and the key/value reports the node publishes.

No rclpy here, so the node stays a thin translation layer and this stays testable.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from arl_planner.contract import outcomes
from arl_planner.contract.command import check_command
from arl_planner.contract.frame import Frame
from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv

SAFE_COMMAND = np.array(outcomes.SAFE_COMMAND)
"""Straight wheels, full brake: what replaces a missing, stale or unusable command."""


def sanitize_command(axes: Any) -> tuple[np.ndarray, str | None]:
    """Return the command to apply for received ``axes`` and why it differs (None if it does not).

    Wrong length or non-finite values are rejected (the safe command is applied instead);
    finite values out of [-1, 1] are clamped.
    """
    check = check_command(axes)
    if check.command is None:
        return SAFE_COMMAND.copy(), f"{check.problem}; applied the safe stop"
    if check.problem is not None:
        return check.command, f"{check.problem}; clamped to {check.command.tolist()}"
    return check.command, None


@dataclass(frozen=True)
class StepReport:
    """What one bridge step produced, ready to publish."""

    frame: Frame
    step: dict[str, Any]
    outcome: dict[str, Any] | None
    crash: dict[str, Any] | None


class Stepper:
    """Episodes of a scenario on one seed, as the bridge runs them.

    Episode ``n`` is what ``ArlDrivingEnv(scenario)`` gives after ``reset(seed=seed)`` followed
    by ``n`` plain ``reset()`` calls (training maps), so the env reproduces any bridge run
    offline; with ``held_out``, it is ``arl eval``'s episode ``n`` (map ``EVAL_SEED_START + n``,
    reset seed ``seed + n``), so a stack and ``arl eval`` drive the same episodes. Stamps are
    the env's step time plus the end time of all previous episodes, so sim time never repeats.

    Args:
        scenario: Scenario name or YAML path.
        seed: Seed of the first reset.
        held_out: Drive the held-out maps in order, as ``arl eval`` does.
    """

    def __init__(self, scenario: str, seed: int, *, held_out: bool = False) -> None:
        self.env = ArlDrivingEnv(scenario)
        self.scenario_name = scenario
        self.seed = seed
        self.held_out = held_out
        self.episodes = 0
        self.dt_ns = round(1e9 / self.env.scenario.episode.policy_hz)
        self._offset_ns = 0
        self._first = True
        self.frame = self.reset()

    def reset(self) -> Frame:
        """Start the next episode (the sim clock moves one step past the previous one). An
        episode cut short by a reset keeps its number, without an outcome; the next one gets
        the next number."""
        if self.env.world is not None:
            self._offset_ns = self.frame.stamp_ns + self.dt_ns
            if not self.done:
                self.episodes += 1
        if self.held_out:
            self.env.reset(seed=self.seed + self.episodes,
                           options={"map_seed": EVAL_SEED_START + self.episodes})
        else:
            self.env.reset(seed=self.seed if self._first else None)
        self._first = False
        self.episode_reward = 0.0
        self.frame = self._stamped(self.env.last_frame())
        return self.frame

    def _stamped(self, frame: Frame) -> Frame:
        return replace(frame, stamp_ns=self._offset_ns + frame.stamp_ns)

    def step(self, command: np.ndarray) -> StepReport:
        """Apply a sanitised command for one step; on episode end, report it (no auto-reset)."""
        previous = self.frame.stamp_ns
        _, reward, terminated, truncated, info = self.env.step(command)
        self.episode_reward += reward
        self.frame = self._stamped(self.env.last_frame())
        step = {"step": info["step"], "reward": reward, **info["reward_terms"],
                "steering": float(command[0]), "throttle": float(command[1]),
                "speed": info["speed"], "terminated": terminated, "truncated": truncated,
                "previous_stamp_ns": previous, "episode": self.episodes}
        outcome = crash = None
        if terminated or truncated:
            outcome = {"outcome": info["outcome"], "reward": self.episode_reward,
                       "steps": info["step"], "route_completion": info["route_completion"],
                       "scenario": self.scenario_name, "seed": self.seed,
                       "map_seed": info["map_seed"], "episode": self.episodes}
            if info["outcome"] in outcomes.FAILURE_OUTCOMES:
                odom = self.frame.odom
                crash = {"event": info["outcome"], "x": odom.x, "y": odom.y,
                         "speed": odom.speed, "step": info["step"], "episode": self.episodes}
            self.episodes += 1
        return StepReport(self.frame, step, outcome, crash)

    @property
    def done(self) -> bool:
        """Whether the current episode has ended."""
        return self.env.world is not None and self.env.world.outcome is not None

