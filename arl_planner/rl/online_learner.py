"""Online learning for the planner node: a replay buffer filled from the stream and TD3 training
sessions in a background thread, whose actor replaces the driving one atomically."""

from __future__ import annotations

import copy
import ctypes
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from arl_planner.rl.checkpoint import PolicyInfo, save_agent
from arl_planner.rl.networks import Actor
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.stream import Transition
from arl_planner.rl.td3 import NETWORK_FILES, TD3

_MALLOC_TRIM = getattr(ctypes.CDLL(None), "malloc_trim", None)
"""glibc's ``malloc_trim`` (None under a C library without it)."""


def release_free_heap() -> bool:
    """Give the heap's free pages back to the system (glibc's ``malloc_trim(0)``; a few ms).

    A session allocates and frees megabytes (the rollback copy, the batches' temporaries, the
    old actor), which the allocator otherwise keeps: ``bench/learner_rss.py`` measures the
    learner's RSS 10-17 MB lower with this over 40-60 sessions. Return whether anything was
    called.
    """
    if _MALLOC_TRIM is None:
        return False
    _MALLOC_TRIM(0)
    return True


class SessionCancelled(RuntimeError):
    """Raised in a session's thread at its next mini-batch once :meth:`OnlineLearner.cancel`
    was called."""


class OnlineLearner:
    """The planner's learner.

    The driving actor is a copy of the agent's: a session trains the agent (and only the
    agent) in its thread, then swaps a fresh copy in, so inference never sees half-updated
    weights.

    Args:
        agent: The TD3 agent loaded from the checkpoint.
        info: Its policy.json contents.
        capacity: Replay buffer size.
        min_transitions: Transitions needed before a session may start (at least one batch).
    """

    def __init__(self, agent: TD3, info: PolicyInfo, *, capacity: int,
                 min_transitions: int) -> None:
        self.agent, self.info = agent, info
        self.buffer = ReplayBuffer(agent.state_dim, agent.action_dim, capacity, seed=0)
        self.min_transitions = max(min_transitions, agent.config.batch_size)
        self.actor: Actor = self._snapshot()
        self.version = 0
        self.updates_done = 0
        self.state = "idle"
        self.last_message = ""
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()

    def _snapshot(self) -> Actor:
        return copy.deepcopy(self.agent.actor).eval().requires_grad_(False)

    def add(self, transition: Transition) -> None:
        """Store one transition (thread-safe against a running session's sampling)."""
        with self._lock:
            self.buffer.add(transition.state, transition.action, transition.next_state,
                            transition.reward, transition.done)

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        """Mini-batch for `TD3.train`, drawn under the buffer lock; raises
        :class:`SessionCancelled` once the session was cancelled."""
        if self._cancel.is_set():
            raise SessionCancelled("cancelled")
        with self._lock:
            return self.buffer.sample(batch_size)

    @property
    def training(self) -> bool:
        """Whether a session is running."""
        return self._thread is not None and self._thread.is_alive()

    def start(self, updates: int, *, save_dir: Path | None = None,
              on_done: Callable[[str], None] | None = None) -> tuple[bool, str]:
        """Start a session of ``updates`` TD3 updates; return (started, why / what)."""
        if self.training:
            return False, (f"a training session is running (policy version {self.version}, "
                           f"{self.updates_done} updates done); try again when it ends")
        if len(self.buffer) < self.min_transitions:
            return False, (f"too few transitions: the buffer holds {len(self.buffer)}, a "
                           f"session needs at least {self.min_transitions}")
        if updates < 1:
            return False, f"retrain.updates is {updates}, expected >= 1"
        self.state = "training"
        self._cancel.clear()
        self._thread = threading.Thread(target=self._run, args=(updates, save_dir, on_done),
                                        name="arl-retrain", daemon=True)
        self._thread.start()
        return True, (f"started {updates} updates on {len(self.buffer)} transitions "
                      f"(policy version {self.version})")

    def cancel(self) -> tuple[bool, str]:
        """Stop the running session at its next update; it rolls back to the policy it
        started from, so nothing is swapped in or saved. Return (cancelled, why / what)."""
        if not self.training:
            return False, f"no training session is running (policy version {self.version})"
        self._cancel.set()
        return True, (f"cancelling the session: it rolls back to policy version "
                      f"{self.version}")

    def _agent_state(self) -> dict[str, Any]:
        agent = self.agent
        return copy.deepcopy({
            "networks": {n: getattr(agent, n).state_dict() for n in NETWORK_FILES},
            "optimizers": {n: getattr(agent, f"{n}_optimizer").state_dict()
                           for n in ("actor", "critic")},
            "total_it": agent.total_it})

    def _restore(self, state: dict[str, Any]) -> None:
        agent = self.agent
        for name, weights in state["networks"].items():
            getattr(agent, name).load_state_dict(weights)
        for name, optimizer in state["optimizers"].items():
            getattr(agent, f"{name}_optimizer").load_state_dict(optimizer)
        agent.total_it = state["total_it"]

    def _diverged(self, stats: dict[str, float]) -> str | None:
        bad = {k: v for k, v in stats.items() if not math.isfinite(v)}
        if bad:
            return f"non-finite {bad}"
        for name in NETWORK_FILES:
            if not all(bool(torch.isfinite(p).all()) for p in getattr(self.agent, name)
                       .parameters()):
                return f"non-finite {name} weights"
        return None

    def _run(self, updates: int, save_dir: Path | None,
             on_done: Callable[[str], None] | None) -> None:
        before = self._agent_state()
        try:
            stats = self.agent.train(self, updates)
            diverged = self._diverged(stats)
            if diverged is not None:  # a poisoned buffer must not replace a working policy
                self._restore(before)
                raise ValueError(f"the session diverged ({diverged}); rolled back to policy "
                                 f"version {self.version}, nothing swapped in or saved")
            self.actor = self._snapshot()  # one attribute store: the swap is atomic
            self.version += 1
            self.updates_done += updates
            message = (f"policy version {self.version}: {updates} updates, critic loss "
                       f"{stats.get('critic_loss', float('nan')):.4f}")
            if save_dir is not None:
                save_agent(self.agent, save_dir, metadata={
                    "observation_layout_hash": self.info.observation_layout_hash,
                    "train_avg_reward": self.info.train_avg_reward,
                    "steps_trained": self.info.steps_trained + len(self.buffer),
                    "policy_version": self.version})
                message += f"; saved to {save_dir}"
            self.state = "idle"
        except SessionCancelled:
            self._restore(before)
            self.state = "cancelled"
            message = (f"training session cancelled; rolled back to policy version "
                       f"{self.version}, nothing swapped in or saved")
        except (ValueError, RuntimeError, OSError) as exc:  # keep driving on the old actor
            self.state = "failed"
            message = f"training session failed: {exc}"
        self.last_message = message
        del before
        release_free_heap()
        if on_done is not None:
            on_done(message)
