"""Recording over real DDS: the recorder node in its own process, on this module's domain."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.duration import Duration

from arl_planner.apps.offline_recording import record_offline
from arl_planner.apps.stack import StackOptions, run_stack
from arl_planner.bag.bag import decode
from arl_planner.bag.bag_eval import evaluate_bag
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.metadata import RUN_RECORD, VERSIONS_RECORD, git_revision
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.ros import ros_io

pytestmark = pytest.mark.ros

RECORDER = "arl_planner.bag.recorder_node"
TOPICS = default_topics()


def test_stack_records_every_message_and_the_bag_gives_the_live_metrics(
        ros_domain: int, tmp_path: Path, checkpoint: Path, check_transforms) -> None:
    options = StackOptions(scenario="s1", policy=str(checkpoint), episodes=2, seed=4,
                           domain_id=ros_domain, with_adapter=False, record=True,
                           bag_dir=tmp_path, run="run")
    summary = run_stack(options, echo=lambda _: None, log_dir=tmp_path)
    assert summary["episodes"] == 2 and summary["exit_codes"]["arl_recorder"] == 0, summary
    report, rec = evaluate_bag(tmp_path / "run")
    # Parity: the metrics of the bag equal, exactly, those arl stack computed live.
    assert report["summary"] == summary["metrics"], (report["episodes"],
                                                     report["incomplete_episodes"], summary)
    assert report["finalised"] and report["stopped"] is None
    # No drops at full lockstep speed: every message the bridge published is in the bag.
    steps = sum(e["steps"] for e in report["episodes"])
    statuses = _reports(tmp_path / "run", TOPICS.bridge_status.name)
    repeats = sum(s.get("event") == "timeout" for s in statuses)
    frames = steps + 2 + repeats
    counts = rec.scan.counts
    for key in (*FRAME_TOPICS, "pose", "clock"):
        assert counts[TOPICS.topics[key].name] == frames, (key, counts)
    assert counts[TOPICS.episode_step.name] == steps
    assert counts[TOPICS.episode_outcome.name] == 2
    assert counts[TOPICS.road_markers.name] == 2
    # And the planner's side: every frame's command, the first ones included (the run's very
    # last frame may be left unanswered when the planner is stopped).
    stamps = _stamps(tmp_path / "run", (TOPICS.odom.name, TOPICS.cmd.name))
    frames, cmds = stamps[TOPICS.odom.name], stamps[TOPICS.cmd.name]
    assert cmds <= frames and frames - cmds <= {max(frames)}, sorted(frames - cmds)
    # The transforms: written by the recorder from the odometry (tf2_msgs does not import
    # here), one /tf per odometry message, /tf_static once.
    assert check_transforms(tmp_path / "run") == counts[TOPICS.odom.name]
    # The metadata records: what was run, from the outcomes and the planner's status.
    run = rec.scan.metadata[RUN_RECORD]
    actor = (checkpoint / "actor.safetensors").read_bytes()
    assert run == {"scenario": "s1", "seed": "4", "recorded_by": "arl_recorder",
                   "map_seeds": json.dumps({str(i): int(e["map_seed"])
                                            for i, e in enumerate(report["episodes"])}),
                   "policy": str(checkpoint), "policy_path": str(checkpoint.resolve()),
                   "policy_sha256": hashlib.sha256(actor).hexdigest(),
                   "git_revision": git_revision()}
    scan = open_bag(tmp_path / "run")
    went_live: dict[str, str] = {}
    for t, _, raw in iter_messages(scan):
        if t == TOPICS.planner_status.name:
            msg = decode(scan.types[t], raw)
            went_live.setdefault(ros_io.diagnostic_values(msg)["policy_version"],
                                 str(ros_io.from_time(msg.header.stamp)))
    assert went_live and rec.scan.metadata[VERSIONS_RECORD] == went_live
    assert [v["version"] for v in report["recording"]["policy_versions"]] == sorted(
        int(v) for v in went_live)


def _stamps(bag: Path, topics: tuple[str, ...]) -> dict[str, set[int]]:
    scan = open_bag(bag)
    out: dict[str, set[int]] = {t: set() for t in topics}
    for t, _, raw in iter_messages(scan):
        if t in out:
            out[t].add(ros_io.from_time(decode(scan.types[t], raw).header.stamp))
    return out


def _reports(bag: Path, topic: str) -> list[dict[str, str]]:
    scan = open_bag(bag)
    return [ros_io.diagnostic_values(decode(scan.types[t], raw))
            for t, _, raw in iter_messages(scan) if t == topic]


def _record_reports(probe, children, tmp_path: Path, n: int) -> object:
    """Start a recorder, publish ``n`` step reports once it has matched, wait for the acks."""
    recorder = children.start("recorder", RECORDER, bag_dir=tmp_path, run="run",
                              flush_period=0.1)
    pub = probe.publisher("episode_step", DiagnosticArray)
    probe.wait_for(lambda: pub.get_subscription_count() > 0, "the recorder's subscription", 30)
    for i in range(n):
        pub.publish(ros_io.diagnostic_array("episode_step", {"step": i + 1}, i))
    assert pub.wait_for_all_acked(Duration(seconds=10))
    return recorder


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_finalise_the_bag(probe, children, tmp_path: Path, sig) -> None:
    recorder = _record_reports(probe, children, tmp_path, 50)
    recorder.send_signal(sig)
    assert recorder.wait(10) == 0, children.log("recorder")
    scan = open_bag(tmp_path / "run")
    assert scan.finalised, children.log("recorder")
    steps = _reports(tmp_path / "run", TOPICS.episode_step.name)
    assert [s["step"] for s in steps] == [str(i + 1) for i in range(50)]


def test_after_kill_9_the_bag_is_readable_up_to_its_last_chunk(probe, children,
                                                               tmp_path: Path) -> None:
    recorder = _record_reports(probe, children, tmp_path, 50)
    bag = tmp_path / "run"
    probe.wait_for(lambda: len(_reports(bag, TOPICS.episode_step.name)) == 50,
                   "the reports in a complete chunk on disk", 10)  # flush_period 0.1 s
    recorder.kill()
    recorder.wait(10)
    scan = open_bag(bag)
    assert not scan.finalised
    assert len(_reports(bag, TOPICS.episode_step.name)) == 50
    list(iter_messages(scan))
    assert "cut short" in scan.stopped  # no summary, no footer: it says where it stopped


def test_bag_play_republishes_the_recording(probe, tmp_path: Path) -> None:
    records = record_offline(tmp_path / "run", 1, scenario="straight", seed=2)
    steps = probe.collect("episode_step", DiagnosticArray)
    odom = probe.collect("odom", Odometry)
    play = subprocess.Popen([sys.executable, "-m", "arl_planner.apps.cli", "bag", "play",
                             str(tmp_path / "run"), "--rate", "50", "--delay", "5", "--topics",
                             TOPICS.episode_step.name, TOPICS.odom.name],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=os.environ.copy())
    probe.wait_for(lambda: play.poll() is not None, "arl bag play to finish", 120)  # spinning
    out, err = play.communicate()
    assert play.returncode == 0, err
    summary = json.loads(out.splitlines()[-1])
    assert summary["per_topic"] == {TOPICS.episode_step.name: records[0].steps,
                                    TOPICS.odom.name: records[0].steps + 1}
    probe.wait_for(lambda: len(steps) == records[0].steps,
                   lambda: f"every replayed step report, got {len(steps)}", 10)
    assert [ros_io.diagnostic_values(m)["step"] for m in steps] == [
        str(i + 1) for i in range(records[0].steps)]
    assert len(odom) == records[0].steps + 1
