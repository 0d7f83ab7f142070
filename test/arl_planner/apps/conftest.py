"""A model that trains in seconds, for the apps' end-to-end tests."""

from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

TINY = {"name": "tiny", "description": "a few hundred steps on the straight road",
        "training": "adaptive", "steps": 400, "lateral_reward": True, "scenario": "straight",
        "start_timesteps": 100, "eval_freq": 200, "eval_episodes": 1,
        "td3": {"hidden": [16, 16], "batch_size": 32}}


@pytest.fixture(scope="session")
def tiny_model() -> Callable[..., Path]:
    """``tiny_model(path, **changes)`` writes the tiny model file, with changes, to ``path``."""
    def write(path: Path, **changes: object) -> Path:
        path.write_text(yaml.safe_dump({**TINY, **changes}))
        return path
    return write
