# Parameters of the arl_adapter node (arl_planner/ros/adapter_node.py); adaptive.* are the
# AdaptiveModule's rule settings (arl_planner/rl/adaptive.py documents each).
/**/arl_adapter:
  ros__parameters:
    use_sim_time: true
    policy: default           # its policy.json train_avg_reward is the threshold ...
    train_avg_reward: .nan    # ... unless this is a finite number
    call_timeout: 5.0         # s (wall clock) to wait for the planner's answer to a call
    adaptive.significant_drop_fraction: 0.2
    adaptive.significant_drop_updates: 10
    adaptive.subtle_drop_fraction: 0.7
    adaptive.subtle_drop_episodes: 3
    adaptive.subtle_drop_updates: 30
    adaptive.batch_every_steps: 10000
    adaptive.batch_updates: 1000
    adaptive.retrain_on_failure: true
