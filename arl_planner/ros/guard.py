"""Callbacks that no message can break: a callback that raises drops its message, counts it,
and says why in a log line throttled per topic; nothing reaches the executor."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from rclpy.node import Node

LOG_PERIOD_S = 1.0
"""At most one log line per topic (or other key) in this many seconds."""
MAX_KEYS = 256
"""Keys whose last log time is kept (all are forgotten beyond it)."""
MAX_LINE = 2000
"""Characters of a log line at most (a message can hold megabytes)."""


class CallbackGuard:
    """Guards a node's callbacks.

    Args:
        node: Whose logger says why.
        on_drop: Also told each reason (e.g. to put it in the node's status).
    """

    def __init__(self, node: Node, on_drop: Callable[[str], None] | None = None) -> None:
        self.node, self.on_drop = node, on_drop
        self.dropped: Counter[str] = Counter()
        """Messages dropped, per topic."""
        self._logged: dict[str, float] = {}

    def wrap(self, topic: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """``callback``, guarded: an exception drops the message (see :meth:`drop`)."""

        def guarded(msg: Any) -> None:
            try:
                callback(msg)
            except Exception as exc:  # any bad message, by design: the node goes on
                self.drop(topic, f"{type(exc).__name__}: {exc}")

        return guarded

    def drop(self, topic: str, reason: str) -> None:
        """Count a message of ``topic`` dropped for ``reason``, and log it (throttled)."""
        self.dropped[topic] += 1
        text = f"dropped a message on {topic} ({self.dropped[topic]} so far): {reason}"
        if self.on_drop is not None:
            self.on_drop(text)
        self.log(topic, text)

    def log(self, key: str, text: str, *, info: bool = False) -> bool:
        """Log ``text`` (a warning, or with ``info`` at info level) unless ``key`` logged in
        the last second; return whether it was logged."""
        now = time.monotonic()
        if now - self._logged.get(key, float("-inf")) < LOG_PERIOD_S:
            return False
        if len(self._logged) >= MAX_KEYS:
            self._logged.clear()
        self._logged[key] = now
        # Two call sites: rclpy fixes a call site's severity at its first call.
        if info:
            self.node.get_logger().info(text[:MAX_LINE])
        else:
            self.node.get_logger().warning(text[:MAX_LINE])
        return True
