"""Benchmark the live Foxglove view's cost per lockstep step; prints JSON.

Runs the lockstep stack (bridge + planner, no adapter, no recorder) for the same episodes
three ways: without the Foxglove node, with it and no client, and with one WebSocket client
subscribed to every channel it advertises (a plain ``websockets`` client reading everything,
as Foxglove would). The arms alternate for ``--rounds`` rounds, so drift on a shared machine
falls on each alike. Per arm: steps/s (from the step reports' arrival times), each process's
CPU time per step (``/proc``), and for the client what it received. Added cost per step =
1 / rate with the view - 1 / rate without it (the issue's goals: <= 0.3 ms with no client, <=
1 ms with one).

    python bench/foxglove.py [--scenario s1] [--episodes 3] [--rounds 2] [--policy DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from websockets.sync.client import connect

from arl_planner.apps.stack import (
    Processes,
    StackOptions,
    isolated_domain_id,
    node_commands,
    ros_env,
)
from arl_planner.contract.topics import default_topics
from arl_planner.rl.policy import DEFAULT_POLICY
from arl_planner.ros import ros_io
from arl_planner.ros.node_main import own_context

ARMS = ("none", "server", "client")


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Watcher(threading.Thread):
    """A Foxglove protocol client subscribed to every advertised channel; counts what it gets."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.stop = port, threading.Event()
        self.subscribed = threading.Event()
        self.messages = self.bytes = 0
        self.error: str | None = None

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # reported in the JSON, not lost in a thread
            self.error = repr(exc)
            self.subscribed.set()

    def _run(self) -> None:
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", max_size=None, open_timeout=2,
                             subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        with ws:
            channels: dict[str, int] = {}
            settle = time.monotonic() + 1.0  # advertisements arrive right after the connect
            while time.monotonic() < settle:
                try:
                    message = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                    channels.update({c["topic"]: c["id"]
                                     for c in json.loads(message)["channels"]})
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": cid} for i, cid in enumerate(channels.values())]}))
            self.channels = len(channels)
            self.subscribed.set()
            while not self.stop.is_set():
                try:
                    message = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(message, bytes) and message[0] == 0x01:
                    self.messages += 1
                    self.bytes += len(message)


def run_arm(arm: str, scenario: str, episodes: int, seed: int, policy: Path,
            timeout: float) -> dict[str, Any]:
    """One lockstep run of ``episodes`` with the view as ``arm`` says; rates and CPU."""
    domain = isolated_domain_id()
    env = ros_env(domain)
    port = _free_port()
    options = StackOptions(scenario=scenario, policy=str(policy), episodes=episodes, seed=seed,
                           domain_id=domain, with_adapter=False,
                           foxglove=None if arm == "none" else port)
    context = own_context(domain)
    node = rclpy.create_node("arl_bench_foxglove", context=context)
    topics = default_topics()
    arrivals: list[float] = []
    outcomes: list[str] = []
    node.create_subscription(DiagnosticArray, topics.episode_step.name,
                             lambda _: arrivals.append(time.perf_counter()),
                             ros_io.qos_profile(topics.episode_step.qos,
                                                min_depth=ros_io.BURST_DEPTH))
    node.create_subscription(DiagnosticArray, topics.episode_outcome.name,
                             lambda m: outcomes.append(ros_io.diagnostic_values(m)["outcome"]),
                             ros_io.qos_profile(topics.episode_outcome.qos))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    commands = node_commands(options)
    watcher = Watcher(port) if arm == "client" else None
    # The bridge starts last: the view (and its client) are up before the first step.
    bridge = [c for c in commands if c[0] == "sim_bridge"]
    procs = Processes([c for c in commands if c[0] != "sim_bridge"], env)
    try:
        if watcher is not None:
            watcher.start()
            watcher.subscribed.wait(60)
        elif arm == "server":
            time.sleep(3.0)  # as long as the client's start takes, roughly
        procs.start(bridge)
        pids = {name: proc.pid for name, proc in procs.children.items()}
        deadline = time.monotonic() + timeout
        while not arrivals and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        cpu_start = {name: _cpu_seconds(pid) for name, pid in pids.items()}
        first = len(arrivals)
        while len(outcomes) < episodes and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        cpu = {name: _cpu_seconds(pid) - cpu_start[name] for name, pid in pids.items()}
        steps = max(len(arrivals) - first, 1)
    finally:
        if watcher is not None:  # the client leaves before the server stops
            watcher.stop.set()
            watcher.join(5)
        procs.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if len(outcomes) < episodes:
        raise RuntimeError(f"{arm}: {len(outcomes)} of {episodes} episodes in {timeout} s")
    out: dict[str, Any] = {
        "steps": len(arrivals),
        "steps_per_s": round((len(arrivals) - 1) / (arrivals[-1] - arrivals[0]), 1),
        "cpu_ms_per_step": {n: round(s * 1e3 / steps, 3) for n, s in cpu.items()}}
    if watcher is not None:
        out["client"] = {"channels": getattr(watcher, "channels", 0),
                         "messages": watcher.messages,
                         "messages_per_step": round(watcher.messages / max(len(arrivals), 1), 1),
                         "bytes_per_step": round(watcher.bytes / max(len(arrivals), 1)),
                         "error": watcher.error}
    return out


def main() -> None:
    """Parse arguments, run the arms, print one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="s1")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY)
    parser.add_argument("--timeout", type=float, default=300.0)
    args = parser.parse_args()
    runs: dict[str, list[dict[str, Any]]] = {arm: [] for arm in ARMS}
    for r in range(args.rounds):
        for arm in ARMS if r % 2 == 0 else tuple(reversed(ARMS)):
            runs[arm].append(run_arm(arm, args.scenario, args.episodes, args.seed,
                                     args.policy, args.timeout))
    ms = {arm: statistics.median(1e3 / run["steps_per_s"] for run in arm_runs)
          for arm, arm_runs in runs.items()}
    cpu = {arm: {name: round(statistics.median(run["cpu_ms_per_step"].get(name, 0.0)
                                               for run in arm_runs), 3)
                 for name in arm_runs[0]["cpu_ms_per_step"]} for arm, arm_runs in runs.items()}
    print(json.dumps({
        "scenario": args.scenario, "episodes": args.episodes, "rounds": args.rounds,
        "policy": str(args.policy), "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2),
        "ms_per_step": {arm: round(v, 3) for arm, v in ms.items()},
        "added_ms_per_step": {"server_no_client": round(ms["server"] - ms["none"], 3),
                              "one_client": round(ms["client"] - ms["none"], 3)},
        "cpu_ms_per_step_median": cpu, "runs": runs}))


if __name__ == "__main__":
    main()
