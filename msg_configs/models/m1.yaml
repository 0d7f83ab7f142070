# Paper model 1: static, 1e6 steps, no lateral reward.
name: m1
description: static, 1e6 steps, no lateral reward
training: static
steps: 1000000
lateral_reward: false
