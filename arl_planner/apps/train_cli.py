"""``arl train``: train a model variant by its recipe (TD3 or DAgger), or offline from bags.

The heavy imports wait for the command, so that ``arl --help`` stays quick."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> None:
    """Register ``arl train`` on the ``arl`` subparsers ``sub``."""
    train = sub.add_parser("train", help="train a model variant (msg_configs/models)")
    train.add_argument("--model", default="m1", help="m1..m4 or a model YAML path")
    train.add_argument("--steps", type=int, help="environment steps (overrides the model's)")
    train.add_argument("--scenario", help="scenario to train on, or several comma-separated "
                       "(one drawn per episode); overrides the model's")
    train.add_argument("--seed", type=int, help="seed (overrides the model's)")
    train.add_argument("--batch-size", type=int, help="TD3 batch size (overrides the model's)")
    train.add_argument("--out", type=Path, help="run directory (default runs/<model>)")
    train.add_argument("--resume", type=Path, help="checkpoint to start a new run from (fine-"
                       "tuning); a stopped run continues by itself when trained into its "
                       "--out again")
    train.add_argument("--checkpoint-every", type=float, default=300.0, metavar="SECONDS",
                       help="wall seconds between the run's resume states (default 300)")
    train.add_argument("--threads", type=int, help="torch threads")
    train.add_argument("--from-bag", type=Path, nargs="+", metavar="BAG",
                       help="offline: TD3 updates on the recorded transitions of these bags, "
                            "starting from --resume (default: the shipped policy)")
    train.add_argument("--updates", type=int, default=1000, help="with --from-bag: updates")
    train.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    """Train a model variant offline."""
    from arl_planner.apps.model_variants import load_model
    from arl_planner.apps.recipes import train_run

    overrides: dict = {}
    for key in ("steps", "scenario", "seed"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    if "," in overrides.get("scenario", ""):
        overrides["scenario"] = overrides["scenario"].split(",")
    if args.batch_size is not None:
        overrides["td3"] = {"batch_size": args.batch_size}
    if args.from_bag:
        from arl_planner.apps.offline_training import train_from_bags
        from arl_planner.rl.policy import resolve_policy

        init = resolve_policy(str(args.resume) if args.resume else "default")
        out = args.out or Path("runs") / "from_bag"
        print(f"offline TD3 on {len(args.from_bag)} bag(s) from {init}: {args.updates} updates "
              f"-> {out}", file=sys.stderr)
        print(json.dumps(train_from_bags(args.from_bag, init, out, updates=args.updates,
                                         seed=args.seed or 0)))
        return 0
    model = load_model(args.model, overrides)
    out = args.out or Path("runs") / model.name
    if model.recipe == "dagger":
        dagger = model.dagger_config()
        budget = f"{dagger.rounds} DAgger rounds of {dagger.steps_per_round} steps"
    else:
        budget = f"{model.steps} steps"
    print(f"training {model.name} ({model.description}) on {model.scenario}: {budget} -> {out}",
          file=sys.stderr)
    summary = train_run(model, out, resume=args.resume, threads=args.threads,
                          command=["arl", *sys.argv[1:]],
                          checkpoint_every_s=args.checkpoint_every)
    print(json.dumps(summary))
    return 0
