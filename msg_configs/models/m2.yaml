# Paper model 2: static, 2e6 steps, no lateral reward.
name: m2
description: static, 2e6 steps, no lateral reward
training: static
steps: 2000000
lateral_reward: false
