"""A driving learning test that really learns: TD3 drives a short straight road to the end.

The recipe is the default policy's (lateral reward, MetaDrive's -5 terminal penalties), with
smaller networks and batches for CI; about a minute on one core. The update runs in fp32 here:
in bf16 this seed's run learned on the earlier development machine and learned nothing in 20k
or 30k steps on an AMD EPYC with native bf16 (avx512_bf16), whose bf16 matmuls round
differently, so at this size the bf16 outcome depends on the CPU (test_td3.py pins the bf16
update against the fp32 one).
"""

import numpy as np
import pytest
import torch

from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3, TD3Config
from arl_planner.rl.training import evaluate_policy, run_training
from arl_sim_bridge.env import ArlDrivingEnv

RECIPE = {"reward": {"lateral": True, "out_of_road": -5.0, "crash_vehicle": -5.0,
                     "crash_object": -5.0}}
STEPS = 20_000


@pytest.mark.learning
def test_td3_drives_a_straight_road_to_success():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = ArlDrivingEnv("straight", map_seeds=range(200), overrides=RECIPE)
    held_out = ArlDrivingEnv("straight", map_seeds=range(1000, 1010), overrides=RECIPE)
    agent = TD3(59, 2, 1.0, TD3Config(hidden=(64, 64), batch_size=128, precision="fp32"))
    buffer = ReplayBuffer(59, 2, STEPS, seed=0)

    def success_rate() -> float:
        wins = 0
        for i in range(10):
            obs, _ = held_out.reset(seed=i)
            done = False
            while not done:
                obs, _, terminated, truncated, info = held_out.step(agent.select_action(obs))
                done = terminated or truncated
            wins += info["outcome"] == "success"
        return wins / 10

    before = success_rate()
    run_training(env, agent, buffer, total_steps=STEPS, start_timesteps=1000, expl_noise=0.1,
                 seed=0)
    after = success_rate()
    reward, _ = evaluate_policy(agent, held_out, n_episodes=5, seed=0)
    assert before == 0.0
    assert after >= 0.8, f"success rate {after} after {STEPS} steps, expected >= 0.8"
    assert reward > 50.0  # the road is 70-110 m long: most of it was driven
    assert np.isfinite(reward)
