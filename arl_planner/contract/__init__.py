"""The contract between the parts: frames, the observation, topics, configuration."""
