"""Evaluation sweeps and training runs on Ray: ``arl eval`` and ``arl reproduce`` with
``--workers N`` (a local Ray of N CPUs, started and stopped by the command) or ``--ray-address
ADDR`` (an existing cluster; ``auto`` honours ``RAY_ADDRESS``). ``--workers 1`` without an
address is the serial, in-process path and never imports Ray.

**Evaluation.** A sweep is a list of :class:`EvalJob` (policy, scenarios, maps, mode, seed). It
is split into Ray tasks of one (policy, scenario, mode, map chunk) each; a task drives its
episodes with :func:`arl_planner.apps.evaluation.run_chunk` and returns their records, and the
driver puts each scenario's chunks back in map order and summarises them. Episode ``i`` always
runs on map ``EVAL_SEED_START + i`` with reset seed ``seed + i``, so a static evaluation gives
the serial records bit for bit, however the maps are chunked. An adaptive evaluation is one
chunk per scenario unless ``chunk`` says otherwise: then each chunk adapts on its own from the
checkpoint, seeded with ``seed + start``, and the result depends on the chunk size (the default,
one chunk, is the serial run).

Policies travel through Ray's object store: the driver reads the checkpoint's files (policy.json
and the weights) once, puts them in the store, and every task unpacks them into a temporary
directory of its worker (once per worker process), so a worker on another machine needs no copy
of ``runs/``. Scenarios travel as loaded configs, the policy's overrides applied. A worker that
dies (killed, out of memory, its node lost) has its task retried by Ray (``max_retries``); an
exception raised by the evaluation itself is not retried and stops the sweep.

**Training.** :func:`train_runs` runs each (model, seed) training run as a Ray task that asks
for the CPUs the run trains with (``threads``, default 1). The run directory must be on storage
that every node sees at the same path (a shared file system): the run continues from its own
``resume/`` state (:mod:`arl_planner.apps.experiment`), so a task retried after its node was
lost goes on from the run's last checkpoint. A task checks that it sees the driver's runs
directory before it trains, and refuses with the reason when it does not.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import math
import os
import shutil
import sys
import tempfile
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arl_planner.apps.evaluation import (
    RULE_DRIVERS,
    Chunk,
    deploys_adaptively,
    evaluate_here,
    make_driver,
    make_report,
    run_chunk,
    summarise_chunks,
)
from arl_planner.apps.experiment import RESUME_DIR
from arl_planner.apps.model_variants import ModelConfig
from arl_planner.apps.ray_session import MAX_RETRIES, Session, is_serial, ray_session
from arl_planner.apps.recipes import train_run
from arl_planner.bag.progress import progress as progress_bar
from arl_planner.rl.checkpoint import OPTIM_FILE, POLICY_FILE
from arl_planner.rl.policy import resolve_policy
from arl_planner.rl.td3 import NETWORK_FILES

MAX_CHUNK = 10
"""The default chunk of a static sweep is at most this many maps: small enough to balance the
load at the end of a sweep, large enough that a task's overhead is a small part of it."""
TASKS_PER_CPU = 8
"""A static sweep's default chunk gives at least this many tasks per CPU of the cluster."""
RUNS_MARKER = ".arl-runs-token"
"""Written by the driver in the runs directory; a training task that cannot read the same token
does not see the driver's storage."""
ACTOR_FILES = (POLICY_FILE, "actor.safetensors")
AGENT_FILES = (POLICY_FILE, *(f"{n}.safetensors" for n in NETWORK_FILES), OPTIM_FILE)


# --- policies through the object store ---------------------------------------------------------

@dataclass(frozen=True)
class PolicyPayload:
    """A policy as it travels to the workers: a rule-based driver's name, or a checkpoint's
    files (policy.json and the weights the mode needs) as bytes."""

    rule: str | None
    files: dict[str, bytes] = field(default_factory=dict)
    digest: str = ""


def pack_policy(policy: str | Path, *, adaptive: bool) -> PolicyPayload:
    """Read the files of ``policy`` that its mode loads: the actor to drive, the whole agent to
    adapt."""
    if isinstance(policy, str) and policy in RULE_DRIVERS:
        return PolicyPayload(policy)
    path = resolve_policy(policy)
    names = AGENT_FILES if adaptive else ACTOR_FILES
    files = {name: (path / name).read_bytes() for name in names if (path / name).is_file()}
    digest = hashlib.sha256()
    for name, data in sorted(files.items()):
        digest.update(name.encode() + b"\0" + len(data).to_bytes(8, "little") + data)
    return PolicyPayload(None, files, digest.hexdigest())


_UNPACKED: dict[str, Path] = {}
"""Payload digest -> its directory in this worker process."""


def unpack_policy(payload: PolicyPayload) -> str | Path:
    """The policy to give :func:`make_driver` on a worker: the rule's name, or a directory of
    the checkpoint's files (written once per process, removed when the process exits)."""
    if payload.rule is not None:
        return payload.rule
    directory = _UNPACKED.get(payload.digest)
    if directory is None:
        directory = Path(tempfile.mkdtemp(prefix="arl-policy-"))
        atexit.register(shutil.rmtree, directory, ignore_errors=True)
        for name, data in payload.files.items():
            (directory / name).write_bytes(data)
        _UNPACKED[payload.digest] = directory
    return directory


# --- evaluation ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class EvalJob:
    """One :func:`evaluate` call of a sweep."""

    policy: str | Path
    scenarios: tuple[str, ...]
    episodes: int
    adaptive: bool
    seed: int = 0
    steering_alpha: float = 1.0


def _eval_task(payload: PolicyPayload, scenario: Any, name: str, start: int, stop: int,
               seed: int, adaptive: bool, threads: int, steering_alpha: float) -> dict[str, Any]:
    """A Ray task: one chunk of maps of one scenario."""
    import ray
    import torch

    began = time.perf_counter()
    torch.set_num_threads(threads)
    driver = make_driver(unpack_policy(payload), adaptive=adaptive,
                         steering_alpha=steering_alpha)
    chunk = run_chunk(driver, scenario, start, stop, seed=seed, name=name)
    return {"chunk": chunk, "node": ray.get_runtime_context().get_node_id(), "pid": os.getpid(),
            "seconds": time.perf_counter() - began}


def default_chunk(jobs: Sequence[EvalJob], cpus: int) -> int:
    """Maps per task of a static sweep: at least :data:`TASKS_PER_CPU` tasks per CPU, at most
    :data:`MAX_CHUNK` maps a task."""
    total = sum(job.episodes * len(job.scenarios) for job in jobs)
    return max(1, min(MAX_CHUNK, math.ceil(total / (TASKS_PER_CPU * max(cpus, 1)))))


def _chunks(episodes: int, size: int) -> list[tuple[int, int]]:
    return [(start, min(start + size, episodes)) for start in range(0, episodes, size)]


def evaluate(policy: str | Path, scenarios: list[str], episodes: int, *,
             adaptive: bool | None = None, seed: int = 0, progress: bool = True,
             workers: int = 1, ray_address: str | None = None, chunk: int | None = None,
             threads: int | None = None, steering_alpha: float = 1.0) -> dict[str, Any]:
    """Evaluate ``policy`` on each scenario for ``episodes`` held-out maps: in this process
    (``workers`` 1 and no ``ray_address``: :func:`evaluate_here`, Ray is not imported), or on
    a local Ray of ``workers`` CPUs started and stopped here, or the cluster at ``ray_address``
    (``"auto"``: ``RAY_ADDRESS``, else a cluster started on this machine), in tasks of
    ``chunk`` maps of one scenario. A static evaluation's records are the serial ones, bit for
    bit. The report is :func:`evaluate_here`'s, plus ``"distributed"`` on Ray (tasks, chunk
    size, work per node).

    Raises:
        ValueError: As :func:`evaluate_here`, and for a bad worker count or address.
    """
    if episodes <= 0:
        raise ValueError(f"episodes is {episodes}, expected a positive number")
    if is_serial(workers, ray_address):
        return evaluate_here(policy, scenarios, episodes, adaptive=adaptive, seed=seed,
                             progress=progress, steering_alpha=steering_alpha)
    if adaptive is None:
        adaptive = deploys_adaptively(policy)
    job = EvalJob(policy, tuple(scenarios), episodes, adaptive, seed, steering_alpha)
    return evaluate_sweep([job], workers=workers, address=ray_address, chunk=chunk,
                          threads=threads, progress=progress)[0]


def evaluate_sweep(jobs: Sequence[EvalJob], *, workers: int = 1, address: str | None = None,
                   chunk: int | None = None, threads: int | None = None, progress: bool = True,
                   on_report: Callable[[int, dict[str, Any]], None] | None = None
                   ) -> list[dict[str, Any]]:
    """Evaluate every job; return their reports (as :func:`evaluate_here` writes them), in
    order.

    Args:
        workers, address: Where: see :func:`ray_session`; ``workers`` 1 and no address is the
            serial path (each job is :func:`evaluate_here` in this process).
        chunk: Maps per task (default: :func:`default_chunk` for static jobs, the whole
            scenario for adaptive ones, whose results depend on it).
        threads: CPUs (and torch threads) of each task (default 1).
        progress: Serial: per-episode lines; on Ray: one progress bar for the whole sweep.
        on_report: Called with (job index, report) as soon as a job's tasks are all done.

    Raises:
        ValueError: for a bad job, worker count, address or chunk; what an episode raised.
    """
    for job in jobs:
        if job.episodes <= 0:
            raise ValueError(f"episodes is {job.episodes}, expected a positive number")
        if not job.scenarios:
            raise ValueError(f"no scenarios to evaluate {job.policy} on")
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk must be a positive number of maps, got {chunk!r}")
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be positive, got {threads}")
    if is_serial(workers, address):
        reports = []
        for index, job in enumerate(jobs):
            report = evaluate_here(job.policy, list(job.scenarios), job.episodes,
                                   adaptive=job.adaptive, seed=job.seed, progress=progress,
                                   steering_alpha=job.steering_alpha)
            if on_report is not None:
                on_report(index, report)
            reports.append(report)
        return reports
    if not jobs:
        return []
    with ray_session(workers, address) as session:
        return _sweep_on_ray(list(jobs), session, chunk, threads or 1, progress, on_report)


def _sweep_on_ray(jobs: list[EvalJob], session: Session, chunk: int | None, threads: int,
                  progress: bool,
                  on_report: Callable[[int, dict[str, Any]], None] | None) -> list[dict[str, Any]]:
    import ray

    from arl_sim_bridge.scenario import load_scenario

    # On the driver: refuse a bad policy or scenario before any task, name the drivers.
    drivers = [make_driver(job.policy, adaptive=job.adaptive, steering_alpha=job.steering_alpha)
               for job in jobs]
    payloads: dict[tuple[str, bool], Any] = {}
    static_size = chunk or default_chunk([j for j in jobs if not j.adaptive], session.cpus)
    task = ray.remote(_eval_task).options(num_cpus=threads, max_retries=MAX_RETRIES,
                                          retry_exceptions=False)
    pending: dict[Any, tuple[int, str]] = {}
    left: Counter[int] = Counter()
    sizes: dict[int, int] = {}
    for index, (job, driver) in enumerate(zip(jobs, drivers, strict=True)):
        key = (str(job.policy), job.adaptive)
        if key not in payloads:
            payloads[key] = ray.put(pack_policy(job.policy, adaptive=job.adaptive))
        size = min(job.episodes, chunk or (job.episodes if job.adaptive else static_size))
        sizes[index] = size
        for scenario in job.scenarios:
            config = load_scenario(scenario, driver.overrides)
            for start, stop in _chunks(job.episodes, size):
                ref = task.remote(payloads[key], config, scenario, start, stop, job.seed,
                                  job.adaptive, threads, job.steering_alpha)
                pending[ref] = (index, scenario)
                left[index] += 1
    tasks = len(pending)
    chunks: dict[int, dict[str, list[Chunk]]] = {i: {s: [] for s in j.scenarios}
                                                 for i, j in enumerate(jobs)}
    nodes: dict[int, Counter[str]] = {i: Counter() for i in range(len(jobs))}
    task_s: Counter[int] = Counter()
    reports: dict[int, dict[str, Any]] = {}
    bar = progress_bar(sum(j.episodes * len(j.scenarios) for j in jobs), unit="episode",
                       desc=f"evaluating on Ray ({tasks} tasks, {session.cpus} CPUs)",
                       disable=not progress, file=sys.stderr)
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index, scenario = pending.pop(ref)
                result = ray.get(ref)
                piece: Chunk = result["chunk"]
                chunks[index][scenario].append(piece)
                nodes[index][result["node"]] += len(piece.records)
                task_s[index] += result["seconds"]
                bar.update(len(piece.records))
                left[index] -= 1
                if left[index] == 0:
                    job = jobs[index]
                    report = make_report(job.policy, drivers[index].name, job.adaptive,
                                         job.episodes, job.seed,
                                         {s: summarise_chunks(chunks[index][s])
                                          for s in job.scenarios}, job.steering_alpha)
                    report["distributed"] = {
                        "ray_address": session.address, "cpus": session.cpus,
                        "chunk": sizes[index], "threads": threads,
                        "tasks": sum(len(_chunks(job.episodes, sizes[index]))
                                     for _ in job.scenarios),
                        "episodes_per_node": dict(nodes[index]),
                        "task_seconds": round(task_s[index], 3)}
                    reports[index] = report
                    if on_report is not None:
                        on_report(index, report)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        bar.close()
    return [reports[i] for i in range(len(jobs))]


# --- training ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrainRun:
    """One training run of a sweep: ``train_run(model, out)``."""

    name: str
    model: ModelConfig
    out: Path
    command: list[str] | None = None


def run_finished(out: Path) -> bool:
    """Whether ``out`` holds a finished run (its summary and no resume state)."""
    return ((out / "summary.json").is_file() and not (out / RESUME_DIR).exists()
            and not (out / f"{RESUME_DIR}.old").exists())


def check_shared_runs(marker: str, token: str, node: str) -> None:
    """Refuse to train on a node that does not read the driver's ``token`` in ``marker``: its
    runs directory is not the driver's, so the run would neither resume nor reach the
    driver."""
    try:
        seen: str | None = Path(marker).read_text()
    except OSError:
        seen = None
    if seen != token:
        raise ValueError(f"node {node} does not see the runs directory {Path(marker).parent} "
                         "of the driver (no matching token in it): put --runs on storage "
                         "that every node mounts at the same path (docs/cluster.md)")


def _train_task(model: ModelConfig, out: str, threads: int, command: list[str] | None,
                checkpoint_every_s: float, marker: str, token: str) -> dict[str, Any]:
    """A Ray task: one training run, continuing from the run's own resume state."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    check_shared_runs(marker, token, node)
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    # The run's progress bar and messages go to its own log, not to the driver's terminal.
    with (directory / "train.log").open("a") as log, contextlib.redirect_stderr(log):
        print(f"--- node {node}, pid {os.getpid()}, {time.strftime('%Y-%m-%d %H:%M:%S')}",
              file=log, flush=True)
        summary = train_run(model, directory, threads=threads, command=command,
                              checkpoint_every_s=checkpoint_every_s)
    return {"summary": summary, "node": node}


def train_runs(runs: Sequence[TrainRun], *, workers: int = 1, address: str | None = None,
               threads: int | None = None, checkpoint_every_s: float = 300.0,
               log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)
               ) -> dict[str, dict[str, Any]]:
    """Train every run (each continues from its resume state, a finished one returns its
    summary); return the summaries by run name.

    Serial: one after another in this process. On Ray: each unfinished run is a task with
    ``threads`` CPUs (default 1), retried from its last checkpoint if its worker or node dies;
    every run directory must be on storage shared by the nodes.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be positive, got {threads}")
    summaries: dict[str, dict[str, Any]] = {}
    serial = is_serial(workers, address)
    todo = []
    for run in runs:
        if serial or run_finished(run.out):
            log(f"train {run.name}: {run.model.steps} steps -> {run.out}")
            summaries[run.name] = train_run(run.model, run.out, threads=threads,
                                              command=run.command,
                                              checkpoint_every_s=checkpoint_every_s)
        else:
            todo.append(run)
    if not todo:
        return {run.name: summaries[run.name] for run in runs}
    import ray

    cpus = threads or 1
    with ray_session(workers, address) as session:
        task = ray.remote(_train_task).options(num_cpus=cpus, max_retries=MAX_RETRIES,
                                               retry_exceptions=False)
        pending: dict[Any, TrainRun] = {}
        tokens: dict[Path, tuple[str, str]] = {}
        for run in todo:
            root = run.out.resolve().parent
            if root not in tokens:
                root.mkdir(parents=True, exist_ok=True)
                token = uuid.uuid4().hex
                (root / RUNS_MARKER).write_text(token)
                tokens[root] = (str(root / RUNS_MARKER), token)
            log(f"train {run.name}: {run.model.steps} steps -> {run.out} (a Ray task, {cpus} "
                f"CPU(s), on a cluster of {session.cpus}; log in {run.out / 'train.log'})")
            ref = task.remote(run.model, str(run.out.resolve()), cpus, run.command,
                              checkpoint_every_s, *tokens[root])
            pending[ref] = run
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    run = pending.pop(ref)
                    result = ray.get(ref)
                    summaries[run.name] = result["summary"]
                    log(f"trained {run.name} on node {result['node'][:12]}: "
                        f"{result['summary'].get('steps_trained')} steps")
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    return {run.name: summaries[run.name] for run in runs}
