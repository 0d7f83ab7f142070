# The default policy shipped in arl_planner/default_policy: model 4 at a quarter of the paper's
# budget (500k steps on the S1-S5 mixture, lateral reward, adaptive at evaluation; about 70
# minutes on one CPU core) with these changes, each found necessary on this budget. `arl
# reproduce --recipe ours` trains all four models with them; its M4 is this run, names aside.
# - MetaDrive's default terminal penalty of -5 instead of the authors' -50: with -50, TD3 on
#   small budgets settles on standing still (a parked car earns 0, one that has not yet
#   learned to steer earns less);
# - training episodes time out after 10 s standing still, so the budget is not spent parked
#   (a timeout truncates, it does not change the return being learned);
# - 256-256 networks, batch 256 and Adam at 3e-4 (Fujimoto's later defaults): about four
#   times the updates per CPU second of 400-300 / 500, and the 400-300 actor at 1e-3 saturated
#   its tanh on S1 within 20k steps and stopped improving.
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
