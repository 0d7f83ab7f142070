"""One entry point for a training run, whatever its model's recipe: TD3
(:func:`arl_planner.apps.experiment.train_model`) or DAgger
(:func:`arl_planner.apps.imitation.train_dagger`)."""

from __future__ import annotations

from pathlib import Path

from arl_planner.apps.experiment import train_model
from arl_planner.apps.imitation import train_dagger
from arl_planner.apps.model_variants import ModelConfig


def train_run(model: ModelConfig, out: Path, *, resume: Path | None = None,
              threads: int | None = None, command: list[str] | None = None,
              checkpoint_every_s: float = 300.0) -> dict:
    """Train ``model`` into ``out`` by its recipe; a stopped run continues from its own state.

    Raises:
        ValueError: For ``resume`` (a checkpoint to fine-tune) with a DAgger model, which
            starts from its teacher; and as the recipe's trainer raises.
    """
    if model.recipe == "dagger":
        if resume is not None:
            raise ValueError(f"resume fine-tunes a TD3 run from a checkpoint; model "
                             f"{model.name} is a DAgger run, which continues by itself when "
                             "trained into its --out")
        # DAgger keeps its resume state after every round, whatever the period.
        return train_dagger(model, out, threads=threads, command=command)
    return train_model(model, out, resume=resume, threads=threads, command=command,
                       checkpoint_every_s=checkpoint_every_s)
