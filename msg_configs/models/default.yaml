# Our recipe: `arl reproduce --recipe ours` trains all four models with this file's training
# changes (scenario_overrides, td3) and keeps each model's own steps, lateral reward and mode;
# `arl train --model default` trains this file as it stands (model 4 at a quarter of the
# paper's budget: 500k steps on the S1-S5 mixture, lateral reward, adaptive at evaluation).
# The shipped default policy (arl_planner/policies/default) is this recipe's M3 with the
# authors' -50 penalties (the m3-penalty50 ablation of msg_configs/ablations.yaml), deployed
# static: docs/results.md. The changes against the authors' recipe, each measured by an ablation:
# - MetaDrive's default terminal penalty of -5 instead of the authors' -50: with -50, TD3 stood
#   still for its first 140k steps (a parked car earns 0, one that has not yet learned to steer
#   earns less), then learned a better static driver (m3-penalty50 seed 0; its seed 1 drives
#   worse than M3) and a worse adaptive one;
#   kept at -5 so that the table's four models stay one recipe;
# - training episodes time out after 10 s standing still, so the budget is not spent parked
#   (a timeout truncates, it does not change the return being learned; m3-stall30s, the
#   paper's 30 s, drives worse);
# - 256-256 networks, batch 256 and Adam at 3e-4 (Fujimoto's later defaults): about four
#   times the updates per CPU second of 400-300 / 500; with the authors' TD3 (m3-paper-td3)
#   our recipe's M3 stood still for all its 250k steps.
name: default
description: m4 recipe at 500k steps, -5 terminal penalties, stall timeout, 256-256 nets
training: adaptive
steps: 500000
lateral_reward: true
scenario: [s1, s2, s3, s4, s5]
scenario_overrides:
  reward: {out_of_road: -5.0, crash_vehicle: -5.0, crash_object: -5.0}
  episode: {max_stall_steps: 100}
eval_freq: 20000
td3: {hidden: [256, 256], batch_size: 256, lr: 0.0003}
