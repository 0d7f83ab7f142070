"""``arl_planner`` node: assembles frames from the standard topics, runs the TD3 actor on the
shared observation, publishes ``/arl/cmd``, learns from the stream and serves ``~/retrain``."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import (
    LifecycleNode,
    LifecyclePublisher,
    LifecycleState,
    TransitionCallbackReturn,
)
from rclpy.parameter import Parameter
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import Joy, LaserScan
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, MultiArrayLayout
from std_srvs.srv import Trigger

from arl_planner.contract.config import ConfigError
from arl_planner.contract.observation import ObservationError, build_observation, default_layout
from arl_planner.contract.outcomes import SAFE_COMMAND
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.rl.checkpoint import CheckpointError, load_policy, load_trainable
from arl_planner.rl.learner import OnlineLearner
from arl_planner.rl.networks import Actor
from arl_planner.rl.policy import resolve_policy
from arl_planner.rl.stream import FrameAssembler, Transition, TransitionCollector
from arl_planner.ros import ros_io
from arl_planner.ros.node_main import run_node

MSG_TYPES = {"odom": Odometry, "lidar": LaserScan, "side": LaserScan, "centerline": PathMsg,
             "checkpoints": PathMsg, "cmd_applied": Joy}


def _int_range(text: str, lo: int, hi: int, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only,
                               integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])

NODE_NAME = "arl_planner"


def _check_save_dir(save_dir: str) -> None:
    """Refuse a save directory that is empty or inside the installed package (the shipped
    default policy among it): sessions must never overwrite what the stack ships."""
    package = Path(__file__).resolve().parents[1]
    target = Path(save_dir).resolve()
    if not save_dir or target == package or package in target.parents:
        raise ConfigError(f"save_dir {save_dir!r} is inside the installed package {package}, "
                          f"expected a directory of its own (default runs/planner)"
                          if save_dir else "save_dir is empty, expected a directory")


class Planner(LifecycleNode):
    """The TD3 planner, a lifecycle node (see docs/architecture.md, "ROS nodes"): configure
    loads the policy, activate starts answering frames; ``autostart`` does both at start."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.add_on_set_parameters_callback(self._on_set)
        self.declare_parameter("policy", "default", ParameterDescriptor(
            description="checkpoint directory, or 'default' for the shipped policy",
            read_only=True))
        self.declare_parameter("retrain.updates", 10, _int_range(
            "TD3 updates per ~/retrain session", 1, 1_000_000))
        self.declare_parameter("retrain.min_transitions", 0, _int_range(
            "transitions needed before a session (at least one batch)", 0, 10_000_000))
        self.declare_parameter("buffer_capacity", 100_000, _int_range(
            "replay buffer capacity", 1, 10_000_000, read_only=True))
        self.declare_parameter("watchdog_timeout", 0.5, ParameterDescriptor(
            description="no complete frame for this long [s]: publish the safe command",
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0)]))
        # Read-only: set where the node is started, not by anyone on the domain (a remote
        # save_dir would write checkpoints anywhere the process may write).
        self.declare_parameter("save_after_retrain", False, ParameterDescriptor(
            description="save a checkpoint to save_dir after each session", read_only=True))
        self.declare_parameter("save_dir", "runs/planner", ParameterDescriptor(
            description="checkpoint directory written after sessions (never inside the "
                        "installed package)", read_only=True))
        self.declare_parameter("publish_observation", False, ParameterDescriptor(
            description="debug: publish each observation on /arl/planner/observation",
            read_only=True))
        self.declare_parameter("min_cmd_subscribers", 1, _int_range(
            "subscribe to the frames only once /arl/cmd has this many subscriptions (the "
            "bridge, +1 with a recorder), so that no command goes unrecorded", 1, 100,
            read_only=True))
        self.declare_parameter("autostart", True, ParameterDescriptor(
            description="configure and activate at start; false: wait for a lifecycle manager "
                        "(~/change_state)", read_only=True))
        torch.set_num_threads(1)  # inference of one state; the learner shares the cores
        self.topics = default_topics()
        self._qos = {k: ros_io.qos_profile(s.qos) for k, s in self.topics.topics.items()}
        self.layout = default_layout()
        self.learner: OnlineLearner | None = None
        self.actor_only: Actor | None = None
        self.no_learning = ""
        self.refusal: str | None = None
        self.active = False
        self.failure = "see the log"
        """Why the last configure failed."""
        self._entities: list[Any] = []  # what on_configure creates and on_cleanup destroys
        if self.get_parameter("autostart").value:
            for name, trigger in (("configure", self.trigger_configure),
                                  ("activate", self.trigger_activate)):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    raise ConfigError(f"the {name} transition failed: {self.failure}")

    # --- lifecycle ------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the policy; create the publishers (silent until active), subscriptions,
        ``~/retrain`` and the timers. Any error is logged, and what was made is undone."""
        try:
            self._configure()
        except Exception as exc:  # rclpy would swallow it silently: say why, then fail
            self.failure = f"configure failed: {exc!r}"
            self.get_logger().error(self.failure)
            self._destroy_entities()
            return TransitionCallbackReturn.FAILURE
        return super().on_configure(state)

    def _configure(self) -> None:
        _check_save_dir(self.get_parameter("save_dir").value)
        self.no_learning = ""
        self.learner, self.refusal = self._load(self.get_parameter("policy").value)
        self.assembler = FrameAssembler(FRAME_TOPICS)
        self.collector = TransitionCollector()
        self.frames = self.safe_commands = 0
        self.last_reason = self.refusal or ""
        self._last_frame_at = time.monotonic()
        self._last_stamp: int | None = None
        self._watchdog_fired = False
        self._logged_at = 0.0
        qos = self._qos
        self.cmd_pub = self.create_lifecycle_publisher(  # deep: the recorder may lag
            Joy, self.topics.cmd.name, ros_io.writer_profile(self.topics.cmd.qos),
            **ros_io.HOT_PATH_PUB)
        self.status_pub = self.create_lifecycle_publisher(
            DiagnosticArray, self.topics.planner_status.name, qos["planner_status"])
        self.obs_pub = self.create_lifecycle_publisher(
            Float32MultiArray, self.topics.planner_observation.name, qos["planner_observation"]
        ) if self.get_parameter("publish_observation").value else None
        entities = self._entities
        entities += [self.cmd_pub, self.status_pub, *([self.obs_pub] if self.obs_pub else [])]
        self._subscribed = False
        entities.append(self.create_service(Trigger, "~/retrain", self._on_retrain))
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # must tick while sim time stalls
        entities.append(self.create_timer(0.1, self._on_watchdog, clock=steady))
        entities.append(self.create_timer(1.0, self._publish_status, clock=steady))
        self._subscribe_when_heard()

    def _subscribe_when_heard(self) -> None:
        """Subscribe to the frames and step reports once ``/arl/cmd`` has
        ``min_cmd_subscribers``: a lockstep bridge waits for these subscriptions, so it starts
        only when every listener of the commands (a recorder too) gets them all."""
        if self._subscribed or (self.cmd_pub.get_subscription_count()
                                < self.get_parameter("min_cmd_subscribers").value):
            return
        qos = self._qos
        for key in FRAME_TOPICS:
            self._entities.append(self.create_subscription(
                MSG_TYPES[key], self.topics.topics[key].name,
                partial(self._on_part, key), qos[key],
                raw=key in ros_io.WIRE_KEYS, **ros_io.HOT_PATH_SUB))
        self._entities.append(self.create_subscription(
            DiagnosticArray, self.topics.episode_step.name, self._on_step, qos["episode_step"],
            **ros_io.HOT_PATH_SUB))
        self._subscribed = True

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start answering frames and publishing, from a clean slate: parts of frames from
        before a deactivation are dropped, and the watchdog starts afresh."""
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.assembler = FrameAssembler(FRAME_TOPICS)
        self._last_stamp, self._watchdog_fired = None, False
        self.active, self._last_frame_at = True, time.monotonic()
        self._publish_status()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop answering frames (a lockstep bridge then reports timeouts)."""
        self.active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the policy and what on_configure created (refused during a session)."""
        if self.learner is not None and self.learner.state == "training":
            self.get_logger().error("cleanup refused: a training session is running")
            return TransitionCallbackReturn.FAILURE
        self._destroy_entities()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Leave whatever state for finalized (a running session's thread is a daemon: it
        finds no status publisher at its end and says nothing)."""
        self.active = False
        self._destroy_entities()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: undo what configure made, back to unconfigured."""
        self.active = False
        self._destroy_entities()
        return super().on_error(state)

    def _destroy_entities(self) -> None:
        destroy: dict[type[Any], Callable[[Any], object]] = {
            LifecyclePublisher: self.destroy_lifecycle_publisher,
            Subscription: self.destroy_subscription, Service: self.destroy_service,
            Timer: self.destroy_timer}
        for entity in self._entities:
            next(f for kind, f in destroy.items() if isinstance(entity, kind))(entity)
        self._entities = []
        self.learner = self.actor_only = None

    def _load(self, policy: str) -> tuple[OnlineLearner | None, str | None]:
        try:
            path = resolve_policy(policy)
        except FileNotFoundError as exc:
            return None, self._refuse(f"refused policy {policy!r}: {exc}")
        try:
            agent, info = load_trainable(path)
        except CheckpointError as exc:
            try:  # an inference-only checkpoint (actor + policy.json) still drives
                self.actor_only, _ = load_policy(path)
            except CheckpointError as actor_exc:
                return None, self._refuse(f"refused policy {policy!r}: {actor_exc}")
            self.no_learning = f"policy {policy!r} cannot be trained: {exc}"
            self.get_logger().warning(f"{self.no_learning}; driving with its actor only")
            return None, None
        self.get_logger().info(f"loaded policy {path} (trained {info.steps_trained} steps)")
        return OnlineLearner(agent, info, capacity=self.get_parameter("buffer_capacity").value,
                             min_transitions=self.get_parameter(
                                 "retrain.min_transitions").value), None

    def _refuse(self, reason: str) -> str:
        reason += "; publishing safe commands only"
        self.get_logger().error(reason)
        return reason

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "watchdog_timeout" and not (
                    isinstance(p.value, float) and 0.01 <= p.value <= 60.0):
                return SetParametersResult(successful=False, reason=(
                    f"watchdog_timeout {p.value!r}, expected a float in [0.01, 60] s"))
        return SetParametersResult(successful=True)

    # --- driving ---------------------------------------------------------------------------

    def _safe(self, stamp_ns: int, reason: str) -> None:
        self.safe_commands += 1
        # A new reason is always logged; a repeated one at most once a second.
        if reason != self.last_reason or time.monotonic() - self._logged_at > 1.0:
            self.get_logger().warning(f"safe command for stamp {stamp_ns}: {reason}")
            self._logged_at = time.monotonic()
        self.last_reason = reason
        self.cmd_pub.publish(ros_io.joy_message(SAFE_COMMAND, stamp_ns))

    def _on_part(self, key: str, msg: object) -> None:
        if not self.active:
            return
        try:
            stamp = ros_io.stamp_of(msg)
        except ValueError as exc:  # no stamp: no frame to answer; the watchdog covers it
            self.get_logger().warning(f"dropped a malformed {key} message: {exc}")
            return
        parts = self.assembler.add(key, stamp, msg)
        if parts is None:
            return
        self.frames += 1
        self._last_frame_at, self._last_stamp, self._watchdog_fired = time.monotonic(), stamp, False
        self.assembler.discard_up_to(stamp)
        try:
            frame = ros_io.frame_from_messages(ros_io.FrameMessages(**parts))
            obs = build_observation(frame, self.layout)
        except ObservationError as exc:
            self._safe(stamp, f"malformed frame: {exc}")
            return
        if self.obs_pub is not None:
            self.obs_pub.publish(Float32MultiArray(
                layout=MultiArrayLayout(dim=[MultiArrayDimension(
                    label=f"stamp_ns={stamp}", size=len(obs), stride=len(obs))]),
                data=obs.tolist()))
        actor = self.learner.actor if self.learner else self.actor_only
        if actor is None:
            self._safe(stamp, self.refusal or "no policy")
            return
        self.cmd_pub.publish(ros_io.joy_message(actor.act(obs), stamp))
        self._learn(self.collector.observation(stamp, obs, frame.cmd_applied))

    def _on_step(self, msg: DiagnosticArray) -> None:
        if not self.active:
            return
        try:
            self._learn(self.collector.step(ros_io.from_time(msg.header.stamp),
                                            ros_io.diagnostic_values(msg)))
        except ValueError as exc:  # one bad report loses its transition, nothing else
            self.get_logger().warning(f"dropped a step report: {exc}", throttle_duration_sec=1.0)

    def _learn(self, transition: Transition | None) -> None:
        if transition is not None and self.learner is not None:
            self.learner.add(transition)

    def _on_watchdog(self) -> None:
        self._subscribe_when_heard()
        if not self.active:
            return
        timeout = self.get_parameter("watchdog_timeout").value
        pending = self.assembler.newest_incomplete()
        if self._watchdog_fired or time.monotonic() - self._last_frame_at < timeout:
            return
        if pending is None and self._last_stamp is None:
            return  # nothing has ever arrived: no stream to guard yet
        self._watchdog_fired = True
        if pending is not None:
            stamp, missing = pending
            self.assembler.discard_up_to(stamp)
            self._safe(stamp, f"no complete frame for {timeout} s: missing {missing}")
        else:
            assert self._last_stamp is not None  # with neither, it returned above
            self._safe(self._last_stamp, f"no frame for {timeout} s: inputs stopped arriving")

    # --- learning --------------------------------------------------------------------------

    def _on_retrain(self, _request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        if not self.active:  # its status (which the adapter waits on) is silent then
            response.success, response.message = False, "the planner is not active"
            return response
        if self.learner is None:
            response.success, response.message = False, self.refusal or self.no_learning
            return response
        save = Path(self.get_parameter("save_dir").value) \
            if self.get_parameter("save_after_retrain").value else None
        response.success, response.message = self.learner.start(
            self.get_parameter("retrain.updates").value, save_dir=save,
            on_done=self._on_session_done)
        self.get_logger().info(f"~/retrain: {response.message}")
        self._publish_status()
        return response

    def _on_session_done(self, message: str) -> None:
        self.get_logger().info(message)
        self._publish_status()

    def _publish_status(self) -> None:
        if not self._entities:  # cleaned up or shut down (a session may end afterwards)
            return
        learner = self.learner
        values = {"policy": self.get_parameter("policy").value,
                  "policy_version": learner.version if learner else -1,
                  "training_state": learner.state if learner else (
                      "refused" if self.refusal else "inference_only"),
                  "buffer_size": len(learner.buffer) if learner else 0,
                  "updates_done": learner.updates_done if learner else 0,
                  "frames": self.frames, "safe_commands": self.safe_commands,
                  "last_reason": self.last_reason,
                  "last_session": learner.last_message if learner else ""}
        level = DiagnosticStatus.ERROR if self.refusal else DiagnosticStatus.OK
        stamp = self._last_stamp or 0
        self.status_pub.publish(ros_io.diagnostic_array("arl_planner", values, stamp,
                                                        level=level))


def main(args: list[str] | None = None) -> None:
    """Run the planner until shutdown."""
    run_node(NODE_NAME, Planner, args)


if __name__ == "__main__":
    main()
