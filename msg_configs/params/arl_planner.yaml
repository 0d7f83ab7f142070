# Parameters of the arl_planner node: the one source of their defaults (arl_planner/ros/
# planner_node.py PARAMS says what each means and its range; `ros2 param describe` shows it).
/**/arl_planner:
  ros__parameters:
    use_sim_time: true
    policy: default           # checkpoint directory, or a shipped name: default, m1 ... m4 (arl_planner/policies/)
    retrain.updates: 10       # TD3 updates per ~/retrain session (the adapter sets it per rule)
    retrain.min_transitions: 0  # transitions needed before a session (at least one batch)
    retrain.min_interval: 0.05  # [s] between accepted ~/retrain calls; sooner ones are refused
    buffer_capacity: 100000
    steering_alpha: 1.0       # steering filter (arl eval --steering-alpha): 1 none; 0.85 a third less jitter (docs/results.md)
    watchdog_timeout: 0.5     # [s] without a complete frame -> safe command
    save_after_retrain: false
    save_dir: runs/planner
    publish_observation: false  # debug: each observation on /arl/planner/observation
    min_cmd_subscribers: 1    # frames are subscribed once /arl/cmd has this many listeners (+1: recorder)
    autostart: true           # configure + activate at start; false: wait for ~/change_state
