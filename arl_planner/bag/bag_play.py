"""``arl bag play``: republish a bag's messages at their recorded timing, for machines without
``ros2 bag play``. The recorded ``/clock`` is republished with them, so nodes on sim time follow
the recording."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from arl_planner.bag.bag import BagError, iter_messages, open_bag


def play_bag(path: Path, *, rate: float = 1.0, topics: list[str] | None = None,
             domain_id: int | None = None, delay: float = 1.0,
             should_stop: Callable[[], bool] = lambda: False,
             echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Publish the bag's messages (raw CDR) with the recorded gaps between them divided by
    ``rate``; return the counts (and the damaged parts of the bag, which were skipped).

    The publishers of the topics ``metadata.yaml`` lists are created first, then playing waits
    ``delay`` s, so that subscribers have matched before the first message (a bag that was not
    finalised creates them as its topics appear).

    Raises:
        BagError: If the bag cannot be read, ``rate`` is not positive, or a requested topic is
            not in the bag.
    """
    import rclpy
    from rclpy.duration import Duration

    from arl_planner.contract.topics import QosSpec, default_topics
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
            spec = known[topic] if topic in known else QosSpec(  # rclpy's default
                "reliable", "volatile", "keep_last", 10)
            publishers[topic] = node.create_publisher(msg_class, topic,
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
            sent[topic] = sent.get(topic, 0) + 1
        unacked = [t for t, pub in publishers.items()  # reliable subscribers get the last ones
                   if pub is not None and not pub.wait_for_all_acked(Duration(seconds=2.0))]
        if unacked:
            echo(f"not acknowledged within 2 s by every subscriber: {unacked}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return {"bag": str(path), "published": sum(sent.values()), "per_topic": sent,
            "stopped": scan.stopped, "damaged": [str(d) for d in scan.damaged]}
