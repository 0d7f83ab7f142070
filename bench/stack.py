"""Benchmark the ROS stack in lockstep against the in-process env, in the same run; prints JSON.

Runs the bridge and the planner as separate processes on an isolated domain for a number of
episodes and measures the stack's steps/s (from the step reports' arrival times), the bridge's
frame-published -> command-received latency (p50, p99) and each node's CPU time per step (from
``/proc``; on a shared machine it varies less than wall time). Then the same policy drives the
same scenario and seed in-process (env.step + build_observation + actor) for as many steps.
ROS overhead per step = 1 / stack rate - 1 / in-process rate.

With ``--realtime-seconds N`` it also runs the stack in realtime mode for N seconds and reports
whether it held 10 Hz: the mean rate, the periods between step reports (max, and the largest
deviation from 100 ms) and the late steps (a period over 1.5 x 100 ms: a missed deadline).

With ``--retrain-updates N`` it also measures inference during a training session (key
``retrain_latency``): a third lockstep run of bridge + planner, with no episode limit, takes
``--retrain-warmup-steps`` steps (left out), then ``--idle-steps`` steps with the planner idle,
then runs ``arl retrain --updates N`` (a process of its own: it sets ``retrain.updates`` and calls
``~/retrain``) and goes on stepping until the session has ended. Each step report is put in the
phase the planner's latched status (``training_state``) said when it arrived: ``idle`` before the
session, ``training`` while it runs (the steps between launching ``arl retrain`` and the status
saying ``training`` are left out). It reports the frame -> command latency p50/p99 and the
steps/s of both phases, their ratios, and whether p99 during training stays within 2x idle.

    python bench/stack.py [--scenario s1] [--episodes 3] [--policy DIR]
                          [--realtime-seconds 180] [--retrain-updates 10000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor

from arl_planner.apps.stack import (
    Processes,
    StackOptions,
    isolated_domain_id,
    node_commands,
    ros_env,
)
from arl_planner.contract.topics import default_topics
from arl_planner.rl.checkpoint import load_policy
from arl_planner.rl.policy import DEFAULT_POLICY
from arl_planner.ros import ros_io
from arl_planner.ros.node_main import own_context
from arl_sim_bridge.env import ArlDrivingEnv

REALTIME_PERIOD_S = 0.1  # the bridge's default rate, 10 Hz
LATE_FACTOR = 1.5  # a period longer than this many periods missed its deadline
RETRAIN_P99_LIMIT = 2.0  # goal: frame -> command p99 during a session <= this x idle


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux ``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stack_run(scenario: str, episodes: int, seed: int, policy: Path, timeout: float, *,
              realtime_s: float = 0.0) -> dict:
    """Run bridge + planner for ``episodes`` (or ``realtime_s`` s in realtime mode); return
    rates and latencies."""
    domain = isolated_domain_id()
    env = ros_env(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    options = StackOptions(scenario=scenario, policy=str(policy),
                           episodes=0 if realtime_s else episodes, seed=seed, domain_id=domain,
                           with_adapter=False, mode="realtime" if realtime_s else "lockstep")
    context = own_context(domain)
    node = rclpy.create_node("arl_bench", context=context)
    topics = default_topics()
    arrivals: list[float] = []
    latencies: list[float] = []
    outcomes: list[dict] = []

    def on_step(msg: DiagnosticArray) -> None:
        arrivals.append(time.perf_counter())
        latencies.append(float(ros_io.diagnostic_values(msg)["cmd_latency_ms"]))

    for key, callback in (("episode_step", on_step),
                          ("episode_outcome", lambda m: outcomes.append(
                              ros_io.diagnostic_values(m)))):
        spec = topics.topics[key]
        node.create_subscription(DiagnosticArray, spec.name, callback,
                                 ros_io.qos_profile(spec.qos))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    procs = Processes(node_commands(options), env)
    pids = {name: proc.pid for name, proc in procs.children.items()}
    try:
        deadline = time.monotonic() + (timeout if not realtime_s else 30.0)
        while not arrivals and time.monotonic() < deadline:  # measure from the first step on
            executor.spin_once(timeout_sec=0.1)
        cpu_start = {name: _cpu_seconds(pid) for name, pid in pids.items()}
        first_steps = len(arrivals)
        if realtime_s:
            deadline = time.monotonic() + realtime_s
        while (realtime_s or len(outcomes) < episodes) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        cpu = {name: _cpu_seconds(pid) - cpu_start[name] for name, pid in pids.items()}
        cpu_steps = max(len(arrivals) - first_steps, 1)
    finally:
        procs.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    cpu_ms = {name: round(seconds * 1e3 / cpu_steps, 3) for name, seconds in cpu.items()}
    if realtime_s:
        periods = np.diff(arrivals)
        late = int((periods > LATE_FACTOR * REALTIME_PERIOD_S).sum())
        return {"seconds": realtime_s, "steps": len(arrivals),
                "steps_per_s": round((len(arrivals) - 1) / (arrivals[-1] - arrivals[0]), 3),
                "period_ms_max": round(float(periods.max()) * 1e3, 1),
                "period_jitter_ms_max": round(
                    float(np.abs(periods - REALTIME_PERIOD_S).max()) * 1e3, 1),
                "period_jitter_ms_p99": round(float(np.percentile(
                    np.abs(periods - REALTIME_PERIOD_S), 99)) * 1e3, 1),
                "late_steps": late, "held_10hz": late == 0, "cpu_ms_per_step": cpu_ms}
    if len(outcomes) < episodes:
        raise RuntimeError(f"stack finished {len(outcomes)} of {episodes} episodes in {timeout} s")
    # Rate from the first to the last step report; the first interval includes no start-up.
    steps = len(arrivals)
    rate = (steps - 1) / (arrivals[-1] - arrivals[0])
    lat = np.array([x for x in latencies if x >= 0])
    return {"steps": steps, "steps_per_s": round(rate, 1),
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "cpu_ms_per_step": cpu_ms, "outcomes": [o["outcome"] for o in outcomes]}


def _latency_stats(samples: list[tuple[float, float]]) -> dict:
    """p50/p99 latency and steps/s of ``(arrival time, latency ms)`` step reports."""
    lat = np.array([ms for _, ms in samples if ms >= 0])
    if len(lat) == 0:
        return {"steps": len(samples), "latency_ms_p50": None, "latency_ms_p99": None,
                "latency_ms_max": None, "steps_per_s": None}
    times = [t for t, _ in samples]
    rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else None
    return {"steps": len(samples),
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "latency_ms_max": round(float(lat.max()), 3),
            "steps_per_s": round(rate, 1) if rate else None}


def retrain_run(scenario: str, seed: int, policy: Path, updates: int, *, idle_steps: int,
                warmup_steps: int, timeout: float) -> dict:
    """Lockstep bridge + planner: frame -> command latency idle, then during a session of
    ``updates`` TD3 updates started with ``arl retrain --updates``."""
    domain = isolated_domain_id()
    env = ros_env(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    options = StackOptions(scenario=scenario, policy=str(policy), episodes=0, seed=seed,
                           domain_id=domain, with_adapter=False, mode="lockstep")
    context = own_context(domain)
    node = rclpy.create_node("arl_bench_retrain", context=context)
    topics = default_topics()
    phase = {"now": "warmup"}
    samples: dict[str, list[tuple[float, float]]] = {
        "warmup": [], "idle": [], "starting": [], "training": [], "after": []}
    status: dict[str, str] = {}

    def on_step(msg: DiagnosticArray) -> None:
        samples[phase["now"]].append(
            (time.perf_counter(), float(ros_io.diagnostic_values(msg)["cmd_latency_ms"])))

    def on_status(msg: DiagnosticArray) -> None:
        status.update(ros_io.diagnostic_values(msg))
        training = status.get("training_state") == "training"
        if training and phase["now"] == "starting":
            phase["now"] = "training"
        elif not training and phase["now"] == "training":
            phase["now"] = "after"

    for key, callback in (("episode_step", on_step), ("planner_status", on_status)):
        spec = topics.topics[key]
        node.create_subscription(DiagnosticArray, spec.name, callback,
                                 ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    procs = Processes(node_commands(options), env)
    client: subprocess.Popen | None = None
    try:
        deadline = time.monotonic() + timeout

        def spin_until(done) -> None:
            while not done():
                if time.monotonic() > deadline:
                    counts = {k: len(v) for k, v in samples.items()}
                    raise RuntimeError(f"retrain bench: the {phase['now']} phase still ran "
                                       f"after {timeout} s (steps per phase: {counts})")
                if procs.exited():
                    raise RuntimeError(f"a node exited: {procs.exited()}")
                executor.spin_once(timeout_sec=0.1)

        spin_until(lambda: len(samples["warmup"]) >= warmup_steps)
        phase["now"] = "idle"
        spin_until(lambda: len(samples["idle"]) >= idle_steps)
        phase["now"] = "starting"
        client = subprocess.Popen(
            [sys.executable, "-m", "arl_planner.apps.cli", "retrain", "--domain-id",
             str(domain), "--updates", str(updates), "--session-timeout", str(timeout)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        spin_until(lambda: client.poll() is not None and phase["now"] != "training")
        out, err = client.communicate()
    finally:
        if client is not None and client.poll() is None:
            client.kill()
            client.wait()
        procs.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    try:
        session = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        session = {"success": False, "message": f"arl retrain exited with {client.returncode}: "
                   f"{(out + err).strip()[-500:]}"}
    idle, training = _latency_stats(samples["idle"]), _latency_stats(samples["training"])

    def ratio(key: str) -> float | None:
        return (round(training[key] / idle[key], 3)
                if training[key] is not None and idle[key] else None)

    p99_ratio = ratio("latency_ms_p99")
    return {"updates": updates, "session": session, "idle": idle, "training": training,
            "steps_left_out": {"warmup": len(samples["warmup"]),
                               "starting": len(samples["starting"]),
                               "after": len(samples["after"])},
            "p50_ratio": ratio("latency_ms_p50"), "p99_ratio": p99_ratio,
            "steps_per_s_ratio": ratio("steps_per_s"),
            "p99_within_2x": p99_ratio is not None and p99_ratio <= RETRAIN_P99_LIMIT}


def inprocess_run(scenario: str, steps: int, seed: int, policy: Path) -> dict:
    """The same policy driving the env directly for ``steps`` steps."""
    actor, _ = load_policy(policy)
    env = ArlDrivingEnv(scenario)
    obs, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(actor.act(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    elapsed = time.perf_counter() - start
    return {"steps": steps, "steps_per_s": round(steps / elapsed, 1)}


def main() -> None:
    """Parse arguments, run both measurements and print one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="s1")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY,
                        help="checkpoint (default: the shipped default policy, which drives)")
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--realtime-seconds", type=float, default=0.0,
                        help="also run realtime mode this long, e.g. 180 (default 0: skip)")
    parser.add_argument("--retrain-updates", type=int, default=0,
                        help="also measure latency during a session of this many updates, "
                        "e.g. 10000 (default 0: skip; the planner caps it at 100000)")
    parser.add_argument("--idle-steps", type=int, default=1000,
                        help="idle lockstep steps measured before the session (they also "
                        "fill the replay buffer past one batch)")
    parser.add_argument("--retrain-warmup-steps", type=int, default=100,
                        help="steps left out before the idle ones")
    parser.add_argument("--retrain-timeout", type=float, default=3600.0,
                        help="give up the retrain measurement after this long [s]")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    policy = args.policy
    stack = stack_run(args.scenario, args.episodes, args.seed, policy, args.timeout)
    inproc = inprocess_run(args.scenario, stack["steps"], args.seed, policy)
    realtime = stack_run(args.scenario, 0, args.seed, policy, args.timeout,
                         realtime_s=args.realtime_seconds) if args.realtime_seconds else None
    retrained = retrain_run(args.scenario, args.seed, policy, args.retrain_updates,
                            idle_steps=args.idle_steps, warmup_steps=args.retrain_warmup_steps,
                            timeout=args.retrain_timeout) if args.retrain_updates else None
    overhead = 1e3 / stack["steps_per_s"] - 1e3 / inproc["steps_per_s"]
    print(json.dumps({"scenario": args.scenario, "episodes": args.episodes, "policy": str(policy),
                      "cpu": platform.processor() or platform.machine(),
                      "cpus": os.cpu_count(), "stack_lockstep": stack,
                      "in_process": inproc, "ros_overhead_ms_per_step": round(overhead, 3),
                      "realtime_10hz": realtime, "retrain_latency": retrained}))


if __name__ == "__main__":
    main()
