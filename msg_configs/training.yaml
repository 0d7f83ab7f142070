# Defaults of every model field (msg_configs/models/*.yaml override any subset). The TD3
# hyper-parameters' defaults are those of arl_planner.rl.td3.TD3Config (the authors' values);
# `td3:` below overrides them.
name: default
description: TD3 trained the authors' way
training: static            # static, or adaptive: the adaptive module keeps training at eval
steps: 1000000              # environment steps of the offline phase
lateral_reward: false
scenario_overrides: {}      # merged into the scenario, e.g. {reward: {out_of_road: -5.0}}
scenario: s1                # scenario trained on (training map seeds 0..999), or a list of
                            # them, e.g. [s1, s2]: each episode draws one uniformly
seed: 0
start_timesteps: 10000      # random warm-up steps
train_every_episode: true   # train after each episode for as many updates as it had steps
eval_freq: 10000            # evaluate the deterministic policy every this many steps
eval_episodes: 10
buffer_size: 1000000
# Overrides of TD3Config, e.g. {batch_size: 256, hidden: [256, 256]}; {precision: fp32} runs
# the update in float32, as before the bf16 default (bf16 matmuls, float32 weights and Adam).
td3: {}
recipe: td3                 # td3: the loop above; dagger: the privileged expert labels the
                            # states the student visits (arl_planner/rl/dagger.py)
dagger: {}                  # overrides of DaggerConfig (recipe dagger), e.g. {rounds: 8}
