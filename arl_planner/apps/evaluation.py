"""``arl eval``: evaluate a driver on scenarios over held-out map seeds, optionally adaptive.

The driver is a TD3 checkpoint, the pure-pursuit baseline or the privileged expert
(:func:`make_driver`, also the demo's), its steering optionally filtered as the planner's
``steering_alpha`` filters it. Episode ``i`` of every scenario runs on map seed
``EVAL_SEED_START + i`` (never seen in training) with reset seed ``seed + i``, so two drivers
meet the same maps and traffic. With ``adaptive`` (checkpoints only) the paper's adaptive module
runs in-process: after each episode it may request a TD3 training session on the transitions
collected so far, and the policy keeps changing while it is evaluated. Each scenario starts
again from the checkpoint.

The episodes run here one after another, or on Ray (``workers``, ``ray_address``) in chunks of
maps (:func:`run_chunk`, :mod:`arl_planner.apps.distributed`, docs/cluster.md).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.contract.command import check_steering_alpha, smooth_steering
from arl_planner.contract.observation import default_layout
from arl_planner.contract.outcomes import OUTCOMES
from arl_planner.rl.adaptive import AdaptiveModule
from arl_planner.rl.baseline import PurePursuitDriver
from arl_planner.rl.checkpoint import (
    PolicyInfo,
    load_policy,
    load_trainable,
    read_policy_info,
)
from arl_planner.rl.metrics import EpisodeRecord, summarise
from arl_planner.rl.policy import resolve_policy
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3
from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv
from arl_sim_bridge.expert import ExpertDriver
from arl_sim_bridge.scenario import ScenarioConfig
from arl_sim_bridge.world import World

ADAPTIVE_BUFFER = 200_000
RULE_DRIVERS = ("baseline", "expert")  # drivers by name; anything else names a checkpoint
MODES = ("static", "adaptive")
"""How a checkpoint is evaluated: as it is, or with the adaptive module."""


@dataclass(frozen=True)
class Driver:
    """What drives an episode: ``act(env, observation) -> [steering, throttle]``.

    Attributes:
        name: For humans.
        act: The action for the env's current step.
        info: A checkpoint's metadata; None for a rule-based driver.
        agent: The TD3 agent, for adaptive evaluation (which trains it); else None.
    """

    name: str
    act: Callable[[ArlDrivingEnv, np.ndarray], np.ndarray]
    info: PolicyInfo | None = None
    agent: TD3 | None = None

    @property
    def overrides(self) -> dict | None:
        """Scenario overrides the policy was trained with (its reward), if any."""
        return self.info.metadata.get("scenario_overrides") if self.info else None


def make_driver(policy: str | Path, *, adaptive: bool = False,
                steering_alpha: float = 1.0) -> Driver:
    """The driver for ``policy``: ``"baseline"`` (pure pursuit on the env's frames),
    ``"expert"`` (the privileged expert on the env's world), or a TD3 checkpoint (a directory,
    or ``"default"`` for the shipped one) acting on the observation.

    Args:
        policy: As ``arl eval --policy`` takes it; a ``Path`` is always a checkpoint.
        adaptive: Load the full agent, to be trained while it drives (checkpoints only).
        steering_alpha: Filter its steering (:func:`smooth_steering`, as the planner's
            ``steering_alpha``); 1: as it drives.

    Raises:
        ValueError: If ``adaptive`` is asked of a rule-based driver, or ``steering_alpha`` is
            not in (0, 1].
        FileNotFoundError: If a checkpoint directory does not exist.
    """
    alpha = check_steering_alpha(steering_alpha)
    driver = _driver(policy, adaptive)
    if alpha == 1.0:
        return driver
    act = driver.act
    return replace(driver, name=f"{driver.name}, steering alpha {alpha:g}",
                   act=lambda env, obs: smooth_steering(
                       act(env, obs), float(env.last_frame().cmd_applied[0]), alpha))


def _driver(policy: str | Path, adaptive: bool) -> Driver:
    name = policy if isinstance(policy, str) and policy in RULE_DRIVERS else None
    if name is not None and adaptive:
        raise ValueError(f"adaptive evaluation trains a TD3 checkpoint; policy {name!r} is a "
                         "rule-based driver, expected a checkpoint directory or 'default'")
    if name == "baseline":
        baseline = PurePursuitDriver()
        return Driver("pure-pursuit baseline", lambda env, _obs: baseline.act(env.last_frame()))
    if name == "expert":
        expert = ExpertDriver()
        # Drivers act after reset(), so the world exists (and act() checks that it does).
        return Driver("privileged expert",
                      lambda env, _obs: expert.act(cast(World, env.world)))
    path = resolve_policy(policy)
    if adaptive:
        agent, info = load_trainable(path)
        act, kind = agent.select_action, "TD3 agent"
    else:
        agent = None
        actor, info = load_policy(path)
        act, kind = actor.act, "TD3 policy"
    return Driver(f"{kind} {path}", lambda _env, obs: act(obs), info, agent)


@dataclass
class Chunk:
    """The episodes of one scenario on a contiguous range of its held-out maps: the unit of work
    that a distributed sweep hands to a worker (:mod:`arl_planner.apps.distributed`).

    Attributes:
        scenario: The scenario's name as the report keys it.
        start, stop: Episode indices ``start .. stop - 1`` (maps ``EVAL_SEED_START + i``).
        seed: The chunk's seed of the adaptive module's updates and buffer (``seed + start``).
        records: One per episode, in map order.
        sessions: The adaptive module's training sessions (global episode indices).
        final_average: The adaptive module's running average at the chunk's end (adaptive only).
        dt: The simulation step, for the smoothness metrics.
    """

    scenario: str
    start: int
    stop: int
    seed: int
    records: list[EpisodeRecord]
    sessions: list[dict[str, Any]]
    final_average: float | None
    dt: float


def run_chunk(driver: Driver, scenario: str | ScenarioConfig, start: int, stop: int, *,
              seed: int, name: str | None = None, progress: bool = False) -> Chunk:
    """Drive episodes ``start .. stop - 1`` of ``scenario``: episode ``i`` on map
    ``EVAL_SEED_START + i`` with reset seed ``seed + i``, whatever the chunk, so a static
    evaluation's records do not depend on how the maps are split. An adaptive driver (one with
    an agent) starts from its checkpoint at ``start`` and its updates and buffer are seeded with
    ``seed + start``: the whole range in one chunk is the serial evaluation exactly, several
    chunks adapt independently (their results depend on the chunking).

    Args:
        scenario: A name or path (the policy's scenario overrides are applied), or a config
            with them already applied.
        name: The scenario's name in the report (default: ``scenario`` itself, or the config's).
    """
    if not 0 <= start < stop:
        raise ValueError(f"episode range {start}..{stop} is empty or negative")
    agent = driver.agent
    adaptive = agent is not None
    chunk_seed = seed + start
    if adaptive:
        torch.manual_seed(chunk_seed)  # the updates' target-policy noise: runs repeat exactly
        assert driver.info is not None  # an agent comes with its checkpoint's info
        module = AdaptiveModule(driver.info.train_avg_reward)
        buffer = ReplayBuffer(default_layout().size, 2, ADAPTIVE_BUFFER, seed=chunk_seed)
    # Evaluate with the reward the policy was trained with (it matters for the adaptive rules).
    maps = range(EVAL_SEED_START + start, EVAL_SEED_START + stop)
    if isinstance(scenario, ScenarioConfig):
        env = ArlDrivingEnv(scenario, map_seeds=maps)
        label = name or scenario.name
    else:
        env = ArlDrivingEnv(scenario, overrides=driver.overrides, map_seeds=maps)
        label = name or scenario
    records: list[EpisodeRecord] = []
    sessions: list[dict[str, Any]] = []
    for i in range(start, stop):
        obs, info_step = env.reset(seed=seed + i, options={"map_seed": EVAL_SEED_START + i})
        steering, speed, done = [], [], False
        while not done:
            action = np.clip(driver.act(env, obs), -1.0, 1.0)
            next_obs, reward, terminated, truncated, info_step = env.step(action)
            if adaptive:
                buffer.add(obs, action, next_obs, float(reward), terminated)
            steering.append(float(action[0]))
            speed.append(info_step["speed"])
            obs, done = next_obs, terminated or truncated
        record = EpisodeRecord(info_step["outcome"], info_step["episode_reward"],
                               info_step["route_completion"], np.array(steering),
                               np.array(speed), map_seed=info_step["map_seed"])
        records.append(record)
        if agent is not None:  # adaptive
            for request in module.observe_episode(record.reward, record.outcome, record.steps):
                trained = len(buffer) >= agent.config.batch_size
                if trained:
                    agent.train(buffer, request.updates)
                sessions.append({"episode": i, "rule": request.rule, "updates": request.updates,
                                 "trained": trained, "reason": request.reason})
        if progress:
            print(f"  {label} episode {i + 1}/{stop}: {record.outcome:13s} "
                  f"reward {record.reward:8.1f}  route {100 * record.route_completion:5.1f} %  "
                  f"{record.steps} steps", file=sys.stderr, flush=True)
    assert env.world is not None  # after the episodes' reset()
    return Chunk(label, start, stop, chunk_seed, records, sessions,
                 module.average if adaptive else None, env.world.dt)


def summarise_chunks(chunks: list[Chunk]) -> dict[str, Any]:
    """One scenario's summary from its chunks (any order; together they must cover the
    episodes ``0 .. n - 1`` once): :func:`arl_planner.rl.metrics.summarise` of the records in
    map order, the per-episode records, and the adaptive statistics."""
    chunks = sorted(chunks, key=lambda c: c.start)
    expected = 0
    for chunk in chunks:
        if chunk.start != expected:
            raise ValueError(f"chunks of {chunk.scenario} cover episodes up to {expected}, then "
                             f"start at {chunk.start}")
        expected = chunk.stop
    records = [r for chunk in chunks for r in chunk.records]
    summary = summarise(records, dt=chunks[0].dt)
    # Per episode, for comparisons paired on the maps (McNemar's test, bootstraps over maps).
    summary["records"] = [{"map_seed": r.map_seed, "outcome": r.outcome,
                           "reward": round(r.reward, 3), "steps": r.steps,
                           "route_completion": round(r.route_completion, 4)} for r in records]
    if chunks[0].final_average is not None:  # adaptive
        sessions = [s for chunk in chunks for s in chunk.sessions]
        summary["adaptive"] = {"sessions": len(sessions),
                               "updates": sum(s["updates"] for s in sessions if s["trained"]),
                               "final_average": chunks[-1].final_average, "log": sessions}
        if len(chunks) > 1:  # each chunk adapted on its own, from the checkpoint
            summary["adaptive"]["chunks"] = [
                {"start": c.start, "stop": c.stop, "seed": c.seed,
                 "final_average": c.final_average} for c in chunks]
    return summary


def _run_scenario(driver: Driver, scenario: str, episodes: int, *, seed: int,
                  progress: bool) -> dict[str, Any]:
    return summarise_chunks([run_chunk(driver, scenario, 0, episodes, seed=seed,
                                       progress=progress)])


def read_report(path: Path) -> dict[str, Any]:
    """An ``arl eval --json`` report from ``path``.

    Raises:
        ValueError: If the file is not readable JSON, or not a report (no ``scenarios``).
    """
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"evaluation report {path} is not readable JSON: {exc}") from exc
    if not isinstance(report, dict) or not isinstance(report.get("scenarios"), dict):
        raise ValueError(f"evaluation report {path} has no 'scenarios': not an `arl eval` report")
    return report


def deploys_adaptively(policy: str | Path) -> bool:
    """Whether ``policy`` runs with the adaptive module unless told ``--static``: the mode it
    was shipped in (``arl ship``'s ``deployment``), else its model's ``training`` (``adaptive``
    for the paper's M3 and M4)."""
    if isinstance(policy, str) and policy in RULE_DRIVERS:
        return False
    metadata = read_policy_info(resolve_policy(policy), expected_layout_hash=None).metadata
    return metadata.get("deployment", metadata.get("training")) == "adaptive"


def evaluate_here(policy: str | Path, scenarios: list[str], episodes: int, *,
                  adaptive: bool | None = None, seed: int = 0, progress: bool = True,
                  steering_alpha: float = 1.0) -> dict[str, Any]:
    """Evaluate ``policy`` (see :func:`make_driver`, which ``steering_alpha`` goes to) on each
    scenario for ``episodes`` held-out maps in this process, one episode after another, with
    the adaptive module when ``adaptive`` (default: :func:`deploys_adaptively`). On Ray:
    :func:`arl_planner.apps.distributed.evaluate`.

    Returns:
        ``{"policy", "driver", "adaptive", "steering_alpha", "episodes", "seed", "scenarios":
        {name: summary}}``
        where each summary is :func:`arl_planner.rl.metrics.summarise`'s dict (outcome counts and
        rates with 95 % Wilson intervals, mean episode length in steps, ...), plus adaptive
        statistics.

    Raises:
        ValueError: If ``episodes`` is not positive, ``adaptive`` is asked of a rule-based
            driver, or ``steering_alpha`` is not in (0, 1].
    """
    if episodes <= 0:
        raise ValueError(f"episodes is {episodes}, expected a positive number")
    if adaptive is None:
        adaptive = deploys_adaptively(policy)
    # Refuses a bad policy or alpha before any episode.
    driver = make_driver(policy, adaptive=adaptive, steering_alpha=steering_alpha)
    name, results = driver.name, {}
    for i, scenario in enumerate(scenarios):
        if i:  # each scenario starts again from the checkpoint
            driver = make_driver(policy, adaptive=adaptive, steering_alpha=steering_alpha)
        results[scenario] = _run_scenario(driver, scenario, episodes, seed=seed,
                                          progress=progress)
    return make_report(policy, name, adaptive, episodes, seed, results, steering_alpha)


def make_report(policy: str | Path, driver: str, adaptive: bool, episodes: int, seed: int,
                scenarios: dict[str, Any], steering_alpha: float = 1.0) -> dict[str, Any]:
    """An evaluation report (see :func:`evaluate`) from its per-scenario summaries."""
    return {"policy": str(policy), "driver": driver, "adaptive": adaptive,
            "steering_alpha": steering_alpha, "episodes": episodes, "seed": seed,
            "scenarios": scenarios}


def format_table(report: dict[str, Any]) -> str:
    """A plain-text table of a report: rates with 95 % intervals, reward, smoothness, length."""
    head = (f"{'scenario':10s} {'success':>17s} {'crash_veh':>17s} {'crash_obj':>17s} "
            f"{'out_of_road':>17s} {'timeout':>17s} {'reward':>8s} {'|dsteer|':>8s} "
            f"{'jerk':>7s} {'km/h':>6s} {'route':>6s} {'steps':>6s}")
    lines = [head, "-" * len(head)]
    for name, s in report["scenarios"].items():
        cells = []
        for outcome in OUTCOMES:
            o = s["outcomes"][outcome]
            cells.append(f"{100 * o['rate']:4.0f}% [{100 * o['ci95'][0]:3.0f},"
                         f"{100 * o['ci95'][1]:3.0f}]")
        lines.append(f"{name:10s} " + " ".join(f"{c:>17s}" for c in cells)
                     + f" {s['reward_mean']:8.1f} {s['steering_delta_mean']:8.3f} "
                     f"{s['steering_jerk_rms']:7.1f} {3.6 * s['speed_mean']:6.1f} "
                     f"{100 * s['route_completion_mean']:5.1f}% {s['steps_mean']:6.0f}")
    return "\n".join(lines)


def plot_report(report: dict[str, Any], path: Path) -> Path:
    """Bar chart of success, collision and out-of-road rates per scenario (the paper's style)."""
    plt = pyplot()

    names = list(report["scenarios"])
    groups = {"success": ["success"], "collision": ["crash_vehicle", "crash_object"],
              "out of road": ["out_of_road"], "timeout": ["timeout"]}
    x = np.arange(len(names))
    width = 0.8 / len(groups)
    fig, ax = plt.subplots(figsize=(max(6, 1.8 * len(names)), 4))
    for j, (label, keys) in enumerate(groups.items()):
        rates = [100 * sum(report["scenarios"][n]["outcomes"][k]["rate"] for k in keys)
                 for n in names]
        bars = ax.bar(x + (j - 1.5) * width, rates, width, label=label)
        ax.bar_label(bars, fmt="%.0f", fontsize=7)
    ax.set_xticks(x, [n.upper() for n in names])
    ax.set_ylabel("% of episodes")
    ax.set_ylim(0, 105)
    mode = "adaptive" if report["adaptive"] else "static"
    ax.set_title(f"{Path(report['policy']).name} ({mode}), {report['episodes']} held-out "
                 "maps per scenario")
    ax.legend(fontsize=8)
    save_figure(fig, path)
    return path
