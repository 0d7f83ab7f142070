"""Learning curves of the fp32 and the bf16 TD3 update on the same run: does the fast path
learn as well? Trains the default recipe on S1 once per precision (same seed, same maps; each
run resumable in its own directory) and plots both in one PNG; prints JSON.

    python bench/precision_curves.py [--steps 100000] [--runs ~/arl-runs/precision]
                                     [--png docs/figures/td3_precision_curves.png]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.apps.experiment import train_model
from arl_planner.apps.model_variants import load_model
from arl_planner.bag.plots import pyplot

PRECISIONS = ("fp32", "bf16")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _plot(runs: dict[str, Path], png: Path, steps: int) -> dict:
    plt = pyplot()

    fig, (train_ax, eval_ax) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    out = {}
    for precision, directory in runs.items():
        episodes = _rows(directory / "progress.csv")
        ends = np.array([int(r["total_steps"]) for r in episodes])
        rewards = np.array([float(r["reward"]) for r in episodes])
        window = max(5, len(rewards) // 40)
        smooth = np.convolve(rewards, np.ones(window) / window, mode="valid")
        train_ax.plot(ends[window - 1:], smooth, label=f"{precision} (mean of {window} episodes)")
        evals = _rows(directory / "evaluations.csv")
        x = [int(r["total_steps"]) for r in evals]
        y = [float(r["avg_reward"]) for r in evals]
        eval_ax.plot(x, y, "o-", label=precision)
        summary = json.loads((directory / "summary.json").read_text())
        out[precision] = {"episodes": len(rewards), "evaluations": dict(zip(x, y, strict=True)),
                          "last_tenth_train_reward": round(float(
                              rewards[ends > 0.9 * ends[-1]].mean()), 1),
                          "wall_s": summary["wall_s"]}
    train_ax.set_title("training episodes (with exploration noise)")
    eval_ax.set_title("evaluation: 10 held-out maps, deterministic")
    for ax in (train_ax, eval_ax):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend()
    train_ax.set_ylabel("episode reward")
    fig.suptitle(f"TD3 update precision, default recipe on S1, {steps} steps, seed 0")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return out


def main() -> None:
    """Train what is missing, plot, print JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--runs", type=Path, default=Path.home() / "arl-runs" / "precision")
    parser.add_argument("--png", type=Path,
                        default=Path("docs") / "figures" / "td3_precision_curves.png")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--plot-only", action="store_true",
                        help="plot the runs already in --runs/{fp32,bf16}, train nothing")
    args = parser.parse_args()
    if args.steps <= 0:
        parser.error(f"--steps must be positive, got {args.steps}")
    runs = {}
    for precision in PRECISIONS:
        model = load_model("default", {"name": f"default_{precision}", "steps": args.steps,
                                       "td3": {"precision": precision}})
        runs[precision] = args.runs / precision
        if not args.plot_only:
            train_model(model, runs[precision], threads=args.threads)
    print(json.dumps({"steps": args.steps, "png": str(args.png),
                      "runs": _plot(runs, args.png, args.steps)}, indent=2))


if __name__ == "__main__":
    main()
