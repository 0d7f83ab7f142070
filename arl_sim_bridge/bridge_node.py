"""``sim_bridge`` node: owns the simulation, publishes the frame topics and sim time, applies
commands in lockstep or realtime, and reports step rewards, episode outcomes and crashes."""

from __future__ import annotations

import time

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Joy
from std_srvs.srv import Trigger

from arl_planner.contract.config import ConfigError
from arl_planner.contract.frame import Frame
from arl_planner.contract.topics import FRAME_TOPICS, default_topics, namespaced
from arl_planner.ros import params, ros_io
from arl_planner.ros.guard import CallbackGuard
from arl_planner.ros.node_main import run_node
from arl_planner.ros.params import Param
from arl_planner.ros.transforms import (
    TF,
    TF_QOS,
    TF_STATIC,
    TF_TYPE,
    static_transforms,
    tf2_importable,
    tf_from_odometry_message,
)
from arl_sim_bridge import markers
from arl_sim_bridge.scenario import load_scenario
from arl_sim_bridge.stepper import SAFE_COMMAND, Stepper, sanitize_command

MODES = ("lockstep", "realtime")
NOT_PUBLISHED = ("cmd", "planner_status", "adapter_decisions", "planner_observation")


NODE_NAME = "sim_bridge"
PARAMS = {
    "scenario": Param("scenario name (msg_configs/scenarios) or YAML path", read_only=True),
    "seed": Param("seed of the first episode", 0, 2**31 - 1, read_only=True),
    "held_out": Param("drive arl eval's held-out maps in order (episode n: map 100000 + n, "
                      "reset seed seed + n) instead of training maps", read_only=True),
    "mode": Param("lockstep or realtime", read_only=True),
    "rate": Param("realtime step rate [Hz]", 0.1, 1000.0, read_only=True),
    "cmd_timeout": Param("lockstep: wait this long for the answer, then repeat the frame; "
                         "realtime: a command older than this is replaced by the safe stop [s]",
                         0.01, 60.0),
    "episode_limit": Param("stop after this many episodes (0: never)", 0, 1_000_000),
    "min_frame_subscribers": Param("lockstep starts once every frame topic has this many "
                                   "subscribers (the planner; +1 for a recorder)", 1, 100,
                                   read_only=True),
    "min_step_subscribers": Param("... and /arl/episode/step this many (the planner; +1 for "
                                  "each listener such as arl stack or a recorder)", 1, 100,
                                  read_only=True),
    "min_outcome_subscribers": Param("after episode_limit episodes, wait up to 5 s for this "
                                     "many /arl/episode/outcome subscribers (latched: a late "
                                     "match still gets every outcome) before exiting", 0, 100,
                                     read_only=True),
    "markers_every": Param("publish /arl/viz/markers every this many steps (0: only at "
                           "episode start)", 0, 10_000),
}
"""The bridge's parameters; their defaults are in msg_configs/params/sim_bridge.yaml."""


class SimBridge(Node):
    """The simulator bridge (see docs/architecture.md, "ROS nodes")."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.add_on_set_parameters_callback(self._on_set)
        params.declare(self, PARAMS)
        param = self.get_parameter
        self.mode = param("mode").value
        self.sim = Stepper(param("scenario").value, param("seed").value,
                           held_out=param("held_out").value)
        self.topics = default_topics()
        ns = self.get_namespace()
        self.names = {key: namespaced(spec.name, ns) for key, spec in self.topics.topics.items()}
        """Every topic's name under this node's namespace (topics.yaml's in the root one)."""
        # Deep writer histories: in lockstep a recorder that stalls for a moment falls behind
        # by more than a topic's depth of frames, which keep_last would overwrite.
        self.pubs = {key: self.create_publisher(ros_io.message_type(spec.type), self.names[key],
                                                ros_io.writer_profile(spec.qos),
                                                **ros_io.HOT_PATH_PUB)
                     for key, spec in self.topics.topics.items()
                     if key not in NOT_PUBLISHED}
        # /tf (map -> base_link per frame) and /tf_static (the sensors) where tf2_msgs imports
        # (a full ROS install); without it the recorder writes the same messages to the bag.
        self.tf_pubs = {topic: self.create_publisher(ros_io.message_type(TF_TYPE),
                                                     namespaced(topic, ns),
                                                     ros_io.writer_profile(qos))
                        for topic, qos in TF_QOS.items()} if tf2_importable() else {}
        if self.tf_pubs:
            self.tf_pubs[TF_STATIC].publish(static_transforms())
        cmd = self.topics.cmd
        self.guard = CallbackGuard(self)
        self.create_subscription(Joy, self.names["cmd"],
                                 self.guard.wrap(self.names["cmd"], self._on_cmd),
                                 ros_io.qos_profile(cmd.qos), **ros_io.HOT_PATH_SUB)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.finished = False
        self.started = False
        self.timeouts = 0
        self._sent_at = 0.0
        self._latest: tuple[Joy, float] | None = None
        period = 1.0 / param("rate").value if self.mode == "realtime" else 0.02
        self.timer = self.create_timer(period, self._on_timer)

    # --- parameters ------------------------------------------------------------------------

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "mode" and p.value not in MODES:
                return SetParametersResult(successful=False,
                                           reason=f"mode {p.value!r}, expected one of {MODES}")
            if p.name == "scenario":
                try:
                    load_scenario(p.value)
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # --- publishing ------------------------------------------------------------------------

    def _publish_frame(self, frame: Frame, *, road: bool = False) -> None:
        stamp = frame.stamp_ns
        self._sent_at = time.monotonic()  # the command latency counts from the frame's start
        msgs = ros_io.frame_messages(frame)
        for key in FRAME_TOPICS:  # first, so that the planner starts on them at once
            self.pubs[key].publish(getattr(msgs, key))
        if self.tf_pubs:
            self.tf_pubs[TF].publish(tf_from_odometry_message(msgs.odom))
        self.pubs["clock"].publish(Clock(clock=ros_io.to_time(stamp)))
        self.pubs["pose"].publish(ros_io.pose_stamped(frame))
        world = self.sim.env.world
        assert world is not None  # the stepper resets its env when it is built
        if road:
            self.pubs["road_markers"].publish(markers.road_markers(world, stamp))
        every = self.get_parameter("markers_every").value
        if road or (every and world.steps % every == 0):
            self.pubs["markers"].publish(markers.traffic_markers(world, stamp))

    def _status(self, message: str, values: dict, *, warn: bool = True) -> None:
        level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        self.pubs["bridge_status"].publish(ros_io.diagnostic_array(
            "sim_bridge", values, self.sim.frame.stamp_ns, message=message, level=level))

    # --- stepping --------------------------------------------------------------------------

    def _advance(self, axes: list[float] | tuple[float, ...], latency_s: float = -1.0) -> None:
        command, reason = sanitize_command(axes)
        if reason:
            self.guard.log("bad_command", reason)
            self._status(reason, {"event": "bad_command"})
        report = self.sim.step(command)
        stamp = report.frame.stamp_ns
        # Frame published -> its command received, in lockstep; -1 in realtime (no answer).
        step = {**report.step, "cmd_latency_ms": latency_s * 1e3 if latency_s >= 0 else -1.0}
        self._publish_frame(report.frame)
        self.pubs["episode_step"].publish(ros_io.diagnostic_array("episode_step", step, stamp))
        if report.crash:
            self.pubs["crash"].publish(ros_io.diagnostic_array("crash", report.crash, stamp))
        if report.outcome is None:
            return
        self.pubs["episode_outcome"].publish(ros_io.diagnostic_array(
            "episode_outcome", report.outcome, stamp, message=report.outcome["outcome"]))
        self.get_logger().info(f"episode {report.outcome['episode']}: {report.outcome}")
        limit = self.get_parameter("episode_limit").value
        if limit and self.sim.episodes >= limit:
            dropped = sum(self.guard.dropped.values())
            self._status(f"finished {self.sim.episodes} episodes",
                         {"event": "finished", "dropped_messages": dropped}, warn=False)
            self.finished = True
            self.timer.cancel()
            return
        self._publish_frame(self.sim.reset(), road=True)

    def _matched(self) -> bool:
        # First messages are lost before discovery matches, so both modes wait for both ends.
        frames = self.get_parameter("min_frame_subscribers").value
        return (self.count_publishers(self.names["cmd"]) > 0
                and all(self.pubs[k].get_subscription_count() >= frames for k in FRAME_TOPICS)
                and self.pubs["episode_step"].get_subscription_count()
                >= self.get_parameter("min_step_subscribers").value)

    def _on_timer(self) -> None:
        if self.finished:
            return
        if not self.started:  # either mode starts once its listeners (a recorder too) match
            if self._matched():
                self.started = True
                self.get_logger().info(f"matched; {self.mode} starts on {self.sim.scenario_name}")
                self._publish_frame(self.sim.frame, road=True)
            return
        if self.mode == "realtime":
            latest = self._latest
            fresh = (latest is not None
                     and time.monotonic() - latest[1] <= self.get_parameter(
                         "cmd_timeout").value)
            if latest is not None and not fresh:
                self.get_logger().warning("stale command: applying the safe stop",
                                          throttle_duration_sec=2.0)
            self._advance(latest[0].axes if latest is not None and fresh
                          else SAFE_COMMAND.tolist())
            return
        if time.monotonic() - self._sent_at > self.get_parameter("cmd_timeout").value:
            self.timeouts += 1
            stamp = self.sim.frame.stamp_ns
            text = f"timeout waiting for command for stamp {stamp} ns; repeating the frame"
            self.guard.log("timeout", text)
            self._status(text, {"event": "timeout", "stamp_ns": stamp,
                                "timeouts": self.timeouts})
            self._publish_frame(self.sim.frame)

    def _on_cmd(self, msg: Joy) -> None:
        # A command over its size cap or stamped before 0 raises: the guard drops it.
        ros_io.check_size("cmd", msg)
        if self.finished:
            return
        if self.mode == "realtime":
            self._latest = (msg, time.monotonic())
        elif self.started and ros_io.from_time(msg.header.stamp) == self.sim.frame.stamp_ns \
                and not self.sim.done:
            self._advance(msg.axes, time.monotonic() - self._sent_at)

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self._publish_frame(self.sim.reset(), road=True)
        response.success, response.message = True, f"episode reset at {self.sim.frame.stamp_ns} ns"
        return response


ACK_TIMEOUT = 10.0
"""At the episode limit: how long [s] to wait for every subscriber's acknowledgements."""


def _spin_until_done(node: SimBridge, executor: Executor) -> None:
    while rclpy.ok() and not node.finished:
        executor.spin_once(timeout_sec=0.1)
    if node.finished:  # the outcomes must reach their subscribers before we exit
        deadline = time.monotonic() + 5.0  # a listener still in discovery gets a moment
        wanted = node.get_parameter("min_outcome_subscribers").value
        while (node.pubs["episode_outcome"].get_subscription_count() < wanted
               and time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        # Reliable subscribers get every last message: a sample lost on the way is resent
        # only after the next heartbeat (Fast DDS: every 3 s), so wait longer than that.
        deadline = time.monotonic() + ACK_TIMEOUT
        for pub in node.pubs.values():
            left = max(deadline - time.monotonic(), 0.01)
            if not pub.wait_for_all_acked(Duration(seconds=left)):
                node.get_logger().warning(f"{pub.topic_name}: not every subscriber "
                                          f"acknowledged the last messages in {ACK_TIMEOUT} s")


def main(args: list[str] | None = None) -> None:
    """Run the bridge until shutdown or ``episode_limit`` episodes."""
    run_node(NODE_NAME, SimBridge, args, spin=_spin_until_done)


if __name__ == "__main__":
    main()
