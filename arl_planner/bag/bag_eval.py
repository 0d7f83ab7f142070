"""Offline evaluation of recorded runs (``arl bag eval``) and learning from them
(``arl train --from-bag``).

A bag is cut into episodes by the ``episode`` field of the bridge's step and outcome reports,
never by arrival order (topics arrive in any order). Metrics go through
:class:`arl_planner.rl.metrics.EpisodeBuilder` and :func:`~arl_planner.rl.metrics.summarise`, the
code ``arl stack`` reports live with, so a bag and its live run give equal numbers. Recorded
frames are rebuilt with :func:`arl_planner.ros.ros_io.frame_from_messages` and
:func:`arl_planner.contract.observation.build_observation`, as the planner node does.
"""

from __future__ import annotations

import bisect
import itertools
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag import BagError, BagScan, decode, iter_messages, open_bag
from arl_planner.bag.plots import pyplot
from arl_planner.contract.observation import ObservationError, build_observation, default_layout
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.rl.metrics import EpisodeBuilder, rolling_success, summarise
from arl_planner.rl.stream import FrameAssembler, Transition, TransitionCollector
from arl_planner.ros import ros_io

METRIC_TOPICS = ("episode_step", "episode_outcome")
PLOT_TOPICS = ("odom", "road_markers")
VERSION_TOPICS = ("planner_status",)
TREND_BLOCKS = 5
"""The run's trend: its success rate in this many consecutive blocks of episodes."""
POLICY_TOPICS = (*FRAME_TOPICS, "cmd")
AGREEMENT_TOLERANCE = 0.1
"""A candidate action agrees with the recorded one when no axis differs by more than this."""


@dataclass
class Recording:
    """The decoded content of a bag that evaluation needs.

    Attributes:
        scan: What the bag scan found (files, types, counts, where it stopped).
        episodes: The step and outcome reports, joined.
        steps: ``(stamp_ns, values)`` of every step report.
        odom: Ego ``(x, y)`` per frame stamp.
        roads: ``(stamp_ns, [polyline (n, 2)])`` of every road message.
        frames: Complete frames by stamp (only when asked for).
        commands: The planner's first ``/arl/cmd`` axes per stamp they answer (when asked for).
        versions: ``(stamp_ns, policy_version)`` of every planner status, in bag order.
        skipped: Topics whose message type is unknown here (their messages are skipped).
    """

    scan: BagScan
    episodes: EpisodeBuilder = field(default_factory=EpisodeBuilder)
    steps: list[tuple[int, dict[str, str]]] = field(default_factory=list)
    odom: dict[int, tuple[float, float]] = field(default_factory=dict)
    roads: list[tuple[int, list[np.ndarray]]] = field(default_factory=list)
    frames: dict[int, ros_io.FrameMessages] = field(default_factory=dict)
    commands: dict[int, np.ndarray] = field(default_factory=dict)
    versions: list[tuple[int, int]] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)


def load_recording(path: Path, *, frames: bool = False) -> Recording:
    """Read a bag; with ``frames``, also the planner's frames and commands.

    Raises:
        BagError: If the bag cannot be read, or lacks topics the evaluation needs (all are
            listed).
    """
    topics = default_topics().topics
    wanted = METRIC_TOPICS + PLOT_TOPICS + VERSION_TOPICS + (POLICY_TOPICS if frames else ())
    key_of = {topics[k].name: k for k in wanted}
    rec = Recording(open_bag(path))
    assembler = FrameAssembler(FRAME_TOPICS, keep=10_000)
    for topic, log_ns, raw in iter_messages(rec.scan):
        key = key_of.get(topic)
        if key is None:
            continue
        msg: Any
        if key in ros_io.WIRE_KEYS and rec.scan.types[topic] == "nav_msgs/msg/Path":
            msg = raw  # ros_io.frame_from_messages reads the bytes without message objects
        else:
            msg = decode(rec.scan.types[topic], raw)
        if msg is None:
            continue
        if key in FRAME_TOPICS and frames:
            try:
                stamp = ros_io.stamp_of(msg)
            except ValueError as exc:
                raise BagError(f"bag {path}: the {topic} message logged at {log_ns} ns is "
                               f"malformed: {exc}") from exc
            parts = assembler.add(key, stamp, msg)
            if parts is not None:
                rec.frames[stamp] = ros_io.FrameMessages(**parts)
        if key == "episode_step":
            stamp, values = ros_io.from_time(msg.header.stamp), ros_io.diagnostic_values(msg)
            rec.steps.append((stamp, values))
            rec.episodes.step(values, stamp)
        elif key == "episode_outcome":
            rec.episodes.outcome(ros_io.diagnostic_values(msg))
        elif key == "odom":
            position = msg.pose.pose.position
            rec.odom[ros_io.from_time(msg.header.stamp)] = (position.x, position.y)
        elif key == "road_markers":
            rec.roads.append((ros_io.from_time(msg.markers[0].header.stamp) if msg.markers
                              else 0, _polylines(msg)))
        elif key == "planner_status":
            version = ros_io.diagnostic_values(msg).get("policy_version", "")
            if version.lstrip("-").isdigit():  # a status without a version says nothing here
                rec.versions.append((ros_io.from_time(msg.header.stamp), int(version)))
        elif key == "cmd":  # the first answer counts, as in the bridge (later: watchdog stops)
            rec.commands.setdefault(ros_io.from_time(msg.header.stamp),
                                    np.array(msg.axes, np.float32))
    for topic, msgtype in rec.scan.types.items():
        try:
            ros_io.message_type(msgtype)
        except ValueError:
            rec.skipped[topic] = msgtype
            warnings.warn(f"topic {topic}: message type {msgtype!r} is unknown here; its "
                          f"{rec.scan.counts[topic]} messages are skipped", stacklevel=2)
    needed = METRIC_TOPICS + (POLICY_TOPICS if frames else ())
    missing = sorted(topics[k].name for k in needed if topics[k].name not in rec.scan.counts
                     or topics[k].name in rec.skipped)
    if missing:
        raise BagError(f"bag {path} lacks the topics {missing}, which "
                       f"{'--policy / --from-bag need' if frames else 'evaluation needs'}; it "
                       f"holds {sorted(rec.scan.counts)}")
    return rec


def _polylines(msg: Any) -> list[np.ndarray]:
    return [np.array([(p.x, p.y) for p in m.points]) for m in msg.markers
            if m.ns.startswith("road_edges") and len(m.points) >= 2]


def episode_stamps(rec: Recording) -> dict[int, list[int]]:
    """Frame stamps of each episode in order: its first frame, then one per step."""
    out: dict[int, list[int]] = {}
    for stamp, values in sorted(rec.steps, key=lambda sv: (int(sv[1]["episode"]),
                                                           int(sv[1]["step"]))):
        stamps = out.setdefault(int(values["episode"]), [])
        if not stamps:
            stamps.append(int(values["previous_stamp_ns"]))
        stamps.append(stamp)
    return out


def episode_versions(rec: Recording) -> dict[int, int | None]:
    """The policy version that drove each finished episode to its end: the latest planner
    status stamped at or before its last frame (None without one)."""
    statuses = sorted(rec.versions)
    stamps = [stamp for stamp, _ in statuses]
    ends = {episode: max(s) for episode, s in episode_stamps(rec).items()}
    out: dict[int, int | None] = {}
    for episode in rec.episodes.finished:
        i = bisect.bisect_right(stamps, ends.get(episode, -1)) - 1
        out[episode] = statuses[i][1] if i >= 0 else None
    return out


def success_trend(outcomes: list[str], blocks: int = TREND_BLOCKS) -> list[dict[str, Any]]:
    edges = np.linspace(0, len(outcomes), min(blocks, len(outcomes)) + 1).round().astype(int)
    return [{"episodes": [int(a), int(b)],
             "success": float(np.mean([o == "success" for o in outcomes[a:b]]))}
            for a, b in itertools.pairwise(edges)]


def version_runs(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for i, episode in enumerate(episodes):
        if not out or out[-1]["version"] != episode["policy_version"]:
            out.append({"version": episode["policy_version"], "first_episode": i,
                        "episodes": 0, "successes": 0})
        out[-1]["episodes"] += 1
        out[-1]["successes"] += episode["outcome"] == "success"
    for run in out:
        run["success"] = run.pop("successes") / run["episodes"]
    return out


def evaluate_bag(path: Path, *, policy: Path | None = None) -> tuple[dict[str, Any], Recording]:
    """Metrics of a recorded run (and, with ``policy``, the candidate's open-loop agreement).

    Returns:
        The report (``summary`` is :func:`~arl_planner.rl.metrics.summarise`'s dict) and the
        decoded recording (for plots).
    """
    start = time.perf_counter()
    rec = load_recording(path, frames=policy is not None)
    records = rec.episodes.records()
    read_s = time.perf_counter() - start
    size = sum(f.stat().st_size for f in rec.scan.files)
    versions = episode_versions(rec)
    report: dict[str, Any] = {
        "bag": str(path), "finalised": rec.scan.finalised, "stopped": rec.scan.stopped,
        "messages": sum(rec.scan.counts.values()), "megabytes": round(size / 1e6, 3),
        "incomplete_episodes": rec.episodes.incomplete, "skipped_unknown_types": rec.skipped,
        "summary": summarise(records, dt=rec.episodes.dt or 0.1),
        "episodes": [{"outcome": r.outcome, "reward": r.reward, "steps": r.steps,
                      "route_completion": r.route_completion, "map_seed": r.map_seed,
                      "policy_version": versions[e]}
                     for e, r in zip(rec.episodes.finished, records, strict=True)],
        "read_s": round(read_s, 3)}
    report["trend"] = success_trend([r.outcome for r in records])
    report["versions"] = version_runs(report["episodes"])
    if policy is not None:
        report["policy"] = open_loop(rec, policy)
    return report, rec


def _observations(rec: Recording, stamps: list[int]) -> tuple[np.ndarray, list[int]]:
    layout = default_layout()
    obs, kept = [], []
    for stamp in stamps:
        try:
            obs.append(build_observation(ros_io.frame_from_messages(rec.frames[stamp]), layout))
        except ObservationError:
            continue  # the planner answered such a frame with the safe stop, not the policy
        kept.append(stamp)
    return np.array(obs, dtype=np.float32).reshape(-1, layout.size), kept


def open_loop(rec: Recording, policy: Path) -> dict[str, Any]:
    """Run a candidate policy on every recorded frame the planner answered; compare actions.

    Returns agreement with the recorded ``/arl/cmd`` (mean |difference| per axis, the fraction
    of frames where every axis is within :data:`AGREEMENT_TOLERANCE`) and the candidate critic's
    Q-estimates of its own and of the recorded actions.
    """
    import torch

    from arl_planner.rl.checkpoint import load_trainable

    agent, info = load_trainable(policy)
    stamps = sorted(set(rec.frames) & set(rec.commands))
    obs, stamps = _observations(rec, stamps)
    if not stamps:
        raise BagError("the bag has no frame answered by a command; nothing to compare")
    recorded = np.stack([rec.commands[s] for s in stamps]).astype(np.float32)
    candidate = np.clip(agent.actor.act(obs), -1.0, 1.0).astype(np.float32)
    with torch.no_grad():
        state = torch.as_tensor(obs, device=agent.device)
        q_own = agent.critic.q1(state, torch.as_tensor(candidate, device=agent.device))
        q_rec = agent.critic.q1(state, torch.as_tensor(recorded, device=agent.device))
    diff = np.abs(candidate - recorded)
    return {"policy": str(policy), "steps_trained": info.steps_trained, "frames": len(stamps),
            "mean_abs_diff": {"steering": float(diff[:, 0].mean()),
                              "throttle": float(diff[:, 1].mean())},
            "agreement": float((diff.max(axis=1) <= AGREEMENT_TOLERANCE).mean()),
            "tolerance": AGREEMENT_TOLERANCE,
            "q_candidate_mean": float(q_own.mean()), "q_recorded_mean": float(q_rec.mean())}


def bag_transitions(rec: Recording) -> list[Transition]:
    """The replay transitions of a recording, joined as the planner joins them live."""
    collector = TransitionCollector(keep=10_000)
    steps = dict(rec.steps)
    stamps = sorted(rec.frames)
    obs, kept = _observations(rec, stamps)
    out = []
    for row, stamp in zip(obs, kept, strict=True):
        items = [collector.observation(stamp, row, rec.frames[stamp].cmd_applied.axes)]
        if stamp in steps:
            try:
                items.append(collector.step(stamp, steps[stamp]))
            except ValueError as exc:  # a bad report loses its transition, not the bag
                warnings.warn(f"skipped the step report at {stamp} ns: {exc}", stacklevel=2)
        out += [item for item in items if item is not None]
    return out


def format_bag_report(report: dict[str, Any]) -> str:
    """A short human-readable summary of :func:`evaluate_bag`'s report."""
    s = report["summary"]
    lines = [f"bag {report['bag']}: {s['episodes']} episodes, {report['messages']} messages, "
             f"{report['megabytes']} MB, read in {report['read_s']} s"]
    if report["stopped"]:
        lines.append(f"  recovered up to the damage: {report['stopped']}")
    if report["incomplete_episodes"]:
        lines.append(f"  episodes without an outcome (cut short): "
                     f"{report['incomplete_episodes']}")
    for outcome, r in s["outcomes"].items():
        lines.append(f"  {outcome:14s} {100 * r['rate']:5.1f} %  (95 % CI "
                     f"{100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f})")
    lines.append(f"  reward {s['reward_mean']:.2f} +- {s['reward_std']:.2f}   route "
                 f"{100 * s['route_completion_mean']:.1f} %   speed {s['speed_mean']:.2f} m/s   "
                 f"|d steering| {s['steering_delta_mean']:.4f}")
    if len(report["trend"]) > 1:
        lines.append("  success by block of episodes: " + " -> ".join(
            f"{100 * b['success']:.0f} % ({b['episodes'][0] + 1}-{b['episodes'][1]})"
            for b in report["trend"]))
    runs = report["versions"]
    if any(v["version"] is not None for v in runs):
        shown = [*runs[:4], None, *runs[-4:]] if len(runs) > 9 else runs
        lines.append("  policy versions: " + ", ".join(
            f"... ({len(runs) - 8} more)" if v is None else
            f"v{v['version']} from episode {v['first_episode'] + 1} ({v['episodes']} "
            f"episodes, {100 * v['success']:.0f} % success)" for v in shown))
    if "policy" in report:
        p = report["policy"]
        lines.append(f"  candidate {p['policy']}: agreement {100 * p['agreement']:.1f} % "
                     f"(within {p['tolerance']}) over {p['frames']} frames, mean |diff| "
                     f"steering {p['mean_abs_diff']['steering']:.3f} throttle "
                     f"{p['mean_abs_diff']['throttle']:.3f}; Q candidate "
                     f"{p['q_candidate_mean']:.2f} vs recorded {p['q_recorded_mean']:.2f}")
    return "\n".join(lines)


def plot_bag(report: dict[str, Any], rec: Recording, out: Path, *,
             max_trajectories: int = 6) -> list[Path]:
    """``episodes.png`` (outcome and reward per episode, steering and speed traces) and
    ``trajectories.png`` (top-down ego paths over the recorded road) in ``out``."""
    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    records = rec.episodes.records()
    colours = {"success": "tab:green", "crash_vehicle": "tab:red", "crash_object": "tab:orange",
               "out_of_road": "tab:purple", "timeout": "tab:gray"}
    fig, axes = plt.subplots(3, 1, figsize=(10, 8))
    for outcome, colour in colours.items():
        idx = [i for i, r in enumerate(records) if r.outcome == outcome]
        axes[0].scatter(idx, [records[i].reward for i in idx], c=colour, label=outcome, s=18)
    axes[0].set(xlabel="episode", ylabel="reward", title=f"{Path(report['bag']).name}: "
                f"outcome per episode")
    axes[0].legend(fontsize=7, ncol=5)
    if records:  # the trend, and where a new policy version took over
        window = max(5, len(records) // 10)
        rolling = axes[0].twinx()
        rolling.plot(100 * rolling_success([r.outcome for r in records], window), c="k", lw=1)
        rolling.set(ylim=(0, 100), ylabel=f"success, last {window} episodes (%)")
        for run in report["versions"][1:]:
            axes[0].axvline(run["first_episode"] - 0.5, c="0.5", ls=":", lw=0.8)
    offset = 0
    for r in records:
        x = offset + np.arange(r.steps)
        axes[1].plot(x, r.steering, lw=0.7, c=colours[r.outcome])
        axes[2].plot(x, r.speed, lw=0.7, c=colours[r.outcome])
        offset += r.steps
    axes[1].set(ylabel="steering [-1, 1]")
    axes[2].set(xlabel="step (episodes one after another)", ylabel="speed [m/s]")
    fig.tight_layout()
    paths = [out / "episodes.png"]
    fig.savefig(paths[0], dpi=100)
    plt.close(fig)

    stamps = episode_stamps(rec)
    by_episode = dict(zip(rec.episodes.finished, records, strict=True))
    shown = [e for e in by_episode if e in stamps][:max_trajectories]
    if shown:
        cols = min(3, len(shown))
        rows = -(-len(shown) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4 * rows), squeeze=False)
        for ax, episode in zip(axes.flat, shown, strict=False):
            first = stamps[episode][0]
            roads = [lines for stamp, lines in rec.roads if stamp <= first]
            for line in roads[-1] if roads else []:
                ax.plot(line[:, 0], line[:, 1], c="0.6", lw=0.8)
            xy = np.array([rec.odom[s] for s in stamps[episode] if s in rec.odom])
            if len(xy):
                ax.plot(xy[:, 0], xy[:, 1], c=colours[by_episode[episode].outcome], lw=1.5)
                ax.plot(*xy[0], "k^", ms=5)
            ax.set_aspect("equal")
            ax.set_title(f"episode {episode}: {by_episode[episode].outcome}", fontsize=9)
        for ax in list(axes.flat)[len(shown):]:
            ax.axis("off")
        fig.tight_layout()
        paths.append(out / "trajectories.png")
        fig.savefig(paths[1], dpi=100)
        plt.close(fig)
    return paths


def train_from_bags(bags: list[Path], init: Path, out: Path, *, updates: int,
                    seed: int = 0) -> dict[str, Any]:
    """Offline batch learning from logged drives: fill a replay buffer with every recorded
    transition of ``bags`` and run ``updates`` TD3 updates, starting from checkpoint ``init``.

    Returns:
        A summary: transitions, the critic loss of the first and of the last update chunk, and
        the checkpoint written to ``out``.

    Raises:
        BagError: If a bag cannot be read or holds no transitions.
        ValueError: If ``updates`` < 1.
    """
    from arl_planner.rl.checkpoint import load_trainable
    from arl_planner.rl.replay_buffer import ReplayBuffer

    if updates < 1:
        raise ValueError(f"updates={updates}, expected >= 1")
    layout = default_layout()
    transitions = [t for bag in bags for t in bag_transitions(load_recording(bag, frames=True))]
    if not transitions:
        raise BagError(f"the bags {[str(b) for b in bags]} hold no complete transition")
    agent, info = load_trainable(init, layout=layout)
    buffer = ReplayBuffer(layout.size, 2, len(transitions), seed=seed)
    for t in transitions:
        buffer.add(t.state, t.action, t.next_state, t.reward, t.done)
    chunk = max(1, updates // 10)
    losses, done = [], 0
    while done < updates:
        n = min(chunk, updates - done)
        losses.append(agent.train(buffer, n)["critic_loss"])
        done += n
    agent.save(out, metadata={"observation_layout_hash": layout.layout_hash,
                              "train_avg_reward": info.train_avg_reward,
                              "steps_trained": info.steps_trained,
                              "offline": {"from_bags": [str(b) for b in bags], "init": str(init),
                                          "transitions": len(transitions), "updates": updates,
                                          "seed": seed}})
    return {"transitions": len(transitions), "updates": updates,
            "critic_loss_first": losses[0], "critic_loss_last": losses[-1], "out": str(out)}
