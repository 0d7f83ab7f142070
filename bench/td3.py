"""Benchmark our TD3 against Stable-Baselines3's on the planner's network sizes; prints JSON.

Measures updates/s of `TD3.train` (precision "fp32" and "bf16"; the default "auto" is "bf16" only
where the CPU has native bf16, `default_precision_here` says which) and of SB3's
`TD3.train` on pre-filled replay buffers (same 400-300 networks, the authors' hyper-parameters,
sampling included), for batch sizes 256 and 500, `select_action` latency for one 59-dim state,
and the env steps/s of the paper's training loop on scenario S1.
Rounds alternate between the implementations; rates are medians over rounds and ratios are
medians of back-to-back pairs, so drift in machine load hits both sides alike. On a machine
shared with other jobs, the best round of each (`best_*`) is the least disturbed measure; the
load average before and after the run says how shared it was.

    python bench/td3.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import TD3 as SB3TD3
from stable_baselines3.common.logger import configure

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3, TD3Config, resolve_precision

OBS_DIM = 59
ACTION_DIM = 2
HIDDEN = (400, 300)
BUFFER_ROWS = 100_000


class _SpacesOnlyEnv(gym.Env):
    """Just the spaces SB3 needs to build its networks; never stepped."""

    observation_space = gym.spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """Return a zero observation (never called by the benchmark)."""
        return np.zeros(OBS_DIM, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Return a zero transition (never called by the benchmark)."""
        return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}


def _transitions(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "states": rng.random((BUFFER_ROWS, OBS_DIM), dtype=np.float32),
        "actions": rng.uniform(-1, 1, (BUFFER_ROWS, ACTION_DIM)).astype(np.float32),
        "next_states": rng.random((BUFFER_ROWS, OBS_DIM), dtype=np.float32),
        "rewards": rng.standard_normal(BUFFER_ROWS).astype(np.float32),
        "dones": (rng.random(BUFFER_ROWS) < 0.01).astype(np.float32),
    }


def _ours(data: dict[str, np.ndarray], batch_size: int, precision: str) -> Callable[[int], None]:
    buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, BUFFER_ROWS, seed=0)
    buffer.add_batch(**data)
    agent = TD3(OBS_DIM, ACTION_DIM, 1.0, TD3Config(hidden=HIDDEN, batch_size=batch_size,
                                                    precision=precision))
    return lambda n: agent.train(buffer, n)


def _sb3(data: dict[str, np.ndarray], batch_size: int) -> Callable[[int], None]:
    # The authors' hyper-parameters, so both sides do the same work per update.
    model = SB3TD3("MlpPolicy", _SpacesOnlyEnv(), policy_kwargs={"net_arch": list(HIDDEN)},
                   buffer_size=BUFFER_ROWS, learning_starts=0, batch_size=batch_size,
                   policy_delay=2, target_policy_noise=0.5, target_noise_clip=0.2,
                   device="cpu", seed=0)
    model.set_logger(configure(None, [""]))
    rb = model.replay_buffer
    rb.observations[:, 0] = data["states"]
    rb.next_observations[:, 0] = data["next_states"]
    rb.actions[:, 0] = data["actions"]
    rb.rewards[:, 0] = data["rewards"]
    rb.dones[:, 0] = data["dones"]
    rb.full, rb.pos = True, 0
    return lambda n: model.train(gradient_steps=n, batch_size=batch_size)


def _rate(run: Callable[[int], None], updates: int) -> float:
    start = time.perf_counter()
    run(updates)
    return updates / (time.perf_counter() - start)


def _updates_per_s(batch_size: int, updates: int, rounds: int) -> dict[str, float]:
    data = _transitions(np.random.default_rng(0))
    runs = {"ours_fp32": _ours(data, batch_size, "fp32"),
            "ours_bf16": _ours(data, batch_size, "bf16"),
            "sb3": _sb3(data, batch_size)}
    for run in runs.values():
        run(max(updates // 10, 4))  # warm-up: allocator, MKL/oneDNN kernel selection
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            rates[name].append(_rate(run, updates))
    out = {name: round(statistics.median(r), 1) for name, r in rates.items()}
    # Ratios of back-to-back runs, so a load spike on a shared machine hits both sides.
    pairs = {"ratio_ours_vs_sb3": ("ours_fp32", "sb3"),
             "ratio_bf16_vs_sb3": ("ours_bf16", "sb3"),
             "ratio_bf16_vs_fp32": ("ours_bf16", "ours_fp32")}
    for key, (num, den) in pairs.items():
        ratios = [a / b for a, b in zip(rates[num], rates[den], strict=True)]
        out[key] = round(statistics.median(ratios), 2)
    best = {name: max(r) for name, r in rates.items()}
    out |= {f"best_{name}": round(rate, 1) for name, rate in best.items()}
    out |= {f"best_{key}": round(best[num] / best[den], 2) for key, (num, den) in pairs.items()}
    return out


def _select_action_latency(calls: int) -> dict[str, float]:
    agent = TD3(OBS_DIM, ACTION_DIM, 1.0, TD3Config(hidden=HIDDEN))
    state = np.random.default_rng(0).random(OBS_DIM, dtype=np.float32)
    for _ in range(200):
        agent.select_action(state)
    times = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter_ns()
        agent.select_action(state)
        times[i] = time.perf_counter_ns() - start
    p50, p99 = np.percentile(times / 1e3, [50, 99])
    return {"p50_us": round(float(p50), 1), "p99_us": round(float(p99), 1), "calls": calls}


def _training_loop_s1(steps: int) -> dict[str, float]:
    """Env steps/s of the paper's loop on S1 (one update per env step, after each episode),
    with the default policy's settings (batch 256, bf16) and the authors' (batch 500) in fp32 and
    bf16 ("auto", the default precision, is bf16 only where bf16 is native)."""
    from arl_planner.rl.training import run_training
    from arl_sim_bridge.env import ArlDrivingEnv

    out = {}
    for name, config in (("batch256_bf16", TD3Config(batch_size=256, precision="bf16")),
                         ("batch500_fp32", TD3Config(precision="fp32")),
                         ("batch500_bf16", TD3Config(precision="bf16"))):
        env = ArlDrivingEnv("s1")
        agent = TD3(OBS_DIM, ACTION_DIM, 1.0, config)
        buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, steps, seed=0)
        # Warm-up fills the buffer at env speed; the timed part trains after every episode.
        warm = config.batch_size
        run_training(env, agent, buffer, total_steps=warm, start_timesteps=warm, expl_noise=0.1,
                     seed=0)
        start = time.perf_counter()
        result = run_training(env, agent, buffer, total_steps=steps, start_timesteps=0,
                              expl_noise=0.1, seed=1, train_every_episode=False)
        out[name] = round(result.total_steps / (time.perf_counter() - start), 1)
    env = ArlDrivingEnv("s1")
    env.reset(seed=0)
    start, n = time.perf_counter(), 0
    while n < 5 * steps:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        n += 1
        if terminated or truncated:
            env.reset()
    out["env_only_random_actions"] = round(n / (time.perf_counter() - start), 1)
    return out


def main() -> None:
    """Parse arguments, run the benchmarks, print one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)),
                        help="torch intra-op threads (default: all cores)")
    parser.add_argument("--quick", action="store_true", help="fewer updates and rounds")
    args = parser.parse_args()
    if args.threads <= 0:
        parser.error(f"--threads must be positive, got {args.threads}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    updates, rounds, calls = (40, 3, 2000) if args.quick else (150, 5, 10000)

    load_before = os.getloadavg()[0]
    result = {
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "cpu": platform.processor() or platform.machine(),
        "threads": args.threads,
        "obs_dim": OBS_DIM,
        "action_dim": ACTION_DIM,
        "hidden": list(HIDDEN),
        "updates_per_round": updates,
        "rounds": rounds,
        "updates_per_s": {str(b): _updates_per_s(b, updates, rounds) for b in (256, 500)},
        "select_action": _select_action_latency(calls),
        "training_loop_s1_env_steps_per_s": _training_loop_s1(300 if args.quick else 2000),
        "default_precision": TD3Config().precision,
        "default_precision_here": resolve_precision(TD3Config().precision, torch.device("cpu")),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
