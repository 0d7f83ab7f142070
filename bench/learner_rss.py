"""The planner's learner over many online sessions: RSS after each, with and without giving the
freed heap back at a session's end (``release_free_heap``). Prints JSON.

    python bench/learner_rss.py [--sessions 60] [--policy default]

Each arm runs in a fresh process: the shipped policy's learner (as the planner loads it) with
5000 random transitions, then ``--sessions`` sessions of the adapter's request sizes in turn
(10, 30, 1000, 10, 10 updates), the driving actor answering a state every 2 ms beside each, as
the planner's inference does. ``growth_mb`` is the RSS after the last session less that after
the fifth (the first sessions allocate Adam's state and the batches' buffers once).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SIZES = (10, 30, 1000, 10, 10)
"""Updates of the sessions in turn: the adapter's significant, subtle and batch requests."""
MB = 1e6


def _rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) * 1000 / MB
    raise RuntimeError("no VmRSS in /proc/self/status")


def arm(trim: bool, sessions: int, policy: str) -> dict:
    """One arm, in this process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import numpy as np
    import torch

    from arl_planner.rl import online_learner
    from arl_planner.rl.planner_core import load_driving_policy
    from arl_planner.rl.stream import Transition

    torch.set_num_threads(1)
    if not trim:
        online_learner.release_free_heap = lambda: False
    learner = load_driving_policy(policy, capacity=100_000, min_transitions=0).learner
    assert learner is not None, f"policy {policy!r} cannot be trained"
    rng = np.random.default_rng(0)
    dim = learner.agent.state_dim
    for _ in range(5000):
        learner.add(Transition(rng.standard_normal(dim, np.float32),
                               rng.uniform(-1, 1, 2).astype(np.float32),
                               rng.standard_normal(dim, np.float32),
                               float(rng.standard_normal()), False))
    state = torch.zeros(1, dim)
    rss, seconds = [], []
    for i in range(sessions):
        started, why = learner.start(SIZES[i % len(SIZES)])
        assert started, why
        begin = time.perf_counter()
        while learner.training:
            with torch.no_grad():
                learner.actor(state)
            time.sleep(0.002)
        seconds.append(time.perf_counter() - begin)
        rss.append(round(_rss_mb(), 2))
    return {"trim": trim, "rss_mb": rss, "growth_mb": round(rss[-1] - rss[min(4, len(rss) - 1)], 2),
            "rss_mb_last": rss[-1], "session_s_mean": round(sum(seconds) / len(seconds), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=60)
    parser.add_argument("--policy", default="default")
    parser.add_argument("--arm", choices=["trim", "no-trim"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.sessions < 6:
        parser.error(f"--sessions is {args.sessions}, expected at least 6")
    if args.arm:
        print(json.dumps(arm(args.arm == "trim", args.sessions, args.policy)))
        return
    out = {"sessions": args.sessions, "policy": args.policy, "sizes": SIZES}
    for name in ("no-trim", "trim"):
        done = subprocess.run([sys.executable, __file__, "--arm", name, "--sessions",
                               str(args.sessions), "--policy", args.policy],
                              check=True, capture_output=True, text=True)
        out[name] = json.loads(done.stdout.strip().splitlines()[-1])
    out["growth_less_with_trim_mb"] = round(out["no-trim"]["growth_mb"]
                                            - out["trim"]["growth_mb"], 2)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
