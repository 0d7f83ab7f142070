# The default policy shipped in arl_planner/default_policy, on a budget that trains in about an
# hour on 2 CPU cores. Model 3's recipe (lateral reward, adaptive at evaluation) with two
# changes: MetaDrive's default terminal penalty of -5 instead of the authors' -50 (with -50,
# TD3 on small budgets settles on standing still: a parked car earns 0, a car that has not yet
# learned to steer earns less), and cheaper updates (batch 256, bf16 autocast).
name: default
description: m3 recipe with -5 terminal penalties, 1-hour CPU budget
training: adaptive
steps: 300000
lateral_reward: true
reward: {out_of_road: -5.0, crash_vehicle: -5.0, crash_object: -5.0}
eval_freq: 20000
td3: {batch_size: 256, bf16_autocast: true}
