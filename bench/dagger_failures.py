"""Why does a student fail? It drives held-out episodes while the privileged expert labels every
step; for each failed episode, print the last second of the student's throttle and steering
beside the expert's, and count the failures where the expert was braking hard (throttle
<= -0.9 over the last second) while the student was not (> -0.5 on average); prints JSON lines.

    python bench/dagger_failures.py POLICY [--episodes 15] [--scenarios s1 s5]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.rl.checkpoint import load_policy
from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv
from arl_sim_bridge.expert import ExpertDriver

LAST = 10  # steps of the last second


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", type=Path)
    parser.add_argument("--episodes", type=int, default=15)
    parser.add_argument("--scenarios", nargs="+", default=["s1", "s5"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    actor, _ = load_policy(args.policy)
    for scenario in args.scenarios:
        env = ArlDrivingEnv(scenario, map_seeds=range(EVAL_SEED_START,
                                                      EVAL_SEED_START + args.episodes))
        failures, unbraked = [], 0
        for i in range(args.episodes):
            obs, _ = env.reset(seed=i, options={"map_seed": EVAL_SEED_START + i})
            expert, trace, done = ExpertDriver(), [], False
            info: dict = {}
            while not done:
                assert env.world is not None
                label, action = expert.act(env.world), actor.act(obs)
                trace.append((*action, *label))
                obs, _, terminated, truncated, info = env.step(np.clip(action, -1, 1))
                done = terminated or truncated
            if info["outcome"] == "success":
                continue
            last = np.array(trace[-LAST:])
            braking = bool(last[:, 3].max() <= -0.9 and last[:, 1].mean() > -0.5)
            unbraked += braking and info["outcome"].startswith("crash")
            failures.append({"map_seed": EVAL_SEED_START + i, "outcome": info["outcome"],
                             "steps": len(trace),
                             "student_throttle": np.round(last[:, 1], 2).tolist(),
                             "expert_throttle": np.round(last[:, 3], 2).tolist(),
                             "student_steering": np.round(last[-5:, 0], 2).tolist(),
                             "expert_steering": np.round(last[-5:, 2], 2).tolist()})
        for failure in failures:
            print(json.dumps({"scenario": scenario, **failure}))
        print(json.dumps({"scenario": scenario, "episodes": args.episodes,
                          "failures": len(failures),
                          "collisions": sum(f["outcome"].startswith("crash") for f in failures),
                          "collisions_with_the_expert_braking_and_the_student_not": unbraked}))


if __name__ == "__main__":
    main()
