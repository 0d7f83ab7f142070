# Parameters of the arl_recorder node (arl_planner/bag/recorder_node.py).
/**/arl_recorder:
  ros__parameters:
    bag_dir: bags   # bags go to <bag_dir>/<run>/
    flush_period: 1.0   # s between MCAP chunk ends: what a kill -9 can lose
    run: ""         # empty: run-<UTC date>-<time>; an existing bag is never overwritten
    # topics: defaults to every topic of msg_configs/topics.yaml; set a list to choose.
