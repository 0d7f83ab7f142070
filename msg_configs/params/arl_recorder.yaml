# Parameters of the arl_recorder node (arl_planner/recorder_node.py).
arl_recorder:
  ros__parameters:
    bag_dir: bags   # bags go to <bag_dir>/<run>/
    run: ""         # empty: run-<UTC date>-<time>; an existing bag is never overwritten
    # topics: defaults to every topic of msg_configs/topics.yaml; set a list to choose.
