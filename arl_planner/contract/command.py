"""The command ``[steering, throttle]``, each in [-1, 1]: its one check, for the simulator's env
(which refuses a bad action) and the bridge (which applies the safe stop, or clamps)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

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
