"""``arl train``: train a model variant offline, with logs, checkpoints and a learning curve.

A run directory holds ``best/`` and ``last/`` checkpoints, ``progress.csv`` (one row per
episode), ``evaluations.csv``, TensorBoard events under ``tb/``, ``learning_curve.png`` and
``summary.json``.
"""

from __future__ import annotations

import csv
import json
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from arl_planner.models import ModelConfig
from arl_planner.observation import default_layout
from arl_planner.replay_buffer import ReplayBuffer
from arl_planner.td3 import TD3
from arl_planner.training import Evaluation, TrainingEpisode, run_training
from arl_sim_bridge.env import TRAIN_SEEDS, ArlDrivingEnv

# Periodic evaluations run on held-out seeds just below the evaluation range of `arl eval`.
VALIDATION_SEEDS = range(TRAIN_SEEDS, TRAIN_SEEDS + 100)


def git_revision() -> str:
    """The source tree's git revision, or ``unknown``."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent, check=False)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"


@dataclass
class _RunLog:
    """CSV, TensorBoard and progress-bar bookkeeping of one run."""

    directory: Path
    total_steps: int

    def __post_init__(self) -> None:
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.directory.mkdir(parents=True, exist_ok=True)
        self.episodes_file = (self.directory / "progress.csv").open("w", newline="")
        self.episodes = csv.writer(self.episodes_file)
        self.episodes.writerow(["episode", "total_steps", "steps", "reward", "outcome",
                                "route_completion", "critic_loss", "actor_loss", "wall_s"])
        self.evals_file = (self.directory / "evaluations.csv").open("w", newline="")
        self.evals = csv.writer(self.evals_file)
        self.evals.writerow(["total_steps", "avg_reward", "avg_steps"])
        self.tb = SummaryWriter(str(self.directory / "tb"))
        self.bar = tqdm(total=self.total_steps, unit="step", dynamic_ncols=True,
                        mininterval=2.0, file=sys.stderr)
        self.start = time.perf_counter()

    def episode(self, record: TrainingEpisode) -> None:
        stats = record.train_stats or {}
        info = record.info
        self.episodes.writerow([record.episode, record.total_steps, record.steps,
                                round(record.reward, 4), info.get("outcome"),
                                round(info.get("route_completion", 0.0), 4),
                                stats.get("critic_loss", ""), stats.get("actor_loss", ""),
                                round(time.perf_counter() - self.start, 1)])
        self.tb.add_scalar("train/episode_reward", record.reward, record.total_steps)
        self.tb.add_scalar("train/route_completion", info.get("route_completion", 0.0),
                           record.total_steps)
        for key, value in stats.items():
            self.tb.add_scalar(f"train/{key}", value, record.total_steps)
        self.bar.update(record.total_steps - self.bar.n)

    def evaluation(self, total_steps: int, avg_reward: float, avg_steps: float) -> None:
        self.evals.writerow([total_steps, round(avg_reward, 4), round(avg_steps, 1)])
        self.evals_file.flush()
        self.episodes_file.flush()
        self.tb.add_scalar("eval/avg_reward", avg_reward, total_steps)
        self.bar.set_postfix_str(f"eval {avg_reward:.1f} @ {total_steps}")

    def close(self) -> None:
        self.bar.close()
        self.tb.close()
        self.episodes_file.close()
        self.evals_file.close()


def _plot_learning_curve(directory: Path, rewards: list[float], steps: list[int],
                         evaluations: list[tuple[int, float]]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    ends = np.cumsum(steps)
    ax.plot(ends, rewards, ".", ms=2, alpha=0.3, label="training episodes")
    if len(rewards) >= 10:
        window = max(10, len(rewards) // 50)
        smooth = np.convolve(rewards, np.ones(window) / window, mode="valid")
        ax.plot(ends[window - 1:], smooth, label=f"training, mean of {window}")
    if evaluations:
        x, y = zip(*evaluations, strict=True)
        ax.plot(x, y, "o-", label="evaluation (deterministic, held-out maps)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.grid(alpha=0.3)
    ax.legend()
    path = directory / "learning_curve.png"
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def train_model(model: ModelConfig, out: Path, *, resume: Path | None = None,
                threads: int | None = None, command: list[str] | None = None) -> dict:
    """Train ``model`` offline and write its run directory; return the summary.

    Args:
        model: The model variant (steps, lateral reward, TD3 settings, schedule).
        out: Run directory (created).
        resume: Checkpoint to continue from (networks, targets, optimiser state); its
            ``steps_trained`` count towards ``model.steps``.
        threads: torch threads (default: torch's choice).
        command: The command line that started the run, stored in ``policy.json``.
    """
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(model.seed)
    overrides = model.env_overrides()
    env = ArlDrivingEnv(model.scenario, overrides=overrides)
    eval_env = ArlDrivingEnv(model.scenario, overrides=overrides, map_seeds=VALIDATION_SEEDS)
    layout = default_layout()
    done_before = 0
    if resume is not None:
        agent, info = TD3.load(resume, expected_layout_hash=layout.layout_hash)
        done_before = info.steps_trained
    else:
        agent = TD3(layout.size, 2, 1.0, model.td3_config())
    remaining = model.steps - done_before
    if remaining <= 0:
        raise ValueError(f"the checkpoint {resume} already has {done_before} steps, model "
                         f"{model.name} asks for {model.steps}")
    buffer = ReplayBuffer(layout.size, 2, min(model.buffer_size, remaining), seed=model.seed)
    log = _RunLog(out, remaining)
    rewards: list[float] = []
    best = {"reward": -np.inf}
    metadata = {"observation_layout_hash": layout.layout_hash, "model": asdict(model),
                "scenario": model.scenario, "git_revision": git_revision(),
                "command": shlex.join(command) if command else None,
                "training": model.training, "scenario_overrides": overrides}

    def save(name: str, steps: int) -> None:
        average = float(np.mean(rewards)) if rewards else 0.0
        agent.save(out / name, metadata={**metadata, "train_avg_reward": average,
                                         "steps_trained": done_before + steps})

    def on_evaluation(evaluation: Evaluation) -> None:
        log.evaluation(evaluation.total_steps, evaluation.avg_reward, evaluation.avg_steps)
        if evaluation.avg_reward > best["reward"]:
            best["reward"] = evaluation.avg_reward
            save("best", evaluation.total_steps)

    def on_episode(record: TrainingEpisode) -> None:
        rewards.append(record.reward)
        log.episode(record)

    start = time.perf_counter()
    try:
        result = run_training(
            env, agent, buffer, total_steps=remaining,
            start_timesteps=0 if resume else min(model.start_timesteps, remaining // 10),
            expl_noise=agent.config.expl_noise, seed=model.seed,
            train_every_episode=model.train_every_episode, eval_env=eval_env,
            eval_freq=min(model.eval_freq, remaining), eval_episodes=model.eval_episodes,
            callback=on_episode, eval_callback=on_evaluation)
    finally:
        log.close()
    save("last", result.total_steps)
    if best["reward"] == -np.inf:
        save("best", result.total_steps)
    curve = _plot_learning_curve(out, result.episode_rewards, result.episode_steps,
                                 [(e.total_steps, e.avg_reward) for e in result.evaluations])
    summary = {"model": model.name, "scenario": model.scenario, "steps": result.total_steps,
               "steps_trained": done_before + result.total_steps,
               "episodes": len(result.episode_rewards),
               "train_avg_reward": float(np.mean(rewards)) if rewards else None,
               "best_eval_reward": None if best["reward"] == -np.inf else best["reward"],
               "last_eval": asdict(result.evaluations[-1]) if result.evaluations else None,
               "wall_s": round(time.perf_counter() - start, 1),
               "checkpoints": [str(out / "best"), str(out / "last")],
               "learning_curve": str(curve)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
