"""One recorded episode read back from a bag for drawing: its frames (the stamps of its step
reports, as ``arl bag eval`` cuts a bag), the ego's odometry, scans, route and applied command
per frame, the traffic boxes and the road. Two passes over the file (the step reports say
which frames to keep), so memory holds one episode, whatever the bag's length."""

from __future__ import annotations

import bisect
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag import BagError, decode
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.contract.topics import RecordedNames, default_topics
from arl_planner.ros import ros_io

TOPICS = default_topics().topics


@dataclass
class Scan:
    """A LaserScan's beams in ``base_link``."""

    angles: np.ndarray
    ranges: np.ndarray
    range_max: float


@dataclass
class Box:
    """A traffic marker's box in ``map``."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    rgba: tuple[float, float, float, float]


@dataclass
class Episode:
    """What the video of one episode draws, read from a bag.

    Attributes:
        episode: The episode number (the bridge's count).
        stamps: Its frame stamps [ns] in order: the first frame, then one per step.
        odom: ``(x, y, yaw, speed)`` per stamp.
        lidar, side: The scans per stamp.
        centerline, checkpoints: The route's poses ``(n, 2)`` per stamp.
        command: ``(steering, throttle)`` applied per stamp.
        reward: The episode's reward so far per stamp (0 at its first frame).
        traffic: ``(stamp, {(ns, id): Box})`` of every traffic array near the episode.
        road: ``(polyline (n, 2), rgba, width)`` of the road's markers.
        outcome: The outcome report's values (None when the bag lacks it).
        versions: ``(stamp, policy_version)`` of the planner's statuses, in stamp order.
        policy: The policy name of the planner's status ("" without one).
    """

    episode: int
    stamps: list[int]
    odom: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)
    lidar: dict[int, Scan] = field(default_factory=dict)
    side: dict[int, Scan] = field(default_factory=dict)
    centerline: dict[int, np.ndarray] = field(default_factory=dict)
    checkpoints: dict[int, np.ndarray] = field(default_factory=dict)
    command: dict[int, tuple[float, float]] = field(default_factory=dict)
    reward: dict[int, float] = field(default_factory=dict)
    traffic: list[tuple[int, dict[tuple[str, int], Box]]] = field(default_factory=list)
    road: list[tuple[np.ndarray, tuple[float, float, float, float], float]] = field(
        default_factory=list)
    outcome: dict[str, str] | None = None
    versions: list[tuple[int, int]] = field(default_factory=list)
    policy: str = ""

    def version_at(self, stamp: int) -> int | None:
        """The policy version live at ``stamp``: the latest status at or before it (the first
        status when none is that early; None without any)."""
        if not self.versions:
            return None
        i = bisect.bisect_right([s for s, _ in self.versions], stamp) - 1
        return self.versions[max(i, 0)][1]

    def traffic_at(self, stamp: int) -> list[Box]:
        """The traffic boxes at ``stamp``, each interpolated between the arrays before and
        after it when both hold it (the bridge publishes them once a second)."""
        if not self.traffic:
            return []
        stamps = [s for s, _ in self.traffic]
        i = bisect.bisect_right(stamps, stamp) - 1
        if i < 0:
            return list(self.traffic[0][1].values())
        t0, before = self.traffic[i]
        if i + 1 >= len(self.traffic) or t0 == stamp:
            return list(before.values())
        t1, after = self.traffic[i + 1]
        f = (stamp - t0) / (t1 - t0)
        out = []
        for key, a in before.items():
            b = after.get(key)
            if b is None or math.hypot(b.x - a.x, b.y - a.y) > 60.0:  # gone, or a new episode
                out.append(a)
                continue
            dyaw = math.remainder(b.yaw - a.yaw, math.tau)
            out.append(Box(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.yaw + f * dyaw,
                           a.length, a.width, a.rgba))
        return out


_ARRAYS = {TOPICS["markers"].name, TOPICS["road_markers"].name}


def raw_stamp(topic: str, raw: bytes) -> int | None:
    """The header stamp [ns] of a raw little-endian CDR message, read without decoding it (a
    MarkerArray's: its first marker's); None when it cannot be read so."""
    offset = 8 if topic in _ARRAYS else 4
    if len(raw) < offset + 8 or raw[1] != 1 or (offset == 8 and raw[4:8] == b"\0\0\0\0"):
        return None
    sec, nanosec = struct.unpack_from("<iI", raw, offset)
    return sec * 1_000_000_000 + nanosec if sec >= 0 and nanosec < 1_000_000_000 else None


def _xyyaw(pose: Any) -> tuple[float, float, float]:
    return (float(pose.position.x), float(pose.position.y),
            ros_io.quaternion_yaw(pose.orientation))


def _scan(msg: Any) -> Scan:
    ranges = np.asarray(msg.ranges, dtype=float)
    angles = msg.angle_min + msg.angle_increment * np.arange(len(ranges))
    return Scan(angles, ranges, float(msg.range_max))


def _poses(msg: Any) -> np.ndarray:
    return np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses],
                    dtype=float).reshape(-1, 2)


def _rgba(color: Any) -> tuple[float, float, float, float]:
    return (float(color.r), float(color.g), float(color.b), float(color.a) or 1.0)


def _boxes(msg: Any) -> dict[tuple[str, int], Box]:
    out = {}
    for m in msg.markers:
        if m.action == 0 and m.type == 1:  # ADD, CUBE
            x, y, yaw = _xyyaw(m.pose)
            out[(m.ns, m.id)] = Box(x, y, yaw, float(m.scale.x), float(m.scale.y),
                                    _rgba(m.color))
    return out


def _road(msg: Any) -> list[tuple[np.ndarray, tuple[float, float, float, float], float]]:
    return [(np.array([(p.x, p.y) for p in m.points], dtype=float), _rgba(m.color),
             float(m.scale.x)) for m in msg.markers
            if m.action == 0 and m.type == 4 and len(m.points) >= 2]  # ADD, LINE_STRIP


def episodes_of(path: Path) -> tuple[dict[int, list[int]], dict[int, list[float]],
                                     dict[int, dict[str, str]], list[tuple[int, int]], str]:
    """First pass: per episode its frame stamps and step rewards, the outcomes, the planner's
    ``(stamp, policy_version)`` statuses and its policy name."""
    scan = open_bag(path)
    step_topic, outcome_topic = TOPICS["episode_step"].name, TOPICS["episode_outcome"].name
    status_topic = TOPICS["planner_status"].name
    steps: dict[int, list[tuple[int, int, int, float]]] = {}
    outcomes: dict[int, dict[str, str]] = {}
    versions: list[tuple[int, int]] = []
    policy = ""
    names = RecordedNames(scan.listed)  # a stack's bag from arl stack --stacks: /car1/...
    for recorded, _, raw in iter_messages(scan):
        topic = names.contract(recorded)
        if topic not in (step_topic, outcome_topic, status_topic):
            continue
        msg = decode(scan.types[recorded], raw)
        if msg is None:
            continue
        values = ros_io.diagnostic_values(msg)
        try:
            if topic == step_topic:
                steps.setdefault(int(values["episode"]), []).append(
                    (int(values["step"]), ros_io.from_time(msg.header.stamp),
                     int(values["previous_stamp_ns"]), float(values["reward"])))
            elif topic == outcome_topic:
                outcomes[int(values["episode"])] = values
            elif "policy_version" in values:
                versions.append((ros_io.from_time(msg.header.stamp),
                                 int(values["policy_version"])))
                policy = values.get("policy", policy)
        except (KeyError, ValueError):
            continue  # a report without the fields: not one of the bridge's
    stamps: dict[int, list[int]] = {}
    rewards: dict[int, list[float]] = {}
    for episode, rows in steps.items():
        rows.sort()
        stamps[episode] = [rows[0][2], *(r[1] for r in rows)]
        rewards[episode] = [r[3] for r in rows]
    return stamps, rewards, outcomes, sorted(versions), policy


def load_episode(path: Path, episode: int | None = None) -> Episode:
    """Read what the video of ``episode`` draws (default: the bag's first finished episode,
    else its first).

    Raises:
        BagError: If the bag has no step reports, or not those of ``episode`` (the message
            lists the episodes it has).
    """
    stamps, rewards, outcomes, versions, policy = episodes_of(path)
    if not stamps:
        raise BagError(f"bag {path} has no step reports ({TOPICS['episode_step'].name}): "
                       "nothing says which frames make an episode")
    if episode is None:
        finished = [e for e in sorted(stamps) if e in outcomes]
        episode = finished[0] if finished else min(stamps)
    if episode not in stamps:
        raise BagError(f"bag {path} has no episode {episode}; it has episodes "
                       f"{sorted(stamps)}")
    ep = Episode(episode, stamps[episode], outcome=outcomes.get(episode), versions=versions,
                 policy=policy)
    total = 0.0
    ep.reward[ep.stamps[0]] = 0.0
    for stamp, reward in zip(ep.stamps[1:], rewards[episode], strict=True):
        total += reward
        ep.reward[stamp] = total
    _read_frames(path, ep)
    if not ep.odom:
        raise BagError(f"bag {path}: episode {episode} has no odometry "
                       f"({TOPICS['odom'].name}) to draw")
    return ep


def _read_frames(path: Path, ep: Episode) -> None:
    """Second pass: the frames of ``ep``'s stamps, the traffic near them and its road."""
    scan = open_bag(path)
    wanted = set(ep.stamps)
    first, last = ep.stamps[0], ep.stamps[-1]
    names = {TOPICS[k].name: k for k in ("odom", "lidar", "side", "centerline", "checkpoints",
                                         "cmd_applied", "markers", "road_markers")}
    road_stamp = -1
    recorded = RecordedNames(scan.listed)
    for topic, _, raw in iter_messages(scan):
        key = names.get(recorded.contract(topic))
        if key is None:
            continue
        stamp = raw_stamp(recorded.contract(topic), raw)
        if stamp is None:  # not little-endian, or an empty array: decode to know
            msg = decode(scan.types[topic], raw)
            if msg is None or key in ("markers", "road_markers"):
                continue
            stamp = ros_io.from_time(msg.header.stamp)
        if key == "road_markers":
            if road_stamp <= stamp <= first:  # the road the episode started on
                msg = decode(scan.types[topic], raw)
                if msg is not None:
                    ep.road, road_stamp = _road(msg), stamp
            continue
        if key == "markers":
            if first - 2_000_000_000 <= stamp <= last + 2_000_000_000:
                msg = decode(scan.types[topic], raw)
                if msg is not None:
                    ep.traffic.append((stamp, _boxes(msg)))
            continue
        if stamp not in wanted:
            continue
        msg = decode(scan.types[topic], raw)
        if msg is None:
            continue
        if key == "odom":
            x, y, yaw = _xyyaw(msg.pose.pose)
            ep.odom[stamp] = (x, y, yaw, float(msg.twist.twist.linear.x))
        elif key == "lidar":
            ep.lidar[stamp] = _scan(msg)
        elif key == "side":
            ep.side[stamp] = _scan(msg)
        elif key == "centerline":
            ep.centerline[stamp] = _poses(msg)
        elif key == "checkpoints":
            ep.checkpoints[stamp] = _poses(msg)
        else:
            axes = list(msg.axes)
            ep.command[stamp] = (float(axes[0]), float(axes[1])) if len(axes) >= 2 else (
                math.nan, math.nan)
    ep.traffic.sort(key=lambda item: item[0])
