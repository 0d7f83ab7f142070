# Paper model 4: adaptive, 2e6 steps, lateral reward.
name: m4
description: adaptive, 2e6 steps, lateral reward
training: adaptive
steps: 2000000
lateral_reward: true
