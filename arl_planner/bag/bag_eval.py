"""Offline evaluation of recorded runs (``arl bag eval``), and the replay transitions a bag
holds (what ``arl train --from-bag`` learns from: ``arl_planner.apps.offline_training``).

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
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag import BagError, decode
from arl_planner.bag.bag_read import BagScan, iter_messages, open_bag
from arl_planner.bag.metadata import RunMetadata
from arl_planner.contract.observation import ObservationError, build_observation, default_layout
from arl_planner.contract.topics import FRAME_TOPICS, RecordedNames, default_topics
from arl_planner.rl.metrics import EpisodeBuilder, summarise
from arl_planner.rl.stream import FrameAssembler, Transition, TransitionCollector
from arl_planner.ros import ros_io
from arl_planner.ros.transforms import TF_QOS, TF_TYPE

METRIC_TOPICS = ("episode_step", "episode_outcome")
PLOT_TOPICS = ("odom", "road_markers")
VERSION_TOPICS = ("planner_status",)
TREND_BLOCKS = 5
"""The run's trend: its success rate in this many consecutive blocks of episodes."""
POLICY_TOPICS = (*FRAME_TOPICS, "cmd")
AGREEMENT_TOLERANCE = 0.1
"""A candidate action agrees with the recorded one when no axis differs by more than this."""


FRAME_WINDOW = 1000
"""Frames, commands and step reports waiting for their partners (they travel on different
topics, so they may arrive out of step) are kept for this many stamps at most: what reading
frames holds, whatever the bag's length."""


@dataclass
class Recording:
    """The decoded content of a bag that evaluation needs (no frames: those stream past, see
    :func:`evaluate_bag` and :func:`bag_transitions`).

    Attributes:
        scan: What the bag scan found (files, types, counts, where it stopped, damage).
        episodes: The step and outcome reports, joined.
        steps: ``(stamp_ns, values)`` of every step report.
        odom: Ego ``(x, y)`` per frame stamp.
        roads: ``(stamp_ns, [polyline (n, 2)])`` of every road message.
        versions: ``(stamp_ns, policy_version)`` of every planner status, in bag order.
        skipped: Topics whose message type is unknown here (their messages are skipped).
        damaged_episodes: Episodes left out of ``episodes`` because some of their step
            reports were in a damaged part of the bag.
    """

    scan: BagScan
    episodes: EpisodeBuilder = field(default_factory=EpisodeBuilder)
    steps: list[tuple[int, dict[str, str]]] = field(default_factory=list)
    odom: dict[int, tuple[float, float]] = field(default_factory=dict)
    roads: list[tuple[int, list[np.ndarray]]] = field(default_factory=list)
    versions: list[tuple[int, int]] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    damaged_episodes: list[int] = field(default_factory=list)


Event = tuple[str, int, Any]
"""What :func:`_read` yields with ``frames``: ``("frame", stamp, FrameMessages)`` once a frame is
complete, ``("cmd", stamp, axes)`` per command and ``("step", stamp, values)`` per step
report, in bag order."""


def _read(rec: Recording, *, frames: bool) -> Iterator[Event]:
    """Read ``rec``'s bag into ``rec``; with ``frames``, also yield the frames, commands and
    step reports as they complete (none is kept here).

    Raises:
        BagError: If the bag cannot be read, or lacks topics the evaluation needs (all are
            listed); at the end, after what was read was yielded.
    """
    path = rec.scan.path
    topics = default_topics().topics
    wanted = METRIC_TOPICS + PLOT_TOPICS + VERSION_TOPICS + (POLICY_TOPICS if frames else ())
    key_of = {topics[k].name: k for k in wanted}
    names = RecordedNames(rec.scan.listed)  # a stack's bag from arl stack --stacks: /car1/...
    assembler = FrameAssembler(FRAME_TOPICS, keep=FRAME_WINDOW)
    outcomes: list[dict[str, str]] = []
    for topic, log_ns, raw in iter_messages(rec.scan):
        key = key_of.get(names.contract(topic))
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
                stamp = ros_io.stamp_of(msg, key)
            except ValueError as exc:
                raise BagError(f"bag {path}: the {topic} message logged at {log_ns} ns is "
                               f"malformed: {exc}") from exc
            parts = assembler.add(key, stamp, msg)
            if parts is not None:
                yield "frame", stamp, ros_io.FrameMessages(**parts)
        if key == "episode_step":
            stamp, values = ros_io.from_time(msg.header.stamp), ros_io.diagnostic_values(msg)
            rec.steps.append((stamp, values))
            rec.episodes.step(values, stamp)
            if frames:
                yield "step", stamp, values
        elif key == "episode_outcome":
            outcomes.append(ros_io.diagnostic_values(msg))
            rec.episodes.outcome(outcomes[-1])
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
        elif key == "cmd":
            yield "cmd", ros_io.from_time(msg.header.stamp), np.array(msg.axes, np.float32)
    for topic, msgtype in rec.scan.types.items():
        if names.contract(topic) in TF_QOS and msgtype == TF_TYPE:
            continue  # not needed here, and read without tf2_msgs (ros.transforms)
        try:
            ros_io.message_type(msgtype)
        except ValueError:
            rec.skipped[topic] = msgtype
            warnings.warn(f"topic {topic}: message type {msgtype!r} is unknown here; its "
                          f"{rec.scan.counts[topic]} messages are skipped", stacklevel=3)
    needed = METRIC_TOPICS + (POLICY_TOPICS if frames else ())
    recorded = {k: names.recorded(topics[k].name) for k in needed}
    missing = sorted(name for name in recorded.values() if name not in rec.scan.counts
                     or name in rec.skipped)
    if missing:
        raise BagError(f"bag {path} lacks the topics {missing}, which "
                       f"{'--policy / --from-bag need' if frames else 'evaluation needs'}; it "
                       f"holds {sorted(rec.scan.counts)}")
    if rec.scan.damaged:
        _leave_out_damaged_episodes(rec, outcomes)


def _leave_out_damaged_episodes(rec: Recording, outcomes: list[dict[str, str]]) -> None:
    """Rebuild ``rec.episodes`` without the episodes whose step reports were lost to damage
    (their metrics cannot be computed); they are listed in ``rec.damaged_episodes``."""
    have: dict[int, set[int]] = {}
    for _, values in rec.steps:
        have.setdefault(int(values["episode"]), set()).add(int(values["step"]))
    lost = sorted({int(v["episode"]) for v in outcomes
                   if have.get(int(v["episode"]), set()) != set(range(1, int(v["steps"]) + 1))})
    if not lost:
        return
    episodes = EpisodeBuilder()
    for stamp, values in rec.steps:
        if int(values["episode"]) not in lost:
            episodes.step(values, stamp)
    for values in outcomes:
        if int(values["episode"]) not in lost:
            episodes.outcome(values)
    episodes.dt = rec.episodes.dt
    rec.episodes, rec.damaged_episodes = episodes, lost


def load_recording(path: Path, *, frames: bool = False) -> Recording:
    """Read a bag's metrics, versions and plot data; with ``frames``, also check that its
    frames and commands are there and readable (they are not kept).

    Raises:
        BagError: If the bag cannot be read, or lacks topics the evaluation needs (all are
            listed).
    """
    rec = Recording(open_bag(path))
    for _ in _read(rec, frames=frames):
        pass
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


def version_runs(episodes: list[dict[str, Any]],
                 live_from: dict[int, int] | None = None) -> list[dict[str, Any]]:
    """Runs of consecutive episodes with one policy version, with their success rate; with
    ``live_from`` (version -> sim time [ns], the bag's ``arl.policy_versions`` metadata), also
    when each version went live (``live_from_ns``, None when the metadata does not say)."""
    out: list[dict[str, Any]] = []
    for i, episode in enumerate(episodes):
        if not out or out[-1]["version"] != episode["policy_version"]:
            out.append({"version": episode["policy_version"], "first_episode": i,
                        "episodes": 0, "successes": 0})
            if live_from is not None:
                out[-1]["live_from_ns"] = live_from.get(episode["policy_version"])
        out[-1]["episodes"] += 1
        out[-1]["successes"] += episode["outcome"] == "success"
    for run in out:
        run["success"] = run.pop("successes") / run["episodes"]
    return out


def evaluate_bag(path: Path, *, policy: Path | None = None) -> tuple[dict[str, Any], Recording]:
    """Metrics of a recorded run (and, with ``policy``, the candidate's open-loop agreement,
    computed while the frames stream past: memory does not grow with the bag).

    Returns:
        The report (``summary`` is :func:`~arl_planner.rl.metrics.summarise`'s dict) and the
        decoded recording (for plots).
    """
    compare = OpenLoop(policy) if policy is not None else None
    start = time.perf_counter()
    rec = Recording(open_bag(path))
    for kind, stamp, item in _read(rec, frames=compare is not None):
        assert compare is not None
        if kind == "frame":
            compare.frame(stamp, item)
        elif kind == "cmd":
            compare.command(stamp, item)
    records = rec.episodes.records()
    read_s = time.perf_counter() - start - (compare.seconds if compare else 0.0)
    size = sum(f.stat().st_size for f in rec.scan.files)
    versions = episode_versions(rec)
    report: dict[str, Any] = {
        "bag": str(path), "finalised": rec.scan.finalised, "stopped": rec.scan.stopped,
        "damaged": [d.as_dict() for d in rec.scan.damaged],
        "damaged_episodes": rec.damaged_episodes, "write_error": rec.scan.write_error,
        "messages": sum(rec.scan.counts.values()), "megabytes": round(size / 1e6, 3),
        "incomplete_episodes": rec.episodes.incomplete, "skipped_unknown_types": rec.skipped,
        "summary": summarise(records, dt=rec.episodes.dt or 0.1),
        "episodes": [{"outcome": r.outcome, "reward": r.reward, "steps": r.steps,
                      "route_completion": r.route_completion, "map_seed": r.map_seed,
                      "policy_version": versions[e]}
                     for e, r in zip(rec.episodes.finished, records, strict=True)],
        "read_s": round(read_s, 3)}
    report["trend"] = success_trend([r.outcome for r in records])
    meta = RunMetadata.from_records(rec.scan.metadata)
    report["recording"] = meta.as_dict() if meta is not None else None
    report["versions"] = version_runs(report["episodes"],
                                      meta.versions if meta is not None else {})
    if compare is not None:
        report["policy"] = compare.result()
    return report, rec


def _observation(msgs: ros_io.FrameMessages) -> np.ndarray | None:
    """The observation of a frame; None for one the planner answers with the safe stop."""
    try:
        return build_observation(ros_io.frame_from_messages(msgs), default_layout())
    except ObservationError:
        return None


def _bounded(table: OrderedDict[int, Any]) -> None:
    while len(table) > FRAME_WINDOW:
        table.popitem(last=False)


class OpenLoop:
    """A candidate policy run on every recorded frame the planner answered, compared with the
    recorded action, as frames and commands stream past (fed in bag order, in any order of
    topics).

    The recorded action of a frame is the first ``/arl/cmd`` with its stamp (the one the bridge
    applied; a later one is the watchdog's). A frame waits for its command, or a command for its
    frame, for :data:`FRAME_WINDOW` stamps at most. Frames are evaluated in batches of
    :data:`BATCH`; only sums are kept.
    """

    BATCH = 256

    def __init__(self, policy: Path) -> None:
        from arl_planner.rl.checkpoint import load_trainable

        self.policy = policy
        self.agent, self.info = load_trainable(policy)
        self.seconds = 0.0
        """Time spent building observations and running the networks [s]."""
        self._obs: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cmds: OrderedDict[int, np.ndarray] = OrderedDict()
        self._compared: OrderedDict[int, None] = OrderedDict()
        self._batch: list[tuple[np.ndarray, np.ndarray]] = []
        self._n = self._agree = 0
        self._diff = np.zeros(2)
        self._q_own = self._q_rec = 0.0

    def frame(self, stamp: int, msgs: ros_io.FrameMessages) -> None:
        """A complete frame (a repeated one counts once)."""
        if stamp in self._compared or stamp in self._obs:
            return
        start = time.perf_counter()
        obs = _observation(msgs)
        self.seconds += time.perf_counter() - start
        if obs is None:
            return
        if stamp in self._cmds:
            self._pair(stamp, obs, self._cmds.pop(stamp))
        else:
            self._obs[stamp] = obs
            _bounded(self._obs)

    def command(self, stamp: int, axes: np.ndarray) -> None:
        """A recorded command (only the first one of a stamp counts)."""
        if stamp in self._compared or stamp in self._cmds:
            return
        if stamp in self._obs:
            self._pair(stamp, self._obs.pop(stamp), axes)
        else:
            self._cmds[stamp] = axes
            _bounded(self._cmds)

    def _pair(self, stamp: int, obs: np.ndarray, axes: np.ndarray) -> None:
        self._compared[stamp] = None
        _bounded(self._compared)
        self._batch.append((obs, axes))
        if len(self._batch) >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        import torch

        if not self._batch:
            return
        start = time.perf_counter()
        obs = np.stack([o for o, _ in self._batch]).astype(np.float32)
        recorded = np.stack([a for _, a in self._batch]).astype(np.float32)
        self._batch.clear()
        candidate = np.clip(self.agent.actor.act(obs), -1.0, 1.0).astype(np.float32)
        with torch.no_grad():
            state = torch.as_tensor(obs, device=self.agent.device)
            q_own = self.agent.critic.q1(state, torch.as_tensor(candidate,
                                                                device=self.agent.device))
            q_rec = self.agent.critic.q1(state, torch.as_tensor(recorded,
                                                                device=self.agent.device))
        diff = np.abs(candidate - recorded)
        self._n += len(obs)
        self._diff += diff.sum(axis=0, dtype=np.float64)
        self._agree += int((diff.max(axis=1) <= AGREEMENT_TOLERANCE).sum())
        self._q_own += float(q_own.double().sum())
        self._q_rec += float(q_rec.double().sum())
        self.seconds += time.perf_counter() - start

    def result(self) -> dict[str, Any]:
        """Agreement with the recorded ``/arl/cmd`` (mean |difference| per axis, the fraction of
        frames where every axis is within :data:`AGREEMENT_TOLERANCE`) and the candidate
        critic's Q-estimates of its own and of the recorded actions.

        Raises:
            BagError: If no frame was answered by a command.
        """
        self._flush()
        if not self._n:
            raise BagError("the bag has no frame answered by a command; nothing to compare")
        n = self._n
        return {"policy": str(self.policy), "steps_trained": self.info.steps_trained,
                "frames": n, "mean_abs_diff": {"steering": float(self._diff[0] / n),
                                               "throttle": float(self._diff[1] / n)},
                "agreement": self._agree / n, "tolerance": AGREEMENT_TOLERANCE,
                "q_candidate_mean": self._q_own / n, "q_recorded_mean": self._q_rec / n}


def bag_transitions(path: Path) -> Iterator[Transition]:
    """The replay transitions of a bag, joined as the planner joins them live, yielded as they
    complete while the bag streams past (memory does not grow with the bag).

    Raises:
        BagError: If the bag cannot be read or lacks the topics (at the end of the bag).
    """
    collector = TransitionCollector(keep=FRAME_WINDOW)
    for kind, stamp, item in _read(Recording(open_bag(path)), frames=True):
        transition = None
        if kind == "frame":
            obs = _observation(item)
            if obs is not None:
                transition = collector.observation(stamp, obs, item.cmd_applied.axes)
        elif kind == "step":
            try:
                transition = collector.step(stamp, item)
            except ValueError as exc:  # a bad report loses its transition, not the bag
                warnings.warn(f"skipped the step report at {stamp} ns: {exc}", stacklevel=2)
        if transition is not None:
            yield transition
