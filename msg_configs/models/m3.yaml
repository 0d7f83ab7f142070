# Paper model 3: adaptive, 1e6 steps, lateral reward.
name: m3
description: adaptive, 1e6 steps, lateral reward
training: adaptive
steps: 1000000
lateral_reward: true
