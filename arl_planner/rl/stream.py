"""Plain logic of the planner's input stream: assembling frames from messages matched by stamp,
and turning the stream of observations and step reports into replay transitions."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np


class FrameAssembler:
    """Collects the messages of a frame, keyed by stamp, until every part is there.

    Args:
        keys: The parts a frame needs (``arl_planner.contract.topics.FRAME_TOPICS``).
        keep: Incomplete stamps kept; older ones are dropped (their messages were lost).
    """

    def __init__(self, keys: tuple[str, ...], keep: int = 8) -> None:
        self.keys = keys
        self.keep = keep
        self._pending: OrderedDict[int, dict[str, Any]] = OrderedDict()

    def add(self, key: str, stamp_ns: int, msg: Any) -> dict[str, Any] | None:
        """Store one message; return all parts of its frame once the frame is complete.

        A repeated frame (same stamp, published again) completes again and is returned again.
        """
        if key not in self.keys:
            raise ValueError(f"part {key!r} is not a frame part, expected one of {self.keys}")
        parts = self._pending.setdefault(stamp_ns, {})
        parts[key] = msg
        if len(parts) == len(self.keys):
            del self._pending[stamp_ns]
            return parts
        while len(self._pending) > self.keep:
            self._pending.popitem(last=False)
        return None

    def newest_incomplete(self) -> tuple[int, list[str]] | None:
        """The newest stamp still missing parts, and which parts; None if none."""
        if not self._pending:
            return None
        stamp = max(self._pending)
        return stamp, [k for k in self.keys if k not in self._pending[stamp]]

    def discard_up_to(self, stamp_ns: int) -> None:
        """Forget incomplete frames at or before ``stamp_ns`` (they were answered)."""
        for stamp in [s for s in self._pending if s <= stamp_ns]:
            del self._pending[stamp]


@dataclass(frozen=True)
class Transition:
    """One replay transition."""

    state: np.ndarray
    action: np.ndarray
    next_state: np.ndarray
    reward: float
    done: bool


class TransitionCollector:
    """Joins observations (by stamp) with the bridge's step reports into transitions.

    A step report stamped ``s`` names the stamp of the frame it started from
    (``previous_stamp_ns``); the action is the command the bridge applied, which the frame at
    ``s`` carries as ``cmd_applied``. ``done`` is ``terminated`` only: a timeout truncates and
    still bootstraps.

    Args:
        keep: Observations and reports kept while waiting for their partner.
    """

    def __init__(self, keep: int = 32) -> None:
        self.keep = keep
        self._obs: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._steps: OrderedDict[int, tuple[int, float, bool]] = OrderedDict()
        """Checked step reports: stamp -> (previous stamp, reward, terminated)."""

    def observation(self, stamp_ns: int, obs: np.ndarray, cmd_applied: np.ndarray
                    ) -> Transition | None:
        """Record a valid observation; return the transition it completes, if any."""
        self._obs[stamp_ns] = (obs, np.asarray(cmd_applied, dtype=np.float32))
        self._trim(self._obs)
        return self._link(stamp_ns)

    def step(self, stamp_ns: int, values: dict[str, str]) -> Transition | None:
        """Record a step report (``/arl/episode/step`` values); return its transition, if any.

        Raises:
            ValueError: For a report that lacks a key or holds a bad value (it is not kept).
        """
        self._steps[stamp_ns] = _step_values(values)
        self._trim(self._steps)
        return self._link(stamp_ns)

    def _trim(self, table: OrderedDict[int, Any]) -> None:
        while len(table) > self.keep:
            table.popitem(last=False)

    def _link(self, stamp_ns: int) -> Transition | None:
        values = self._steps.get(stamp_ns)
        if values is None or stamp_ns not in self._obs:
            return None
        previous_stamp, reward, terminated = values
        previous = self._obs.get(previous_stamp)
        if previous is None:
            return None
        del self._steps[stamp_ns]  # a repeated frame must not add the transition twice
        next_obs, action = self._obs[stamp_ns]
        return Transition(previous[0], action, next_obs, reward, terminated)


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _step_values(values: dict[str, str]) -> tuple[int, float, bool]:
    """``previous_stamp_ns``, ``reward`` and ``terminated`` of a step report, checked.

    Raises:
        ValueError: Naming the key that is missing or the value that is not what is expected.
    """
    missing = sorted({"previous_stamp_ns", "reward", "terminated"} - set(values))
    if missing:
        raise ValueError(f"step report lacks {missing}")
    try:
        previous = int(values["previous_stamp_ns"])
        reward = float(values["reward"])
    except ValueError as exc:
        raise ValueError(f"step report previous_stamp_ns {values['previous_stamp_ns']!r} / "
                         f"reward {values['reward']!r}: expected an int and a number") from exc
    if not abs(reward) <= _FLOAT32_MAX:  # NaN fails too
        raise ValueError(f"step report reward {values['reward']!r} is not a finite float32")
    if values["terminated"] not in ("True", "False"):
        raise ValueError(f"step report terminated {values['terminated']!r}, expected 'True' or "
                         f"'False'")
    return previous, reward, values["terminated"] == "True"
