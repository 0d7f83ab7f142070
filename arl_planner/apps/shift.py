"""``arl shift``: does the adaptive module recover when the world changes?

Model 3's recipe is trained on one scenario (S1, light traffic) and then deployed for many
consecutive episodes on another (S2, density 0.4), once with the adaptive module (which keeps
training the policy on what it meets) and once without, on the same maps and traffic, for
several deployment seeds. Everything lands in the runs directory and is reused when it is
already there, so the command resumes where it stopped::

    <runs>/shift/<model>-<train>-seed0/         arl train's run directory (unless --policy)
    <runs>/shift/eval/<deploy>-<mode>-seed<k>.json
    <runs>/shift/results/                       shift.md, shift.json, shift.png
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arl_planner.apps.distributed import evaluate
from arl_planner.apps.experiment import train_model
from arl_planner.apps.reproduce import (
    CHECKPOINT,
    MODES,
    _cached,
    _successes,
    _write_json,
    mcnemar_p,
    run_model,
)
from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.rl.checkpoint import read_policy_info
from arl_planner.rl.metrics import rolling_success
from arl_planner.rl.policy import resolve_policy

SEED_STRIDE = 100_000
"""Deployment seed k resets episode i with seed ``k * SEED_STRIDE + i``: other traffic, the
same maps (map seeds do not depend on the seed)."""


def summarise_shift(reports: dict[str, list[dict]], deploy: str, window: int) -> dict[str, Any]:
    """Success per arm and seed, early against late, and the paired test of the two arms.

    Args:
        reports: mode -> one ``evaluate`` report per deployment seed, in seed order.
    """
    arms: dict[str, Any] = {}
    for mode, per_seed in reports.items():
        outcomes = [[r["outcome"] for r in rep["scenarios"][deploy]["records"]]
                    for rep in per_seed]
        third = max(len(outcomes[0]) // 3, 1)
        arms[mode] = {
            "success": [float(np.mean([o == "success" for o in out])) for out in outcomes],
            "first_third": [float(np.mean([o == "success" for o in out[:third]]))
                            for out in outcomes],
            "last_third": [float(np.mean([o == "success" for o in out[-third:]]))
                           for out in outcomes],
            "rolling": [rolling_success(out, window).round(4).tolist() for out in outcomes],
            "sessions": [rep["scenarios"][deploy].get("adaptive", {}).get("sessions", 0)
                         for rep in per_seed],
        }
    test = None
    if set(MODES) <= set(reports):
        only_static, only_adaptive, p = mcnemar_p(_successes(reports["static"], deploy),
                                                  _successes(reports["adaptive"], deploy))
        test = {"only_static": only_static, "only_adaptive": only_adaptive, "p": p}
    return {"arms": arms, "test": test}


def format_shift(result: dict[str, Any]) -> str:
    """``shift.md``: one row per arm, then the paired test."""
    lines = [f"Policy `{result['policy']}` (trained on {result['train'].upper()}), deployed "
             f"for {result['episodes']} consecutive episodes on {result['deploy'].upper()}, "
             f"{result['seeds']} deployment seeds; success in %, seed by seed.", "",
             "| arm | success | first third | last third | training sessions |",
             "|---|---|---|---|---|"]
    for mode, arm in result["arms"].items():
        def cells(values: list[float]) -> str:
            return " / ".join(f"{100 * v:.1f}" for v in values)
        lines.append(f"| {mode} | {cells(arm['success'])} | {cells(arm['first_third'])} | "
                     f"{cells(arm['last_third'])} | "
                     f"{' / '.join(str(s) for s in arm['sessions'])} |")
    if result["test"]:
        t = result["test"]
        lines += ["", f"Paired on maps and traffic (exact McNemar, all seeds): only static "
                      f"succeeded {t['only_static']}, only adaptive {t['only_adaptive']}, "
                      f"p = {t['p']:.3g}."]
    return "\n".join(lines) + "\n"


def plot_shift(result: dict[str, Any], path: Path) -> Path:
    """Rolling success over the deployment episodes: each seed thin, the mean thick."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    for (mode, arm), colour in zip(result["arms"].items(), ("tab:blue", "tab:orange"),
                                   strict=False):
        rolling = np.array(arm["rolling"]) * 100
        x = np.arange(1, rolling.shape[1] + 1)
        for curve in rolling:
            ax.plot(x, curve, color=colour, alpha=0.3, lw=0.8)
        ax.plot(x, rolling.mean(axis=0), color=colour, lw=2, label=f"{mode} (mean of seeds)")
    ax.set_xlabel(f"deployment episode on {result['deploy'].upper()}")
    ax.set_ylabel(f"success rate, last {result['window']} episodes (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"Trained on {result['train'].upper()}, deployed on "
                 f"{result['deploy'].upper()}")
    save_figure(fig, path)
    return path


def shift_experiment(runs: Path, *, policy: str | Path | None = None, model: str = "m3",
                     recipe: str = "ours", budget: str = "quarter", train: str = "s1",
                     deploy: str = "s2", seeds: int = 2, episodes: int = 300,
                     window: int = 50, threads: int | None = None,
                     log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)) -> dict:
    """Train (unless ``policy`` is given), deploy both arms for every seed, write the results.

    Args:
        policy: A checkpoint to deploy instead of training ``model`` on ``train`` (which is
            then read from its metadata).

    Raises:
        ValueError: for non-positive seeds, episodes or window, or an unknown model, budget
            or recipe.
    """
    if seeds <= 0 or episodes <= 0 or window <= 0:
        raise ValueError(f"seeds, episodes and window must be positive, got {seeds}, "
                         f"{episodes} and {window}")
    if threads:
        torch.set_num_threads(threads)
    root = runs / "shift"
    if policy is None:
        config = replace(run_model(model, 0, budget, recipe), scenario=train)
        out = root / f"{model}-{train}-seed0"
        log(f"train {model} ({recipe} recipe, {budget} budget) on {train}: {config.steps} "
            f"steps -> {out}")
        train_model(config, out, threads=threads,
                    command=["arl", "shift", "--model", model, "--train", train])
        policy = out / CHECKPOINT
    else:  # the scenario it was trained on, as its checkpoint says
        trained_on = read_policy_info(resolve_policy(policy), expected_layout_hash=None)\
            .metadata.get("model", {}).get("scenario")
        train = "+".join(trained_on) if isinstance(trained_on, list) else str(trained_on)
    reports: dict[str, list[dict]] = {}
    for mode in MODES:
        reports[mode] = []
        for k in range(seeds):
            log(f"deploy {mode} seed {k}: {episodes} episodes on {deploy}")
            reports[mode].append(_cached(
                root / "eval" / f"{deploy}-{mode}-seed{k}.json",
                partial(evaluate, policy, [deploy], episodes, adaptive=mode == "adaptive",
                        seed=k * SEED_STRIDE, progress=False)))
    result = {"policy": str(policy), "train": train, "deploy": deploy, "episodes": episodes,
              "seeds": seeds, "window": window, **summarise_shift(reports, deploy, window)}
    results = root / "results"
    _write_json(results / "shift.json", result)
    (results / "shift.md").write_text(format_shift(result))
    plot_shift(result, results / "shift.png")
    log(f"results in {results}")
    return result


