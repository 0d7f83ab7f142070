# The default policy shipped in arl_planner/default_policy: model 3's recipe (lateral reward,
# adaptive at evaluation) on a budget that trains in about an hour on 2 CPU cores: smaller
# batches and bf16 autocast make each update cheaper.
name: default
description: m3 recipe, 1-hour CPU budget (batch 256, bf16 autocast)
training: adaptive
steps: 300000
lateral_reward: true
eval_freq: 20000
td3: {batch_size: 256, bf16_autocast: true}
