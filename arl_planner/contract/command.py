"""The command ``[steering, throttle]``, each in [-1, 1]: its one check, for the simulator's env
(which refuses a bad action) and the bridge (which applies the safe stop, or clamps); and the
steering filter that ``arl eval --steering-alpha`` and the planner's ``steering_alpha`` apply."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

COMMAND_SIZE = 2
PREVIEW = 4
"""A message shows at most twice this many values: a 100 000-axis Joy is named, not printed."""


def preview(values: np.ndarray, shown: int = PREVIEW) -> str:
    """``values`` for a log line, short whatever their size."""
    if values.size <= 2 * shown:
        return str(values.tolist())
    head = ", ".join(str(v) for v in values[:shown].tolist())
    return f"[{head}, ...] ({values.size} values)"


@dataclass(frozen=True)
class CommandCheck:
    """What :func:`check_command` found.

    Attributes:
        command: The command to apply: the values, clamped to [-1, 1]; None when unusable.
        problem: What is wrong, naming the values; None when nothing is.
    """

    command: np.ndarray | None
    problem: str | None


def check_command(values: Any, *, noun: str = "command", tolerance: float = 0.0) -> CommandCheck:
    """Check ``values`` as a command: two finite numbers in [-1, 1].

    A command of another size, or with a value that is not finite, is unusable; one with values
    out of range (by more than ``tolerance``) is usable once clamped, and says so.
    """
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.shape != (COMMAND_SIZE,):
        return CommandCheck(None, f"{noun} {preview(array)} has {array.size} values, expected "
                                  f"{COMMAND_SIZE} ([steering, throttle])")
    if not np.isfinite(array).all():
        return CommandCheck(None, f"{noun} {array.tolist()} is not finite, expected values in "
                                  "[-1, 1]")
    clamped = np.clip(array, -1.0, 1.0)
    if np.any(np.abs(array - clamped) > tolerance):
        return CommandCheck(clamped, f"{noun} {array.tolist()} is out of range, expected values "
                                     "in [-1, 1]")
    return CommandCheck(clamped, None)


def check_steering_alpha(alpha: Any) -> float:
    """``alpha`` as a steering filter's gain: a number in (0, 1] (1: no filter)."""
    if (isinstance(alpha, bool) or not isinstance(alpha, numbers.Real)
            or not 0 < float(alpha) <= 1):
        raise ValueError(f"steering alpha {alpha!r} is not a number in (0, 1], expected e.g. "
                         "0.7 (1: no filter)")
    return float(alpha)


def smooth_steering(command: np.ndarray, applied_steering: float,
                    alpha: float) -> npt.NDArray[np.float32]:
    """``command`` with its steering moved only ``alpha`` of the way from the steering last
    applied (an exponential moving average of the commands: less jitter, some lag); the
    throttle as it is. ``alpha`` 1 returns the command unchanged."""
    smoothed = np.array(command, dtype=np.float32)
    smoothed[0] = applied_steering + alpha * (smoothed[0] - applied_steering)
    return smoothed
