"""Benchmark recording and offline evaluation; prints JSON.

1. Recorder at full lockstep speed: ``arl stack`` (bridge, planner, recorder over DDS) runs a
   scenario with recording on, then the same run without it (the peer), in this run. Reports
   steps/s both ways, recorded messages/s and MB/s, and drops (messages the bridge published
   that are not in the bag, counted from the frames and step reports as the ROS test does).
2. ``arl bag eval`` throughput on that bag and on a large bag: messages/s and MB/s, against
   reading and deserialising every message with ``rosbags`` (the peer).
3. The time to evaluate a bag of ``--episodes`` episodes (default 1000): 20 episodes driven
   offline (``arl_planner.apps.offline_recording``: the messages a run publishes), replicated.

    python bench/bag.py [--scenario s1] [--stack-episodes 3] [--episodes 1000]
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from arl_planner.apps.offline_recording import record_offline
from arl_planner.apps.stack import StackOptions, run_stack
from arl_planner.bag.bag import decode
from arl_planner.bag.bag_eval import evaluate_bag
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.bag_write import BagWriter
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.ros import ros_io


def _stack(scenario: str, episodes: int, bag_dir: Path, record: bool) -> tuple[dict, float]:
    options = StackOptions(scenario=scenario, episodes=episodes, seed=0, with_adapter=False,
                           record=record, bag_dir=bag_dir, run="stack")
    start = time.perf_counter()
    summary = run_stack(options, echo=lambda _: None)
    return summary, time.perf_counter() - start


def _drops(bag: Path, report: dict) -> dict[str, int]:
    topics = default_topics()
    scan = open_bag(bag)
    repeats = sum(ros_io.diagnostic_values(decode(scan.types[t], raw)).get("event") == "timeout"
                  for t, _, raw in iter_messages(scan) if t == topics.bridge_status.name)
    steps = sum(e["steps"] for e in report["episodes"])
    frames = steps + len(report["episodes"]) + repeats
    expected = {**{topics.topics[k].name: frames for k in (*FRAME_TOPICS, "pose", "clock")},
                topics.episode_step.name: steps,
                topics.episode_outcome.name: len(report["episodes"])}
    return {t: n - scan.counts[t] for t, n in expected.items()}


def _rosbags_read(bag: Path) -> float:
    """Seconds to read and deserialise every message with rosbags (the peer)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    start = time.perf_counter()
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            store.deserialize_cdr(raw, conn.msgtype)
    return time.perf_counter() - start


def _eval_rates(bag: Path) -> dict:
    start = time.perf_counter()
    report, _ = evaluate_bag(bag)
    ours = time.perf_counter() - start
    peer = _rosbags_read(bag)
    return {"episodes": report["summary"]["episodes"], "messages": report["messages"],
            "megabytes": report["megabytes"], "eval_s": round(ours, 3),
            "eval_messages_per_s": round(report["messages"] / ours),
            "eval_mb_per_s": round(report["megabytes"] / ours, 2),
            "rosbags_read_deserialise_s": round(peer, 3),
            "speedup_vs_rosbags_read": round(peer / ours, 2)}


def _replicate(base: Path, out: Path, copies: int) -> None:
    """A bag of ``copies`` x the base bag's episodes: the base's messages again and again, the
    ``episode`` of each step and outcome report renumbered (writing 1000 episodes through the
    simulator would take many minutes; evaluating them costs the same either way)."""
    from rclpy.serialization import serialize_message

    topics = default_topics()
    renumber = {topics.episode_step.name, topics.episode_outcome.name}
    scan = open_bag(base)
    messages = list(iter_messages(scan))
    episodes = 1 + max(int(ros_io.diagnostic_values(decode(scan.types[t], raw))["episode"])
                       for t, _, raw in messages if t == topics.episode_outcome.name)
    bag = BagWriter(out)
    for topic, msgtype in scan.types.items():
        spec = next((s for s in topics.topics.values() if s.name == topic), None)
        bag.add_topic(topic, msgtype, [spec.qos] if spec else [])
    t = 0
    for copy in range(copies):
        for topic, _, raw in messages:
            t += 1000
            if topic in renumber:
                msg = decode(scan.types[topic], raw)
                for kv in msg.status[0].values:
                    if kv.key == "episode":
                        kv.value = str(int(kv.value) + copy * episodes)
                raw = serialize_message(msg)
            bag.write(topic, t, raw)
        bag.flush()
    bag.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="s1")
    parser.add_argument("--stack-episodes", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=1000,
                        help="episodes of the offline-written bag")
    args = parser.parse_args()
    out: dict = {"machine": platform.processor() or platform.machine()}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        summary, wall = _stack(args.scenario, args.stack_episodes, root / "rec", True)
        plain, plain_wall = _stack(args.scenario, args.stack_episodes, root / "plain", False)
        bag = root / "rec" / "stack"
        report, _ = evaluate_bag(bag)
        steps = sum(e["steps"] for e in report["episodes"])
        drops = _drops(bag, report)
        out["recorder"] = {
            "scenario": args.scenario, "episodes": report["summary"]["episodes"],
            "steps": steps, "wall_s_recording": round(wall, 2),
            "wall_s_not_recording": round(plain_wall, 2),
            "steps_per_s_recording": summary["steps_per_s"],
            "steps_per_s_not_recording": plain["steps_per_s"],
            "recording_slowdown": round(plain["steps_per_s"] / summary["steps_per_s"], 3),
            "recorded_messages": report["messages"],
            "recorded_messages_per_s": round(report["messages"] * summary["steps_per_s"] / steps),
            "recorded_mb_per_s": round(report["megabytes"] * summary["steps_per_s"] / steps, 3),
            "drops": sum(drops.values()), "drops_per_topic": drops,
            "live_equals_bag_metrics": summary["metrics"] == report["summary"],
            "note": "rates over the stepping (first to last step report); wall_s includes "
                    "starting the processes and discovery"}
        out["eval_stack_bag"] = _eval_rates(bag)
        base = 20
        record_offline(root / "base", base, scenario="straight", seed=0)
        _replicate(root / "base", root / "large", -(-args.episodes // base))
        out["eval_large_bag"] = {**_eval_rates(root / "large"),
                                 "built_from": f"{base} offline-driven straight episodes, "
                                               "replicated and renumbered"}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
