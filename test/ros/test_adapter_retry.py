"""The adapter against a planner that refuses: a request refused as ``too soon`` or because a
``session is running`` waits and is tried again, and is decided once, when it is accepted. The
adapter and a stand-in planner (its ``retrain.updates`` parameter and ``~/retrain`` service
under the planner's names) run in this process, with discovery off."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import Trigger

from arl_planner.contract.topics import default_topics
from arl_planner.ros import ros_io

pytestmark = pytest.mark.ros

TOPICS = default_topics()
ANSWERS = [(False, "too soon: the last session was accepted 0.01 s ago"),
           (False, "a training session is running (policy version 0); try again when it ends"),
           (True, "started 10 updates on 600 transitions (policy version 0)")]
"""What the stand-in planner answers to its first three ``~/retrain`` calls."""


def test_a_refused_request_is_retried_until_the_planner_takes_it(
        in_process: Callable[..., Any]) -> None:
    from arl_planner.ros.adapter_node import Adapter

    env = in_process()
    planner = env.add(rclpy.create_node("arl_planner"))
    planner.declare_parameter("retrain.updates", 10)
    calls: list[float] = []

    def retrain(_request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        calls.append(time.monotonic())
        response.success, response.message = ANSWERS[min(len(calls), len(ANSWERS)) - 1]
        return response

    planner.create_service(Trigger, TOPICS.services["retrain"].name, retrain)
    adapter = env.add(Adapter())
    probe = env.add(rclpy.create_node("arl_test_probe"))
    decisions: list[DiagnosticArray] = []
    probe.create_subscription(DiagnosticArray, TOPICS.adapter_decisions.name, decisions.append,
                              ros_io.qos_profile(TOPICS.adapter_decisions.qos))
    outcome = probe.create_publisher(DiagnosticArray, TOPICS.topics["episode_outcome"].name,
                                     ros_io.qos_profile(TOPICS.topics["episode_outcome"].qos))
    status = probe.create_publisher(DiagnosticArray, TOPICS.topics["planner_status"].name,
                                    ros_io.qos_profile(TOPICS.topics["planner_status"].qos))
    env.spin_until(lambda: (outcome.get_subscription_count() > 0
                            and adapter.retrain.service_is_ready()),
                   "the adapter's subscription and the planner's services")
    # A crash: the failure rule asks for a session.
    outcome.publish(ros_io.diagnostic_array("episode_outcome", {
        "episode": 0, "outcome": "crash_vehicle", "reward": 1.0, "steps": 50}, 1))
    env.spin_until(lambda: len(calls) == 2, "the first call and its retry after 'too soon'")
    # Refused as 'session is running': the request waits for the planner's status to say idle.
    time.sleep(0.6)
    for _ in range(20):
        env.executor.spin_once(timeout_sec=0.02)
    assert len(calls) == 2, "retried while the planner reported a running session"
    status.publish(ros_io.diagnostic_array("planner_status", {"training_state": "idle"}, 2))
    env.spin_until(lambda: any(d.status[0].message == "retrain started" for d in decisions),
                   "the accepted request's decision")
    for _ in range(20):
        env.executor.spin_once(timeout_sec=0.02)
    made = [d.status[0].message for d in decisions]
    assert len(calls) == 3, calls
    assert made == ["retrain", "retrain started"], made  # the refusals were not decisions
    values = {kv.key: kv.value for kv in decisions[-1].status[0].values}
    assert values["rule"] == "significant_drop" and values["retrain_success"] == "True"
