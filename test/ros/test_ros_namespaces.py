"""Stacks side by side in ROS namespaces, over real DDS on this module's domain: each stack's
names under its namespace (its sim time too), no cross-talk, one bag per car."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters

from arl_planner.apps.offline_recording import record_offline
from arl_planner.apps.stack import StackOptions, run_stack
from arl_planner.bag.bag import decode
from arl_planner.bag.bag_eval import evaluate_bag
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.episode_frames import load_episode
from arl_planner.bag.metadata import RUN_RECORD
from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import FRAME_TOPICS, default_topics, namespaced
from arl_planner.ros import ros_io

pytestmark = pytest.mark.ros

TOPICS = default_topics()
PLANNER = "arl_planner.ros.planner_node"
EPISODES = 2


def _reports(scan, messages: list, topic: str) -> list[dict[str, str]]:
    return [ros_io.diagnostic_values(decode(scan.types[t], raw))
            for t, _, raw in messages if t == topic]


def test_two_stacks_run_side_by_side_and_each_bag_holds_only_its_own_car(
        ros_domain: int, tmp_path: Path, checkpoint: Path) -> None:
    options = StackOptions(scenario="straight", policy=str(checkpoint), episodes=EPISODES,
                           seed=3, domain_id=ros_domain, record=True, bag_dir=tmp_path,
                           run="run", stacks=2)
    lines: list[str] = []
    summary = run_stack(options, echo=lines.append, log_dir=tmp_path)
    assert set(summary["stacks"]) == {"/car1", "/car2"}, summary
    assert summary["episodes"] == 2 * EPISODES and summary["interrupted_by"] is None, summary
    for i, (ns, stack) in enumerate(sorted(summary["stacks"].items())):
        other = "/car2" if ns == "/car1" else "/car1"
        # Both finish, every node of each stack cleanly.
        assert stack["episodes"] == EPISODES and stack["metrics"]["episodes"] == EPISODES, stack
        assert stack["exit_codes"] == {"arl_recorder": 0, "sim_bridge": 0, "arl_planner": 0,
                                       "arl_adapter": 0}, stack
        assert sum(line.startswith(f"{ns}: episode ") for line in lines) == EPISODES, lines
        bag = tmp_path / f"run-{ns.strip('/')}"
        assert stack["bag"] == str(bag)
        scan = open_bag(bag)
        messages = list(iter_messages(scan))
        assert scan.finalised and not scan.damaged and set(scan.counts) <= set(scan.listed)
        # Every topic of the bag lies under its own namespace: /clock and /tf too.
        assert all(t.startswith(f"{ns}/") for t in scan.listed), sorted(scan.listed)
        assert not any(t.startswith(f"{other}/") for t in scan.listed)
        assert {namespaced(n, ns) for n in ("/clock", "/tf", "/tf_static")} <= set(scan.counts)
        # Only its own car's messages: its step reports and frames add up to its own
        # episodes exactly (another bridge's would double them).
        outcomes = _reports(scan, messages, namespaced(TOPICS.episode_outcome.name, ns))
        assert [o["episode"] for o in outcomes] == [str(e) for e in range(EPISODES)]
        steps = _reports(scan, messages, namespaced(TOPICS.episode_step.name, ns))
        assert len(steps) == sum(int(o["steps"]) for o in outcomes), (len(steps), outcomes)
        repeats = sum(s.get("event") == "timeout"
                      for s in _reports(scan, messages,
                                        namespaced(TOPICS.bridge_status.name, ns)))
        frames = len(steps) + EPISODES + repeats
        for key in FRAME_TOPICS:
            assert scan.counts[namespaced(TOPICS.topics[key].name, ns)] == frames, (
                key, scan.counts)
        # /clock is best effort, as ROS's is: a loaded machine may drop some, never add one.
        assert frames // 2 <= scan.counts[namespaced(TOPICS.clock.name, ns)] <= frames, (
            frames, scan.counts)
        assert scan.counts[namespaced("/tf", ns)] == scan.counts[namespaced(
            TOPICS.odom.name, ns)]
        # Its own seed, and arl bag eval reads the namespaced bag to the live metrics.
        assert scan.metadata[RUN_RECORD]["seed"] == str(3 + i)
        report, _ = evaluate_bag(bag)
        assert report["summary"] == stack["metrics"], (report["episodes"], stack)
        episode = load_episode(bag, 0)  # and arl bag render finds its frames
        assert len(episode.odom) == int(outcomes[0]["steps"]) + 1 and episode.road


def test_a_namespaced_node_has_its_names_services_parameters_and_clock_under_it(
        probe, children, checkpoint, ros_domain) -> None:
    children.start("planner", PLANNER, namespace="car1", policy=checkpoint,
                   params_file=config_dir() / "params" / "arl_planner.yaml")
    graph = probe.node
    probe.wait_for(lambda: ("arl_planner", "/car1") in graph.get_node_names_and_namespaces(),
                   "the planner in /car1", 30)
    # Its parameter services, from its file's /**/arl_planner section: use_sim_time is set.
    client = graph.create_client(GetParameters, "/car1/arl_planner/get_parameters")
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(GetParameters.Request(names=["use_sim_time", "policy"]))
    probe.wait_for(future.done, "the planner's parameters", 20)
    assert [v.bool_value for v in future.result().values][:1] == [True]
    assert future.result().values[1].string_value == str(checkpoint)
    # Sim time follows the stack's own clock (node_main's /clock:=clock), not the domain's.
    probe.wait_for(lambda: graph.count_subscribers("/car1/clock") >= 1,
                   "the planner's time source on /car1/clock", 20)
    assert graph.count_subscribers("/clock") == 0
    # ~/retrain comes with configure, after the parameter services: wait for discovery.
    wanted = {"/car1/arl_planner/retrain", "/car1/arl_planner/set_parameters"}
    probe.wait_for(lambda: wanted <= set(dict(graph.get_service_names_and_types())),
                   "the planner's services under /car1", 30)
    services = dict(graph.get_service_names_and_types())
    assert not any(s.startswith("/arl_planner/") for s in services)
    probe.wait_for(lambda: graph.count_publishers("/car1/arl/planner/status") >= 1,
                   "the planner's status under /car1", 20)
    assert graph.count_publishers(TOPICS.planner_status.name) == 0
    # arl retrain reaches it under its namespace (refused: no transitions yet), and nothing
    # at the root.
    def retrain(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "arl_planner.apps.cli", "retrain",
                               "--domain-id", str(ros_domain), *extra],
                              capture_output=True, text=True, timeout=120)

    answer = retrain("--namespace", "car1", "--timeout", "15")
    assert '"success": false' in answer.stdout and "too few" in answer.stdout, answer
    root = retrain("--timeout", "2")
    assert root.returncode == 2, root
    assert "service /arl_planner/retrain is not available" in root.stderr, root.stderr


def test_bag_play_moves_a_recording_into_a_namespace(probe, tmp_path: Path) -> None:
    records = record_offline(tmp_path / "run", 1, scenario="straight", seed=2)
    steps = probe.collect("episode_step", DiagnosticArray, namespace="car2")
    root_steps = probe.collect("episode_step", DiagnosticArray)
    play = subprocess.Popen([sys.executable, "-m", "arl_planner.apps.cli", "bag", "play",
                             str(tmp_path / "run"), "--rate", "50", "--delay", "5", "--topics",
                             TOPICS.episode_step.name, "--namespace", "car2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe.wait_for(lambda: play.poll() is not None, "arl bag play to finish", 120)  # spinning
    out, err = play.communicate()
    assert play.returncode == 0, err
    summary = json.loads(out.splitlines()[-1])
    assert summary["per_topic"] == {"/car2/arl/episode/step": records[0].steps}
    probe.wait_for(lambda: len(steps) == records[0].steps,
                   lambda: f"every replayed step report under /car2, got {len(steps)}", 10)
    assert not root_steps
