# The default policy shipped in arl_planner/default_policy, on a budget that trains in about an
# hour on 2 CPU cores. Model 3's recipe (lateral reward, adaptive at evaluation) with these
# changes, each found necessary on this budget:
# - MetaDrive's default terminal penalty of -5 instead of the authors' -50: with -50, TD3 on
#   small budgets settles on standing still (a parked car earns 0, one that has not yet
#   learned to steer earns less);
# - training episodes time out after 10 s standing still, so the budget is not spent parked
#   (a timeout truncates, it does not change the return being learned);
# - 256-256 networks, batch 256 and Adam at 3e-4 (Fujimoto's later defaults): about four
#   times the updates per CPU second of 400-300 / 500, and the 400-300 actor at 1e-3 saturated
#   its tanh on S1 within 20k steps and stopped improving.
name: default
description: m3 recipe, -5 terminal penalties, stall timeout, 256-256 nets, 1-hour CPU budget
training: adaptive
steps: 250000
lateral_reward: true
scenario_overrides:
  reward: {out_of_road: -5.0, crash_vehicle: -5.0, crash_object: -5.0}
  episode: {max_stall_steps: 100}
eval_freq: 20000
td3: {hidden: [256, 256], batch_size: 256, lr: 0.0003}
