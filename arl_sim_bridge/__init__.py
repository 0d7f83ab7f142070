"""highway-env simulation of the paper's scenarios: maps, traffic, sensors, reward and env."""

from gymnasium.envs.registration import register

register(id="ArlDriving-v0", entry_point="arl_sim_bridge.env:ArlDrivingEnv")
