"""``arl_adapter`` node: feeds episode outcomes to the paper's :class:`AdaptiveModule` and, per
request, sets the planner's ``retrain.updates`` and calls its ``~/retrain``."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import deque
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_srvs.srv import Trigger

from arl_planner.contract.topics import default_topics, namespaced
from arl_planner.rl.adaptive import AdaptiveConfig, AdaptiveModule, TrainingRequest
from arl_planner.rl.checkpoint import POLICY_FILE
from arl_planner.rl.policy import resolve_policy
from arl_planner.ros import params, ros_io
from arl_planner.ros.guard import CallbackGuard
from arl_planner.ros.node_main import run_node
from arl_planner.ros.params import Param

NODE_NAME = "arl_adapter"
PARAMS = {
    "policy": Param("checkpoint whose policy.json train_avg_reward is the threshold",
                    read_only=True),
    "train_avg_reward": Param("threshold; NaN reads it from the policy's policy.json",
                              read_only=True),
    "call_timeout": Param("seconds (wall clock) to wait for the planner's answer to a service "
                          "call before the request is given up", 0.5, 120.0, read_only=True),
    **{f"adaptive.{f.name}": Param(f"AdaptiveConfig.{f.name} (arl_planner/rl/adaptive.py)",
                                   read_only=True) for f in dataclasses.fields(AdaptiveConfig)},
}
"""The adapter's parameters; their defaults are in msg_configs/params/arl_adapter.yaml."""
RETRY_LATER = ("session is running", "too soon")
"""Refusals of ~/retrain after which a request waits and is tried again, not dropped."""


class Adapter(Node):
    """The adaptive module as a node (see docs/architecture.md, "ROS nodes")."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        params.declare(self, PARAMS)
        self.call_timeout = float(self.get_parameter("call_timeout").value)
        config = AdaptiveConfig(**{f.name: self.get_parameter(f"adaptive.{f.name}").value
                                   for f in dataclasses.fields(AdaptiveConfig)})
        self.module = AdaptiveModule(self._threshold(), config)
        self.topics = default_topics()
        ns = self.get_namespace()
        qos = {k: ros_io.qos_profile(s.qos) for k, s in self.topics.topics.items()}
        self.decisions = self.create_publisher(
            DiagnosticArray, namespaced(self.topics.adapter_decisions.name, ns),
            qos["adapter_decisions"])
        self.guard = CallbackGuard(self)
        for key, callback in (("episode_outcome", self._on_outcome), ("crash", self._on_crash),
                              ("planner_status", self._on_planner_status)):
            name = namespaced(self.topics.topics[key].name, ns)
            self.create_subscription(DiagnosticArray, name, self.guard.wrap(name, callback),
                                     qos[key])
        services = self.topics.services
        self.set_params = self.create_client(
            SetParameters, namespaced(services["planner_set_parameters"].name, ns))
        self.retrain = self.create_client(Trigger, namespaced(services["retrain"].name, ns))
        self.queue: deque[tuple[int, TrainingRequest]] = deque()
        self._unavailable_since: float | None = None
        """Since when (monotonic s) the planner's services have not been there for a request."""
        self.busy = False
        self.planner_training = False  # a request waits for the planner's running session
        self._call: tuple[Future, float, int, TrainingRequest] | None = None
        """The service call in flight: future, when it was made (monotonic s), the outcome's
        stamp, the request. A call given up on may still be carried out by the planner."""
        # Wall clock: with use_sim_time, sim time stops when the bridge or planner does.
        self.create_timer(0.25, self._check_call, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.crashes = 0
        self.get_logger().info(f"threshold (training average reward) {self.module.average}")

    def _threshold(self) -> float:
        value = self.get_parameter("train_avg_reward").value
        if math.isfinite(value):
            return float(value)
        policy = self.get_parameter("policy").value
        path = resolve_policy(policy) / POLICY_FILE
        return float(json.loads(path.read_text(encoding="utf-8"))["train_avg_reward"])

    def _decide(self, stamp_ns: int, values: dict, message: str) -> None:
        # Every decision is published; the log says each kind at most once a second, so that
        # a burst of outcomes (garbage, or a flood of short episodes) cannot flood it.
        self.guard.log(message, f"{message}: {values}", info=True)
        self.decisions.publish(ros_io.diagnostic_array("arl_adapter", values, stamp_ns,
                                                       message=message))

    def _on_crash(self, msg: DiagnosticArray) -> None:
        values = ros_io.diagnostic_values(msg, "crash")
        self.crashes += 1
        self.guard.log("crash", f"crash event: {values}")

    def _on_planner_status(self, msg: DiagnosticArray) -> None:
        values = ros_io.diagnostic_values(msg, "planner_status")
        self.planner_training = values.get("training_state") == "training"
        self._next()

    def _on_outcome(self, msg: DiagnosticArray) -> None:
        # A stamp before 0 or a report over its size cap raises: the guard drops it.
        values = ros_io.diagnostic_values(msg, "episode_outcome")
        stamp = ros_io.from_time(msg.header.stamp)
        try:
            requests = self.module.observe_episode(float(values["reward"]), values["outcome"],
                                                   int(values["steps"]))
        except (KeyError, ValueError) as exc:
            self._decide(stamp, {"error": str(exc)}, "ignored a malformed outcome")
            return
        self._decide(stamp, {"episode": values.get("episode", ""), "outcome": values["outcome"],
                             "reward": values["reward"], "average": self.module.average,
                             "crashes_seen": self.crashes,
                             "dropped_messages": sum(self.guard.dropped.values()),
                             "requests": ",".join(r.rule for r in requests) or "none",
                             "reasons": "; ".join(r.reason for r in requests)},
                     "retrain" if requests else "no retraining")
        self.queue.extend((stamp, r) for r in requests)
        self._next()

    def _next(self) -> None:
        if self.busy or self.planner_training or not self.queue:
            return
        if not (self.set_params.service_is_ready() and self.retrain.service_is_ready()):
            # Discovery can lag the first outcome: wait up to call_timeout (the timer retries)
            # before the queued requests are dropped.
            now = time.monotonic()
            self._unavailable_since = self._unavailable_since or now
            if now - self._unavailable_since < self.call_timeout:
                return
            stamp, request = self.queue.popleft()
            self._decide(stamp, {"rule": request.rule, "updates": request.updates},
                         "dropped: the planner's services are not available")
            self._next()
            return
        self._unavailable_since = None
        stamp, request = self.queue.popleft()
        self.busy = True
        param = Parameter("retrain.updates", Parameter.Type.INTEGER, request.updates)
        self._watch(self.set_params.call_async(SetParameters.Request(
            parameters=[param.to_parameter_msg()])), stamp, request, self._on_params_set)

    def _watch(self, future: Future, stamp: int, request: TrainingRequest,
               done: Callable[[Future, int, TrainingRequest], None]) -> None:
        self._call = (future, time.monotonic(), stamp, request)

        def on_done(f: Future) -> None:
            if self._call is not None and self._call[0] is f:  # not one given up on
                self._call = None
                done(f, stamp, request)

        future.add_done_callback(on_done)

    def _check_call(self) -> None:
        if self._call is None:
            self._next()  # a request refused as too soon is tried again
            return
        if self._call[0].done() or time.monotonic() - self._call[1] < self.call_timeout:
            return
        future, _, stamp, request = self._call
        self._call = None
        future.cancel()
        self.busy = False
        self._decide(stamp, {"rule": request.rule, "updates": request.updates},
                     f"service call timed out after {self.call_timeout} s: the planner does "
                     "not answer")
        self._next()

    def _failed(self, future: Future, stamp: int, request: TrainingRequest) -> bool:
        if future.exception() is None and future.result() is not None:
            return False
        self.busy = False
        self._decide(stamp, {"rule": request.rule, "error": repr(future.exception())},
                     "service call failed")
        self._next()
        return True

    def _on_params_set(self, future: Future, stamp: int, request: TrainingRequest) -> None:
        if self._failed(future, stamp, request):
            return
        result = future.result().results[0]
        if not result.successful:
            self.busy = False
            self._decide(stamp, {"rule": request.rule, "reason": result.reason},
                         "planner refused retrain.updates")
            self._next()
            return
        self._watch(self.retrain.call_async(Trigger.Request()), stamp, request,
                    self._on_retrained)

    def _on_retrained(self, future: Future, stamp: int, request: TrainingRequest) -> None:
        if self._failed(future, stamp, request):
            return
        self.busy = False
        response = future.result()
        if not response.success and any(why in response.message for why in RETRY_LATER):
            # Not a decision: the request waits until the planner reports it is idle (or, too
            # soon after the last call, for the next timer tick).
            self.queue.appendleft((stamp, request))
            self.planner_training = "session is running" in response.message
            return
        self._decide(stamp, {"rule": request.rule, "updates": request.updates,
                             "reason": request.reason, "retrain_success": response.success,
                             "retrain_message": response.message},
                     "retrain started" if response.success else "retrain refused")
        self._next()


def main(args: list[str] | None = None) -> None:
    """Run the adapter until shutdown."""
    run_node(NODE_NAME, Adapter, args)


if __name__ == "__main__":
    main()
