"""The ``arl`` command line: one entry point for the stack's jobs."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _demo(args: argparse.Namespace) -> int:
    """Drive one episode, render it to a GIF and print its outcome."""
    import imageio.v2 as imageio

    from arl_planner.baseline import PurePursuitDriver
    from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv

    env = ArlDrivingEnv(args.scenario, render_mode="rgb_array",
                        map_seeds=range(EVAL_SEED_START, EVAL_SEED_START + 200))
    driver = PurePursuitDriver()
    _, info = env.reset(seed=args.seed)
    frames = [env.render()]
    start = time.perf_counter()
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(driver.act(env.last_frame()))
        done = terminated or truncated
        frames.append(env.render())
        if len(frames) % 50 == 0:
            print(f"  step {info['step']:4d}  speed {info['speed'] * 3.6:5.1f} km/h  "
                  f"route {100 * info['route_completion']:5.1f} %", flush=True)
    args.gif.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(args.gif, frames[::2], duration=0.2, loop=0)
    summary = {"scenario": args.scenario, "map_seed": info["map_seed"],
               "driver": "pure-pursuit baseline", "outcome": info["outcome"],
               "steps": info["step"], "reward": round(info["episode_reward"], 2),
               "route_completion": round(info["route_completion"], 3),
               "wall_s": round(time.perf_counter() - start, 1), "gif": str(args.gif)}
    print(json.dumps(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``arl`` subcommand."""
    parser = argparse.ArgumentParser(prog="arl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="drive one episode and render it to a GIF")
    demo.add_argument("--scenario", default="s1", help="scenario name or YAML path")
    demo.add_argument("--seed", type=int, default=0, help="episode seed")
    demo.add_argument("--gif", type=Path, default=Path("out/demo.gif"), help="output GIF")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``arl`` command line."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except (ValueError, RuntimeError) as exc:  # config and input errors: say why, no traceback
        print(f"arl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
