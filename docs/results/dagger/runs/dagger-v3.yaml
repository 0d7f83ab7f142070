# The expert's student: DAgger with the privileged expert as labeller (arl_planner/rl/dagger.py).
# Round 0 clones the expert's own noisy rollouts; each later round lets the student drive more
# of the steps (the expert drives each step with probability 0.5 ** round), and the expert
# labels every state the student visits. The student sees the planner's observation only.
# `steps` is unused by this recipe: a run labels rounds x steps_per_round steps (12 x 25 000).
# What each setting measured (docs/results.md, "The expert's student"):
# - steering and throttle weighted alike (a 4:1 steering weight left the student unable to
#   brake), expert noise 0.05 (0.1 made a third of the expert's own rollouts fail);
# - teacher_adopts_lane: the expert takes the lane the student drove into as its choice; without
#   it (v1) its labels steer back to a lane no observation shows;
# - 256-256 networks (a 512-512 run, stopped after two rounds, was no better at a third of the
#   speed); neither a throttle quantile of 0.3 nor hiding the applied command from the
#   student (the copycat problem) helped on the validation maps.
name: dagger-v3
description: DAgger student of the privileged expert, S1-S5 and objects
training: static
recipe: dagger
steps: 1
lateral_reward: true
scenario: [s1, s2, s3, s4, s5, objects]
eval_episodes: 30
td3: {hidden: [256, 256], batch_size: 256, lr: 0.0003}
dagger: {steering_weight: 1.0, expert_noise: 0.05, updates_per_round: 10000, teacher_adopts_lane: true, ignore_inputs: [steering, last_steering, last_throttle]}
