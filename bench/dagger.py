"""The teacher loop's cost: env steps/s of DAgger collection (the privileged expert labelling
every step, the student driving) against the same student driving alone (`arl eval`'s loop),
and the fit's gradient steps/s; prints JSON.

Rounds alternate between the two loops on the same episodes (S1 and S5 training maps, the
student a fresh 256-256 actor: its weights do not change the cost); rates are medians over
rounds and the ratio is the median of back-to-back pairs, so load drift hits both sides.

    python bench/dagger.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.contract.observation import default_layout
from arl_planner.rl.dagger import DaggerConfig, collect, fit
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3, TD3Config
from arl_sim_bridge.env import ArlDrivingEnv
from arl_sim_bridge.expert import ExpertDriver


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _teacher_loop(env: ArlDrivingEnv, agent: TD3, steps: int, seed: int) -> float:
    """Steps/s of one DAgger round driven by the student (beta 0), every step labelled."""
    expert = ExpertDriver()
    dataset = ReplayBuffer(env.layout.size, 2, steps + 10_000)
    episode = [seed]

    def reset() -> tuple[np.ndarray, str]:
        obs, _ = env.reset(seed=episode[0], options={"map_seed": episode[0]})
        episode[0] += 1
        return obs, env.scenario.name

    config = DaggerConfig(steps_per_round=steps)
    start = time.perf_counter()
    collect(config, 0.0, reset=reset, step=env.step, teacher=lambda: expert.act(env.world),
            learner=agent.select_action, dataset=dataset, rng=np.random.default_rng(seed))
    return len(dataset) / (time.perf_counter() - start)


def _student_alone(env: ArlDrivingEnv, agent: TD3, steps: int, seed: int) -> float:
    """Steps/s of the student driving the same episodes with no teacher (whole episodes)."""
    done_steps, episode = 0, seed
    start = time.perf_counter()
    while done_steps < steps:
        obs, _ = env.reset(seed=episode, options={"map_seed": episode})
        episode += 1
        for _ in range(DaggerConfig().max_episode_steps):
            obs, _, terminated, truncated, _ = env.step(np.clip(agent.select_action(obs), -1, 1))
            done_steps += 1
            if terminated or truncated:
                break
    return done_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter rounds")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rounds, steps = (3, 1500) if args.quick else (5, 5000)
    layout = default_layout()
    torch.manual_seed(0)
    agent = TD3(layout.size, 2, 1.0, TD3Config(hidden=(256, 256)))
    load = os.getloadavg()[0]
    report: dict = {"cpu": _cpu(), "threads": args.threads, "rounds": rounds,
                    "steps_per_round": steps, "load_before": round(load, 2)}
    for scenario in ("s1", "s5"):
        env = ArlDrivingEnv(scenario)
        teacher, alone, ratios = [], [], []
        for r in range(rounds):
            teacher.append(_teacher_loop(env, agent, steps, 10 * r))
            alone.append(_student_alone(env, agent, steps, 10 * r))
            ratios.append(teacher[-1] / alone[-1])
        report[scenario] = {"teacher_loop_steps_per_s": round(statistics.median(teacher), 1),
                            "student_alone_steps_per_s": round(statistics.median(alone), 1),
                            "ratio": round(statistics.median(ratios), 3)}
    dataset = ReplayBuffer(layout.size, 2, 50_000, seed=0)
    rows = np.random.default_rng(0).random((50_000, layout.size), np.float32)
    dataset.add_batch(rows, np.zeros((50_000, 2)), rows, np.zeros(50_000), np.zeros(50_000))
    updates = 200 if args.quick else 1000
    config = DaggerConfig(updates_per_round=updates)
    start = time.perf_counter()
    fit(agent.actor, agent.actor_optimizer, dataset, config, np.random.default_rng(0))
    report["fit_updates_per_s"] = round(updates / (time.perf_counter() - start), 1)
    report["load_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
