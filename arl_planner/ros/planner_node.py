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
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import (
    LifecycleNode,
    LifecyclePublisher,
    LifecycleState,
    TransitionCallbackReturn,
)
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import Joy, LaserScan
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, MultiArrayLayout
from std_srvs.srv import Trigger

from arl_planner.contract.config import ConfigError
from arl_planner.contract.observation import ObservationError, default_layout
from arl_planner.contract.topics import FRAME_TOPICS, default_topics, namespaced
from arl_planner.rl.planner_core import Command, PlannerCore, load_driving_policy
from arl_planner.ros import params, ros_io
from arl_planner.ros.guard import CallbackGuard
from arl_planner.ros.node_main import run_node
from arl_planner.ros.params import Param

MSG_TYPES = {"odom": Odometry, "lidar": LaserScan, "side": LaserScan, "centerline": PathMsg,
             "checkpoints": PathMsg, "cmd_applied": Joy}

NODE_NAME = "arl_planner"
PARAMS = {
    "policy": Param("checkpoint directory, or a shipped name (default, m1 ... m4)",
                    read_only=True),
    "retrain.updates": Param("TD3 updates per ~/retrain session", 1, 100_000),
    "retrain.min_transitions": Param("transitions needed before a session (at least one "
                                     "batch)", 0, 2_000_000),
    "retrain.min_interval": Param("least time between two accepted ~/retrain calls; sooner "
                                  "ones are refused with the reason [s]", 0.0, 3600.0),
    "buffer_capacity": Param("replay buffer capacity (transitions; 2e6 take about 1 GB)", 1,
                             2_000_000, read_only=True),
    "steering_alpha": Param("steering filter: each command's steering moves this fraction of "
                            "the way from the applied steering (1: none; less: smoother, "
                            "later)", 0.01, 1.0, read_only=True),
    "watchdog_timeout": Param("no complete frame for this long [s]: publish the safe command",
                              0.01, 60.0),
    # Read-only: set where the node is started, not by anyone on the domain (a remote
    # save_dir would write checkpoints anywhere the process may write).
    "save_after_retrain": Param("save a checkpoint to save_dir after each session",
                                read_only=True),
    "save_dir": Param("checkpoint directory written after sessions (never inside the installed "
                      "package)", read_only=True),
    "publish_observation": Param("debug: publish each observation on "
                                 "/arl/planner/observation", read_only=True),
    "min_cmd_subscribers": Param("subscribe to the frames only once /arl/cmd has this many "
                                 "subscriptions (the bridge, +1 with a recorder), so that no "
                                 "command goes unrecorded", 1, 100, read_only=True),
    "autostart": Param("configure and activate at start; false: wait for a lifecycle manager "
                       "(~/change_state)", read_only=True),
}
"""The planner's parameters; their defaults are in msg_configs/params/arl_planner.yaml."""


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
    loads the policy, activate starts answering frames; ``autostart`` does both at start.
    What it decides is :class:`PlannerCore`'s; the node converts, publishes and logs."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        params.declare(self, PARAMS)
        torch.set_num_threads(1)  # inference of one state; the learner shares the cores
        self.topics = default_topics()
        self.names = {key: namespaced(spec.name, self.get_namespace())
                      for key, spec in self.topics.topics.items()}
        """Every topic's name under this node's namespace (topics.yaml's in the root one)."""
        self._qos = {k: ros_io.qos_profile(s.qos) for k, s in self.topics.topics.items()}
        self.layout = default_layout()
        self.core: PlannerCore | None = None
        self.active = False
        self.failure = "see the log"
        """Why the last configure failed."""
        self._entities: list[Any] = []  # what on_configure creates and on_cleanup destroys
        self.guard = CallbackGuard(self, on_drop=self._dropped)
        if self.get_parameter("autostart").value:
            for name, trigger in (("configure", self.trigger_configure),
                                  ("activate", self.trigger_activate)):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    raise ConfigError(f"the {name} transition failed: {self.failure}")

    def _dropped(self, reason: str) -> None:
        if self.core is not None:
            self.core.drop(reason)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    # --- lifecycle ------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the policy; create the publishers (silent until active), subscriptions,
        ``~/retrain``, ``~/cancel_retrain`` and the timers. Any error is logged, and what was
        made is undone."""
        try:
            self._configure()
        except Exception as exc:  # rclpy would swallow it silently: say why, then fail
            self.failure = f"configure failed: {exc!r}"
            self.get_logger().error(self.failure)
            self._destroy_entities()
            return TransitionCallbackReturn.FAILURE
        return super().on_configure(state)

    def _configure(self) -> None:
        _check_save_dir(self._param("save_dir"))
        policy = load_driving_policy(self._param("policy"),
                                     capacity=self._param("buffer_capacity"),
                                     min_transitions=self._param("retrain.min_transitions"),
                                     layout=self.layout)
        log = self.get_logger()
        if policy.refusal:
            log.error(policy.refusal)
        elif policy.no_learning:
            log.warning(f"{policy.no_learning}; driving with its actor only")
        else:
            log.info(policy.loaded)
        self.core = PlannerCore(policy, self.layout, time.monotonic(),
                                steering_alpha=self._param("steering_alpha"))
        qos = self._qos
        self.cmd_pub = self.create_lifecycle_publisher(  # deep: the recorder may lag
            Joy, self.names["cmd"], ros_io.writer_profile(self.topics.cmd.qos),
            **ros_io.HOT_PATH_PUB)
        self.status_pub = self.create_lifecycle_publisher(
            DiagnosticArray, self.names["planner_status"], qos["planner_status"])
        self.obs_pub = self.create_lifecycle_publisher(
            Float32MultiArray, self.names["planner_observation"], qos["planner_observation"]
        ) if self._param("publish_observation") else None
        entities = self._entities
        entities += [self.cmd_pub, self.status_pub, *([self.obs_pub] if self.obs_pub else [])]
        self._subscribed = False
        entities.append(self.create_service(Trigger, "~/retrain", self._on_retrain))
        entities.append(self.create_service(Trigger, "~/cancel_retrain", self._on_cancel))
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # must tick while sim time stalls
        entities.append(self.create_timer(0.1, self._on_watchdog, clock=steady))
        entities.append(self.create_timer(1.0, self._publish_status, clock=steady))
        self._subscribe_when_heard()

    def _subscribe_when_heard(self) -> None:
        """Subscribe to the frames and step reports once ``/arl/cmd`` has
        ``min_cmd_subscribers``: a lockstep bridge waits for these subscriptions, so it starts
        only when every listener of the commands (a recorder too) gets them all."""
        if self._subscribed or (self.cmd_pub.get_subscription_count()
                                < self._param("min_cmd_subscribers")):
            return
        qos = self._qos
        wrap, names = self.guard.wrap, self.names
        for key in FRAME_TOPICS:
            self._entities.append(self.create_subscription(
                MSG_TYPES[key], names[key], wrap(names[key], partial(self._on_part, key)),
                qos[key], raw=key in ros_io.WIRE_KEYS, **ros_io.HOT_PATH_SUB))
        self._entities.append(self.create_subscription(
            DiagnosticArray, names["episode_step"],
            wrap(names["episode_step"], self._on_step), qos["episode_step"],
            **ros_io.HOT_PATH_SUB))
        self._subscribed = True

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start answering frames and publishing, from a clean slate: parts of frames from
        before a deactivation are dropped, and the watchdog starts afresh."""
        result = super().on_activate(state)  # enables the lifecycle publishers
        assert self.core is not None  # activation follows a configure
        self.core.restart(time.monotonic())
        self.active = True
        self._publish_status()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop answering frames (a lockstep bridge then reports timeouts)."""
        self.active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the policy and what on_configure created (refused during a session)."""
        learner = self.core.policy.learner if self.core else None
        if learner is not None and learner.training:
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
        self.core = None

    # --- driving ---------------------------------------------------------------------------

    def _publish(self, stamp_ns: int, command: Command) -> None:
        if command.log:
            self.get_logger().warning(f"safe command for stamp {stamp_ns}: {command.reason}")
        self.cmd_pub.publish(ros_io.joy_message(command.action, stamp_ns))

    def _on_part(self, key: str, msg: object) -> None:
        core = self.core
        if not self.active or core is None:
            return
        now = time.monotonic()
        # A message without a valid stamp raises: the guard drops it (there is no frame to
        # answer; the watchdog covers the stream). One over its size cap is kept as a refusal,
        # so that its frame still completes and gets the safe command.
        stamp = ros_io.stamp_of(msg, key)
        parts = core.add_part(key, stamp, ros_io.admit(key, msg), now)
        if parts is None:
            return
        try:
            frame = ros_io.frame_from_messages(ros_io.FrameMessages(**parts))
        except ObservationError as exc:
            self._publish(stamp, core.safe(f"malformed frame: {exc}", now))
            return
        command = core.command(stamp, frame, now)
        if self.obs_pub is not None and command.observation is not None:
            obs = command.observation
            self.obs_pub.publish(Float32MultiArray(
                layout=MultiArrayLayout(dim=[MultiArrayDimension(
                    label=f"stamp_ns={stamp}", size=len(obs), stride=len(obs))]),
                data=obs.tolist()))
        self._publish(stamp, command)

    def _on_step(self, msg: DiagnosticArray) -> None:
        if not self.active or self.core is None:
            return
        # A bad report raises: the guard drops it, and it loses its transition, nothing else.
        self.core.step_report(ros_io.from_time(msg.header.stamp),
                              ros_io.diagnostic_values(msg, "episode_step"))

    def _on_watchdog(self) -> None:
        self._subscribe_when_heard()
        if not self.active or self.core is None:
            return
        fired = self.core.check_watchdog(time.monotonic(), self._param("watchdog_timeout"))
        if fired is not None:
            self._publish(*fired)

    # --- learning --------------------------------------------------------------------------

    def _on_retrain(self, _request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        if not self.active or self.core is None:  # its status (which the adapter waits on)
            response.success, response.message = False, "the planner is not active"  # is off
            return response
        save = Path(self._param("save_dir")) if self._param("save_after_retrain") else None
        response.success, response.message = self.core.retrain(
            self._param("retrain.updates"), time.monotonic(),
            min_interval=self._param("retrain.min_interval"), save_dir=save,
            on_done=self._on_session_done)
        # A refusal (too few transitions, too soon) is logged at most once a second: a burst
        # of requests must not flood the log; every accepted session is logged.
        if response.success:
            self.get_logger().info(f"~/retrain: {response.message}")
        else:
            self.guard.log("retrain refused", f"~/retrain: {response.message}", info=True)
        self._publish_status()
        return response

    def _on_cancel(self, _request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        if self.core is None:
            response.success, response.message = False, "the planner is not configured"
            return response
        response.success, response.message = self.core.cancel()
        self.get_logger().info(f"~/cancel_retrain: {response.message}")
        return response

    def _on_session_done(self, message: str) -> None:
        self.get_logger().info(message)
        self._publish_status()

    def _publish_status(self) -> None:
        core = self.core
        if core is None or not self._entities:  # cleaned up or shut down (a session may end
            return                               # afterwards)
        values, error = core.status(self._param("policy"))
        level = DiagnosticStatus.ERROR if error else DiagnosticStatus.OK
        self.status_pub.publish(ros_io.diagnostic_array("arl_planner", values,
                                                        core.watchdog.last_stamp or 0,
                                                        level=level))


def main(args: list[str] | None = None) -> None:
    """Run the planner until shutdown."""
    run_node(NODE_NAME, Planner, args)


if __name__ == "__main__":
    main()
