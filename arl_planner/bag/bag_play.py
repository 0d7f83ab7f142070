"""``arl bag play``: republish a bag's messages at their recorded timing, for machines without
``ros2 bag play``. The recorded ``/clock`` is republished with them, so nodes on sim time follow
the recording.

Topics are played under the names they were recorded with, unless a ``namespace`` is given:
then the stack's topics move from the namespace they were recorded in (``/car1/arl/...``, found
by :func:`~arl_planner.contract.topics.recorded_namespace`) to that one (``/car2/arl/...``;
``/`` for the root), ``/clock`` and ``/tf`` with them, as every name of a stack."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from arl_planner.bag.bag import BagError
from arl_planner.bag.bag_read import iter_messages, open_bag


def play_bag(path: Path, *, rate: float = 1.0, topics: list[str] | None = None,
             domain_id: int | None = None, namespace: str | None = None, delay: float = 1.0,
             should_stop: Callable[[], bool] = lambda: False,
             echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Publish the bag's messages (raw CDR) with the recorded gaps between them divided by
    ``rate``; return the counts (and the damaged parts of the bag, which were skipped).

    The publishers of the topics ``metadata.yaml`` lists are created first, then playing waits
    ``delay`` s, so that subscribers have matched before the first message (a bag that was not
    finalised creates them as its topics appear). ``topics`` are names as recorded; the counts
    are by the names played.

    Raises:
        BagError: If the bag cannot be read, ``rate`` is not positive, a requested topic is
            not in the bag, or ``namespace`` is not a ROS namespace.
    """
    import rclpy
    from rclpy.duration import Duration

    from arl_planner.contract.topics import (
        QosSpec,
        RecordedNames,
        check_namespace,
        default_topics,
        namespaced,
    )
    from arl_planner.ros import ros_io
    from arl_planner.ros.node_main import own_context
    from arl_planner.ros.transforms import TF_QOS

    if not rate > 0:
        raise BagError(f"rate={rate}, expected a positive number")
    scan = open_bag(path)
    missing = sorted(set(topics or ()) - set(scan.listed)) if scan.finalised else []
    if missing:
        raise BagError(f"topics {missing} are not in bag {path}; it holds {sorted(scan.listed)}")
    known = {spec.name: spec.qos for spec in default_topics().topics.values()} | TF_QOS
    try:
        target = None if namespace is None else check_namespace(namespace)
    except ValueError as exc:
        raise BagError(str(exc)) from exc
    recorded = RecordedNames(scan.listed)  # the namespace it was recorded in
    names: dict[str, str] = {}  # bag topic -> the name it is published under

    def played(topic: str) -> str:
        if topic not in names:
            names[topic] = (topic if target is None
                            else namespaced(recorded.contract(topic), target))
        return names[topic]

    context = own_context(domain_id)
    node = rclpy.create_node("arl_bag_play", context=context)
    publishers: dict[str, Any] = {}
    sent: dict[str, int] = {}

    def publisher(topic: str, msgtype: str) -> Any:
        if topic not in publishers:
            try:
                msg_class = ros_io.message_type(msgtype)
            except ValueError as exc:
                echo(f"skipping {topic}: {exc}")
                publishers[topic] = None
                return None
            contract = recorded.contract(topic)
            spec = known[contract] if contract in known else QosSpec(  # rclpy's default
                "reliable", "volatile", "keep_last", 10)
            publishers[topic] = node.create_publisher(msg_class, played(topic),
                                                      ros_io.writer_profile(spec))
        return publishers[topic]

    start_wall: float | None = None
    first_log = 0  # the first message's log time [ns], set together with start_wall
    try:
        for topic, msgtype in scan.listed.items():
            if topics is None or topic in topics:
                publisher(topic, msgtype)
        time.sleep(delay)
        for topic, log_ns, raw in iter_messages(scan):
            if should_stop():
                break
            if (topics is not None and topic not in topics) or publisher(
                    topic, scan.types[topic]) is None:
                continue
            if start_wall is None:
                start_wall, first_log = time.monotonic(), log_ns
            due = start_wall + (log_ns - first_log) / 1e9 / rate
            while time.monotonic() < due and not should_stop():  # a signal ends a long gap
                time.sleep(min(0.1, due - time.monotonic()))
            if should_stop():
                break
            publishers[topic].publish(raw)
            sent[played(topic)] = sent.get(played(topic), 0) + 1
        unacked = [played(t) for t, pub in publishers.items()  # reliable subscribers get
                   if pub is not None  # the last ones
                   and not pub.wait_for_all_acked(Duration(seconds=2.0))]
        if unacked:
            echo(f"not acknowledged within 2 s by every subscriber: {unacked}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return {"bag": str(path), "published": sum(sent.values()), "per_topic": sent,
            "stopped": scan.stopped, "damaged": [str(d) for d in scan.damaged]}
