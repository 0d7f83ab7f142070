# Paper model 1: static, 1e6 steps, no lateral reward.
name: m1
description: static, 1e6 steps, no lateral reward
training: static
steps: 1000000
lateral_reward: false
# The paper does not say what its models trained on; it evaluates each on all five
# scenarios, so each trains on their mixture (a scenario drawn per episode, maps 0-999).
scenario: [s1, s2, s3, s4, s5]
# Not in the paper: an episode also times out after 30 s below 0.5 m/s (MetaDrive has no
# stall timeout), in training and evaluation, so that a policy that parks does not spend a
# 10 000-step episode standing still. A timeout is a failure either way.
scenario_overrides: {episode: {max_stall_steps: 300}}
