# The default policy shipped in arl_planner/default_policy, on a budget that trains in about an
# hour on 2 CPU cores. Model 3's recipe (lateral reward, adaptive at evaluation) with three
# changes:
# - MetaDrive's default terminal penalty of -5 instead of the authors' -50: with -50, TD3 on
#   small budgets settles on standing still (a parked car earns 0, one that has not yet
#   learned to steer earns less);
# - training episodes time out after 10 s standing still, so the budget is not spent parked
#   (a timeout truncates, it does not change the return being learned);
# - cheaper updates: batch 256, bf16 autocast.
name: default
description: m3 recipe, -5 terminal penalties, stall timeout, 1-hour CPU budget
training: adaptive
steps: 300000
lateral_reward: true
scenario_overrides:
  reward: {out_of_road: -5.0, crash_vehicle: -5.0, crash_object: -5.0}
  episode: {max_stall_steps: 100}
eval_freq: 20000
td3: {batch_size: 256, bf16_autocast: true}
