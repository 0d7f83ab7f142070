"""``arl train``: train a model variant offline, with logs, checkpoints and a learning curve.

A run directory holds ``best/`` and ``last/`` checkpoints, ``progress.csv`` (one row per
episode), ``evaluations.csv``, TensorBoard events under ``tb/``, ``learning_curve.png`` and
``summary.json``. While the run is under way it also holds ``resume/``: the agent with its
optimiser state, the replay buffer and the training loop's counters and random states, written
between episodes every few minutes. Training the same model into the same directory again
continues from there exactly, as if the run had never stopped; ``resume/`` goes once the run is
finished.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from arl_planner.apps.model_variants import ModelConfig
from arl_planner.bag.metadata import git_revision
from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.bag.progress import progress
from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import load_trainable, save_agent
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3
from arl_planner.rl.training import Evaluation, TrainingEpisode, TrainingLoop, TrainingResult
from arl_sim_bridge.env import TRAIN_SEEDS, make_env

# Periodic evaluations run on held-out seeds just below the evaluation range of `arl eval`.
VALIDATION_SEEDS = range(TRAIN_SEEDS, TRAIN_SEEDS + 100)
RESUME_DIR = "resume"
"""The run directory's sub-directory that a stopped run continues from."""
_RESUME_FILES = ("agent", "buffer.safetensors", "state.json")


def _keep_rows(path: Path, keep: Callable[[list[str]], bool]) -> None:
    # Rewrite a CSV log with its header and the rows `keep` accepts.
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows[:1] + [row for row in rows[1:] if keep(row)])


@dataclass
class _RunLog:
    """CSV, TensorBoard and progress-bar bookkeeping of one run; a continued run first drops
    whatever was logged after the checkpoint it continues from (it is about to happen again)."""

    directory: Path
    total_steps: int
    resumed: TrainingResult | None = None
    wall_s: float = 0.0
    """Wall seconds the run had already taken."""

    def __post_init__(self) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.directory.mkdir(parents=True, exist_ok=True)
        episodes, evals = self.directory / "progress.csv", self.directory / "evaluations.csv"
        done = self.resumed.total_steps if self.resumed else 0
        append = bool(self.resumed) and episodes.is_file() and evals.is_file()
        if append:
            assert self.resumed is not None  # append needs it
            count = len(self.resumed.episode_rewards)
            _keep_rows(episodes, lambda row: int(row[0]) < count)
            _keep_rows(evals, lambda row: int(row[0]) <= done)
        mode = "a" if append else "w"
        self.episodes_file = episodes.open(mode, newline="")
        self.evals_file = evals.open(mode, newline="")
        self.episodes, self.evals = csv.writer(self.episodes_file), csv.writer(self.evals_file)
        if not append:
            self.episodes.writerow(["episode", "total_steps", "steps", "reward", "outcome",
                                    "route_completion", "critic_loss", "actor_loss", "wall_s",
                                    "scenario"])
            self.evals.writerow(["total_steps", "avg_reward", "avg_steps"])
        self.tb = SummaryWriter(str(self.directory / "tb"), purge_step=done or None)
        self.bar = progress(self.total_steps, initial=done, unit="step", file=sys.stderr)
        self.start = time.perf_counter() - self.wall_s

    def elapsed(self) -> float:
        """Wall seconds of the run, earlier sessions included."""
        return time.perf_counter() - self.start

    def episode(self, record: TrainingEpisode) -> None:
        stats = record.train_stats or {}
        info = record.info
        self.episodes.writerow([record.episode, record.total_steps, record.steps,
                                round(record.reward, 4), info.get("outcome"),
                                round(info.get("route_completion", 0.0), 4),
                                stats.get("critic_loss", ""), stats.get("actor_loss", ""),
                                round(self.elapsed(), 1), info.get("scenario", "")])
        self.tb.add_scalar("train/episode_reward", record.reward, record.total_steps)
        self.tb.add_scalar("train/route_completion", info.get("route_completion", 0.0),
                           record.total_steps)
        for key, value in stats.items():
            self.tb.add_scalar(f"train/{key}", value, record.total_steps)
        self.bar.update(record.total_steps - self.bar.n)

    def evaluation(self, total_steps: int, avg_reward: float, avg_steps: float) -> None:
        self.evals.writerow([total_steps, round(avg_reward, 4), round(avg_steps, 1)])
        self.flush()
        self.tb.add_scalar("eval/avg_reward", avg_reward, total_steps)
        self.bar.set_postfix_str(f"eval {avg_reward:.1f} @ {total_steps}")

    def flush(self) -> None:
        self.evals_file.flush()
        self.episodes_file.flush()
        self.tb.flush()

    def close(self) -> None:
        self.bar.close()
        self.tb.close()
        self.episodes_file.close()
        self.evals_file.close()


def _plot_learning_curve(directory: Path, rewards: list[float], steps: list[int],
                         evaluations: list[tuple[int, float]]) -> Path:
    plt = pyplot()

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
    save_figure(fig, path)
    return path


def model_json(model: ModelConfig) -> dict:
    return json.loads(json.dumps(asdict(model)))  # tuples as lists, as read back from JSON


NAMING_FIELDS = ("name", "description")
"""Model fields that do not shape training: a run matches a model whatever these say."""


def same_training(saved: object, model: ModelConfig) -> bool:
    """Whether a run's stored model config trains exactly as ``model`` (names aside)."""
    if not isinstance(saved, dict):
        return False
    want = model_json(model)
    return ({k: v for k, v in saved.items() if k not in NAMING_FIELDS}
            == {k: v for k, v in want.items() if k not in NAMING_FIELDS})


def _resume_state(out: Path) -> Path | None:
    directory = out / RESUME_DIR
    return directory if all((directory / f).exists() for f in _RESUME_FILES) else None


def recover_directory(target: Path) -> bool:
    """Put ``target.old`` back where a :func:`replace_directory` was cut between its two
    renames (``target`` gone, ``target.old`` whole); return whether it did."""
    old = target.with_name(f"{target.name}.old")
    if target.exists() or not old.is_dir():
        return False
    os.replace(old, target)
    return True


def _fsync_tree(directory: Path) -> None:
    # Every file, then every directory: the swap below must not publish unwritten data.
    for path in sorted(directory.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
        fd = os.open(path, flags)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_directory(target: Path, write: Callable[[Path], object]) -> None:
    """Write a directory beside ``target`` (``write(new)``), fsync it, then swap it in: a run
    killed at any moment leaves one complete directory, ``target`` or, between the two
    renames, ``target.old`` (which :func:`recover_directory` puts back when the run goes on)."""
    new, old = target.with_name(f"{target.name}.new"), target.with_name(f"{target.name}.old")
    shutil.rmtree(new, ignore_errors=True)
    write(new)
    _fsync_tree(new)
    if target.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(target, old)
    os.replace(new, target)
    shutil.rmtree(old, ignore_errors=True)


def save_resume_state(out: Path, agent: TD3, buffer: ReplayBuffer, state: dict,
                      metadata: dict, *, buffer_file: str = "buffer.safetensors") -> None:
    """Write ``out/resume/`` whole (beside, then swapped in): the agent with its Adam state,
    ``buffer`` (as ``buffer_file``) and ``state.json``."""
    def write(new: Path) -> None:
        save_agent(agent, new / "agent", metadata=metadata)
        buffer.save(new / buffer_file)
        (new / "state.json").write_text(json.dumps(state))

    replace_directory(out / RESUME_DIR, write)


def _load_resume_state(directory: Path, model: ModelConfig,
                       layout_hash: str) -> tuple[TD3, ReplayBuffer, dict]:
    state = json.loads((directory / "state.json").read_text())
    if not isinstance(state, dict) or not same_training(state.get("model"), model):
        saved = state.get("model") if isinstance(state, dict) else state
        raise ValueError(f"{directory.parent} holds an unfinished run of another model "
                         f"configuration ({saved}), not of {model_json(model)}; train into "
                         f"another --out directory")
    agent, _ = load_trainable(directory / "agent")
    return agent, ReplayBuffer.load(directory / "buffer.safetensors"), state


def train_model(model: ModelConfig, out: Path, *, resume: Path | None = None,
                threads: int | None = None, command: list[str] | None = None,
                checkpoint_every_s: float = 300.0) -> dict:
    """Train ``model`` offline and write its run directory; return the summary.

    A run directory that holds an unfinished run of the same training configuration (its
    ``resume/`` state; the model's name and description aside) continues from its last
    checkpoint exactly; one that holds its finished run returns its summary.

    Args:
        model: The model variant (steps, lateral reward, TD3 settings, schedule).
        out: Run directory (created).
        resume: Checkpoint to start from (networks, targets, optimiser state), for a new run
            that fine-tunes it; its ``steps_trained`` count towards ``model.steps``.
        threads: torch threads (default: torch's choice).
        command: The command line that started the run, stored in ``policy.json``.
        checkpoint_every_s: Wall seconds between the ``resume/`` states (0: after every
            episode).

    Raises:
        ValueError: if ``out`` holds a run of another model configuration, or ``resume`` is
            given for a directory that holds a run, or the checkpoint has all the steps.
    """
    if not (isinstance(checkpoint_every_s, (int, float)) and 0 <= checkpoint_every_s < np.inf):
        raise ValueError(f"checkpoint_every_s must be a finite number of seconds >= 0, got "
                         f"{checkpoint_every_s!r}")
    if threads:
        torch.set_num_threads(threads)
    layout = default_layout()
    for name in (RESUME_DIR, "best", "last"):  # a save cut between its renames
        recover_directory(out / name)
    saved = _resume_state(out)
    summary_file = out / "summary.json"
    if saved is None and summary_file.is_file():
        summary = json.loads(summary_file.read_text())
        if not same_training(summary.get("model_config"), model):
            raise ValueError(f"{out} holds a finished run of another model configuration "
                             f"({summary.get('model_config')}); train into another --out "
                             f"directory")
        return summary
    if saved is not None and resume is not None:
        raise ValueError(f"{out} holds an unfinished run, which continues from its own state; "
                         f"drop the checkpoint {resume} or train into another --out directory")
    torch.manual_seed(model.seed)
    overrides = model.env_overrides()
    env = make_env(model.scenario, overrides=overrides)
    eval_env = make_env(model.scenario, overrides=overrides, map_seeds=VALIDATION_SEEDS)
    state: dict = {"model": model_json(model), "done_before": 0, "best_reward": None,
                   "wall_s": 0.0}
    if saved is not None:
        agent, buffer, state = _load_resume_state(saved, model, layout.layout_hash)
    elif resume is not None:
        agent, info = load_trainable(resume, layout=layout)
        state["done_before"] = info.steps_trained
    else:
        agent = TD3(layout.size, 2, 1.0, model.td3_config())
    done_before = state["done_before"]
    remaining = model.steps - done_before
    if remaining <= 0:
        raise ValueError(f"the checkpoint {resume} already has {done_before} steps, model "
                         f"{model.name} asks for {model.steps}")
    if saved is None:
        buffer = ReplayBuffer(layout.size, 2, min(model.buffer_size, remaining), seed=model.seed)
    loop = TrainingLoop(
        env, agent, buffer, total_steps=remaining,
        start_timesteps=0 if resume else min(model.start_timesteps, remaining // 10),
        expl_noise=agent.config.expl_noise, seed=model.seed,
        train_every_episode=model.train_every_episode, eval_env=eval_env,
        eval_freq=min(model.eval_freq, remaining), eval_episodes=model.eval_episodes)
    if saved is not None:
        loop.load_state_dict(state["loop"])
    log = _RunLog(out, remaining, loop.result if saved else None, state["wall_s"])
    metadata = {"observation_layout_hash": layout.layout_hash, "model": asdict(model),
                "scenario": model.scenario, "git_revision": git_revision(),
                "command": shlex.join(command) if command else None,
                "training": model.training, "scenario_overrides": overrides}

    def policy_metadata(steps: int) -> dict:
        rewards = loop.result.episode_rewards
        average = float(np.mean(rewards)) if rewards else 0.0
        return {**metadata, "train_avg_reward": average, "steps_trained": done_before + steps}

    def save(name: str, steps: int) -> None:
        replace_directory(out / name,
                          lambda new: save_agent(agent, new, metadata=policy_metadata(steps)))

    def on_evaluation(evaluation: Evaluation) -> None:
        log.evaluation(evaluation.total_steps, evaluation.avg_reward, evaluation.avg_steps)
        if state["best_reward"] is None or evaluation.avg_reward > state["best_reward"]:
            state["best_reward"] = evaluation.avg_reward
            save("best", evaluation.total_steps)

    last_checkpoint = time.monotonic()

    def checkpoint(loop: TrainingLoop) -> None:
        nonlocal last_checkpoint
        if time.monotonic() - last_checkpoint < checkpoint_every_s:
            return
        log.flush()
        state.update(loop=loop.state_dict(), wall_s=log.elapsed())
        save_resume_state(out, agent, buffer, state,
                           policy_metadata(loop.result.total_steps))
        last_checkpoint = time.monotonic()

    try:
        result = loop.run(log.episode, on_evaluation, checkpoint)
    finally:
        log.close()
    save("last", result.total_steps)
    if state["best_reward"] is None:
        save("best", result.total_steps)
    curve = _plot_learning_curve(out, result.episode_rewards, result.episode_steps,
                                 [(e.total_steps, e.avg_reward) for e in result.evaluations])
    rewards = result.episode_rewards
    summary = {"model": model.name, "scenario": model.scenario, "steps": result.total_steps,
               "steps_trained": done_before + result.total_steps,
               "episodes": len(rewards),
               "train_avg_reward": float(np.mean(rewards)) if rewards else None,
               "best_eval_reward": state["best_reward"],
               "last_eval": asdict(result.evaluations[-1]) if result.evaluations else None,
               "wall_s": round(log.elapsed(), 1),
               "checkpoints": [str(out / "best"), str(out / "last")],
               "learning_curve": str(curve), "model_config": model_json(model)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    shutil.rmtree(out / RESUME_DIR, ignore_errors=True)
    return summary
