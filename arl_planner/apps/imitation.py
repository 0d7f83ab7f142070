"""``arl train`` of a ``recipe: dagger`` model: the privileged expert teaches a learned planner.

A run directory holds ``best/`` and ``last/`` checkpoints (TD3 checkpoints whose actor is the
student, loadable by ``arl eval``, the planner and ``arl ship``), ``rounds.csv`` (one row per
round: the teacher's share, the dataset, the losses, the collection episodes' outcomes and the
validation success rate), ``learning_curve.png`` and ``summary.json``. After every round it
holds ``resume/``: the agent with its Adam state, the aggregated dataset and every random
state; training the same model into the same directory again continues from the last finished
round exactly (a round cut half-way is driven again from its start, with the same draws).
"""

from __future__ import annotations

import csv
import json
import shlex
import shutil
import sys
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from arl_planner.apps.experiment import (
    RESUME_DIR,
    VALIDATION_SEEDS,
    model_json,
    recover_directory,
    replace_directory,
    same_training,
    save_resume_state,
)
from arl_planner.apps.model_variants import ModelConfig
from arl_planner.bag.metadata import git_revision
from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import load_trainable, save_agent
from arl_planner.rl.dagger import collect, fit, ignore_inputs
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3
from arl_sim_bridge.env import ArlDrivingEnv, ScenarioMixture, make_env
from arl_sim_bridge.expert import ExpertDriver
from arl_sim_bridge.world import World

_RESUME_FILES = ("agent", "dataset.safetensors", "state.json")
ROUND_FIELDS = ("round", "beta", "dataset", "episodes", "teacher_share", "success", "collision",
                "out_of_road", "cut", "steering_mse", "throttle_mse", "validation_success",
                "wall_s")


def _scenario_name(env: ArlDrivingEnv | ScenarioMixture) -> str:
    current = env.current if isinstance(env, ScenarioMixture) else env
    assert current is not None  # after reset()
    return current.scenario.name


def validate(agent: TD3, env: ArlDrivingEnv | ScenarioMixture, episodes: int,
             max_steps: int) -> float:
    """Success rate of the student on the validation maps, episode i on reset seed i (the same
    episodes every round), an episode cut at ``max_steps`` counted a failure."""
    successes = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=i)
        for _ in range(max_steps):
            obs, _, terminated, truncated, info = env.step(agent.select_action(obs))
            if terminated or truncated:
                successes += info["outcome"] == "success"
                break
    return successes / episodes


def _plot(directory: Path, rows: list[dict[str, Any]]) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    rounds = [r["round"] for r in rows]
    ax.plot(rounds, [100 * r["validation_success"] for r in rows], "o-",
            label="student, validation maps")
    ax.plot(rounds, [100 * r["success"] for r in rows], "s--", alpha=0.6,
            label="collection episodes (teacher share beta)")
    ax.set_xlabel("DAgger round")
    ax.set_ylabel("success [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    path = directory / "learning_curve.png"
    save_figure(fig, path)
    return path


def _round_row(index: int, beta: float, dataset: int, episodes: list, losses: dict[str, float],
               validation: float, wall_s: float) -> dict[str, Any]:
    outcomes = Counter(e.outcome for e in episodes)
    n, steps = len(episodes), sum(e.steps for e in episodes)
    return {"round": index, "beta": beta, "dataset": dataset, "episodes": n,
            "teacher_share": round(sum(e.teacher_steps for e in episodes) / steps, 4),
            "success": round(outcomes["success"] / n, 4),
            "collision": round((outcomes["crash_vehicle"] + outcomes["crash_object"]) / n, 4),
            "out_of_road": round(outcomes["out_of_road"] / n, 4),
            "cut": round(outcomes[None] / n, 4),
            "steering_mse": round(losses["steering_mse"], 6),
            "throttle_mse": round(losses["throttle_mse"], 6),
            "validation_success": round(validation, 4), "wall_s": round(wall_s, 1)}


def _write_rounds(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=ROUND_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _generators(env: ArlDrivingEnv | ScenarioMixture, rng: np.random.Generator,
                dataset: ReplayBuffer) -> dict[str, np.random.Generator]:
    return {"env": env.np_random, "collect": rng, "dataset": dataset.rng}


def train_dagger(model: ModelConfig, out: Path, *, threads: int | None = None,
                 command: list[str] | None = None) -> dict:
    """Train ``model`` (``recipe: dagger``) into ``out``; return the summary.

    A directory with a finished run of the same configuration returns its summary; one with an
    unfinished run continues from its last round.

    Raises:
        ValueError: If ``out`` holds a run of another model configuration.
    """
    config = model.dagger_config()
    if threads:
        torch.set_num_threads(threads)
    for name in (RESUME_DIR, "best", "last"):
        recover_directory(out / name)
    summary_file, resume = out / "summary.json", out / RESUME_DIR
    saved = resume if all((resume / f).exists() for f in _RESUME_FILES) else None
    if saved is None and summary_file.is_file():
        summary = json.loads(summary_file.read_text())
        if not same_training(summary.get("model_config"), model):
            raise ValueError(f"{out} holds a finished run of another model configuration "
                             f"({summary.get('model_config')}); train into another --out "
                             "directory")
        return cast(dict, summary)
    layout = default_layout()
    overrides = model.env_overrides()
    env = make_env(model.scenario, overrides=overrides)
    val_env = make_env(model.scenario, overrides=overrides, map_seeds=VALIDATION_SEEDS)
    torch.manual_seed(model.seed)
    agent = TD3(layout.size, 2, 1.0, model.td3_config())
    dataset = ReplayBuffer(layout.size, 2, min(config.dataset_size,
                                               config.rounds * (config.steps_per_round
                                                                + config.max_episode_steps)),
                           seed=model.seed)
    rng = np.random.default_rng(model.seed)
    env.reset(seed=model.seed)  # seeds the env's generator; every episode draws from it
    state: dict[str, Any] = {"model": model_json(model), "rounds": [], "best": None,
                             "wall_s": 0.0}
    if saved is not None:
        state = json.loads((saved / "state.json").read_text())
        if not isinstance(state, dict) or not same_training(state.get("model"), model):
            raise ValueError(f"{out} holds an unfinished run of another model configuration, "
                             f"not of {model_json(model)}; train into another --out directory")
        agent, _ = load_trainable(saved / "agent", layout=layout)
        dataset = ReplayBuffer.load(saved / "dataset.safetensors")
        for name, generator in _generators(env, rng, dataset).items():
            generator.bit_generator.state = state["rng"][name]
    ignore_inputs(agent.actor, config.ignore_inputs, layout.names())
    out.mkdir(parents=True, exist_ok=True)
    metadata = {"observation_layout_hash": layout.layout_hash, "model": asdict(model),
                "scenario": model.scenario, "git_revision": git_revision(),
                "command": shlex.join(command) if command else None, "recipe": "dagger",
                "training": model.training, "scenario_overrides": overrides}

    def policy_metadata() -> dict:
        return {**metadata, "train_avg_reward": 0.0, "steps_trained": 0,
                "dagger_rounds": len(state["rounds"]), "dataset": len(dataset)}

    def save(name: str) -> None:
        replace_directory(out / name,
                          lambda new: save_agent(agent, new, metadata=policy_metadata()))

    expert = ExpertDriver()

    def reset() -> tuple[np.ndarray, str]:
        obs, _ = env.reset()
        return obs, _scenario_name(env)

    last_lane: list[tuple[int, int]] = []  # (id of the world, the ego's lane) at the last label

    def teacher() -> np.ndarray:
        current = env.current if isinstance(env, ScenarioMixture) else env
        assert current is not None
        world = cast(World, current.world)
        if config.teacher_adopts_lane:
            here = (id(world), world.local.lane)
            if last_lane and last_lane[0][0] == here[0] and last_lane[0] != here:
                expert.adopt_lane(world)
            last_lane[:] = [here]
        return expert.act(world)

    start = time.perf_counter() - state["wall_s"]
    for index in range(len(state["rounds"]), config.rounds):
        beta = config.beta(index)
        episodes = collect(config, beta, reset=reset, step=env.step, teacher=teacher,
                           learner=agent.select_action, dataset=dataset, rng=rng)
        losses = fit(agent.actor, agent.actor_optimizer, dataset, config, rng)
        agent.actor_target.load_state_dict(agent.actor.state_dict())
        validation = validate(agent, val_env, model.eval_episodes, config.max_episode_steps)
        row = _round_row(index, beta, len(dataset), episodes, losses, validation,
                         time.perf_counter() - start)
        state["rounds"].append(row)
        _write_rounds(out / "rounds.csv", state["rounds"])
        print(f"round {index}: beta {beta:.3f}, {row['episodes']} episodes "
              f"({100 * row['success']:.0f} % success), dataset {len(dataset)}, "
              f"steering mse {row['steering_mse']:.4f}, "
              f"throttle mse {row['throttle_mse']:.4f}, validation {100 * validation:.1f} %, "
              f"{row['wall_s']:.0f} s", file=sys.stderr, flush=True)
        if state["best"] is None or validation >= state["best"]:
            state["best"] = validation
            save("best")
        save("last")
        state["wall_s"] = time.perf_counter() - start
        state["rng"] = {name: g.bit_generator.state
                        for name, g in _generators(env, rng, dataset).items()}
        save_resume_state(out, agent, dataset, state, policy_metadata(),
                          buffer_file="dataset.safetensors")
    rows = state["rounds"]
    curve = _plot(out, rows)
    summary = {"model": model.name, "recipe": "dagger", "scenario": model.scenario,
               "rounds": len(rows), "dataset": len(dataset),
               "best_validation_success": state["best"],
               "last_validation_success": rows[-1]["validation_success"],
               "wall_s": round(state["wall_s"], 1),
               "checkpoints": [str(out / "best"), str(out / "last")],
               "learning_curve": str(curve),
               "dagger_config": json.loads(json.dumps(asdict(config))),
               "model_config": model_json(model)}
    summary_file.write_text(json.dumps(summary, indent=2))
    shutil.rmtree(resume, ignore_errors=True)
    return summary
