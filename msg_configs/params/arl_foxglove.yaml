# Parameters of the arl_foxglove node (arl_planner/ros/foxglove_node.py): the live Foxglove view.
/**/arl_foxglove:
  ros__parameters:
    port: 8765            # ws://host:port; 0: any free port (logged)
    host: 127.0.0.1       # any other address also needs allow_remote: true
    allow_remote: false
    planner: /arl_planner # its parameters are served, its ~/retrain offered as a service
    tf_source: auto       # auto: relay /tf, /tf_static where tf2_msgs imports, else derive them (odometry, contract)
    call_timeout: 5.0     # s to wait for the planner's answer
    # topics: defaults to every topic of msg_configs/topics.yaml, /tf and /tf_static.
