# The expert's student: DAgger with the privileged expert as labeller (arl_planner/rl/dagger.py).
# Round 0 clones the expert's own noisy rollouts; each later round lets the student drive more
# of the steps (the expert drives each step with probability beta_decay ** round), and the expert
# labels every state the student visits. The student sees the planner's observation only.
# `steps` is unused by this recipe: a run labels rounds x steps_per_round steps.
name: dagger-adopt
description: DAgger student of the privileged expert, S1-S5 and objects
training: static
recipe: dagger
steps: 1
lateral_reward: true
scenario: [s1, s2, s3, s4, s5, objects]
eval_episodes: 30
td3: {hidden: [256, 256], batch_size: 256, lr: 0.0003}
dagger: {steering_weight: 1.0, expert_noise: 0.05, updates_per_round: 10000, teacher_adopts_lane: true}
