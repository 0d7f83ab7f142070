"""CallbackGuard: a raising callback drops its message, counts it and logs it, throttled per
key, at either severity from one guard."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.node import Node

from arl_planner.ros.guard import CallbackGuard


@pytest.fixture
def node(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=99)
    made = Node("guard_test", context=context)
    yield made
    made.destroy_node()
    rclpy.try_shutdown(context=context)


def test_a_raising_callback_is_dropped_counted_and_logged_once_a_second(node) -> None:
    reasons: list[str] = []
    guard = CallbackGuard(node, on_drop=reasons.append)
    seen: list[int] = []

    def callback(msg: int) -> None:
        if msg < 0:
            raise ValueError(f"negative {msg}")
        seen.append(msg)

    wrapped = guard.wrap("/t", callback)
    for msg in (1, -1, -2, 3):
        wrapped(msg)
    assert seen == [1, 3] and guard.dropped["/t"] == 2
    assert reasons == ["dropped a message on /t (1 so far): ValueError: negative -1",
                       "dropped a message on /t (2 so far): ValueError: negative -2"]
    # One guard logs at both severities (rclpy fixes one call site's severity), per key.
    assert guard.log("a", "first", info=True) and not guard.log("a", "again", info=True)
    assert guard.log("b", "a warning") and guard.log("c", "info again", info=True)
