"""The ``arl`` command line: one entry point for the stack's jobs."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

POLICY_HELP = ("checkpoint directory, a shipped policy ('default', 'm1' ... 'm4'), 'baseline' "
               "(pure pursuit on the frames) or 'expert' (the privileged rule-based driver)")


def _demo(args: argparse.Namespace) -> int:
    """Drive one episode, render it to a GIF and print its outcome."""
    import imageio.v2 as imageio

    from arl_planner.apps.evaluation import make_driver
    from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv

    driver = make_driver(args.policy)
    env = ArlDrivingEnv(args.scenario, render_mode="rgb_array", overrides=driver.overrides,
                        map_seeds=range(EVAL_SEED_START, EVAL_SEED_START + 200))
    obs, info = env.reset(seed=args.seed)
    frames: list[Any] = [env.render()]  # rgb arrays (the env renders with rgb_array)
    start = time.perf_counter()
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(driver.act(env, obs))
        done = terminated or truncated
        frames.append(env.render())
        if len(frames) % 50 == 0:
            print(f"  step {info['step']:4d}  speed {info['speed'] * 3.6:5.1f} km/h  "
                  f"route {100 * info['route_completion']:5.1f} %", flush=True)
    args.gif.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(args.gif, frames[::2], duration=0.2, loop=0)
    summary = {"scenario": args.scenario, "map_seed": info["map_seed"],
               "driver": driver.name, "outcome": info["outcome"],
               "steps": info["step"], "reward": round(info["episode_reward"], 2),
               "route_completion": round(info["route_completion"], 3),
               "wall_s": round(time.perf_counter() - start, 1), "gif": str(args.gif)}
    print(json.dumps(summary))
    return 0


def _seed_counts(text: str) -> int | dict[str, int]:
    """``--seeds``: ``N`` or ``m1=2,m2=1,...``."""
    try:
        if "=" not in text:
            return int(text)
        pairs = [item.split("=", 1) for item in text.split(",")]
        return {model.strip(): int(count) for model, count in pairs}
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a seed count: expected N or model=N,... (e.g. m1=2,m2=1)"
        ) from None


def _reproduce(args: argparse.Namespace) -> int:
    """Train, evaluate and tabulate the paper's four models."""
    from arl_planner.apps.reproduce import reproduce

    table = reproduce(args.runs, budget=args.budget, recipe=args.recipe, seeds=args.seeds,
                      models=args.models, episodes=args.episodes, threads=args.threads,
                      train_only=args.train_only, workers=args.workers or 1,
                      ray_address=args.ray_address, chunk=args.chunk,
                      checkpoint_every_s=args.checkpoint_every)
    if table:
        print(json.dumps({name: {s: round(r["success"], 3) for s, r in row.items()}
                          for name, row in table["rows"].items()}))
    return 0


def _shift(args: argparse.Namespace) -> int:
    """Train on one scenario, deploy on another, with and without the adaptive module."""
    from arl_planner.apps.shift import shift_experiment

    result = shift_experiment(args.runs, policy=args.policy, model=args.model,
                              recipe=args.recipe, budget=args.budget, train=args.train,
                              deploy=args.deploy, seeds=args.seeds, episodes=args.episodes,
                              window=args.window, threads=args.threads)
    print(json.dumps({mode: arm["success"] for mode, arm in result["arms"].items()}
                     | {"test": result["test"]}))
    return 0


def _eval(args: argparse.Namespace) -> int:
    """Evaluate a policy on scenarios over held-out maps."""
    from arl_planner.apps.distributed import evaluate
    from arl_planner.apps.evaluation import format_table, plot_report

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    report = evaluate(args.policy, args.scenarios, args.episodes, adaptive=args.adaptive,
                      seed=args.seed, progress=not args.quiet, workers=args.workers or 1,
                      ray_address=args.ray_address, chunk=args.chunk, threads=args.threads,
                      steering_alpha=args.steering_alpha)
    print(format_table(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    if args.plot:
        plot_report(report, args.plot)
    print(json.dumps({name: {"success": s["outcomes"]["success"]["rate"],
                             "reward_mean": round(s["reward_mean"], 2)}
                      for name, s in report["scenarios"].items()}))
    return 0


def _compare(args: argparse.Namespace) -> int:
    """Pair two evaluation reports map by map; print the comparison as JSON."""
    from arl_planner.apps.evaluation import read_report
    from arl_planner.apps.reproduce import compare_reports

    print(json.dumps(compare_reports(read_report(args.a), read_report(args.b)), indent=2))
    return 0


def _stack(args: argparse.Namespace) -> int:
    """Run the bridge, planner and adapter nodes together and summarise the episodes."""
    from arl_planner.apps.evaluation import deploys_adaptively
    from arl_planner.apps.stack import StackOptions, isolated_domain_id, run_stack, split_stacks

    domain = isolated_domain_id() if args.domain_id is None else args.domain_id
    adapter = deploys_adaptively(args.policy) if args.adapter is None else args.adapter
    options = StackOptions(scenario=args.scenario, policy=args.policy, episodes=args.episodes,
                           seed=args.seed, held_out=args.held_out, mode=args.mode,
                           domain_id=domain,
                           with_adapter=adapter, record=not args.no_record,
                           bag_dir=args.bag_dir, **({"run": args.run} if args.run else {}),
                           foxglove=args.foxglove, foxglove_host=args.foxglove_host,
                           namespace=args.namespace, stacks=args.stacks)
    try:
        stacks = split_stacks(options)
    except ValueError as exc:
        print(f"arl stack: {exc}", file=sys.stderr)
        return 2
    for stack in stacks:
        ns = stack.namespace
        where = f"{ns}: " if ns else ""
        also = f" --namespace {ns}" if ns else ""
        print(f"arl stack: {where}{args.scenario}, {args.episodes} episode(s), {args.mode}, "
              f"policy {args.policy}, seed {stack.seed}, ROS_DOMAIN_ID={domain} (arl retrain "
              f"--domain-id {domain}{also}), recording to "
              f"{stack.bag or 'nothing (--no-record)'}", file=sys.stderr, flush=True)
        if stack.foxglove is not None:
            print(f"arl stack: {where}live view for Foxglove on ws://{args.foxglove_host}:"
                  f"{stack.foxglove} (Open connection -> Foxglove WebSocket; layout "
                  "msg_configs/foxglove/arl_stack.json)", file=sys.stderr, flush=True)
    if args.log_dir:
        args.log_dir.mkdir(parents=True, exist_ok=True)
    summary = run_stack(options, log_dir=args.log_dir)
    print(json.dumps(summary))
    complete = all(s["episodes"] == args.episodes
                   for s in summary.get("stacks", {"": summary}).values())
    return 0 if complete or summary["interrupted_by"] else 1


def _bag_eval(args: argparse.Namespace) -> int:
    """Evaluate a recorded run offline (and a candidate policy open-loop on it)."""
    from arl_planner.bag.bag_eval import evaluate_bag
    from arl_planner.bag.bag_report import format_bag_report, plot_bag
    from arl_planner.rl.policy import resolve_policy

    policy = resolve_policy(args.policy) if args.policy else None
    report, recording = evaluate_bag(args.bag, policy=policy)
    if not args.no_plots:
        out = args.plots or Path("out") / "bag_eval" / args.bag.resolve().name
        report["plots"] = [str(p) for p in plot_bag(report, recording, out)]
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_bag_report(report))
        for path in report.get("plots", []):
            print(f"  plot: {path}")
    return 0


def _bag_play(args: argparse.Namespace) -> int:
    """Republish a bag at its recorded timing."""
    import signal

    from arl_planner.bag.bag_play import play_bag

    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda num, _frame: stop.append(num))
    summary = play_bag(args.bag, rate=args.rate, topics=args.topics, domain_id=args.domain_id,
                       namespace=args.namespace, delay=args.delay, should_stop=lambda: bool(stop),
                       echo=lambda text: print(text, file=sys.stderr))
    print(json.dumps(summary))
    return 0


def _size(text: str) -> tuple[int, int]:
    """``--size``: ``WIDTHxHEIGHT`` in pixels."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 800x480") from None
    if not (64 <= width <= 4096 and 64 <= height <= 4096):
        raise argparse.ArgumentTypeError(f"{text!r}: each side must be 64..4096 px")
    return width, height


def _bag_render(args: argparse.Namespace) -> int:
    """Render one recorded episode top-down to an MP4 or GIF."""
    from arl_planner.bag.render import render_episode

    summary = render_episode(args.bag, args.out, episode=args.episode, fps=args.fps,
                             stride=args.stride, size=args.size, progress=not args.quiet)
    print(json.dumps(summary))
    return 0


def _ship(args: argparse.Namespace) -> int:
    """Make a checkpoint one of the shipped policies, in its deployment mode."""
    from arl_planner.apps.ship import ship_policy

    reports = {mode: path for mode, path in (("static", args.eval_static),
                                              ("adaptive", args.eval_adaptive)) if path}
    print(ship_policy(args.checkpoint, args.name, mode=args.mode, reports=reports))
    return 0


def _retrain(args: argparse.Namespace) -> int:
    """Force a training session on the planner and print its result."""
    from arl_planner.apps.stack import retrain

    result = retrain(args.domain_id, updates=args.updates, timeout=args.timeout,
                     session_timeout=args.session_timeout, namespace=args.namespace)
    print(json.dumps(result))
    return 0 if result["success"] else 1


def _positive(text: str) -> int:
    """A positive integer argument."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not positive")
    return value


def _add_ray_arguments(parser: argparse.ArgumentParser, *, training: bool = False) -> None:
    """``--workers``, ``--ray-address`` and ``--chunk`` (docs/cluster.md)."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive, metavar="N",
                       help="run on a local Ray of N CPUs, started and stopped by the command "
                            "(default 1: serial, in this process, without Ray)")
    where.add_argument("--ray-address", metavar="ADDR",
                       help="run on the Ray cluster at ADDR (HOST:PORT, or auto: RAY_ADDRESS, "
                            "else the cluster `ray start` began on this machine)"
                            + ("; training runs need --runs on storage every node sees"
                               if training else ""))
    parser.add_argument("--chunk", type=_positive, metavar="MAPS",
                        help="on Ray: maps per task (default: a static sweep's share, at most "
                             "10; an adaptive evaluation's whole scenario, as serial; a smaller "
                             "chunk adapts each chunk on its own from the checkpoint)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``arl`` subcommand."""
    parser = argparse.ArgumentParser(prog="arl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="drive one episode and render it to a GIF")
    demo.add_argument("--scenario", default="s1", help="scenario name or YAML path")
    demo.add_argument("--seed", type=int, default=0, help="episode seed")
    demo.add_argument("--gif", type=Path, default=Path("out/demo.gif"), help="output GIF")
    demo.add_argument("--policy", default="default", help=POLICY_HELP)
    demo.set_defaults(func=_demo)

    from arl_planner.apps import seed_study, train_cli

    train_cli.add_parser(sub)

    evaluate = sub.add_parser("eval", help="evaluate a policy on held-out maps")
    evaluate.add_argument("--policy", default="default", help=POLICY_HELP)
    evaluate.add_argument("--scenarios", nargs="+", default=["s1", "s2", "s3", "s4", "s5"])
    evaluate.add_argument("--episodes", type=int, default=20, help="episodes per scenario")
    mode = evaluate.add_mutually_exclusive_group()
    mode.add_argument("--adaptive", action="store_true", default=None,
                      help="keep training with the adaptive module while evaluating (TD3 "
                           "checkpoints only; the default for models with training: adaptive)")
    mode.add_argument("--static", dest="adaptive", action="store_false",
                      help="evaluate the checkpoint as it is, even a model trained to adapt")
    evaluate.add_argument("--seed", type=int, default=0, help="base reset seed")
    evaluate.add_argument("--steering-alpha", type=float, default=1.0, metavar="ALPHA",
                          help="filter the steering as the planner's steering_alpha does: each "
                               "step moves ALPHA of the way from the applied steering to the "
                               "driver's, in (0, 1] (default 1: as it drives)")
    evaluate.add_argument("--json", type=Path, help="write the full report as JSON")
    evaluate.add_argument("--plot", type=Path, help="write a bar chart PNG")
    evaluate.add_argument("--threads", type=int, help="torch threads")
    evaluate.add_argument("--quiet", action="store_true", help="no per-episode lines (on Ray: "
                          "no progress bar)")
    _add_ray_arguments(evaluate)
    evaluate.set_defaults(func=_eval)

    compare = sub.add_parser("compare", help="pair two arl eval reports map by map (McNemar)")
    compare.add_argument("a", type=Path, help="report A (arl eval --json)")
    compare.add_argument("b", type=Path, help="report B, of the same maps")
    compare.set_defaults(func=_compare)

    repro = sub.add_parser("reproduce", help="train, evaluate and tabulate the paper's models "
                           "(resumes where it stopped)")
    repro.add_argument("--budget", choices=["quarter", "full"], default="quarter",
                       help="quarter: 250k/500k steps (M1, M3 / M2, M4); full: the paper's "
                            "1e6/2e6")
    repro.add_argument("--recipe", choices=["paper", "ours"], default="paper",
                       help="paper: the authors' recipe; ours: each model with the default "
                            "policy's training changes (models/default.yaml)")
    repro.add_argument("--seeds", type=_seed_counts, default=2,
                       help="training seeds per model: N, or per model as m1=2,m2=1,...")
    repro.add_argument("--models", nargs="+", default=["m1", "m2", "m3", "m4"],
                       help="m1..m4 and ablations of msg_configs/ablations.yaml (m3-penalty50, "
                            "...)")
    repro.add_argument("--episodes", type=int, default=200, help="held-out maps per scenario")
    repro.add_argument("--runs", type=Path, default=Path("runs") / "reproduce",
                       help="where runs, evaluations and results go (default runs/reproduce)")
    repro.add_argument("--threads", type=int, help="torch threads")
    repro.add_argument("--train-only", action="store_true", help="stop after training")
    repro.add_argument("--checkpoint-every", type=float, default=300.0, metavar="SECONDS",
                       help="wall seconds between a training run's resume states (default 300)")
    _add_ray_arguments(repro, training=True)
    repro.set_defaults(func=_reproduce)

    seed_study.add_parser(sub)

    shift = sub.add_parser("shift", help="adaptation under shift: train on one scenario, "
                           "deploy on another with and without the adaptive module")
    shift.add_argument("--policy", help="checkpoint or shipped policy to deploy (default: train "
                       "--model first)")
    shift.add_argument("--model", default="m3", choices=["m1", "m2", "m3", "m4"])
    shift.add_argument("--recipe", choices=["paper", "ours"], default="ours")
    shift.add_argument("--budget", choices=["quarter", "full"], default="quarter")
    shift.add_argument("--train", default="s1", help="scenario trained on")
    shift.add_argument("--deploy", default="s2", help="scenario deployed on")
    shift.add_argument("--seeds", type=int, default=2, help="deployment seeds (traffic)")
    shift.add_argument("--episodes", type=int, default=300, help="consecutive episodes")
    shift.add_argument("--window", type=int, default=50, help="rolling success window")
    shift.add_argument("--runs", type=Path, default=Path("runs") / "reproduce",
                       help="runs directory; results in <runs>/shift/results")
    shift.add_argument("--threads", type=int, help="torch threads")
    shift.set_defaults(func=_shift)

    stack = sub.add_parser("stack", help="run the ROS 2 nodes together (no ros2 launch needed)")
    stack.add_argument("--scenario", default="s1", help="scenario name or YAML path")
    stack.add_argument("--policy", default="default",
                       help="checkpoint directory or a shipped policy ('default', 'm1' ... 'm4')")
    stack.add_argument("--episodes", type=int, default=3, help="episodes, then stop")
    stack.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    stack.add_argument("--held-out", action="store_true",
                       help="drive arl eval's held-out maps in order (episode n: map 100000 + n, "
                            "reset seed seed + n), to compare the stack with arl eval")
    stack.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    stack.add_argument("--domain-id", type=int,
                       help="ROS_DOMAIN_ID (default: an isolated one from the process id)")
    adapter = stack.add_mutually_exclusive_group()
    adapter.add_argument("--adapter", action="store_true", default=None,
                         help="start the adapter, which retrains the planner online (the "
                              "default for a policy deployed adaptively, as M3 and M4)")
    adapter.add_argument("--no-adapter", dest="adapter", action="store_false",
                         help="do not start the adapter (the default for a policy deployed "
                              "static, as M1, M2 and the default policy)")
    stack.add_argument("--log-dir", type=Path, help="write each node's output to <node>.log")
    stack.add_argument("--no-record", action="store_true", help="do not record a bag")
    stack.add_argument("--bag-dir", type=Path, default=Path("bags"), help="where bags go")
    stack.add_argument("--run", help="bag name (default run-<UTC time>); never overwritten")
    stack.add_argument("--foxglove", type=int, nargs="?", const=8765, metavar="PORT",
                       help="serve a live view to Foxglove over its WebSocket protocol on "
                            "localhost:PORT (default 8765)")
    stack.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                       help="bind the live view to HOST instead of localhost (serves the "
                            "stack, unauthenticated, to whoever reaches it)")
    stack.add_argument("--namespace", default="", metavar="NS",
                       help="ROS namespace of the stack (car1: every topic, service and "
                            "parameter under /car1); with --stacks N, their prefix (default car)")
    stack.add_argument("--stacks", type=_positive, default=1, metavar="N",
                       help="run N independent stacks side by side on the domain, in "
                            "namespaces car1..carN (seeds seed..seed+N-1), each with its own "
                            "bag <run>-carI and summary")
    stack.set_defaults(func=_stack)

    bag = sub.add_parser("bag", help="recorded runs: evaluate, replay or render a bag")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    bag_eval = bag_sub.add_parser("eval", help="metrics and plots of a recorded run")
    bag_eval.add_argument("bag", type=Path, help="rosbag2 directory (bags/<run>) or .mcap file")
    bag_eval.add_argument("--policy", help="candidate checkpoint (or shipped policy) to run "
                          "open-loop on the frames")
    bag_eval.add_argument("--json", action="store_true", help="print the full report as JSON")
    bag_eval.add_argument("--plots", type=Path, help="plot directory (default out/bag_eval/<run>)")
    bag_eval.add_argument("--no-plots", action="store_true", help="no PNGs")
    bag_eval.set_defaults(func=_bag_eval)
    bag_play = bag_sub.add_parser("play", help="republish a bag at its recorded timing")
    bag_play.add_argument("bag", type=Path, help="rosbag2 directory (bags/<run>) or .mcap file")
    bag_play.add_argument("--rate", type=float, default=1.0, help="speed factor")
    bag_play.add_argument("--topics", nargs="+", help="only these topics")
    bag_play.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the env's)")
    bag_play.add_argument("--delay", type=float, default=1.0,
                          help="seconds between creating the publishers and the first message")
    bag_play.add_argument("--namespace", metavar="NS",
                          help="play the stack's topics under this namespace (car2: "
                               "/car2/arl/...), whatever namespace they were recorded in; "
                               "default: the names as recorded")
    bag_play.set_defaults(func=_bag_play)
    bag_render = bag_sub.add_parser("render", help="draw one recorded episode top-down to an "
                                    "MP4 or GIF, from the bag alone")
    bag_render.add_argument("bag", type=Path, help="rosbag2 directory (bags/<run>) or .mcap file")
    bag_render.add_argument("--episode", type=int,
                            help="episode number (default: the bag's first finished one)")
    bag_render.add_argument("--out", type=Path, help="file.mp4 or file.gif (default "
                            "out/render/<run>-episode<K>.mp4, .gif without ffmpeg)")
    bag_render.add_argument("--fps", type=float, default=10.0,
                            help="video frames per second (10 with --stride 1: real time)")
    bag_render.add_argument("--stride", type=int, default=1, help="draw every N-th frame")
    bag_render.add_argument("--size", type=_size, default=(800, 480), metavar="WxH",
                            help="frame size in pixels (default 800x480)")
    bag_render.add_argument("--quiet", action="store_true", help="no progress bar")
    bag_render.set_defaults(func=_bag_render)

    retrain = sub.add_parser("retrain", help="force a training session on the planner "
                             "(~/retrain) and wait for its result")
    retrain.add_argument("--domain-id", type=int, required=True, help="the stack's ROS_DOMAIN_ID")
    retrain.add_argument("--updates", type=int,
                         help="TD3 updates of this session (sets the planner's retrain.updates)")
    retrain.add_argument("--timeout", type=float, default=10.0,
                         help="seconds to wait for each service")
    retrain.add_argument("--session-timeout", type=float, default=3600.0,
                         help="seconds to wait for the session's end")
    retrain.add_argument("--namespace", default="", metavar="NS",
                         help="the stack's ROS namespace (arl stack --namespace / --stacks)")
    retrain.set_defaults(func=_retrain)

    ship = sub.add_parser("ship", help="make a trained checkpoint a shipped policy "
                          "(arl_planner/policies/NAME), deployed in the given mode")
    ship.add_argument("checkpoint", type=Path, help="TD3 checkpoint directory")
    ship.add_argument("name", help="shipped name: 'default', 'm1' ... 'm4'")
    ship.add_argument("--mode", choices=("static", "adaptive"), required=True,
                      help="what arl eval runs it as unless told --static / --adaptive")
    ship.add_argument("--eval-static", type=Path, metavar="JSON",
                      help="its static `arl eval --json` report, shipped beside it")
    ship.add_argument("--eval-adaptive", type=Path, metavar="JSON",
                      help="its adaptive `arl eval --json` report, shipped beside it")
    ship.set_defaults(func=_ship)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``arl`` command line."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except (ValueError, RuntimeError, OSError) as exc:  # bad input: say why, no traceback
        print(f"arl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
