"""``arl seeds``: one recipe over several training seeds, judged as rliable recommends.

Trains every seed of a model that is missing or unfinished (each run resumes exactly), evaluates
each seed's policy statically on the held-out maps of each scenario, and reports per scenario
every seed's figures, the interquartile mean (IQM) over seeds with a 95 % stratified-bootstrap
interval, and the worst seed; a goal holds only if it holds for the worst seed. Every step keeps
its result, so the command resumes where it stopped::

    <runs>/<model>-seed<k>/            the training run
    <runs>/eval/<model>-seed<k>.json   its evaluation report (arl eval --json)
    <runs>/results.json, results.md    the study
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

METRICS = ("success", "collision", "out_of_road", "timeout", "steering_delta_mean",
           "speed_mean")
"""The per-seed figures of each scenario (rates in [0, 1])."""
HIGHER_IS_BETTER = {"success": True, "collision": False, "out_of_road": False,
                    "timeout": False, "steering_delta_mean": False, "speed_mean": True}


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean along ``axis``: the mean of what is left after cutting
    ``int(0.25 n)`` values from each end (rliable's, scipy's ``trim_mean(x, 0.25)``)."""
    ordered = np.sort(np.asarray(values, float), axis=axis)
    n = ordered.shape[axis]
    cut = int(0.25 * n)
    return np.take(ordered, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def stratified_bootstrap(scores: np.ndarray, *, reps: int = 2000, seed: int = 0
                         ) -> tuple[float, float]:
    """95 % interval of the IQM of ``scores`` (seeds, tasks), resampling seeds with replacement
    within each task (rliable's stratified bootstrap)."""
    scores = np.asarray(scores, float)
    n_seeds, n_tasks = scores.shape
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_seeds, (reps, n_seeds, n_tasks))
    resampled = np.take_along_axis(scores[None], picks, axis=1).reshape(reps, -1)
    low, high = np.percentile(iqm(resampled, axis=1), [2.5, 97.5])
    return float(low), float(high)


def seed_figures(report: dict[str, Any], scenario: str) -> dict[str, float]:
    """One seed's :data:`METRICS` on ``scenario`` from its evaluation report."""
    summary = report["scenarios"][scenario]
    rates = {name: summary["outcomes"].get(name, {"rate": 0.0})["rate"]
             for name in ("success", "crash_vehicle", "crash_object", "out_of_road", "timeout")}
    return {"success": rates["success"],
            "collision": rates["crash_vehicle"] + rates["crash_object"],
            "out_of_road": rates["out_of_road"], "timeout": rates["timeout"],
            "steering_delta_mean": summary["steering_delta_mean"],
            "speed_mean": summary["speed_mean"]}


def summarise_seeds(reports: list[dict[str, Any]], scenarios: list[str]) -> dict[str, Any]:
    """Per scenario and metric: every seed's value, the IQM, its interval and the worst seed;
    and the IQM of success over all scenarios with its stratified interval."""
    table: dict[str, Any] = {}
    for scenario in scenarios:
        figures = [seed_figures(report, scenario) for report in reports]
        row: dict[str, Any] = {}
        for metric in METRICS:
            values = np.array([f[metric] for f in figures])
            low, high = stratified_bootstrap(values[:, None])
            worst = values.min() if HIGHER_IS_BETTER[metric] else values.max()
            row[metric] = {"seeds": values.round(4).tolist(),
                           "iqm": round(float(iqm(values)), 4),
                           "ci95": [round(low, 4), round(high, 4)],
                           "worst": round(float(worst), 4)}
        table[scenario] = row
    success = np.array([[seed_figures(r, s)["success"] for s in scenarios] for r in reports])
    low, high = stratified_bootstrap(success)
    return {"seeds": len(reports), "scenarios": table,
            "overall_success": {"iqm": round(float(iqm(success.ravel())), 4),
                                "ci95": [round(low, 4), round(high, 4)],
                                "worst_seed_mean": round(float(success.mean(axis=1).min()), 4)}}


def format_markdown(model: str, study: dict[str, Any], episodes: int) -> str:
    """The study as a markdown table: a row per scenario, IQM [interval] and the worst seed."""
    lines = [f"# {model}: {study['seeds']} seeds, {episodes} held-out maps per scenario", "",
             "| scenario | success IQM [95 %] | worst seed | every seed | collisions IQM "
             "(worst) | mean abs Δsteering IQM (worst) | speed m/s IQM (worst) |",
             "|---|---|---|---|---|---|---|"]
    for scenario, row in study["scenarios"].items():
        s, c, d, v = (row[k] for k in ("success", "collision", "steering_delta_mean",
                                        "speed_mean"))
        lines.append(
            f"| {scenario} | {100 * s['iqm']:.1f} [{100 * s['ci95'][0]:.1f}, "
            f"{100 * s['ci95'][1]:.1f}] | {100 * s['worst']:.1f} | "
            f"{' / '.join(f'{100 * x:.1f}' for x in s['seeds'])} | {100 * c['iqm']:.1f} "
            f"({100 * c['worst']:.1f}) | {d['iqm']:.4f} ({d['worst']:.4f}) | "
            f"{v['iqm']:.2f} ({v['worst']:.2f}) |")
    overall = study["overall_success"]
    lines += ["", f"Success over all scenarios: IQM {100 * overall['iqm']:.1f} % "
              f"[{100 * overall['ci95'][0]:.1f}, {100 * overall['ci95'][1]:.1f}] (stratified "
              f"bootstrap over seeds); worst seed's mean {100 * overall['worst_seed_mean']:.1f} %.",
              ""]
    return "\n".join(lines)


def seed_study(model_name: str, seeds: int, runs: Path, *, scenarios: list[str],
               episodes: int = 200, checkpoint: str = "best", workers: int = 1,
               threads: int | None = None, train_only: bool = False,
               log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)
               ) -> dict[str, Any]:
    """Train seeds ``0 .. seeds - 1`` of ``model_name``, evaluate each, write the study.

    Raises:
        ValueError: For a non-positive seed or episode count, or an unknown checkpoint name.
    """
    from arl_planner.apps.distributed import evaluate
    from arl_planner.apps.model_variants import load_model
    from arl_planner.apps.recipes import train_run

    if seeds <= 0 or episodes <= 0:
        raise ValueError(f"seeds {seeds} and episodes {episodes} must be positive")
    if checkpoint not in ("best", "last"):
        raise ValueError(f"checkpoint {checkpoint!r}: expected 'best' or 'last'")
    name = load_model(model_name).name
    reports = []
    for seed in range(seeds):
        model = load_model(model_name, {"seed": seed})
        out = runs / f"{name}-seed{seed}"
        log(f"train {out.name}")
        train_run(model, out, threads=threads, command=["arl", "seeds", "--model", model_name])
        if train_only:
            continue
        path = runs / "eval" / f"{name}-seed{seed}.json"
        if not path.is_file():
            log(f"evaluate {out.name}/{checkpoint} on {episodes} maps of {scenarios}")
            report = evaluate(out / checkpoint, scenarios, episodes, adaptive=False,
                              progress=False, workers=workers, threads=threads)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(report, indent=1))
        reports.append(json.loads(path.read_text()))
    if train_only:
        return {}
    study = {"model": name, "episodes": episodes, "checkpoint": checkpoint,
             **summarise_seeds(reports, scenarios)}
    (runs / "results.json").write_text(json.dumps(study, indent=2))
    (runs / "results.md").write_text(format_markdown(name, study, episodes))
    log(f"study in {runs / 'results.md'}")
    return study


def add_parser(sub: Any) -> None:
    """Register ``arl seeds`` on the ``arl`` subparsers ``sub``."""
    parser = sub.add_parser("seeds", help="train and evaluate a model over several seeds: "
                            "IQM with a bootstrap interval and the worst seed (resumes)")
    parser.add_argument("--model", default="dagger", help="model name or YAML path")
    parser.add_argument("--seeds", type=int, default=5, help="training seeds 0..N-1")
    parser.add_argument("--scenarios", nargs="+",
                        default=["s1", "s2", "s3", "s4", "s5", "objects"])
    parser.add_argument("--episodes", type=int, default=200, help="held-out maps per scenario")
    parser.add_argument("--checkpoint", choices=["best", "last"], default="best",
                        help="which checkpoint of each run is evaluated (best: by validation)")
    parser.add_argument("--runs", type=Path, default=Path("runs") / "seeds",
                        help="where runs, evaluations and the study go")
    parser.add_argument("--workers", type=int, default=1, help="evaluation workers (Ray)")
    parser.add_argument("--threads", type=int, help="torch threads")
    parser.add_argument("--train-only", action="store_true", help="stop after training")
    parser.set_defaults(func=_main)


def _main(args: Any) -> int:
    study = seed_study(args.model, args.seeds, args.runs, scenarios=args.scenarios,
                       episodes=args.episodes, checkpoint=args.checkpoint, workers=args.workers,
                       threads=args.threads, train_only=args.train_only)
    if study:
        print(json.dumps({s: row["success"]["iqm"] for s, row in study["scenarios"].items()}
                         | {"overall": study["overall_success"]}))
    return 0
