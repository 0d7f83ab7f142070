"""Reinforcement learning without ROS: TD3, its checkpoints, the replay buffer, the training
loop, the adaptive module, metrics, the baseline driver."""
