"""highway-env simulation of the paper's scenarios: maps, traffic, sensors, reward and env."""
