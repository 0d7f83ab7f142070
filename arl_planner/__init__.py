"""ARL planner: TD3 policy, adaptive module, observation builder, ROS nodes and CLI."""
