"""Soak test of the whole stack (``arl stack``: bridge, planner, adapter, recorder); prints JSON.

Runs ``arl stack`` in realtime mode for ``--realtime-minutes`` (default 30), then again in
lockstep for ``--lockstep-minutes`` (default 10), each phase a run of its own (new processes, a
new bag under ``--out``, or under a temporary directory that is removed at the end), both on one
isolated ``ROS_DOMAIN_ID`` with discovery kept on this machine. A phase ends with SIGINT to
``arl stack``, which stops its nodes as it does for a user's Ctrl-C (the recorder last).

**Sampling.** Every ``--sample-seconds`` (default 5) it reads each node's RSS (``VmRSS`` of
``/proc/<pid>/status``) and its open file descriptors (the entries of ``/proc/<pid>/fd``), and
those of ``arl stack`` itself (its children are found by parent pid and ``-m <module>``).

**Warm-up.** Samples from the first ``--warmup-seconds`` of a phase (default 300 s, at most a
third of the phase) are left out of the fits: imports, DDS discovery, the policy load, torch's
first allocations and the first retrain sessions the adapter asks for (Adam state, autograd
buffers, malloc arenas) make RSS climb once at the start. The planner's first session comes
when the adapter first asks for one, which can be after the warm-up (it needs 256 transitions
and a failure or a drop): its one-time allocations are a step of about 25 MB (``--heap-probe``
shows them native: Python's traced heap stays flat), so the planner's fit starts at the later of
the warm-up and its first session (``policy_version`` 1 in its status; ``first_session_s``).
The per-hour slopes are least-squares fits of the remaining samples (with their standard
error); start/end are the first and last fitted samples; ``rss_mb_per_h_second_half`` fits the
second half of them alone, which tells a plateau (flat there) from a slope. The goal is
judged on the whole window. MB = 10^6 bytes.

**The replay buffer.** The planner's buffer is preallocated with ``np.zeros``, whose pages become
resident only as transitions are written: 4 * (2 * state_dim + action_dim + 2) bytes each (488
for the shipped layout) until it holds ``buffer_capacity`` (100 000 by default: 49 MB). That is
bounded growth by design, not a leak, so the planner's entry also has the slope of its RSS less
those bytes (``rss_less_buffer_mb_per_h``; the buffer's size comes from the planner's latched
``/arl/planner/status``, which this process subscribes to), and the goal is judged on that.

**The bag's chunk index.** An MCAP file ends with a summary that indexes every chunk, so the
recorder's writer (the ``mcap`` library's) holds one index entry per chunk until the bag closes:
growth with the bag's length, by design (a chunk ends each ``flush_period``, 1 s, so that a
``kill -9`` loses at most that). The bytes an entry takes are measured here (``tracemalloc``
around a writer of the bag's own topics), multiplied by the bag's chunks over the phase's
hours, and the recorder's entry also has its slope less that
(``rss_less_chunk_index_mb_per_h``), on which the goal is judged.

**Recording.** After each phase its bag is read (``arl_planner.bag.bag``) and checked against
the bridge's own counters, which its reports carry:

- ``/arl/episode/step``: episodes 0, 1, ... each with steps 1..n (n from the episode's outcome,
  or the last recorded step for the episode the stop cut short);
- every frame a step report names (its stamp and ``previous_stamp_ns``) on each frame topic and
  ``/arl/ego/pose``; in realtime but the run's very first frame, which a realtime bridge steps
  from without publishing it;
- a ``/arl/cmd`` for each of those frames but the last. Lockstep: for every frame the bridge
  stepped from. Realtime: for every frame after the planner's first command, since a realtime
  bridge steps from the start, before the planner listens (``frames_before_first_cmd``);
- an outcome for every episode but a cut-short last one, and as many outcomes as ``arl stack``
  itself reported.

``/clock`` is best effort by the contract, so its losses are reported but do not count.
``all_recorded`` is true when nothing is missing and the bag is finalised and undamaged;
``all_recorded_but_the_last_frame`` forgives the messages of the last frame a step report names
(a bridge stopped by SIGINT does not wait for its subscribers' acknowledgements).

    python bench/soak.py [--realtime-minutes 30] [--lockstep-minutes 10] [--out DIR]
    python bench/soak.py --realtime-minutes 1 --lockstep-minutes 1 --warmup-seconds 20 \\
        --sample-seconds 2        # a smoke run, about 2.5 minutes
    python bench/soak.py --lockstep-minutes 0 --heap-probe --out DIR   # where the planner grows
    python bench/soak.py --realtime-minutes 0 --heap-probe sim_bridge --out DIR

**The heap probe** (``--heap-probe [NODE]``, default ``arl_planner``): that node runs with
``bench/heap_probe`` on its ``PYTHONPATH``, whose ``sitecustomize`` traces its Python
allocations (``tracemalloc``) from the end of the warm-up and writes, every ``--heap-every``
seconds, its RSS, the bytes traced (allocated since and still alive) and the tracebacks holding
most (``<phase>/heap.jsonl``).
The phase's ``heap_probe`` fits both: a traced slope near the RSS slope puts the growth in
Python objects or numpy buffers (and names the lines); a traced slope near 0 puts it in native
allocations (torch, the DDS libraries, the C heap). Tracing slows the node's allocations and
costs memory of its own: its RSS figures are not comparable with a run without the probe.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import struct
import sys
import tempfile
import time
import tracemalloc
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from rclpy.executors import SingleThreadedExecutor

from arl_planner.apps.stack import NODES, RECORDER, Processes, isolated_domain_id, ros_env
from arl_planner.bag.bag import BagError, decode
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.bag_write import BagWriter
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.rl.policy import resolve_policy
from arl_planner.ros import ros_io
from arl_planner.ros.node_main import own_context

MODULES = {module: name for name, module, _ in (RECORDER, *NODES)}
"""Node name of each ``python -m`` module that ``arl stack`` starts."""
STACK = "arl_stack"
EPISODE_LIMIT = 1_000_000  # the bridge's largest: the phase ends by time, not by episodes
MB = 1e6
GOAL_MB_PER_H = 5.0
HEAP_PROBE = Path(__file__).resolve().parent / "heap_probe"


# --- /proc -----------------------------------------------------------------------------------

def children(parent: int) -> dict[str, int]:
    """Node name -> pid of the stack's nodes among ``parent``'s children (Linux ``/proc``)."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) != parent:
                continue
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):  # it exited meanwhile
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "-m" in args[:-1] and args[args.index("-m") + 1] in MODULES:
            found[MODULES[args[args.index("-m") + 1]]] = int(entry)
    return found


def sample(pid: int) -> tuple[int, int] | None:
    """(RSS bytes, open fds) of ``pid``, None once it has exited."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) * 1024
                break
        else:
            return None  # a zombie has no VmRSS
        return rss, len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def fit(t_h: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    """Least-squares slope of ``y`` per hour and its standard error (None with too few)."""
    if len(t_h) < 2 or np.ptp(t_h) == 0:
        return None, None
    dt = t_h - t_h.mean()
    slope = float((dt * (y - y.mean())).sum() / (dt ** 2).sum())
    if len(t_h) < 3:
        return slope, None
    resid = y - y.mean() - slope * dt
    return slope, float(np.sqrt((resid ** 2).sum() / (len(t_h) - 2) / (dt ** 2).sum()))


def _r(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def summarise_samples(rows: list[tuple[float, int, int, int | None]], warmup_s: float,
                      buffer_bytes_each: int | None) -> dict[str, Any]:
    """Fits of ``(t s, rss bytes, fds, buffer transitions)`` samples after ``warmup_s``."""
    kept = [r for r in rows if r[0] >= warmup_s]
    out: dict[str, Any] = {"samples": len(rows), "samples_fitted": len(kept)}
    if not kept:
        return out
    t_h = np.array([r[0] for r in kept]) / 3600.0
    rss = np.array([r[1] for r in kept], dtype=float) / MB
    fds = np.array([r[2] for r in kept], dtype=float)
    rss_slope, rss_err = fit(t_h, rss)
    late = t_h >= (t_h[0] + t_h[-1]) / 2  # a plateau shows as a flat second half
    late_slope, late_err = fit(t_h[late], rss[late])
    fd_slope, fd_err = fit(t_h, fds)
    out.update({"fitted_from_s": round(kept[0][0], 1), "fitted_to_s": round(kept[-1][0], 1),
                "rss_mb_start": _r(rss[0], 2), "rss_mb_end": _r(rss[-1], 2),
                "rss_mb_max": _r(float(rss.max()), 2),
                "rss_mb_per_h": _r(rss_slope), "rss_mb_per_h_stderr": _r(rss_err),
                "rss_mb_per_h_second_half": _r(late_slope),
                "rss_mb_per_h_second_half_stderr": _r(late_err),
                "fd_start": int(fds[0]), "fd_end": int(fds[-1]), "fd_max": int(fds.max()),
                "fd_per_h": _r(fd_slope), "fd_per_h_stderr": _r(fd_err)})
    if buffer_bytes_each is not None:
        known = [r for r in kept if r[3] is not None]
        if known:
            buf = np.array([r[3] for r in known], dtype=float) * buffer_bytes_each / MB
            net, net_err = fit(np.array([r[0] for r in known]) / 3600.0,
                               np.array([r[1] for r in known], dtype=float) / MB - buf)
            out.update({"buffer_mb_start": _r(buf[0], 2), "buffer_mb_end": _r(buf[-1], 2),
                        "rss_less_buffer_mb_per_h": _r(net),
                        "rss_less_buffer_mb_per_h_stderr": _r(net_err)})
    return out


# --- the bag ---------------------------------------------------------------------------------

def _stamp_ns(raw: bytes) -> int:
    """The first field of a CDR message whose type starts with a builtin_interfaces/Time (a
    std_msgs/Header's stamp, or Clock's clock): after the 4-byte encapsulation header, whose
    second byte's low bit says little-endian."""
    sec, nanosec = struct.unpack_from("<iI" if raw[1] & 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def check_bag(bag: Path, mode: str, stack_episodes: int | None) -> dict[str, Any]:
    """Whether the bag holds every message the bridge's reports say was published."""
    topics = default_topics()
    frame_topics = [topics.topics[k].name for k in (*FRAME_TOPICS, "pose")]
    cmd_t, clock_t = topics.cmd.name, topics.clock.name
    stamped = {*frame_topics, clock_t, cmd_t}
    step_t, outcome_t = topics.episode_step.name, topics.episode_outcome.name
    scan = open_bag(bag)
    stamps: dict[str, set[int]] = defaultdict(set)
    steps: dict[int, set[int]] = defaultdict(set)
    referenced: set[int] = set()
    applied: set[int] = set()  # the frames the bridge stepped from
    outcomes: dict[int, int] = {}
    first: tuple[int, int] | None = None
    run_start: int | None = None  # the frame of the run's first step
    for topic, _, raw in iter_messages(scan):
        if topic in stamped:
            stamps[topic].add(_stamp_ns(raw))
        elif topic == step_t:
            values = ros_io.diagnostic_values(decode(scan.types[topic], raw))
            episode, step = int(values["episode"]), int(values["step"])
            first = first or (episode, step)
            steps[episode].add(step)
            previous = int(values["previous_stamp_ns"])
            referenced.update((_stamp_ns(raw), previous))
            applied.add(previous)
            if (episode, step) == (0, 1):
                run_start = previous
        elif topic == outcome_t:
            values = ros_io.diagnostic_values(decode(scan.types[topic], raw))
            outcomes[int(values["episode"])] = int(values["steps"])
    last_frame = max(referenced, default=None)
    if mode == "realtime" and run_start is not None:
        referenced.discard(run_start)  # a realtime bridge steps from it without publishing it
    last_episode = max([*steps, *outcomes], default=-1)
    expected = missing = 0
    for episode in range(last_episode + 1):
        n = outcomes.get(episode, max(steps.get(episode, {0})))
        expected += n
        missing += len(set(range(1, n + 1)) - steps.get(episode, set()))
    at_start = (sum(outcomes.get(e, 0) for e in range(first[0])) + first[1] - 1
                if first else 0)
    no_outcome = [e for e in range(last_episode) if e not in outcomes]
    lost = {t: sorted(referenced - stamps[t]) for t in frame_topics}
    lost_stamps = {x for v in lost.values() for x in v}
    cmds = stamps[cmd_t]
    first_cmd = min(cmds, default=None)
    # Realtime steps from the start, before the planner listens: the frames before its first
    # command were never answered. After it, every frame but the last must have one.
    unanswered = {x for x in referenced - cmds if x != last_frame}
    before_first = {x for x in unanswered if first_cmd is None or x < first_cmd}
    cmd_gaps = len(unanswered - before_first) + (len(before_first) if mode == "lockstep" else 0)
    applied_missing = len(applied - cmds) if mode == "lockstep" else None
    recorded = sum(len(s) for s in steps.values())
    rest_ok = (scan.finalised and not scan.damaged and scan.stopped is None and missing == 0
               and not no_outcome and cmd_gaps == 0 and not applied_missing
               and (stack_episodes is None or stack_episodes == len(outcomes)))
    size = sum(f.stat().st_size for f in scan.files)
    return {"bag": str(bag), "bag_mb": round(size / MB, 1), "finalised": scan.finalised,
            "stopped": scan.stopped, "damaged": [str(d) for d in scan.damaged],
            "counts": dict(sorted(scan.counts.items())),
            "steps": {"recorded": recorded, "expected": expected, "missing": missing,
                      "missing_at_start": at_start,
                      "first_recorded": list(first) if first else None},
            "episodes": {"outcomes_recorded": len(outcomes), "stack_reported": stack_episodes,
                         "ended_without_recorded_outcome": no_outcome[:20]},
            "frames_referenced": len(referenced),
            "frames_missing": {t: len(v) for t, v in lost.items()},
            "frames_missing_stamps_ns": sorted(lost_stamps)[:10],
            "frames_missing_only_the_last": lost_stamps <= {last_frame},
            "clock_missing": len(referenced - stamps[clock_t]),
            "frames_before_first_cmd": len(before_first),
            "frames_without_cmd": cmd_gaps, "applied_cmds_missing": applied_missing,
            "all_recorded": bool(rest_ok and not lost_stamps),
            "all_recorded_but_the_last_frame": bool(rest_ok and lost_stamps <= {last_frame})}


# --- one phase -------------------------------------------------------------------------------

def _stack_summary(log: Path) -> dict[str, Any] | None:
    """The JSON summary ``arl stack`` prints last (None if it printed none)."""
    for line in reversed(log.read_text(errors="replace").splitlines()):
        if line.startswith("{"):
            try:
                value = json.loads(line)
            except ValueError:
                continue
            if isinstance(value, dict) and "exit_codes" in value:
                return value
    return None


def run_phase(mode: str, minutes: float, args: argparse.Namespace, root: Path, domain: int,
              buffer_bytes_each: int) -> dict[str, Any]:
    """One ``arl stack`` run of ``minutes`` in ``mode``, sampled; then its bag checked."""
    run_dir = root / mode
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True)
    env = ros_env(domain)
    if args.heap_probe:
        env.update({"PYTHONPATH": os.pathsep.join(
                        [str(HEAP_PROBE), *filter(None, [env.get("PYTHONPATH")])]),
                    "ARL_HEAP_MATCH": {n: m for m, n in MODULES.items()}[args.heap_probe],
                    "ARL_HEAP_DIR": str(run_dir),
                    "ARL_HEAP_WARMUP": str(min(args.warmup_seconds, minutes * 20.0)),
                    "ARL_HEAP_EVERY": str(args.heap_every)})
    argv = [sys.executable, "-m", "arl_planner.apps.cli", "stack", "--mode", mode,
            "--scenario", args.scenario, "--policy", args.policy, "--seed", str(args.seed),
            "--episodes", str(EPISODE_LIMIT), "--domain-id", str(domain),
            "--log-dir", str(log_dir), "--bag-dir", str(run_dir), "--run", "bag"]
    duration = minutes * 60.0
    warmup = min(args.warmup_seconds, duration / 3)
    context = own_context(domain)
    node = rclpy.create_node("arl_soak", context=context)
    status: dict[str, str] = {}
    spec = default_topics().planner_status
    node.create_subscription(DiagnosticArray, spec.name,
                             lambda m: status.update(ros_io.diagnostic_values(m)),
                             ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    rows: dict[str, list[tuple[float, int, int, int | None]]] = defaultdict(list)
    pids: dict[str, int] = {}
    exited: dict[str, float] = {}
    start = time.monotonic()
    procs = Processes([(STACK, argv)], env, log_dir)
    stack = procs.children[STACK]
    pids[STACK] = stack.pid
    ended_early = False
    first_session: float | None = None
    try:
        next_sample = start
        while (now := time.monotonic()) < start + duration:
            if stack.poll() is not None:
                ended_early = True
                break
            if now >= next_sample:
                next_sample += args.sample_seconds
                if len(pids) < len(MODULES) + 1:
                    pids.update({n: p for n, p in children(stack.pid).items() if n not in pids})
                t = now - start
                buffer = int(status["buffer_size"]) if "buffer_size" in status else None
                if first_session is None and status.get("policy_version", "0") != "0":
                    first_session = t
                for name, pid in pids.items():
                    if name in exited:
                        continue
                    got = sample(pid)
                    if got is None:
                        exited[name] = round(t, 1)
                    else:
                        rows[name].append((t, *got, buffer if name == "arl_planner" else None))
            executor.spin_once(timeout_sec=max(0.0, min(next_sample, start + duration)
                                               - time.monotonic()))
        codes = procs.stop(timeout=90.0, sig=signal.SIGINT)
        wall = time.monotonic() - start
        last_status = dict(status)
    finally:
        if stack.poll() is None:
            procs.stop(timeout=30.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    summary = _stack_summary(log_dir / f"{STACK}.log")
    processes = {}
    for name in (*MODULES.values(), STACK):
        if name not in pids:
            processes[name] = {"found": False}
            continue
        planner = name == "arl_planner"
        processes[name] = {"pid": pids[name], **summarise_samples(
            rows[name], max(warmup, first_session or 0.0) if planner else warmup,
            buffer_bytes_each if planner else None)}
        if planner:
            processes[name]["first_session_s"] = _r(first_session, 1)
        if name in exited:
            processes[name]["exited_at_s"] = exited[name]
    index = _chunk_index(run_dir / "bag", wall / 3600.0)
    recorder = processes.get(MODULES[RECORDER[1]], {})
    if index is not None and recorder.get("rss_mb_per_h") is not None:
        recorder["rss_less_chunk_index_mb_per_h"] = _r(recorder["rss_mb_per_h"]
                                                        - index["mb_per_h"])
    return {"minutes": minutes, "wall_s": round(wall, 1), "warmup_s": round(warmup, 1),
            "ended_early": ended_early, "arl_stack_exit_code": codes[STACK],
            "stack": None if summary is None else {
                k: summary.get(k) for k in ("episodes", "outcomes", "steps_per_s",
                                            "interrupted_by", "exited_early", "exit_codes")},
            "planner_status": {k: last_status.get(k) for k in (
                "policy_version", "updates_done", "buffer_size", "frames", "safe_commands",
                "dropped_messages", "training_state")},
            "processes": processes,
            "recording": _recording(run_dir / "bag", mode,
                                    None if summary is None else summary.get("episodes")),
            "chunk_index": index,
            **({"heap_probe": {"node": args.heap_probe, **heap_summary(run_dir / "heap.jsonl")}}
               if args.heap_probe else {}),
            "logs": str(log_dir)}


def heap_summary(lines: Path, top: int = 10) -> dict[str, Any]:
    """The heap probe's slopes (MB/h of RSS and of traced bytes) and what held most at last."""
    if not lines.is_file():
        return {"lines": 0}
    rows = [json.loads(line) for line in lines.read_text().splitlines()]
    t_h = np.array([r["t_s"] for r in rows]) / 3600.0
    traced, traced_err = fit(t_h, np.array([r["traced_mb"] for r in rows]))
    rss, rss_err = fit(t_h, np.array([r["rss_mb"] for r in rows]))
    return {"lines": len(rows), "span_s": rows[-1]["t_s"],
            "rss_mb_per_h": _r(rss), "rss_mb_per_h_stderr": _r(rss_err),
            "traced_mb_per_h": _r(traced), "traced_mb_per_h_stderr": _r(traced_err),
            "traced_mb_end": rows[-1]["traced_mb"], "top_held_at_end": rows[-1]["top"][:top]}


def _recording(bag: Path, mode: str, stack_episodes: int | None) -> dict[str, Any]:
    try:
        return check_bag(bag, mode, stack_episodes)
    except BagError as exc:  # no bag, or not one: nothing was recorded
        return {"bag": str(bag), "error": str(exc), "all_recorded": False,
                "all_recorded_but_the_last_frame": False}


def chunk_index_bytes(types: dict[str, str], chunks: int = 500) -> float:
    """Bytes the bag writer holds per chunk for its summary, with every topic of ``types``
    (topic -> ``pkg/msg/Type``) in each chunk: measured with ``tracemalloc``."""
    with tempfile.TemporaryDirectory() as tmp:
        writer = BagWriter(Path(tmp) / "bag")
        for topic, msgtype in types.items():
            writer.add_topic(topic, msgtype, [])
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            for k in range(chunks):
                for topic in types:
                    writer.write(topic, k + 1, b"\x00\x01\x00\x00")
                writer.flush()
            held = tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
        writer.close()
    return held / chunks


def _chunk_index(bag: Path, hours: float) -> dict[str, Any] | None:
    """The bag's chunks, the writer's bytes per chunk index and their MB/h over ``hours``."""
    try:
        scan = open_bag(bag)
        chunks = 0
        for file in scan.files:
            with file.open("rb") as stream:
                summary = make_reader(stream).get_summary()
            chunks += len(summary.chunk_indexes) if summary is not None else 0
    except (BagError, OSError, ValueError):
        return None
    each = chunk_index_bytes(scan.listed or scan.types)
    return {"chunks": chunks, "bytes_per_chunk": round(each, 1),
            "mb_per_h": _r(chunks * each / MB / hours)}


def _transition_bytes(policy: str) -> int:
    """Replay-buffer bytes per transition of ``policy``'s layout (float32 state, action,
    next state, reward, not-done)."""
    info = json.loads((resolve_policy(policy) / "policy.json").read_text())
    return 4 * (2 * int(info["state_dim"]) + int(info["action_dim"]) + 2)


def _over_goal(phases: dict[str, dict], goal: float) -> list[str]:
    """``phase/process`` entries whose RSS slope (the planner's net of its buffer, the recorder's
    of its chunk index) is >= goal."""
    over = []
    for phase_name, phase in phases.items():
        for name, entry in phase["processes"].items():
            slope = entry.get("rss_less_buffer_mb_per_h",
                              entry.get("rss_less_chunk_index_mb_per_h", entry.get("rss_mb_per_h")))
            if slope is None or slope >= goal:
                over.append(f"{phase_name}/{name}")
    return over


def main() -> None:
    """Parse arguments, run both phases and print one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realtime-minutes", type=float, default=30.0)
    parser.add_argument("--lockstep-minutes", type=float, default=10.0)
    parser.add_argument("--sample-seconds", type=float, default=5.0)
    parser.add_argument("--warmup-seconds", type=float, default=300.0,
                        help="left out of the fits (at most a third of each phase)")
    parser.add_argument("--scenario", default="s1")
    parser.add_argument("--policy", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain-id", type=int, help="default: 10..99 from this pid")
    parser.add_argument("--goal-mb-per-h", type=float, default=GOAL_MB_PER_H)
    parser.add_argument("--heap-probe", nargs="?", const="arl_planner",
                        choices=sorted(MODULES.values()), metavar="NODE",
                        help="trace this node's Python allocations (default arl_planner; see "
                             "the docstring)")
    parser.add_argument("--heap-every", type=float, default=120.0,
                        help="seconds between the heap probe's records")
    parser.add_argument("--out", type=Path,
                        help="keep the runs (bags, logs) here; default: a temporary "
                        "directory, removed at the end")
    args = parser.parse_args()
    domain = isolated_domain_id() if args.domain_id is None else args.domain_id
    root = args.out or Path(tempfile.mkdtemp(prefix="arl_soak_"))
    root.mkdir(parents=True, exist_ok=True)
    bytes_each = _transition_bytes(args.policy)
    phases: dict[str, dict] = {}
    try:
        for mode, minutes in (("realtime", args.realtime_minutes),
                              ("lockstep", args.lockstep_minutes)):
            if minutes > 0:
                phases[mode] = run_phase(mode, minutes, args, root, domain, bytes_each)
    finally:
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)
    over = _over_goal({p: {"processes": {n: e for n, e in v["processes"].items()
                                         if n != STACK}} for p, v in phases.items()},
                      args.goal_mb_per_h)
    report = {"scenario": args.scenario, "policy": args.policy, "seed": args.seed,
              "domain_id": domain, "cpu": platform.processor() or platform.machine(),
              "cpus": os.cpu_count(), "sample_seconds": args.sample_seconds,
              "replay_bytes_per_transition": bytes_each,
              "goal_rss_mb_per_h": args.goal_mb_per_h, "phases": phases,
              "nodes_over_goal": over, "nodes_within_goal": not over,
              "arl_stack_over_goal": _over_goal(
                  {p: {"processes": {STACK: v["processes"][STACK]}} for p, v in phases.items()},
                  args.goal_mb_per_h),
              "all_recorded": all(p["recording"]["all_recorded"] for p in phases.values()),
              "all_recorded_but_the_last_frame": all(
                  p["recording"]["all_recorded_but_the_last_frame"] for p in phases.values()),
              "out": str(root) if args.out else None}
    if args.out:
        (root / "soak.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
