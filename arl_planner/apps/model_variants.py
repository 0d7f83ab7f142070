"""Model variants: ``msg_configs/training.yaml`` defaults merged with ``models/<name>.yaml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from arl_planner.contract.config import (
    Config,
    config_dir,
    field,
    from_dict,
    load_yaml,
    merge,
    named_file,
)
from arl_planner.rl.dagger import DaggerConfig
from arl_planner.rl.td3 import TD3Config


@dataclass(frozen=True)
class ModelConfig(Config):
    """How one model variant is trained (the paper's M1-M4 and your own)."""

    name: str = field(doc="model name")
    description: str = field(doc="one line for humans")
    training: Literal["static", "adaptive"] = field(doc="adaptive keeps training at eval")
    steps: int = field(doc="environment steps of the offline phase", ge=1)
    lateral_reward: bool = field(doc="multiply progress by the lateral factor")
    scenario_overrides: dict = field(doc="merged into the scenario for training and eval")
    scenario: str | tuple[str, ...] = field(
        doc="scenario trained on, or a list of them: a scenario drawn per episode")
    seed: int = field(doc="seed of torch, the env and exploration", ge=0)
    start_timesteps: int = field(doc="random warm-up steps", ge=0)
    train_every_episode: bool = field(doc="train after each episode (else after each step)")
    eval_freq: int = field(doc="evaluate every this many steps", ge=1)
    eval_episodes: int = field(doc="episodes per evaluation", ge=1)
    buffer_size: int = field(doc="replay buffer capacity", ge=1)
    td3: dict = field(doc="overrides of TD3Config")
    recipe: Literal["td3", "dagger"] = field(
        doc="td3: the paper's TD3 loop; dagger: the privileged expert teaches the planner")
    dagger: dict = field(doc="overrides of DaggerConfig (recipe dagger)")

    def env_overrides(self) -> dict:
        """Scenario overrides this model is trained and evaluated with."""
        return merge(self.scenario_overrides, {"reward": {"lateral": self.lateral_reward}})

    def td3_config(self) -> TD3Config:
        """The TD3 hyper-parameters: ``TD3Config`` defaults with this model's overrides."""
        return TD3Config.from_dict(self.td3, f"model {self.name}: td3")

    def dagger_config(self) -> DaggerConfig:
        """The DAgger settings: ``DaggerConfig`` defaults with this model's overrides."""
        return from_dict(DaggerConfig, self.dagger, f"model {self.name}: dagger")


def load_model(name_or_path: str | Path, overrides: dict | None = None) -> ModelConfig:
    """Load a model variant on top of ``msg_configs/training.yaml``.

    Raises:
        ConfigError: Naming the file, the field, the bad value and what was expected.
    """
    path = named_file("models", name_or_path, "model")
    data = merge(load_yaml(config_dir() / "training.yaml"), load_yaml(path))
    if overrides:
        data = merge(data, overrides)
    config = from_dict(ModelConfig, data, path.name)
    config.td3_config()  # validate the overrides now, not at training time
    config.dagger_config()
    return config
