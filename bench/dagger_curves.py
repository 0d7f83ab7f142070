"""DAgger's curves over rounds, several runs on one figure: the student's validation success and
its fit's steering and throttle errors, from each run's ``rounds.csv``; writes a PNG.

    python bench/dagger_curves.py --out docs/figures/dagger_rounds.png NAME=RUN_DIR ...
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_planner.bag.plots import pyplot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    plt = pyplot()
    fig, (ax_val, ax_fit) = plt.subplots(1, 2, figsize=(11, 4))
    for item in args.runs:
        name, _, directory = item.partition("=")
        with (Path(directory) / "rounds.csv").open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        rounds = [int(r["round"]) for r in rows]
        line, = ax_val.plot(rounds, [100 * float(r["validation_success"]) for r in rows], "o-",
                            label=name)
        ax_fit.plot(rounds, [float(r["steering_mse"]) for r in rows], "o-",
                    color=line.get_color(), label=f"{name}: steering")
        ax_fit.plot(rounds, [float(r["throttle_mse"]) for r in rows], "s--",
                    color=line.get_color(), alpha=0.6, label=f"{name}: throttle")
    ax_val.set(xlabel="DAgger round", ylabel="validation success [%] (30 episodes)",
               ylim=(0, 100))
    ax_fit.set(xlabel="DAgger round", ylabel="squared error to the expert's labels")
    for ax in (ax_val, ax_fit):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":
    main()
