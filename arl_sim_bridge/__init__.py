"""highway-env simulation of the paper's scenarios: block maps, traffic, sensors, reward, env, bridge node."""
