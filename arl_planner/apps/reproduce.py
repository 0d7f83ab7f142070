"""``arl reproduce``: the paper's table, end to end and resumable.

Trains every (model, seed) run that is missing or unfinished (each run continues exactly from
its ``resume/`` state, see :mod:`arl_planner.apps.experiment`), evaluates each run's final policy
statically and adaptively on S1-S5 and the two reference drivers once, then writes the tables,
paired tests and figures. Every step keeps its result in the runs directory and is skipped
when it is already there, so the command resumes where it stopped::

    <runs>/<recipe>-<budget>/<model>-seed<k>/     arl train's run directory
    <runs>/<recipe>-<budget>/eval/<model>-seed<k>-<mode>.json
    <runs>/<recipe>-<budget>/eval/<expert|baseline>.json
    <runs>/<recipe>-<budget>/results/             results.md, results.json, *.png

Two recipes: ``paper`` trains each model as ``msg_configs/models/m<k>.yaml`` says (the
authors' hyper-parameters and -50 penalties); ``ours`` gives each model the training changes
of the default policy (``models/default.yaml``: its scenario overrides, evaluation period and
TD3 settings) and keeps what tells the four apart (steps, lateral reward, static or adaptive).

Ablations (``msg_configs/ablations.yaml``) are models too: ``m3-penalty50`` is M3 of our recipe
with one of its changes reverted, trained, evaluated and tabulated as the models are, and paired
with its model in the tests.

With ``--workers N`` or ``--ray-address`` the training runs are Ray tasks and the evaluations one
sweep of Ray tasks (:mod:`arl_planner.apps.distributed`, docs/cluster.md).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal

import numpy as np

from arl_planner.apps.evaluation import MODES, RULE_DRIVERS
from arl_planner.apps.model_variants import ModelConfig, load_model
from arl_planner.bag.plots import pyplot, save_figure
from arl_planner.contract.config import Config, config_dir, field, from_dict, load_yaml, merge

BUDGETS = {"quarter": 4, "full": 1}
"""Budget name -> divisor of each model's steps (the paper's 1e6 and 2e6)."""
MODELS = ("m1", "m2", "m3", "m4")
RECIPES = ("paper", "ours")
OURS_FIELDS = ("scenario_overrides", "eval_freq", "td3")
"""The fields the ``ours`` recipe takes from the default policy's model file."""
SCENARIOS = ("s1", "s2", "s3", "s4", "s5")
CHECKPOINT = "last"
"""The checkpoint of a run that is evaluated: its final policy, as the paper's."""
PAPER_SUCCESS = {  # the paper's reported success rates (%); None where it gives none
    "m1": {"s1": 60, "s2": None, "s3": None, "s4": 80, "s5": 50},
    "m2": {"s1": 70, "s2": None, "s3": None, "s4": None, "s5": None},
    "m3": {"s1": 75, "s2": None, "s3": None, "s4": None, "s5": None},
    "m4": {"s1": 90, "s2": None, "s3": 90, "s4": 95, "s5": 85},
}
PAPER_S1 = {"m1": (25, 15), "m2": (20, 10), "m3": (20, 5), "m4": (10, 0)}
"""The paper's S1 collision and out-of-road rates (%)."""
COMPARISONS = (("m1", "static", "m1", "adaptive"), ("m2", "static", "m2", "adaptive"),
               ("m3", "static", "m3", "adaptive"), ("m4", "static", "m4", "adaptive"),
               ("m1", "static", "m2", "static"), ("m3", "adaptive", "m4", "adaptive"),
               ("m1", "static", "m3", "adaptive"), ("m1", "static", "m4", "adaptive"))
"""Paired comparisons (A, then B): adaptation, training length, the lateral reward, and the
paper's weakest model against its best."""


@dataclass(frozen=True)
class Ablation(Config):
    """One entry of ``msg_configs/ablations.yaml``: a model of our recipe with one change."""

    model: Literal["m1", "m2", "m3", "m4"] = field(doc="the model whose run it changes")
    description: str = field(doc="one line for humans")
    overrides: dict = field(doc="merged into the model's config after the recipe's")


@cache
def ablations() -> dict[str, Ablation]:
    """The ablations of ``msg_configs/ablations.yaml`` by name.

    Raises:
        ConfigError: Naming the entry, the field and the bad value.
    """
    data = load_yaml(config_dir() / "ablations.yaml")
    return {name: from_dict(Ablation, entry, f"ablations.yaml: {name}")
            for name, entry in data.items()}


def check_models(models: Iterable[str]) -> list[str]:
    """``models`` as a list, each one of M1-M4 or an ablation.

    Raises:
        ValueError: Naming the unknown model and the known ones.
    """
    models = list(models)
    known = [*MODELS, *ablations()]
    for model in models:
        if model not in known:
            raise ValueError(f"model {model!r} is unknown, expected one of {known}")
    return models


def run_model(model: str, seed: int, budget: str, recipe: str = "paper") -> ModelConfig:
    """The model config of one run: the model's steps divided by the budget's, this seed,
    with the ``ours`` recipe's training changes when asked, then an ablation's change.

    Raises:
        ValueError: for an unknown budget, recipe or model, or an ablation outside ``ours``.
    """
    if budget not in BUDGETS:
        raise ValueError(f"budget {budget!r} is unknown, expected one of {list(BUDGETS)}")
    if recipe not in RECIPES:
        raise ValueError(f"recipe {recipe!r} is unknown, expected one of {list(RECIPES)}")
    check_models([model])
    ablation = ablations().get(model)
    if ablation is not None and recipe != "ours":
        raise ValueError(f"{model} changes our recipe; run it with recipe 'ours', not {recipe!r}")
    name = model if ablation is None else ablation.model
    base = load_model(name)
    overrides: dict[str, Any] = {"steps": base.steps // BUDGETS[budget], "seed": seed}
    if recipe == "ours":
        default = load_model("default")
        overrides |= {key: getattr(default, key) for key in OURS_FIELDS}
    if ablation is not None:
        overrides = merge(overrides, ablation.overrides) | {
            "name": model, "description": ablation.description}
    return load_model(name, overrides)


def comparisons(models: Iterable[str]) -> list[tuple[str, str, str, str]]:
    """The paired comparisons of the table: :data:`COMPARISONS`, then each ablation against
    its model in each mode."""
    table = ablations()
    return [*COMPARISONS, *((table[m].model, mode, m, mode) for m in models if m in table
                            for mode in MODES)]


def seeds_per_model(seeds: int | dict[str, int], models: Iterable[str]) -> dict[str, int]:
    """Training seeds of each model: one count for all, or a count per model.

    Raises:
        ValueError: for a count below 1 or a model that is not among ``models``.
    """
    models = list(models)
    counts = dict.fromkeys(models, seeds) if isinstance(seeds, int) else dict(seeds)
    unknown = set(counts) - set(models)
    if unknown:
        raise ValueError(f"seeds given for {sorted(unknown)}, which are not among the models "
                         f"{models}")
    for model, count in counts.items():
        if not isinstance(count, int) or count <= 0:
            raise ValueError(f"seeds of {model} must be a positive integer, got {count!r}")
    missing = set(models) - set(counts)
    if missing:
        raise ValueError(f"no seed count for {sorted(missing)}; give one for every model")
    return {m: counts[m] for m in models}


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _cached(path: Path, make: Callable[[], dict]) -> dict:
    if path.is_file():
        return json.loads(path.read_text())
    report = make()
    _write_json(path, report)
    return report


def mcnemar_p(a: Iterable[bool], b: Iterable[bool]) -> tuple[int, int, float]:
    """Exact two-sided McNemar test of paired successes.

    Returns:
        (episodes only A succeeded in, episodes only B succeeded in, p-value).
    """
    pairs = list(zip(a, b, strict=True))
    only_a = sum(x and not y for x, y in pairs)
    only_b = sum(y and not x for x, y in pairs)
    n = only_a + only_b
    if n == 0:
        return 0, 0, 1.0
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1)) / 2 ** n
    return only_a, only_b, min(1.0, 2 * tail)


def compare_reports(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two ``arl eval`` reports paired map by map (``arl compare``): for each scenario both
    hold, and for all of them, the success rates, the maps only A / only B drove, McNemar's p,
    and each one's mean |Δsteering|.

    Raises:
        ValueError: If the reports share no scenario, or a scenario's maps differ.
    """
    common = [s for s in a.get("scenarios", {}) if s in b.get("scenarios", {})]
    if not common:
        raise ValueError(f"the reports share no scenario (A: {sorted(a.get('scenarios', {}))}, "
                         f"B: {sorted(b.get('scenarios', {}))}), expected the same maps")
    rows: dict[str, dict[str, Any]] = {}
    both: tuple[list[bool], list[bool]] = ([], [])
    for scenario in common:
        maps = [sorted(r["map_seed"] for r in report["scenarios"][scenario]["records"])
                for report in (a, b)]
        if maps[0] != maps[1]:
            raise ValueError(f"scenario {scenario}: the reports ran other maps ({len(maps[0])} "
                             f"and {len(maps[1])}, first {maps[0][:1]} and {maps[1][:1]}), "
                             "expected the same maps to pair")
        wins = _successes([a], scenario), _successes([b], scenario)
        both[0].extend(wins[0])
        both[1].extend(wins[1])
        only_a, only_b, p = mcnemar_p(*wins)
        rows[scenario] = {"maps": len(maps[0]), "success_a": float(np.mean(wins[0])),
                          "success_b": float(np.mean(wins[1])), "only_a": only_a,
                          "only_b": only_b, "p": p,
                          "steering_delta_a": a["scenarios"][scenario]["steering_delta_mean"],
                          "steering_delta_b": b["scenarios"][scenario]["steering_delta_mean"]}
    only_a, only_b, p = mcnemar_p(*both)
    return {"a": a.get("driver"), "b": b.get("driver"), "scenarios": rows,
            "all": {"maps": len(both[0]), "only_a": only_a, "only_b": only_b, "p": p}}


def _successes(reports: list[dict], scenario: str) -> list[bool]:
    # Seed by seed, map by map: what the paired tests pair.
    return [r["outcome"] == "success" for report in reports
            for r in sorted(report["scenarios"][scenario]["records"],
                            key=lambda r: r["map_seed"])]


def _rate(report: dict, scenario: str, outcome: str) -> float:
    return report["scenarios"][scenario]["outcomes"][outcome]["rate"]


def _row(reports: list[dict], scenario: str) -> dict[str, Any]:
    """Means over seeds of one model/mode on one scenario, with the seed means' spread."""
    success = [_rate(r, scenario, "success") for r in reports]
    summaries = [r["scenarios"][scenario] for r in reports]

    def mean(key: str) -> float:
        return float(np.mean([s[key] for s in summaries]))

    return {
        "seeds": len(reports), "success": float(np.mean(success)),
        "success_seed_range": [min(success), max(success)],
        "success_ci95": summaries[0]["outcomes"]["success"]["ci95"] if len(reports) == 1
        else None,
        "collision": float(np.mean([_rate(r, scenario, "crash_vehicle")
                                    + _rate(r, scenario, "crash_object") for r in reports])),
        "out_of_road": float(np.mean([_rate(r, scenario, "out_of_road") for r in reports])),
        "timeout": float(np.mean([_rate(r, scenario, "timeout") for r in reports])),
        "steering_delta": mean("steering_delta_mean"), "speed": mean("speed_mean"),
        "route_completion": mean("route_completion_mean"),
    }


def summarise_table(runs: dict[tuple[str, str], list[dict]], references: dict[str, dict],
                    pairs: Iterable[tuple[str, str, str, str]] = COMPARISONS
                    ) -> dict[str, Any]:
    """The table and the paired tests from the evaluation reports.

    Args:
        runs: (model, mode) -> one report per seed, in seed order.
        references: driver name -> report.
        pairs: (model A, mode A, model B, mode B) of each paired test, where both ran.
    """
    rows = {f"{model}/{mode}": {s: _row(reports, s) for s in SCENARIOS}
            for (model, mode), reports in runs.items()}
    rows |= {name: {s: _row([report], s) for s in SCENARIOS}
             for name, report in references.items()}
    tests = []
    for model_a, mode_a, model_b, mode_b in pairs:
        a, b = runs.get((model_a, mode_a)), runs.get((model_b, mode_b))
        if not a or not b:
            continue
        seeds = min(len(a), len(b))
        for scenario in (*SCENARIOS, "all"):
            names = SCENARIOS if scenario == "all" else (scenario,)
            only_a, only_b, p = mcnemar_p(
                [x for s in names for x in _successes(a[:seeds], s)],
                [x for s in names for x in _successes(b[:seeds], s)])
            tests.append({"a": f"{model_a}/{mode_a}", "b": f"{model_b}/{mode_b}",
                          "scenario": scenario, "seeds": seeds, "only_a": only_a,
                          "only_b": only_b, "p": p})
    return {"rows": rows, "tests": tests}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def format_markdown(table: dict[str, Any], budget: str, recipe: str, episodes: int) -> str:
    """``results.md``: the paper's success rates beside ours, the full table, the tests."""
    rows, lines = table["rows"], []
    lines += [f"Recipe: {recipe}. Budget: {budget} (steps ÷ {BUDGETS[budget]}); {episodes} "
              "held-out maps per "
              f"scenario; the final policy of each run (`{CHECKPOINT}/`).", "",
              "## Success rate (%): the paper beside ours", "",
              "| model | mode | " + " | ".join(f"{s.upper()} paper | {s.upper()} ours"
                                               for s in SCENARIOS) + " |",
              "|---|---|" + "---|---|" * len(SCENARIOS)]
    for name, row in rows.items():
        model, _, mode = name.partition("/")
        paper = PAPER_SUCCESS.get(model, {})
        cells = []
        for s in SCENARIOS:
            ours = _pct(row[s]["success"])
            if row[s]["seeds"] > 1:
                low, high = row[s]["success_seed_range"]
                ours += f" ({_pct(low)}-{_pct(high)})"
            reported = paper.get(s)
            cells += ["-" if reported is None else str(reported), ours]
        lines.append(f"| {model} | {mode or 'reference'} | " + " | ".join(cells) + " |")
    lines += ["", "Seed ranges in brackets. The paper reports S1 collision / out-of-road rates "
              "of " + ", ".join(f"{m.upper()} {c} / {o} %" for m, (c, o) in PAPER_S1.items())
              + ".", "", "## All metrics, mean over seeds", "",
              "| driver | scenario | success | collision | out of road | timeout | "
              "mean abs Δsteering | speed m/s | route completion |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, row in rows.items():
        for s in SCENARIOS:
            r = row[s]
            lines.append(f"| {name} | {s} | {_pct(r['success'])} | {_pct(r['collision'])} | "
                         f"{_pct(r['out_of_road'])} | {_pct(r['timeout'])} | "
                         f"{r['steering_delta']:.3f} | {r['speed']:.2f} | "
                         f"{_pct(r['route_completion'])} |")
    lines += ["", "## Paired tests (exact McNemar on success, same maps and seeds)", "",
              "| A | B | scenario | seeds | only A succeeded | only B succeeded | p |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {t['a']} | {t['b']} | {t['scenario']} | {t['seeds']} | {t['only_a']} | "
              f"{t['only_b']} | {t['p']:.3g} |" for t in table["tests"]]
    return "\n".join(lines) + "\n"


def success_interval(row: dict[str, Any]) -> tuple[float, float]:
    """The error bar of one success rate: the seed means' range, or the Wilson interval of a
    single seed."""
    low, high = row["success_seed_range"] if row["seeds"] > 1 else row["success_ci95"]
    return float(low), float(high)


def plot_success(table: dict[str, Any], path: Path) -> Path:
    """Grouped bars of the success rate per scenario, one bar per driver (the paper's style),
    with the range of the seed means as error bars (the 95 % Wilson interval for one seed)."""
    plt = pyplot()

    rows = table["rows"]
    colors = plt.get_cmap("tab20")  # a model's static and adaptive rows: one hue, dark and light
    fig, ax = plt.subplots(figsize=(12, 4.5))
    width = 0.8 / max(len(rows), 1)
    x = np.arange(len(SCENARIOS))
    for i, (name, row) in enumerate(rows.items()):
        values = np.array([row[s]["success"] for s in SCENARIOS])
        bounds = np.array([success_interval(row[s]) for s in SCENARIOS]).T  # (low, high) x S
        ax.bar(x + i * width, 100 * values, width, label=name, color=colors(i % colors.N),
               yerr=100 * np.abs(bounds - values),
               error_kw={"elinewidth": 0.8, "capsize": 1.5})
    ax.set_xticks(x + 0.4 - width / 2, [s.upper() for s in SCENARIOS])
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    save_figure(fig, path)
    return path


def plot_learning_curves(run_dirs: dict[str, Path], path: Path) -> Path:
    """Periodic evaluation reward of every run against its training steps (a run without its
    ``evaluations.csv``, one brought in as a finished checkpoint, is left out)."""
    import csv

    plt = pyplot()

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name, directory in run_dirs.items():
        if not (directory / "evaluations.csv").is_file():
            continue
        with (directory / "evaluations.csv").open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        ax.plot([int(r["total_steps"]) for r in rows], [float(r["avg_reward"]) for r in rows],
                ".-", label=name)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation reward (10 validation maps)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
    return path


def reproduce(runs: Path, *, budget: str = "quarter", recipe: str = "paper",
              seeds: int | dict[str, int] = 2, models: Iterable[str] = MODELS,
              episodes: int = 200, threads: int | None = None, train_only: bool = False,
              workers: int = 1, ray_address: str | None = None, chunk: int | None = None,
              checkpoint_every_s: float = 300.0,
              log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)) -> dict:
    """Train what is missing, evaluate what is missing, write the results; return the table.

    Args:
        seeds: Training seeds per model (0..n-1): one count for all, or a count per model.
        workers, ray_address: Serial here (1, None), or on Ray: a local Ray of ``workers`` CPUs
            or the cluster at ``ray_address`` (see :mod:`arl_planner.apps.distributed`); each
            training run is then a task with ``threads`` CPUs (default 1) and the evaluations
            one sweep of tasks of ``chunk`` maps. ``runs`` must then be on storage every node
            sees.
        checkpoint_every_s: Wall seconds between a training run's resume states.

    Raises:
        ValueError: for an unknown budget, recipe or model, an ablation outside ``ours``, or
            non-positive seeds or episodes.
    """
    from arl_planner.apps.distributed import (
        EvalJob,
        TrainRun,
        evaluate_sweep,
        run_finished,
        train_runs,
    )
    from arl_planner.apps.ray_session import is_serial, ray_session

    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    serial = is_serial(workers, ray_address)
    models = check_models(models)
    counts = seeds_per_model(seeds, models)
    root = runs / f"{recipe}-{budget}"
    command = ["arl", "reproduce", "--budget", budget, "--recipe", recipe]
    training = [TrainRun(f"{model}-seed{seed}", run_model(model, seed, budget, recipe),
                         root / f"{model}-seed{seed}", command)
                for model in models for seed in range(counts[model])]
    run_dirs = {run.name: run.out for run in training}
    jobs: list[tuple[Path, EvalJob]] = []
    if not train_only:
        for model in models:
            for mode in MODES:
                for seed in range(counts[model]):
                    name = f"{model}-seed{seed}"
                    jobs.append((root / "eval" / f"{name}-{mode}.json",
                                 EvalJob(run_dirs[name] / CHECKPOINT, SCENARIOS, episodes,
                                         mode == "adaptive")))
        jobs += [(root / "eval" / f"{driver}.json", EvalJob(driver, SCENARIOS, episodes, False))
                 for driver in RULE_DRIVERS]
    todo = [(path, job) for path, job in jobs if not path.is_file()]
    needs_ray = not serial and (todo or not all(run_finished(r.out) for r in training))
    with ray_session(workers, ray_address) if needs_ray else contextlib.nullcontext():
        train_runs(training, workers=workers, address=ray_address, threads=threads,
                   checkpoint_every_s=checkpoint_every_s, log=log)
        if train_only:
            return {}
        for _, job in todo:
            log(f"evaluate {_job_name(job)} on {episodes} maps per scenario")
        evaluate_sweep([job for _, job in todo], workers=workers, address=ray_address,
                       chunk=chunk, threads=threads, progress=not serial,
                       on_report=lambda index, report: _write_json(todo[index][0], report))
    results = root / "results"
    results.mkdir(parents=True, exist_ok=True)
    reports = {path: json.loads(path.read_text()) for path, _ in jobs}
    table_runs: dict[tuple[str, str], list[dict]] = {}
    references = {}
    for path, job in jobs:
        if str(job.policy) in RULE_DRIVERS:
            references[str(job.policy)] = reports[path]
        else:
            model = Path(job.policy).parent.name.split("-seed")[0]
            table_runs.setdefault((model, MODES[job.adaptive]), []).append(reports[path])
    table = summarise_table(table_runs, references, comparisons(models))
    _write_json(results / "results.json", {"budget": budget, "recipe": recipe,
                                           "episodes": episodes, "seeds": counts, **table})
    (results / "results.md").write_text(format_markdown(table, budget, recipe, episodes))
    plot_success(table, results / "success.png")
    plot_learning_curves(run_dirs, results / "learning_curves.png")
    log(f"results in {results}")
    return table


def _job_name(job: Any) -> str:
    if str(job.policy) in RULE_DRIVERS:
        return f"the {job.policy}"
    return f"{Path(job.policy).parent.name} {MODES[job.adaptive]}"
