"""What the planner node decides, without ROS: the policy it drives with (or why none), the
command for each frame, the watchdog, the retrain requests it accepts and its status.

The node (``arl_planner.ros.planner_node``) only converts messages, publishes, logs and keeps
the lifecycle; every rule lives here and is unit-tested without a ROS graph. Times are the
caller's monotonic seconds.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.contract.command import check_steering_alpha, smooth_steering
from arl_planner.contract.frame import Frame
from arl_planner.contract.observation import ObservationError, ObservationLayout, build_observation
from arl_planner.contract.outcomes import SAFE_COMMAND
from arl_planner.contract.topics import FRAME_TOPICS
from arl_planner.rl.checkpoint import CheckpointError, load_policy, load_trainable
from arl_planner.rl.networks import Actor
from arl_planner.rl.online_learner import OnlineLearner
from arl_planner.rl.policy import resolve_policy
from arl_planner.rl.stream import FrameAssembler, Transition, TransitionCollector

LOG_REPEAT_S = 1.0
"""A safe command's reason is logged at most this often per cause (the reason without its
values): a burst of garbage that alternates causes gives a few lines a second, not one a
frame."""
MAX_LOG_KINDS = 64
"""Causes whose last log time is kept (all are forgotten beyond it)."""
_VALUES = re.compile(r"\[[^\]]*\]|\([^)]*\)|'[^']*'|-?\d[\d.e+-]*|nan|inf")


def _cause(reason: str) -> str:
    """A reason without the values in it (numbers, quoted and bracketed parts): what stays
    the same when one bad input repeats with other values."""
    return _VALUES.sub("#", reason)[:160]


@dataclass
class DrivingPolicy:
    """The policy a planner drives with, or why it has none.

    Attributes:
        learner: The trainable agent (None: refused, or inference only).
        actor: An inference-only checkpoint's actor (when ``learner`` is None).
        refusal: Why no policy drives (every command is then the safe one).
        no_learning: Why a policy that drives cannot be trained.
        loaded: What was loaded, for the log.
    """

    learner: OnlineLearner | None = None
    actor: Actor | None = None
    refusal: str | None = None
    no_learning: str = ""
    loaded: str = ""

    @property
    def driving_actor(self) -> Actor | None:
        """The actor that answers frames now (a session swaps the learner's in)."""
        return self.learner.actor if self.learner is not None else self.actor


def load_driving_policy(policy: str, *, capacity: int, min_transitions: int,
                        layout: ObservationLayout | None = None) -> DrivingPolicy:
    """Load ``policy`` (a shipped name or a directory) to drive and learn with.

    A trainable checkpoint gets an :class:`OnlineLearner`; an inference-only one (actor and
    policy.json) drives without learning; anything else is refused with the reason.
    """
    def refused(exc: Exception) -> DrivingPolicy:
        return DrivingPolicy(refusal=f"refused policy {policy!r}: {exc}; publishing safe "
                                     "commands only")

    try:
        path = resolve_policy(policy)
    except FileNotFoundError as exc:
        return refused(exc)
    try:
        agent, info = load_trainable(path, layout=layout)
    except CheckpointError as exc:
        try:
            actor, _ = load_policy(path, layout=layout)
        except CheckpointError as actor_exc:
            return refused(actor_exc)
        return DrivingPolicy(actor=actor, no_learning=f"policy {policy!r} cannot be trained: "
                                                       f"{exc}")
    learner = OnlineLearner(agent, info, capacity=capacity, min_transitions=min_transitions)
    return DrivingPolicy(learner=learner,
                         loaded=f"loaded policy {path} (trained {info.steps_trained} steps)")


class Watchdog:
    """Fires once when a stream that began has given no complete frame for ``timeout`` s."""

    def __init__(self, now: float) -> None:
        self.last_stamp: int | None = None
        self.reset(now)

    def reset(self, now: float) -> None:
        """Start afresh: nothing heard yet."""
        self.last_frame_at, self.last_stamp, self.fired = now, None, False

    def frame(self, stamp_ns: int, now: float) -> None:
        """A complete frame arrived: re-arm."""
        self.last_frame_at, self.last_stamp, self.fired = now, stamp_ns, False

    def check(self, now: float, timeout: float, pending: tuple[int, list[str]] | None
              ) -> tuple[int, str] | None:
        """The stamp to answer with the safe command and why, once per silence; else None.

        Args:
            now: Monotonic seconds.
            timeout: Silence that fires it [s].
            pending: The newest incomplete frame's stamp and missing parts, if any.
        """
        if self.fired or now - self.last_frame_at < timeout:
            return None
        if pending is None and self.last_stamp is None:
            return None  # nothing has ever arrived: no stream to guard yet
        self.fired = True
        if pending is not None:
            stamp, missing = pending
            return stamp, f"no complete frame for {timeout} s: missing {missing}"
        assert self.last_stamp is not None  # with neither, it returned above
        return self.last_stamp, f"no frame for {timeout} s: inputs stopped arriving"


@dataclass(frozen=True)
class Command:
    """The answer to one frame.

    Attributes:
        action: ``[steering, throttle]``.
        observation: The observation it was computed from (None: the frame had none).
        reason: Why it is the safe command (None: the policy's).
        log: Whether the reason is due in the log (new, or not logged for a while).
    """

    action: np.ndarray
    observation: np.ndarray | None = None
    reason: str | None = None
    log: bool = False


class PlannerCore:
    """The planner's state between frames.

    Args:
        policy: What drives (:func:`load_driving_policy`).
        layout: The observation layout.
        now: Monotonic seconds.
        steering_alpha: The steering filter's gain (:func:`smooth_steering`); 1: none.

    Raises:
        ValueError: If ``steering_alpha`` is not in (0, 1].
    """

    def __init__(self, policy: DrivingPolicy, layout: ObservationLayout, now: float, *,
                 steering_alpha: float = 1.0) -> None:
        self.policy, self.layout = policy, layout
        self.steering_alpha = check_steering_alpha(steering_alpha)
        self.collector = TransitionCollector()
        self.frames = self.safe_commands = self.dropped = 0
        """Complete frames answered, safe commands among the answers, messages dropped."""
        self.last_reason = policy.refusal or ""
        self._logged_at: dict[str, float] = {}
        self._retrain_at = -np.inf
        self.restart(now)

    def restart(self, now: float) -> None:
        """Forget parts of frames and re-arm the watchdog (on activation)."""
        self.assembler = FrameAssembler(FRAME_TOPICS)
        self.watchdog = Watchdog(now)

    # --- driving ---------------------------------------------------------------------------

    def add_part(self, key: str, stamp_ns: int, msg: Any, now: float) -> dict[str, Any] | None:
        """Store one part of a frame; return every part once the frame is complete."""
        parts = self.assembler.add(key, stamp_ns, msg)
        if parts is not None:
            self.frames += 1
            self.watchdog.frame(stamp_ns, now)
            self.assembler.discard_up_to(stamp_ns)
        return parts

    def command(self, stamp_ns: int, frame: Frame, now: float) -> Command:
        """The command for a complete frame, its steering filtered; its transition (with the
        command the simulator applied) goes to the learner."""
        try:
            obs = build_observation(frame, self.layout)
        except ObservationError as exc:
            return self.safe(f"malformed frame: {exc}", now)
        actor = self.policy.driving_actor
        if actor is None:
            return self.safe(self.policy.refusal or "no policy", now, obs)
        action = actor.act(obs)
        if self.steering_alpha != 1.0:
            action = smooth_steering(action, float(frame.cmd_applied[0]), self.steering_alpha)
        self._learn(self.collector.observation(stamp_ns, obs, frame.cmd_applied))
        return Command(np.asarray(action, dtype=np.float32), obs)

    def safe(self, reason: str, now: float, observation: np.ndarray | None = None) -> Command:
        """The safe command, counted, with whether ``reason`` is due in the log."""
        self.safe_commands += 1
        kind = _cause(reason)
        log = now - self._logged_at.get(kind, -np.inf) > LOG_REPEAT_S
        if log:
            if len(self._logged_at) >= MAX_LOG_KINDS:
                self._logged_at.clear()
            self._logged_at[kind] = now
        self.last_reason = reason
        return Command(np.asarray(SAFE_COMMAND, dtype=np.float32), observation, reason, log)

    def drop(self, reason: str) -> None:
        """Count a message that was dropped (it is not part of any frame or transition)."""
        self.dropped += 1
        self.last_reason = reason

    def step_report(self, stamp_ns: int, values: dict[str, str]) -> None:
        """Join a step report with its observations into a transition for the learner.

        Raises:
            ValueError: For a report that lacks a key or holds a bad value (it loses its
                transition, nothing else; the node counts it with :meth:`drop`).
        """
        self._learn(self.collector.step(stamp_ns, values))

    def check_watchdog(self, now: float, timeout: float) -> tuple[int, Command] | None:
        """The stamp to answer and the safe command, once a stream falls silent for
        ``timeout`` s; else None."""
        fired = self.watchdog.check(now, timeout, self.assembler.newest_incomplete())
        if fired is None:
            return None
        stamp, reason = fired
        self.assembler.discard_up_to(stamp)
        return stamp, self.safe(reason, now)

    def _learn(self, transition: Transition | None) -> None:
        if transition is not None and self.policy.learner is not None:
            self.policy.learner.add(transition)

    # --- learning --------------------------------------------------------------------------

    def retrain(self, updates: int, now: float, *, min_interval: float = 0.0,
                save_dir: Path | None = None,
                on_done: Callable[[str], None] | None = None) -> tuple[bool, str]:
        """Start a session of ``updates`` TD3 updates, refused within ``min_interval`` s of
        the last accepted one; return (started, why / what)."""
        learner = self.policy.learner
        if learner is None:
            return False, self.policy.refusal or self.policy.no_learning
        since = now - self._retrain_at
        if since < min_interval and not learner.training:  # running: it says so
            return False, (f"too soon: the last accepted ~/retrain was {since:.3f} s ago, "
                           f"calls must be at least {min_interval} s apart "
                           "(retrain.min_interval)")
        started, message = learner.start(updates, save_dir=save_dir, on_done=on_done)
        if started:
            self._retrain_at = now
        return started, message

    def cancel(self) -> tuple[bool, str]:
        """Cancel the running session (it rolls back: nothing is swapped in or saved)."""
        if self.policy.learner is None:
            return False, self.policy.refusal or self.policy.no_learning
        return self.policy.learner.cancel()

    # --- status ----------------------------------------------------------------------------

    def status(self, policy_name: str) -> tuple[dict[str, Any], bool]:
        """The status values the node publishes, and whether they report an error."""
        learner = self.policy.learner
        values = {"policy": policy_name,
                  "policy_version": learner.version if learner else -1,
                  "training_state": learner.state if learner else (
                      "refused" if self.policy.refusal else "inference_only"),
                  "buffer_size": len(learner.buffer) if learner else 0,
                  "updates_done": learner.updates_done if learner else 0,
                  "frames": self.frames, "safe_commands": self.safe_commands,
                  "dropped_messages": self.dropped,
                  "last_reason": self.last_reason,
                  "last_session": learner.last_message if learner else ""}
        return values, self.policy.refusal is not None
