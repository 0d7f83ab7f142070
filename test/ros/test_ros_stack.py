"""The nodes over real DDS, each in its own process, on this module's isolated domain."""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import Joy, LaserScan
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray

from arl_planner.contract.observation import build_observation
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.ros import ros_io
from arl_sim_bridge.env import ArlDrivingEnv

pytestmark = pytest.mark.ros

BRIDGE, PLANNER, ADAPTER = ("arl_sim_bridge.bridge_node", "arl_planner.ros.planner_node",
                            "arl_planner.ros.adapter_node")


def _values(msgs: list) -> list[dict[str, str]]:
    return [ros_io.diagnostic_values(m) for m in msgs]


def test_full_stack_runs_lockstep_episodes_and_the_adapter_retrains(probe, children,
                                                                    checkpoint) -> None:
    outcomes = probe.collect("episode_outcome", DiagnosticArray)
    decisions = probe.collect("adapter_decisions", DiagnosticArray)
    steps = probe.collect("episode_step", DiagnosticArray)
    road = probe.collect("road_markers", MarkerArray)
    children.start("planner", PLANNER, policy=checkpoint)
    # A threshold no untrained policy reaches: the first episode is a failure on purpose.
    children.start("adapter", ADAPTER, policy=checkpoint, train_avg_reward=1000.0)
    # Lockstep starts once the planner's and this probe's step subscriptions have matched.
    bridge = children.start("bridge", BRIDGE, scenario="straight", episode_limit=2, seed=1,
                            min_step_subscribers=2)
    probe.wait_for(lambda: len(outcomes) >= 2, "two episode outcomes", 60)
    results = _values(outcomes)
    assert [r["episode"] for r in results] == ["0", "1"]
    assert all(r["outcome"] in ("success", "crash_vehicle", "crash_object", "out_of_road",
                                "timeout") for r in results)
    # The last step and the outcome travel on different topics, so either may be taken first.
    probe.wait_for(lambda: any(v["episode"] == "1" and v["step"] == results[1]["steps"]
                               for v in _values(steps)),
                   lambda: f"the last step of episode 1, {results[1]}: got "
                           f"{[(v['episode'], v['step']) for v in _values(steps)][-5:]}", 10)
    last_step = [v for v in _values(steps) if v["episode"] == "1"][-1]
    assert last_step["step"] == results[1]["steps"]
    assert last_step["terminated"] == str(results[1]["outcome"] != "timeout")
    # The failure fires the significant-drop rule; the planner answers the retrain call.
    probe.wait_for(lambda: any("retrain_message" in d for d in _values(decisions)),
                   "the adapter's retrain call and the planner's answer", 30)
    first = _values(decisions)[0]
    assert first["message"] == "retrain" and "significant_drop" in first["requests"], first
    answered = next(d for d in _values(decisions) if "retrain_message" in d)
    assert answered["retrain_success"] == "True" or "too few" in answered["retrain_message"]
    assert bridge.wait(10) == 0, children.log("bridge")
    # Latched: the road of the current episode reaches even a subscriber that matched late.
    assert any(m.ns == "lanes" for arr in road for m in arr.markers)


def test_planner_observation_over_dds_equals_the_env_observation(probe, children,
                                                                 checkpoint) -> None:
    observations = probe.collect("planner_observation", Float32MultiArray)
    applied = probe.collect("cmd_applied", Joy)
    outcomes = probe.collect("episode_outcome", DiagnosticArray)
    # The bridge first: it waits for the planner, and meanwhile this probe's subscription to
    # cmd_applied (volatile) matches, so that no applied command is missed.
    children.start("bridge", BRIDGE, scenario="straight", episode_limit=1, seed=7)
    probe.wait_for(lambda: probe.node.count_publishers("/arl/ego/cmd_applied"),
                   "the bridge's publishers", 30)
    children.start("planner", PLANNER, policy=checkpoint, publish_observation=True)
    probe.wait_for(lambda: outcomes, "the episode outcome", 60)
    steps = int(ros_io.diagnostic_values(outcomes[0])["steps"])
    probe.wait_for(lambda: len(observations) >= steps + 1,
                   lambda: f"every observation ({len(observations)} of {steps + 1})", 60)
    by_stamp = {int(m.layout.dim[0].label.split("=")[1]): np.array(m.data, dtype=np.float32)
                for m in observations}
    commands = {ros_io.from_time(m.header.stamp): np.array(m.axes, dtype=np.float32)
                for m in applied}
    env = ArlDrivingEnv("straight")
    obs, _ = env.reset(seed=7)
    stamps = sorted(by_stamp)
    assert len(stamps) == steps + 1
    for k, stamp in enumerate(stamps):
        if k:
            obs, *_ = env.step(commands[stamp])
        frame = env.last_frame()
        assert frame.stamp_ns == stamp
        # Exact, bit for bit: the planner's observation over DDS is the env's own.
        np.testing.assert_array_equal(by_stamp[stamp], obs)
        np.testing.assert_array_equal(by_stamp[stamp], build_observation(frame))


def _retrain_cli(domain: int, *extra: str) -> str:
    result = subprocess.run([sys.executable, "-m", "arl_planner.apps.cli", "retrain", "--domain-id",
                             str(domain), "--timeout", "20", *extra], capture_output=True,
                            text=True, timeout=120)
    return result.stdout


def test_retrain_from_another_process_bumps_the_policy_version(probe, children, checkpoint,
                                                                ros_domain) -> None:
    status = probe.collect("planner_status", DiagnosticArray)
    children.start("planner", PLANNER, policy=checkpoint)
    assert '"success": false' in (out := _retrain_cli(ros_domain)) and "too few" in out, out
    children.start("bridge", BRIDGE, scenario="straight")
    probe.wait_for(lambda: status and int(ros_io.diagnostic_values(status[-1])["buffer_size"])
                   >= 32, "32 transitions in the planner's buffer", 60)
    # arl retrain waits for the session's end and says what it gave.
    done = json.loads(_retrain_cli(ros_domain))
    assert done["success"] and done["policy_version"] == 1 and done["updates_done"] == 10, done
    assert "critic loss" in done["message"] and done["seconds"] > 0, done
    done = json.loads(_retrain_cli(ros_domain, "--updates", "25"))
    assert done["policy_version"] == 2 and done["updates_done"] == 35, done
    refused = json.loads(_retrain_cli(ros_domain, "--updates", "0"))
    assert not refused["success"] and "retrain.updates 0 refused" in refused["message"], refused
    probe.wait_for(lambda: int(ros_io.diagnostic_values(status[-1])["policy_version"]) >= 2,
                   "policy version 2", 30)
    last = ros_io.diagnostic_values(status[-1])
    assert int(last["updates_done"]) == 35
    # A long session, set through the standard parameter service; a second call is refused.
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    def call(client, request):
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(request)
        probe.wait_for(future.done, f"an answer from {client.srv_name}", 20)
        return future.result()

    setter = probe.node.create_client(SetParameters, "/arl_planner/set_parameters")
    param = Parameter("retrain.updates", Parameter.Type.INTEGER, 100_000).to_parameter_msg()
    assert call(setter, SetParameters.Request(parameters=[param])).results[0].successful
    for bad in (0, 1_000_000):  # the cap: a session of hours is refused
        msg = Parameter("retrain.updates", Parameter.Type.INTEGER, bad).to_parameter_msg()
        assert not call(setter, SetParameters.Request(parameters=[msg])).results[0].successful
    retrain = probe.node.create_client(Trigger, "/arl_planner/retrain")
    assert call(retrain, Trigger.Request()).success
    second = call(retrain, Trigger.Request())
    assert not second.success and "session is running" in second.message, second.message
    # ... and cancelled: it rolls back, so the version stays 2.
    cancel = probe.node.create_client(Trigger, "/arl_planner/cancel_retrain")
    answer = call(cancel, Trigger.Request())
    assert answer.success and "rolls back" in answer.message, answer.message
    probe.wait_for(lambda: ros_io.diagnostic_values(status[-1])["training_state"] == "cancelled",
                   "the session cancelled", 30)
    assert int(ros_io.diagnostic_values(status[-1])["policy_version"]) == 2


def test_arl_stack_runs_episodes_and_stops_cleanly(checkpoint, ros_domain, tmp_path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "arl_planner.apps.cli", "stack", "--scenario", "straight",
         "--policy", str(checkpoint), "--episodes", "2", "--domain-id", str(ros_domain),
         "--log-dir", str(tmp_path), "--bag-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=90)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and sum(summary["outcomes"].values()) == 2
    assert summary["metrics"]["episodes"] == 2, summary["metrics"]  # no step report lost
    assert Path(summary["bag"]).parent == tmp_path
    assert set(summary["exit_codes"].values()) == {0}, summary
    # The checkpoint is of no adaptive model: no adapter unless asked (--adapter).
    assert set(summary["exit_codes"]) == {"arl_recorder", "sim_bridge", "arl_planner"}, summary
    assert result.stdout.count("episode ") == 2


def test_arl_stack_drops_malformed_reports_and_counts_only_the_bridges_episodes(
        probe, checkpoint, ros_domain, tmp_path) -> None:
    """While ``arl stack`` runs two episodes, the probe sends, ten times a second, what
    ``arl stack`` itself reads but cannot use: an outcome whose reward is ``abc``, an empty
    outcome, a step report of another shape and one of 5000 values. Each is dropped with a
    throttled line; the stack counts the bridge's two episodes alone, with their metrics."""
    outcome = probe.publisher("episode_outcome", DiagnosticArray)
    steps = probe.publisher("episode_step", DiagnosticArray)
    stack = subprocess.Popen(
        [sys.executable, "-m", "arl_planner.apps.cli", "stack", "--scenario", "straight",
         "--policy", str(checkpoint), "--episodes", "2", "--domain-id", str(ros_domain),
         "--no-record", "--no-adapter", "--log-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        probe.wait_for(lambda: outcome.get_subscription_count() > 0 or stack.poll() is not None,
                       "arl stack's subscription to the outcomes", 60)
        started, sent = time.monotonic(), 0
        while stack.poll() is None and time.monotonic() - started < 120:
            outcome.publish(ros_io.diagnostic_array("episode_outcome", {
                "episode": 7, "outcome": "success", "reward": "abc", "steps": 3}, 1))
            outcome.publish(DiagnosticArray())
            steps.publish(ros_io.diagnostic_array("episode_step", {"episode": "x"}, 1))
            steps.publish(ros_io.diagnostic_array("episode_step",
                                                  {str(k): k for k in range(5000)}, 1))
            sent += 1
            probe.executor.spin_once(timeout_sec=0.1)
        out, err = stack.communicate(timeout=60)
    finally:
        if stack.poll() is None:
            stack.kill()
            stack.communicate()
    wall = time.monotonic() - started
    assert stack.returncode == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and sum(summary["outcomes"].values()) == 2, summary
    assert summary["metrics"]["episodes"] == 2, summary["metrics"]
    assert sent > 10, sent  # the garbage overlapped the episodes
    dropped = [line for line in err.splitlines() if "dropped a message on" in line]
    assert any("/arl/episode/outcome" in line for line in dropped), err[-3000:]
    assert any("/arl/episode/step" in line for line in dropped), err[-3000:]
    assert len(dropped) <= 2 * (wall + 2), (len(dropped), wall)  # one a second per topic


def _children_on(domain: int) -> set[int]:
    """Processes whose environment names this ROS domain (arl stack's children)."""
    pids = set()
    for environ in Path("/proc").glob("[0-9]*/environ"):
        try:
            if f"ROS_DOMAIN_ID={domain}\0".encode() in environ.read_bytes():
                pids.add(int(environ.parent.name))
        except OSError:  # gone, or not ours
            continue
    return pids


def _command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200]
    except OSError:
        return "(gone)"


def test_after_kill_9_of_arl_stack_its_children_stop_and_the_bag_is_finalised(
        checkpoint, ros_domain, tmp_path) -> None:
    stack = subprocess.Popen(
        [sys.executable, "-m", "arl_planner.apps.cli", "stack", "--scenario", "straight",
         "--policy", str(checkpoint), "--episodes", "100000", "--domain-id", str(ros_domain),
         "--log-dir", str(tmp_path), "--bag-dir", str(tmp_path), "--run", "run", "--adapter"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert stack.stdout.readline()  # its banner, once the nodes are being started
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_children_on(ros_domain) - {stack.pid}) < 4:
            time.sleep(0.2)
        children = _children_on(ros_domain) - {stack.pid}
        assert len(children) == 4, children  # the recorder, bridge, planner and adapter
        stack.stdout.readline()  # an episode ended: everything runs
    finally:
        stack.kill()
        stack.wait()
    deadline = time.monotonic() + 60  # a liveness bound: a loaded machine stops nodes slowly
    while time.monotonic() < deadline and _children_on(ros_domain) & children:
        time.sleep(0.2)
    left = {pid: _command_line(pid) for pid in _children_on(ros_domain) & children}
    for pid in left:  # not to leave them running when this fails
        os.kill(pid, signal.SIGKILL)
    assert not left, (left, {p.name: p.read_text()[-1500:] for p in tmp_path.glob("*.log")})
    assert (tmp_path / "run" / "metadata.yaml").is_file()  # SIGTERM: the recorder finalised


MAX_LOG_LINES_PER_S = 20
"""A node fed a burst of garbage logs at most this many lines a second (its warnings are
throttled per cause), however many bad messages arrive."""


BURST_ROUNDS, BATCH_ROUNDS = 30, 5
"""The garbage burst's rounds, sent in batches of this many back to back: each round sends two
odometry messages, and a batch of more than the frame topics' queue depth (10) could lose
frame parts to DDS on a loaded machine, not to the planner."""


def _log_rate(children, name: str, since_lines: int, since: float) -> float:
    """Lines per second node ``name`` has logged since it had logged ``since_lines``, at
    monotonic time ``since``, over at least two seconds (a decision of a dozen lines once is
    no flood; a line per message is)."""
    lines = len(children.log(name).splitlines()) - since_lines
    return lines / max(time.monotonic() - since, 2.0)


def _many_poses(n: int, stamp_ns: int) -> bytes:
    """A serialised Path of ``n`` poses, built by repeating one pose's bytes (cheap for 1 M)."""
    from arl_planner.ros import path_wire

    still = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)
    two = path_wire.encode_path(still[:2], stamp_ns, ros_io.MAP_FRAME)
    stride = len(path_wire.encode_path(still, stamp_ns, ros_io.MAP_FRAME)) - len(two)
    raw = bytearray(two[:-stride] + two[-stride:] * (n - 1))
    raw[20:24] = n.to_bytes(4, "little")  # the pose count, after the header with "map"
    return bytes(raw)


@functools.cache
def _first_frame():
    env = ArlDrivingEnv("straight")
    env.reset(seed=0)
    return env.last_frame()


def _frame_messages(stamp_ns: int) -> ros_io.FrameMessages:
    from dataclasses import replace

    return ros_io.frame_messages(replace(_first_frame(), stamp_ns=stamp_ns))


def test_garbage_inputs_give_safe_commands_and_the_planner_survives(probe, children,
                                                                    checkpoint) -> None:
    types = {"odom": Odometry, "lidar": LaserScan, "side": LaserScan, "centerline": PathMsg,
             "checkpoints": PathMsg, "cmd_applied": Joy}
    pubs = {k: probe.publisher(k, types[k]) for k in FRAME_TOPICS}
    cmds = probe.collect("cmd", Joy)
    status = probe.collect("planner_status", DiagnosticArray)
    planner = children.start("planner", PLANNER, policy=checkpoint, watchdog_timeout=0.3)
    probe.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values())
                   and probe.node.count_publishers("/arl/cmd"), "the planner to match", 30)

    def answered(stamp: int) -> bool:
        return any(ros_io.from_time(c.header.stamp) == stamp for c in cmds)

    def send(stamp: int, change=None, skip: str | None = None, attempts: int = 1) -> np.ndarray:
        msgs = _frame_messages(stamp)
        if change:
            change(msgs)
        for attempt in range(attempts):
            for key in FRAME_TOPICS:
                if key != skip:
                    pubs[key].publish(getattr(msgs, key))
            try:
                probe.wait_for(lambda: answered(stamp), f"a command for stamp {stamp}",
                               10 / attempts)
                break
            except AssertionError:
                if attempt == attempts - 1:
                    raise
        return next(np.array(c.axes) for c in cmds if ros_io.from_time(c.header.stamp) == stamp)

    # A repeated frame is answered again, so the first one is resent until the planner's
    # command publisher has matched this probe too.
    assert np.all(np.abs(send(1_000_000_000, attempts=10)) <= 1.0)
    safe = [0.0, -1.0]

    def nan_ranges(m):
        m.lidar.ranges = [float("nan")] * len(m.lidar.ranges)

    def short_scan(m):
        m.lidar.ranges = [10.0] * 7

    np.testing.assert_array_equal(send(2_000_000_000, nan_ranges), safe)
    np.testing.assert_array_equal(send(3_000_000_000, short_scan), safe)
    np.testing.assert_array_equal(send(4_000_000_000, skip="centerline"), safe)  # watchdog
    probe.wait_for(lambda: status and int(ros_io.diagnostic_values(status[-1])["safe_commands"])
                   >= 3, "the status to count the safe commands", 10)
    assert planner.poll() is None, children.log("planner")
    log = children.log("planner")
    assert "non-finite" in log and "shape" in log and "missing ['centerline']" in log, log

    # A whole frame stamped before 0 (its parts are dropped, nothing to answer) and step
    # reports with a NaN, an overflowing, a non-numeric reward or a missing key: the planner
    # says why, goes on, and answers the next good frame.
    from dataclasses import replace

    from rclpy.serialization import deserialize_message

    msgs = _frame_messages(4_500_000_000)
    paths = {k: deserialize_message(getattr(msgs, k), PathMsg)
             for k in ("centerline", "checkpoints")}
    msgs = replace(msgs, **paths)
    for key in FRAME_TOPICS:
        getattr(msgs, key).header.stamp.sec = -5
        pubs[key].publish(getattr(msgs, key))
    steps = probe.publisher("episode_step", DiagnosticArray)
    probe.wait_for(lambda: steps.get_subscription_count() > 0, "the planner's step subscription",
                   10)
    for values in ({"previous_stamp_ns": "1", "reward": "nan", "terminated": "False"},
                   {"previous_stamp_ns": "1", "reward": "1e39", "terminated": "False"},
                   {"previous_stamp_ns": "1", "reward": "abc", "terminated": "False"},
                   {"reward": "1.0"}):
        steps.publish(ros_io.diagnostic_array("episode_step", values, 4_600_000_000))
    probe.wait_for(lambda: "dropped a message on /arl/episode/step" in children.log("planner")
                   and "sec=-5" in children.log("planner"), "the planner to say why", 10)
    assert np.all(np.abs(send(5_000_000_000)) <= 1.0)
    assert planner.poll() is None, children.log("planner")

    # An oversized frame part, a 100 000-axis Joy (the 1 000 000-pose Path is in the burst
    # test below), and a /clock stamped before 0 (rclpy's own sim-time callback raises on it;
    # the node's spin catches it). The part is refused by its size, before conversion, and its
    # frame gets the safe command; the node goes on, and its log stays short.
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    lines, since = len(children.log("planner").splitlines()), time.monotonic()
    probe.publisher("clock", Clock).publish(Clock(clock=Time(sec=-5)))

    def huge_joy(m):
        m.cmd_applied.axes = [0.0] * 100_000

    np.testing.assert_array_equal(send(5_500_000_000, huge_joy), safe)
    assert "/arl/ego/cmd_applied axes: 100000, more than its cap of 2" in children.log(
        "planner")
    assert np.all(np.abs(send(7_000_000_000)) <= 1.0)
    assert planner.poll() is None, children.log("planner")
    log = children.log("planner")
    assert max(map(len, log.splitlines())) < 2000  # sizes named, contents not printed
    assert _log_rate(children, "planner", lines, since) < MAX_LOG_LINES_PER_S, log[-3000:]


def test_a_burst_of_garbage_keeps_the_nodes_alive_and_their_logs_short(probe, children,
                                                                       checkpoint) -> None:
    """A frame whose centerline has 1 000 000 poses (72 MB), refused by its size; then 30
    rounds, in back-to-back batches of five, of: a /clock and a frame part stamped before 0,
    a NaN step reward, a frame with a 100 000-axis Joy, an outcome of 5000 values, one with
    1e8 steps. The planner answers every frame and both nodes stay alive; their logs stay
    under MAX_LOG_LINES_PER_S lines a second."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    pubs = {k: probe.publisher(k, ros_io.message_type(default_topics().topics[k].type))
            for k in FRAME_TOPICS}
    cmds = probe.collect("cmd", Joy)
    decisions = probe.collect("adapter_decisions", DiagnosticArray)
    clock, steps = probe.publisher("clock", Clock), probe.publisher("episode_step",
                                                                    DiagnosticArray)
    outcome = probe.publisher("episode_outcome", DiagnosticArray)
    # A long watchdog: 72 MB take DDS a moment, and a watchdog that fired first would drop
    # the frame's other parts.
    planner = children.start("planner", PLANNER, policy=checkpoint, watchdog_timeout=20.0)
    adapter = children.start("adapter", ADAPTER, policy=checkpoint)
    probe.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values())
                   and steps.get_subscription_count() and outcome.get_subscription_count()
                   and probe.node.count_publishers("/arl/cmd"), "the nodes to match", 30)
    def answered(stamp: int) -> bool:
        return any(ros_io.from_time(c.header.stamp) == stamp for c in cmds)

    for _ in range(20):  # until the planner's command publisher has matched this probe too
        for key in FRAME_TOPICS:
            pubs[key].publish(getattr(_frame_messages(1_000_000_000), key))
        deadline = time.monotonic() + 0.5
        while not answered(1_000_000_000) and time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.05)
        if answered(1_000_000_000):
            break
    assert answered(1_000_000_000), children.log("planner")
    huge = _frame_messages(2_500_000_000)
    huge.centerline = _many_poses(1_000_000, 2_500_000_000)
    for key in FRAME_TOPICS:
        pubs[key].publish(getattr(huge, key))
    probe.wait_for(lambda: answered(2_500_000_000), "the answer to the 1M-pose frame", 30)
    assert [list(c.axes) for c in cmds if ros_io.from_time(c.header.stamp) == 2_500_000_000] \
        == [[0.0, -1.0]]
    assert "/arl/route/centerline poses: 1000000, more than its cap of" in children.log(
        "planner")
    lines = {n: len(children.log(n).splitlines()) for n in ("planner", "adapter")}
    since = time.monotonic()
    for i in range(BURST_ROUNDS):
        clock.publish(Clock(clock=Time(sec=-5)))
        steps.publish(ros_io.diagnostic_array("episode_step", {
            "previous_stamp_ns": "1", "reward": "nan", "terminated": "False"}, 2_000_000_000))
        bad = _frame_messages(3_000_000_000 + i)
        bad.cmd_applied.axes = [0.0] * 100_000
        for key in FRAME_TOPICS:
            pubs[key].publish(getattr(bad, key))
        odd = _frame_messages(4_000_000_000 + i).odom
        odd.header.stamp.sec = -5
        pubs["odom"].publish(odd)
        outcome.publish(ros_io.diagnostic_array("episode_outcome",
                                                {str(k): k for k in range(5000)}, 1 + i))
        outcome.publish(ros_io.diagnostic_array("episode_outcome", {
            "episode": i, "outcome": "crash_vehicle", "reward": -1.0, "steps": 100_000_000},
            100 + i))
        if i % BATCH_ROUNDS == BATCH_ROUNDS - 1:  # a batch's odometry (2 a round) fits its queue
            probe.wait_for(lambda i=i: all(answered(3_000_000_000 + k)
                                           for k in range(i + 1 - BATCH_ROUNDS, i + 1)),
                           f"a command for every frame of burst rounds up to {i}", 30)
    outcome.publish(ros_io.diagnostic_array("episode_outcome", {
        "episode": "last", "outcome": "success", "reward": 5.0, "steps": 10}, 5_000_000_000))
    probe.wait_for(lambda: any(ros_io.diagnostic_values(d).get("episode") == "last"
                               for d in decisions), "the adapter's last decision", 30)
    assert planner.poll() is None, children.log("planner")
    assert adapter.poll() is None, children.log("adapter")
    rates = {n: _log_rate(children, n, lines[n], since) for n in lines}
    assert max(rates.values()) < MAX_LOG_LINES_PER_S, rates


def _lockstep_peer(probe) -> tuple[list, object]:
    """The probe as the bridge's planner: every frame topic and the step reports subscribed,
    ``/arl/cmd`` published; the odometry it receives, and the command publisher."""
    frames = probe.collect("odom", Odometry)
    for key in ("lidar", "side", "centerline", "checkpoints", "cmd_applied", "episode_step"):
        probe.collect(key, ros_io.message_type(default_topics().topics[key].type))
    return frames, probe.publisher("cmd", Joy)


def _command(frames: list, axes: list[float], sec: int | None = None) -> Joy:
    """A command stamped with the bridge's current frame (which it then applies), or ``sec``."""
    msg = Joy(axes=axes)
    msg.header.stamp = frames[-1].header.stamp
    if sec is not None:
        msg.header.stamp.sec = sec
    return msg


def test_bridge_survives_garbage_commands(probe, children) -> None:
    """Over DDS, in lockstep: commands of 100 000 axes, of NaNs, with a 20 000-character frame
    id, answering the current frame: each is applied as the safe stop, the bridge goes on and
    logs fewer than MAX_LOG_LINES_PER_S lines a second."""
    frames, cmd = _lockstep_peer(probe)
    bridge = children.start("bridge", BRIDGE, scenario="straight", cmd_timeout=5.0)
    probe.wait_for(lambda: frames and cmd.get_subscription_count() > 0,
                   "the bridge's first lockstep frame", 60)
    lines, since = len(children.log("bridge").splitlines()), time.monotonic()
    for axes, frame_id in (([0.0] * 100_000, ""), ([float("nan"), 0.0], ""),
                           ([float("inf")] * 2, "x" * 20_000), ([0.0, 0.5], "")):
        seen = len(frames)
        msg = _command(frames, axes)
        msg.header.frame_id = frame_id
        cmd.publish(msg)
        probe.wait_for(lambda seen=seen: len(frames) > seen, f"a step on {len(axes)} axes", 10)
    assert bridge.poll() is None, children.log("bridge")
    assert _log_rate(children, "bridge", lines, since) < MAX_LOG_LINES_PER_S
    assert max(map(len, children.log("bridge").splitlines())) < 2000
    log = children.log("bridge")
    assert "dropped a message on /arl/cmd" in log and "100000" in log, log[-2000:]


def test_reset_over_dds_cuts_the_episode_and_numbers_the_next(probe, children) -> None:
    """``/sim_bridge/reset`` called over DDS mid-episode, in lockstep: the cut episode gets no
    outcome, and the steps after it belong to the next episode number, from step 1."""
    from std_srvs.srv import Trigger

    frames, cmd = _lockstep_peer(probe)
    reports = probe.collect("episode_step", DiagnosticArray)
    outcomes = probe.collect("episode_outcome", DiagnosticArray)
    reset = probe.node.create_client(Trigger, default_topics().services["reset"].name)
    children.start("bridge", BRIDGE, scenario="straight", cmd_timeout=5.0)
    probe.wait_for(lambda: frames and cmd.get_subscription_count() > 0
                   and reset.service_is_ready(), "the bridge's first frame and ~/reset", 60)

    def step(n: int) -> None:
        for _ in range(n):
            seen = len(reports)
            cmd.publish(_command(frames, [0.0, 0.3]))
            probe.wait_for(lambda seen=seen: len(reports) > seen, "a step report", 10)

    step(4)
    future = reset.call_async(Trigger.Request())
    probe.wait_for(future.done, "the reset's answer", 10)
    assert future.result().success, future.result().message
    step(3)
    seen = [(v["episode"], v["step"]) for v in _values(reports)]
    assert seen == [("0", "1"), ("0", "2"), ("0", "3"), ("0", "4"),
                    ("1", "1"), ("1", "2"), ("1", "3")], seen
    assert not outcomes  # the cut episode has no outcome


def test_bridge_survives_a_command_stamped_before_zero(probe, children) -> None:
    frames, cmd = _lockstep_peer(probe)
    bridge = children.start("bridge", BRIDGE, scenario="straight", cmd_timeout=5.0)
    probe.wait_for(lambda: frames and cmd.get_subscription_count() > 0,
                   "the bridge's first lockstep frame", 60)
    for _ in range(5):
        cmd.publish(_command(frames, [0.0, 1.0], sec=-5))
    time.sleep(0.5)
    seen = len(frames)
    cmd.publish(_command(frames, [0.0, 0.5]))
    probe.wait_for(lambda: len(frames) > seen or bridge.poll() is not None,
                   "a step on a good command", 10)
    assert bridge.poll() is None, children.log("bridge")


def test_adapter_survives_garbage_outcomes(probe, children, checkpoint) -> None:
    """Over DDS: outcomes stamped before 0, with a NaN reward, 1e8 steps, a 20 000-character
    value, 5000 values: the adapter stays alive, decides on the next good outcome and logs
    fewer than MAX_LOG_LINES_PER_S lines a second."""
    decisions = probe.collect("adapter_decisions", DiagnosticArray)
    outcome = probe.publisher("episode_outcome", DiagnosticArray)
    adapter = children.start("adapter", ADAPTER, policy=checkpoint)
    probe.wait_for(lambda: outcome.get_subscription_count() > 0, "the adapter", 60)
    lines, since = len(children.log("adapter").splitlines()), time.monotonic()
    bad = ({"episode": 0, "outcome": "success", "reward": 1.0, "steps": 3},
           {"episode": 0, "outcome": "success", "reward": "nan", "steps": 3},
           {"episode": 0, "outcome": "crash_vehicle", "reward": -1.0, "steps": 100_000_000},
           {"episode": "x" * 20_000, "outcome": "success"},
           {str(i): i for i in range(5000)})
    for i, values in enumerate(bad):
        msg = ros_io.diagnostic_array("episode_outcome", values, 1 + i)
        if i % len(bad) == 0:
            msg.header.stamp.sec = -5
        outcome.publish(msg)
    outcome.publish(ros_io.diagnostic_array("episode_outcome", {
        "episode": 1, "outcome": "success", "reward": 5.0, "steps": 10}, 5_000_000_000))
    probe.wait_for(lambda: any(ros_io.diagnostic_values(d).get("episode") == "1"
                               for d in decisions), "the adapter's decision on a good outcome",
                   20)
    assert adapter.poll() is None, children.log("adapter")
    assert _log_rate(children, "adapter", lines, since) < MAX_LOG_LINES_PER_S, \
        children.log("adapter")[-3000:]
    assert max(map(len, children.log("adapter").splitlines())) < 2000


def test_planner_lifecycle_answers_frames_only_when_active(probe, children, checkpoint) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    types = {"odom": Odometry, "lidar": LaserScan, "side": LaserScan, "centerline": PathMsg,
             "checkpoints": PathMsg, "cmd_applied": Joy}
    pubs = {k: probe.publisher(k, types[k]) for k in FRAME_TOPICS}
    cmds = probe.collect("cmd", Joy)
    status = probe.collect("planner_status", DiagnosticArray)
    children.start("planner", PLANNER, policy=checkpoint, autostart=False)
    get_state = probe.node.create_client(GetState, "/arl_planner/get_state")
    change = probe.node.create_client(ChangeState, "/arl_planner/change_state")

    def call(client, request, seconds: float = 5.0):
        """The answer, or None: a reply can be lost while the service's reply writer is still
        matching this client (a known DDS service race), so callers retry or check."""
        future = client.call_async(request)
        deadline = time.monotonic() + seconds
        while not future.done() and time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.05)
        return future.result() if future.done() else None

    def state() -> str:
        for _ in range(6):  # get_state is idempotent: ask again
            answer = call(get_state, GetState.Request())
            if answer is not None:
                return answer.current_state.label
        raise AssertionError("no answer from /arl_planner/get_state")

    def transition(transition_id: int, to: str) -> bool:
        answer = call(change, ChangeState.Request(transition=Transition(id=transition_id)), 20)
        return (answer.success if answer is not None else True) and state() == to

    def answered(stamp: int, seconds: float) -> bool:
        msgs = _frame_messages(stamp)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:  # resent until the command publisher has matched
            for key in FRAME_TOPICS:
                pubs[key].publish(getattr(msgs, key))
            until = time.monotonic() + 0.3
            while time.monotonic() < until:
                probe.executor.spin_once(timeout_sec=0.05)
            if any(ros_io.from_time(c.header.stamp) == stamp for c in cmds):
                return True
        return False

    probe.wait_for(lambda: get_state.service_is_ready() and change.service_is_ready(),
                   "the planner's lifecycle services", 30)
    assert state() == "unconfigured" and not answered(1_000_000_000, 1.0) and not status
    assert transition(Transition.TRANSITION_CONFIGURE, "inactive")
    assert not answered(2_000_000_000, 1.0)
    assert transition(Transition.TRANSITION_ACTIVATE, "active")
    assert answered(3_000_000_000, 15.0)
    probe.wait_for(lambda: status, "the status once active", 10)
    assert transition(Transition.TRANSITION_DEACTIVATE, "inactive")
    assert not answered(4_000_000_000, 1.0)
    assert transition(Transition.TRANSITION_CLEANUP, "unconfigured")


def test_killing_the_planner_in_lockstep_gives_a_timeout_report(probe, children,
                                                                checkpoint) -> None:
    steps = probe.collect("episode_step", DiagnosticArray)
    bridge_status = probe.collect("bridge_status", DiagnosticArray)
    planner = children.start("planner", PLANNER, policy=checkpoint)
    children.start("bridge", BRIDGE, scenario="straight", cmd_timeout=0.3)
    probe.wait_for(lambda: len(steps) >= 5, "five lockstep steps", 60)
    planner.kill()
    planner.wait(5)
    probe.wait_for(lambda: any(ros_io.diagnostic_values(m).get("event") == "timeout"
                               for m in bridge_status), "a timeout report", 10)
    report = next(ros_io.diagnostic_values(m) for m in bridge_status
                  if ros_io.diagnostic_values(m).get("event") == "timeout")
    assert "timeout waiting for command" in report["message"]
    assert "timeout waiting for command" in children.log("bridge")


def test_killing_the_planner_in_realtime_gives_a_safe_stop(probe, children, checkpoint) -> None:
    applied = probe.collect("cmd_applied", Joy)
    planner = children.start("planner", PLANNER, policy=checkpoint)
    children.start("bridge", BRIDGE, scenario="straight", mode="realtime", rate=20.0,
                   cmd_timeout=0.3)
    probe.wait_for(lambda: len(applied) >= 5 and any(list(m.axes) != [0.0, -1.0]
                                                     for m in applied),
                   "the planner's commands being applied", 60)
    planner.kill()
    planner.wait(5)
    seen = len(applied)
    probe.wait_for(lambda: len(applied) > seen + 5 and list(applied[-1].axes) == [0.0, -1.0],
                   "the safe stop applied in realtime", 10)


def test_adapter_gives_up_on_a_planner_that_does_not_answer(probe, children,
                                                            checkpoint) -> None:
    decisions = probe.collect("adapter_decisions", DiagnosticArray)
    status = probe.collect("planner_status", DiagnosticArray)
    planner = children.start("planner", PLANNER, policy=checkpoint)
    children.start("adapter", ADAPTER, policy=checkpoint, train_avg_reward=1000.0,
                   call_timeout=1.0)
    outcome = probe.publisher("episode_outcome", DiagnosticArray)
    probe.wait_for(lambda: status and outcome.get_subscription_count() > 0,
                   "the planner's status and the adapter's subscription", 60)
    planner.send_signal(signal.SIGSTOP)  # its services stay discovered but never answer
    try:
        outcome.publish(ros_io.diagnostic_array("episode_outcome", {
            "episode": 0, "outcome": "crash_vehicle", "reward": -50.0, "steps": 20}, 1))
        probe.wait_for(lambda: any("timed out" in d["message"] for d in _values(decisions)),
                       lambda: f"the adapter giving up, decisions {_values(decisions)}", 20)
    finally:
        planner.send_signal(signal.SIGCONT)
    (gave_up,) = [d for d in _values(decisions) if "timed out" in d["message"]]
    assert gave_up["rule"] and "after 1.0 s" in gave_up["message"]


def test_bridge_refuses_a_bad_parameter_at_start(children) -> None:
    bridge = children.start("bridge", BRIDGE, mode="sideways")
    assert bridge.wait(30) == 2
    assert "mode 'sideways', expected one of ('lockstep', 'realtime')" in children.log("bridge")


def test_planner_refuses_to_save_into_the_package(children, checkpoint) -> None:
    from arl_planner.rl.policy import DEFAULT_POLICY

    planner = children.start("planner", PLANNER, policy=checkpoint,
                             save_dir=str(DEFAULT_POLICY))
    assert planner.wait(30) == 2
    assert "is inside the installed package" in children.log("planner"), children.log("planner")


def test_planner_refuses_a_policy_of_another_layout(probe, children, tmp_path) -> None:
    from arl_planner.rl.checkpoint import save_agent
    from arl_planner.rl.td3 import TD3, TD3Config

    bad = save_agent(TD3(59, 2, 1.0, TD3Config(hidden=(4,), batch_size=8)), tmp_path / "bad",
                     metadata={"observation_layout_hash": "not-this-layout",
                               "train_avg_reward": 0.0, "steps_trained": 0})
    status = probe.collect("planner_status", DiagnosticArray)
    children.start("planner", PLANNER, policy=bad)
    probe.wait_for(lambda: status, "the planner's status", 30)
    values = ros_io.diagnostic_values(status[-1])
    assert values["training_state"] == "refused"
    assert "not-this-layout" in values["last_reason"] and "layout" in values["last_reason"]


def test_colcon_built_planner_node_starts_and_stops_on_sigint(probe, children, checkpoint,
                                                              tmp_path) -> None:
    import os
    import shutil
    import signal
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    # The venv's colcon, also when the venv is not activated (make test runs .venv/bin/python).
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")
    if colcon is None:
        pytest.skip("colcon is not installed")
    subprocess.run([colcon, "--log-base", str(tmp_path / "log"), "build", "--base-paths",
                    str(repo), "--build-base", str(tmp_path / "build"), "--install-base",
                    str(tmp_path / "install")], check=True, capture_output=True, timeout=120)
    prefix = tmp_path / "install" / "arl_planner"
    exe = prefix / "lib" / "arl_planner" / "planner_node"
    assert os.access(exe, os.X_OK)
    site = next(prefix.glob("lib/python*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site),
               AMENT_PREFIX_PATH=f"{prefix}:{os.environ.get('AMENT_PREFIX_PATH', '')}")
    status = probe.collect("planner_status", DiagnosticArray)
    with open(tmp_path / "colcon_planner.log", "w") as log:
        proc = subprocess.Popen([str(exe), "--ros-args", "-p", f"policy:={checkpoint}"],
                                env=env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
    children.procs["colcon_planner"] = proc  # stopped at teardown whatever happens
    probe.wait_for(lambda: status, "the colcon-built planner's status", 30)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(10) == 0
