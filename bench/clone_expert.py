"""Can a policy simply copy the privileged expert? Behaviour cloning as a probe: the expert
drives training maps of S1-S5 (round robin), a fresh 256-256 actor is fitted to its actions by
mean squared error, and the checkpoint is written for ``arl eval``; prints JSON.

    python bench/clone_expert.py --out ~/arl-runs/bc [--steps 150000] [--updates 40000]
    arl eval --policy ~/arl-runs/bc/policy --static --episodes 100

The demonstrations are cached in ``<out>/demos.npz``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.apps.model_variants import load_model
from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import save_agent
from arl_planner.rl.td3 import TD3
from arl_sim_bridge.env import ArlDrivingEnv
from arl_sim_bridge.expert import ExpertDriver

SCENARIOS = ("s1", "s2", "s3", "s4", "s5")


def demonstrations(steps: int, overrides: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """At least ``steps`` (observation, expert action) pairs, whole episodes."""
    envs = [ArlDrivingEnv(s, overrides=overrides) for s in SCENARIOS]
    states, actions, outcomes, episode = [], [], [], 0
    while len(states) < steps:
        env = envs[episode % len(envs)]
        obs, _ = env.reset(seed=episode, options={"map_seed": episode % 1000})
        expert, done = ExpertDriver(), False
        while not done:
            action = np.clip(expert.act(env.world), -1.0, 1.0)
            states.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        outcomes.append(info["outcome"])
        episode += 1
    counts = {o: outcomes.count(o) for o in sorted(set(outcomes))}
    return np.array(states, np.float32), np.array(actions, np.float32), counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--updates", type=int, default=40_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model("default")  # its reward and stall timeout, its network sizes
    overrides = model.env_overrides()
    cache, report = args.out / "demos.npz", {}
    if not cache.is_file():
        start = time.perf_counter()
        states, actions, report["expert_outcomes"] = demonstrations(args.steps, overrides)
        report["collect_s"] = round(time.perf_counter() - start, 1)
        args.out.mkdir(parents=True, exist_ok=True)
        np.savez(cache, states=states, actions=actions)
    data = np.load(cache)
    states, actions = torch.from_numpy(data["states"]), torch.from_numpy(data["actions"])
    torch.manual_seed(args.seed)
    agent = TD3(states.shape[1], actions.shape[1], 1.0, model.td3_config())
    optimiser = torch.optim.Adam(agent.actor.parameters(), lr=1e-3)
    start = time.perf_counter()
    for _ in range(args.updates):
        idx = torch.randint(len(states), (256,))
        loss = ((agent.actor(states[idx]) - actions[idx]) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    agent.actor_target.load_state_dict(agent.actor.state_dict())
    path = save_agent(agent, args.out / "policy", metadata={
        "observation_layout_hash": default_layout().layout_hash, "train_avg_reward": 0.0,
        "steps_trained": 0, "scenario_overrides": overrides, "training": "static",
        "command": " ".join(sys.argv)})
    print(json.dumps({**report, "demonstrations": len(states), "updates": args.updates,
                      "final_mse": round(float(loss.detach()), 5),
                      "fit_s": round(time.perf_counter() - start, 1), "policy": str(path)}))


if __name__ == "__main__":
    main()
