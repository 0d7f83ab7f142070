"""Evaluation on Ray against serial, in one run. Prints JSON.

    python bench/scale.py [--scenarios s1] [--episodes 200] [--policy default] [--chunk N]

One static sweep (``--episodes`` held-out maps of each scenario) four times:

- ``serial``: ``arl eval`` in-process (``--workers 1``, no Ray);
- ``ray_workers_1`` and ``ray_workers_2``: a local Ray of 1 and 2 CPUs, started and stopped
  as ``arl eval --workers N`` does, timed whole (start, sweep, stop) and by part;
- ``two_node_cluster``: the test's ``ray.cluster_utils.Cluster`` (a head and a second node on
  this machine, 1 CPU each), as ``arl eval --ray-address``.

Each Ray run is checked to give the serial records. Ray's overhead: its start-up and stop, the
cost of one task measured with empty tasks on the warm session, and the whole difference to
serial of the one-worker run (its fixed part: start, stop, the worker's start-up and imports);
projected from those parts to a 200-map sweep of the same scenarios, and of ``arl eval``'s
five (at this sweep's seconds per episode). Goals (docs/cluster.md): ``--workers 2`` at least
1.7x serial, the overhead under 5 % of a 200-map sweep. Run it on a quiet machine: other load
takes the second core. The default (s1, 200 maps) takes about ten minutes there.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import torch

from arl_planner.apps import distributed as dist
from arl_planner.apps.distributed import evaluate
from arl_planner.apps.ray_session import ray_session

GOAL_SPEEDUP_2 = 1.7
GOAL_OVERHEAD = 0.05


def _noop() -> int:
    return 0


def _task_overhead(count: int) -> dict:
    """Seconds per empty task on the warm session: submitted together, and one at a time."""
    import ray

    task = ray.remote(_noop).options(num_cpus=1)
    ray.get(task.remote())  # a warm worker
    start = time.perf_counter()
    ray.get([task.remote() for _ in range(count)])
    batch = (time.perf_counter() - start) / count
    start = time.perf_counter()
    for _ in range(min(count, 50)):
        ray.get(task.remote())
    single = (time.perf_counter() - start) / min(count, 50)
    return {"batched_s": round(batch, 5), "round_trip_s": round(single, 5)}


def _ray_run(job: dist.EvalJob, serial: dict, *, workers: int = 1, address: str | None = None,
             chunk: int | None, overhead_tasks: int) -> dict:
    start = time.perf_counter()
    with ray_session(workers, address) as session:
        sweep_start = time.perf_counter()
        # On the session just opened (even for one worker, which arl eval runs serially).
        report = dist.evaluate_sweep([job], address=session.address, chunk=chunk,
                                     progress=False)[0]
        sweep_s = time.perf_counter() - sweep_start
        per_task = _task_overhead(overhead_tasks) if overhead_tasks else None
        stop_start = time.perf_counter()
    stop_s = time.perf_counter() - stop_start
    total_s = time.perf_counter() - start - (stop_start - sweep_start - sweep_s)
    episodes = job.episodes * len(job.scenarios)
    out = {
        "cpus": session.cpus, "tasks": report["distributed"]["tasks"],
        "chunk": report["distributed"]["chunk"],
        "episodes_per_node": sorted(report["distributed"]["episodes_per_node"].values()),
        "start_s": round(session.start_s, 2), "sweep_s": round(sweep_s, 2),
        "stop_s": round(stop_s, 2), "total_s": round(total_s, 2),
        "episodes_per_s": round(episodes / total_s, 3),
        "episodes_per_s_sweep_only": round(episodes / sweep_s, 3),
        "same_records_as_serial": report["scenarios"] == serial["scenarios"],
        # Seconds the tasks spent in their own code (policy load, the episodes), summed.
        "task_s": report["distributed"]["task_seconds"],
        "task_s_per_episode": round(report["distributed"]["task_seconds"] / episodes, 4),
    }
    if per_task is not None:
        out["per_task_overhead"] = per_task
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["s1"])
    parser.add_argument("--episodes", type=int, default=200, help="maps per scenario")
    parser.add_argument("--policy", default="default")
    parser.add_argument("--chunk", type=int, help="maps per task (default: the sweep's own)")
    parser.add_argument("--overhead-tasks", type=int, default=200,
                        help="empty tasks to time a task's overhead")
    parser.add_argument("--no-cluster", action="store_true", help="skip the two-node cluster")
    args = parser.parse_args()
    torch.set_num_threads(1)
    job = dist.EvalJob(args.policy, tuple(args.scenarios), args.episodes, False)
    episodes = args.episodes * len(args.scenarios)
    load_before = os.getloadavg()

    evaluate(args.policy, args.scenarios[:1], 1, adaptive=False, progress=False)  # imports
    start = time.perf_counter()
    serial = evaluate(args.policy, list(args.scenarios), args.episodes, adaptive=False,
                      progress=False)
    serial_s = time.perf_counter() - start
    result: dict = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine(),
                    "load_average_before": [round(x, 2) for x in load_before]},
        "sweep": {"policy": args.policy, "scenarios": args.scenarios,
                  "maps_per_scenario": args.episodes, "episodes": episodes},
        "serial": {"total_s": round(serial_s, 2),
                   "episodes_per_s": round(episodes / serial_s, 3),
                   "s_per_episode": round(serial_s / episodes, 4)},
    }
    for workers in (1, 2):
        run = _ray_run(job, serial, workers=workers, chunk=args.chunk,
                       overhead_tasks=args.overhead_tasks if workers == 1 else 0)
        run["speedup_vs_serial"] = round(serial_s / run["total_s"], 3)
        run["speedup_vs_serial_sweep_only"] = round(serial_s / run["sweep_s"], 3)
        result[f"ray_workers_{workers}"] = run
    if not args.no_cluster:
        from ray.cluster_utils import Cluster

        start = time.perf_counter()
        store = 80 * 2 ** 20
        cluster = Cluster(initialize_head=True, head_node_args={
            "num_cpus": 1, "object_store_memory": store, "include_dashboard": False})
        cluster.add_node(num_cpus=1, object_store_memory=store)
        cluster.wait_for_nodes()
        up_s = time.perf_counter() - start
        try:
            run = _ray_run(job, serial, address=cluster.address, chunk=args.chunk,
                           overhead_tasks=0)
        finally:
            cluster.shutdown()
        run["cluster_up_s"] = round(up_s, 2)
        run["speedup_vs_serial"] = round(serial_s / run["total_s"], 3)
        run["speedup_vs_serial_sweep_only"] = round(serial_s / run["sweep_s"], 3)
        result["two_node_cluster"] = run

    one = result["ray_workers_1"]
    per_task = one["per_task_overhead"]["batched_s"]
    # What the one-worker run cost beyond serial, and its fixed part (start, stop, the worker's
    # own start-up and imports): the rest scales with the number of tasks.
    overhead_s = one["total_s"] - serial_s
    fixed_s = max(0.0, overhead_s - one["tasks"] * per_task)
    def projected_fraction(scenarios: int, maps: int = 200) -> tuple[float, int]:
        # The fixed part, and the per-task part of that sweep's tasks on one worker, over its
        # serial time at this sweep's seconds per episode.
        job = dist.EvalJob(args.policy, tuple(f"s{i}" for i in range(scenarios)), maps, False)
        tasks = scenarios * math.ceil(maps / dist.default_chunk([job], 1))
        return (fixed_s + tasks * per_task) / (serial_s / episodes * maps * scenarios), tasks

    projected, tasks_200 = projected_fraction(len(args.scenarios))
    projected_5, _ = projected_fraction(5)
    result["ray_overhead"] = {
        "start_s": one["start_s"], "stop_s": one["stop_s"], "per_task_s": per_task,
        "measured_s": round(overhead_s, 2),
        # Its parts: the sweep's time outside the tasks' own code (dispatch, the worker's
        # start and imports), and the tasks' episodes against the same ones run serially.
        "outside_tasks_s": round(one["sweep_s"] - one["task_s"], 2),
        "task_s_per_episode_vs_serial": round(one["task_s_per_episode"] * episodes / serial_s, 4),
        "measured_fraction_of_this_sweep": round(overhead_s / serial_s, 4),
        "fixed_s": round(fixed_s, 2),
        "projected_fraction_of_200_map_sweep": round(projected, 4),
        "projected_200_map_tasks": tasks_200,
        "projected_fraction_of_200_map_5_scenario_sweep": round(projected_5, 4),
    }
    result["per_added_core"] = {
        "episodes_per_s_gain": round(result["ray_workers_2"]["episodes_per_s"]
                                     - one["episodes_per_s"], 3),
        "speedup_2_over_1": round(one["total_s"] / result["ray_workers_2"]["total_s"], 3)}
    result["goals"] = {
        "workers_2_speedup": {"goal": GOAL_SPEEDUP_2,
                              "got": result["ray_workers_2"]["speedup_vs_serial"],
                              "met": result["ray_workers_2"]["speedup_vs_serial"]
                              >= GOAL_SPEEDUP_2},
        "overhead_of_200_map_sweep": {"goal": GOAL_OVERHEAD, "got": round(projected, 4),
                                      "met": projected < GOAL_OVERHEAD},
    }
    result["machine"]["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
