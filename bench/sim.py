"""Simulator throughput: our scenarios against stock highway-env, in one run. Prints JSON.

    python bench/sim.py [--seconds 5] [--quick]

Single core: run it with ``taskset -c 0`` for the one-core figure. Steps per second include
episode resets (map generation), as training pays for them too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np

from arl_planner.rl.baseline import PurePursuitDriver
from arl_sim_bridge.env import ArlDrivingEnv


def _rate(env: gym.Env, seconds: float, act) -> dict:
    """Step ``env`` for ``seconds`` with ``act(env)``; return steps/s and episode count."""
    env.reset(seed=0)
    steps = episodes = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(act(env))
        steps += 1
        if terminated or truncated:
            episodes += 1
            env.reset()
    elapsed = time.perf_counter() - start
    return {"steps_per_s": round(steps / elapsed, 1), "steps": steps, "episodes": episodes}


def _random(env: gym.Env) -> np.ndarray:
    return env.action_space.sample()


def _driver(env: ArlDrivingEnv, driver=PurePursuitDriver()) -> np.ndarray:  # noqa: B008
    return driver.act(env.last_frame())


def stock_highway_fast() -> gym.Env:
    """highway-fast-v0 with a 40-cell LidarObservation and ContinuousAction at 10 Hz."""
    import highway_env  # noqa: F401  (registers the envs)

    env = gym.make("highway-fast-v0", config={
        "observation": {"type": "LidarObservation", "cells": 40, "maximum_range": 50},
        "action": {"type": "ContinuousAction"},
        "policy_frequency": 10, "simulation_frequency": 10,
    })
    env.action_space.seed(0)
    return env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0, help="time per measurement")
    parser.add_argument("--quick", action="store_true", help="1 s per measurement")
    args = parser.parse_args()
    seconds = 1.0 if args.quick else args.seconds

    def ours(scenario: str, **overrides) -> ArlDrivingEnv:
        env = ArlDrivingEnv(scenario, overrides=overrides or None)
        env.action_space.seed(0)
        return env

    result: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                "affinity": len(os.sched_getaffinity(0))},
                    "seconds_per_measurement": seconds}
    stock = _rate(stock_highway_fast(), seconds, _random)
    result["stock_highway_fast_v0_lidar40_continuous_10hz"] = stock
    result["random_actions"] = {s: _rate(ours(s), seconds, _random) for s in ("s1", "s2", "s5")}
    result["baseline_driver"] = {s: _rate(ours(s), seconds, _driver) for s in ("s1", "s2", "s5")}
    result["s1_vs_stock_ratio"] = {
        kind: round(result[kind]["s1"]["steps_per_s"] / stock["steps_per_s"], 2)
        for kind in ("random_actions", "baseline_driver")}
    result["scaling_density_s1_baseline_driver"] = {
        str(d): _rate(ours("s1", traffic={"density": d}), seconds, _driver)["steps_per_s"]
        for d in (0.0, 0.1, 0.2, 0.4, 0.7)}
    result["scaling_blocks_s1_baseline_driver"] = {
        str(n): _rate(ours("s1", map={"n_blocks": n}), seconds, _driver)["steps_per_s"]
        for n in (2, 6, 10, 15)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
