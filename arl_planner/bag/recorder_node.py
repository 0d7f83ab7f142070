"""``arl_recorder`` node: records topics to a rosbag2 directory with MCAP storage under ``bags/``.

Subscriptions take the raw CDR bytes (``raw=True``), which go into the bag unchanged
(:class:`arl_planner.bag.bag_write.BagWriter`). The stack's topics (``msg_configs/topics.yaml``) are
subscribed at once with their QoS; any other topic in the ``topics`` parameter is subscribed
as soon as discovery tells its type. SIGINT and SIGTERM close the bag; a chunk ends every
``flush_period`` seconds, so after a ``kill -9`` the MCAP file is readable up to its last complete
chunk (``arl bag eval`` reads it). A write that fails (a full disk, a file size limit) stops the
recording with an error that says so: the bag then ends at its last complete chunk, as a valid
MCAP file, with a ``metadata.yaml`` listing what it holds (when even that fits), and the node
exits with code 1.

Transforms: where ``tf2_msgs`` can be imported (a full ROS install) the bridge publishes
``/tf`` and ``/tf_static``, and they are recorded as they arrive. Where it cannot (the pip
set-up), the recorder writes the same messages itself (:mod:`arl_planner.ros.transforms`):
``/tf_static`` once at the start, and a ``/tf`` after each odometry message, from it, logged
with it. Never both. When the bag closes, its MCAP metadata records say what was recorded
(:mod:`arl_planner.bag.metadata`: the scenario, map seeds, policy, git revision and when each
policy version went live), from the episode outcomes and the planner's status.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from arl_planner.bag.bag import check_run_name, default_run_name
from arl_planner.bag.bag_write import BagWriteError, BagWriter
from arl_planner.bag.metadata import RunMetadata
from arl_planner.contract.topics import QosSpec, default_topics, namespaced
from arl_planner.ros import params, ros_io
from arl_planner.ros.node_main import run_node
from arl_planner.ros.params import Param
from arl_planner.ros.transforms import (
    TF,
    TF_QOS,
    TF_STATIC,
    TF_TYPE,
    static_transforms,
    tf2_importable,
    tf_from_odometry,
)

NODE_NAME = "arl_recorder"
PARAMS = {
    "topics": Param("topics to record, by their names in topics.yaml (under the node's "
                    "namespace, as every name; default: every topic of topics.yaml)",
                    read_only=True,
                    computed=lambda: [spec.name for spec in default_topics().topics.values()]),
    "bag_dir": Param("directory of the bags", read_only=True),
    "flush_period": Param("seconds between MCAP chunk ends: at most this much is lost to a "
                          "kill -9", 0.05, 60.0, read_only=True),
    "run": Param("bag name under bag_dir ([A-Za-z0-9_.-]+; empty: run-<UTC time>); an existing "
                 "bag is never overwritten", read_only=True),
}
"""The recorder's parameters; their defaults are in msg_configs/params/arl_recorder.yaml."""
DRAIN_QUIET = 0.3
DRAIN_TIMEOUT = 5.0
"""After a stop signal: write arriving messages until none came for DRAIN_QUIET s (at most
DRAIN_TIMEOUT s)."""


class Recorder(Node):
    """Records every topic of its ``topics`` parameter into ``<bag_dir>/<run>/``.

    Args:
        failures: Where a failed write (and a failed close) is noted, for the exit code.
    """

    def __init__(self, failures: list[str] | None = None) -> None:
        super().__init__(NODE_NAME)
        self.bag: BagWriter | None = None
        self.failures = [] if failures is None else failures
        self.write_failure: str | None = None
        """Why recording stopped (the disk is full); None while it goes on."""
        known = default_topics()
        ns = self.get_namespace()
        self._known = {namespaced(spec.name, ns): spec for spec in known.topics.values()}
        self._tf_qos = {namespaced(topic, ns): qos for topic, qos in TF_QOS.items()}
        """/tf and /tf_static under this node's namespace, with their QoS."""
        self._tf, self._tf_static = namespaced(TF, ns), namespaced(TF_STATIC, ns)
        params.declare(self, PARAMS)
        topics = list(self.get_parameter("topics").value)
        bad = [t for t in topics if not isinstance(t, str) or not t.startswith("/")]
        if not topics or bad:
            raise ValueError(f"parameter topics={topics!r}: expected a non-empty list of "
                             f"absolute topic names; bad entries {bad!r}")
        topics = [namespaced(t, ns) for t in topics]
        run = check_run_name(self.get_parameter("run").value or default_run_name())
        self.run_metadata = RunMetadata("arl_recorder")
        self.derive_tf = not tf2_importable()
        """Write /tf and /tf_static here (no tf2_msgs), rather than record the bridge's."""
        self._odom = namespaced(known.odom.name, ns)
        self._outcome = namespaced(known.episode_outcome.name, ns)
        self._status = namespaced(known.planner_status.name, ns)
        tf_qos = self._tf_qos
        if self.derive_tf:  # never recorded from ROS as well: each transform once
            topics = [t for t in topics if t not in tf_qos]
        else:
            topics += [t for t in tf_qos if t not in topics]
        self.bag = BagWriter(Path(self.get_parameter("bag_dir").value) / run)
        self._pending = [t for t in topics if t not in self._known and t not in tf_qos]
        try:
            if self.derive_tf and self._odom in topics:
                for topic, qos in tf_qos.items():
                    self.bag.add_topic(topic, TF_TYPE, [qos])
                self.bag.write(self._tf_static, self.get_clock().now().nanoseconds,
                               static_transforms())
            for topic in topics:
                if topic in self._known:
                    spec = self._known[topic]
                    self._subscribe(topic, spec.type, spec.qos)
                elif topic in tf_qos:  # the bridge's, over ROS
                    self._subscribe(topic, TF_TYPE, tf_qos[topic])
        except ValueError:  # the bag holds nothing yet: close it, the error says why
            self.destroy_node()
            raise
        if self._pending:
            self.create_timer(0.5, self._discover)
        self.create_timer(self.get_parameter("flush_period").value, self._flush)
        self.get_logger().info(f"recording {len(topics)} topics to {self.bag.path}")

    def _subscribe(self, topic: str, msgtype: str, qos: QosSpec) -> None:
        assert self.bag is not None
        self.bag.add_topic(topic, msgtype, [qos])
        write = self.bag.write
        clock = self.get_clock()
        also = self._also(topic)

        def on_message(raw: bytes) -> None:
            if self.write_failure is None:
                try:
                    now = clock.now().nanoseconds
                    write(topic, now, raw)
                    if also is not None:
                        also(now, raw)
                except BagWriteError as exc:
                    self._write_failed(exc)

        self.create_subscription(ros_io.message_type(msgtype), topic, on_message,
                                 ros_io.qos_profile(qos, min_depth=ros_io.BURST_DEPTH),
                                 raw=True)

    def _also(self, topic: str) -> Callable[[int, bytes], None] | None:
        """What else a message of ``topic`` gives, after it is written: the ``/tf`` of an
        odometry message (without tf2_msgs), the metadata of an outcome or a planner status."""
        assert self.bag is not None
        write, logger, tf_topic = self.bag.write, self.get_logger(), self._tf
        if topic == self._odom and self.derive_tf:
            def transform(now: int, raw: bytes) -> None:
                try:
                    tf = tf_from_odometry(raw)
                except ValueError as exc:  # the odometry is recorded as it came
                    logger.warning(f"no /tf for an odometry message: {exc}",
                                   throttle_duration_sec=5.0)
                    return
                write(tf_topic, now, tf)
            return transform
        if topic not in (self._outcome, self._status):
            return None

        def note(_now: int, raw: bytes) -> None:
            try:  # the message is recorded whatever it holds; only the metadata may miss it
                msg = deserialize_message(raw, DiagnosticArray)
                values = ros_io.diagnostic_values(msg, topic)  # over its caps: ValueError
            except Exception as exc:  # rclpy raises RMWError (a RuntimeError) and others
                logger.warning(f"{topic}: a message left out of the metadata: {exc}",
                               throttle_duration_sec=5.0)
                return
            if topic == self._outcome:
                self.run_metadata.outcome(values)
            else:
                self.run_metadata.planner_status(values, ros_io.from_time(msg.header.stamp))
        return note

    def _flush(self) -> None:
        if self.bag is not None and self.write_failure is None:
            try:
                self.bag.flush()
            except BagWriteError as exc:
                self._write_failed(exc)

    def _write_failed(self, exc: BagWriteError) -> None:
        self.write_failure = str(exc)
        self.failures.append(self.write_failure)
        self.get_logger().error(f"recording stopped: {exc}")

    def _discover(self) -> None:
        types = dict(self.get_topic_names_and_types())
        for topic in [t for t in self._pending if t in types]:
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            qos = ros_io.qos_spec(publishers[0].qos_profile)
            self._pending.remove(topic)
            try:
                self._subscribe(topic, types[topic][0], qos)
            except ValueError as exc:  # not installed here, or not a Jazzy type: the rest goes on
                self.get_logger().error(f"not recording {topic}: {exc}")
                continue
            self.get_logger().info(f"recording {topic} ({types[topic][0]})")

    def destroy_node(self) -> None:
        """Close the bag (summary, index, ``metadata.yaml``), then the node."""
        if self.bag is not None:
            bag, self.bag = self.bag, None
            for name, values in self.run_metadata.records().items():
                bag.set_metadata(name, values)
            try:
                bag.close()
                counts = dict(sorted(bag.counts.items()))
                self.get_logger().info(f"closed {bag.path}: {sum(counts.values())} messages "
                                       f"{counts}")
            except BagWriteError as exc:
                written = {t: n for t, n in sorted(bag.written().items()) if n}
                if self.write_failure is None:  # it failed while closing: say it all
                    self.failures.append(str(exc))
                    why = str(exc)
                else:  # said when it failed: what is left to say is about metadata.yaml
                    why = str(exc).removeprefix(self.write_failure).lstrip("; ")
                self.get_logger().error(
                    f"closed {bag.path} after a failed write: {sum(written.values())} messages "
                    f"readable {written}, {bag.counts.total() - sum(written.values())} lost; "
                    f"{why}")
        super().destroy_node()


def _drain_after(stop: list[int], node: Recorder, executor: Executor) -> None:
    """Spin until a signal is in ``stop`` (or a write failed), then until the delivered
    messages are written."""
    while not stop and rclpy.ok() and node.write_failure is None:
        executor.spin_once(timeout_sec=0.1)
    if node.write_failure is not None:
        return
    assert node.bag is not None
    quiet_since, written = time.monotonic(), -1
    deadline = time.monotonic() + DRAIN_TIMEOUT
    while time.monotonic() - quiet_since < DRAIN_QUIET and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
        if node.bag.counts.total() != written:
            quiet_since, written = time.monotonic(), node.bag.counts.total()


def main(args: list[str] | None = None) -> None:
    """Record until SIGINT or SIGTERM, then write what has arrived and close the bag.

    Raises:
        SystemExit: With code 1 when the bag could not be written to its end (a full disk).
    """
    # SIGINT / SIGTERM only set a flag, from before the first subscription on: the messages
    # DDS has already delivered (and acknowledged) to our subscriptions are written before
    # the bag closes, even when the signal comes while the node is still starting.
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda num, _frame: stop.append(num))
    failures: list[str] = []
    run_node(NODE_NAME, partial(Recorder, failures), args, spin=partial(_drain_after, stop),
             ros_signals=False)
    if failures:  # logged as it happened
        raise SystemExit(1)


if __name__ == "__main__":
    main()
