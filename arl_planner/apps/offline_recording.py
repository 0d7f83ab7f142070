"""Bags written without DDS: the bridge's own stepping (:class:`arl_sim_bridge.stepper.Stepper`)
driven by a policy, with every message the bridge and the planner publish per step serialised
into a bag as the recorder would write it: ``/tf_static`` first, a ``/tf`` after each odometry
message, and the metadata records (:mod:`arl_planner.bag.metadata`; no planner runs here, so
no policy versions). Fast (no processes, no discovery), for the bag tests and
``bench/bag.py``'s large bags; the ROS tests record real runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from rclpy.serialization import serialize_message

from arl_planner.bag.bag_write import BagWriter
from arl_planner.bag.metadata import RunMetadata
from arl_planner.contract.frame import Frame
from arl_planner.contract.observation import build_observation, default_layout
from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.rl.checkpoint import load_policy
from arl_planner.rl.metrics import EpisodeRecord
from arl_planner.rl.policy import resolve_policy
from arl_planner.ros import ros_io
from arl_planner.ros.transforms import (
    TF,
    TF_QOS,
    TF_STATIC,
    TF_TYPE,
    static_transforms,
    tf_from_odometry,
)
from arl_sim_bridge import markers
from arl_sim_bridge.stepper import Stepper

RECORDED = (*FRAME_TOPICS, "cmd", "episode_step", "episode_outcome", "road_markers")


def record_offline(path: Path, episodes: int, *, scenario: str = "straight", seed: int = 0,
                   policy: str = "default", flush_every: int = 20) -> list[EpisodeRecord]:
    """Drive ``episodes`` episodes and write their messages to a new bag at ``path``.

    Log times are 1 µs apart in publishing order; a chunk ends every ``flush_every`` steps, as
    the recorder's ``flush_period`` does.

    Returns:
        The episode records, built from the stepper's values (not from the bag).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one state at a time: more threads only contend
    try:
        return _record(path, episodes, scenario, seed, policy, flush_every)
    finally:
        torch.set_num_threads(threads)


def _record(path: Path, episodes: int, scenario: str, seed: int, policy: str,
            flush_every: int) -> list[EpisodeRecord]:
    layout = default_layout()
    actor, _ = load_policy(resolve_policy(policy), layout=layout)
    topics = default_topics().topics
    sim = Stepper(scenario, seed=seed)
    bag = BagWriter(path)
    meta = RunMetadata("offline")
    meta.set_policy(policy)
    for key in RECORDED:
        bag.add_topic(topics[key].name, topics[key].type, [topics[key].qos])
    for topic, qos in TF_QOS.items():
        bag.add_topic(topic, TF_TYPE, [qos])
    clock = iter(range(1000, 2**62, 1000))
    bag.write(TF_STATIC, next(clock), static_transforms())

    def write(key: str, msg: object) -> bytes:
        raw = msg if isinstance(msg, bytes) else bytes(serialize_message(msg))
        bag.write(topics[key].name, next(clock), raw)
        return raw

    def write_frame(frame: Frame) -> np.ndarray:
        msgs = ros_io.frame_messages(frame)
        for key in FRAME_TOPICS:
            raw = write(key, getattr(msgs, key))
            if key == "odom":  # as the recorder writes it, right after the odometry
                bag.write(TF, next(clock), tf_from_odometry(raw))
        return build_observation(ros_io.frame_from_messages(msgs), layout)

    records: list[EpisodeRecord] = []
    frame = sim.frame
    assert sim.env.world is not None  # the stepper resets its env when it is built
    write("road_markers", markers.road_markers(sim.env.world, frame.stamp_ns))
    obs = write_frame(frame)
    steering: list[float] = []
    speed: list[float] = []
    while sim.episodes < episodes:
        action = np.clip(actor.act(obs), -1.0, 1.0)
        write("cmd", ros_io.joy_message(action, frame.stamp_ns))
        report = sim.step(action.astype(np.float64))
        obs = write_frame(report.frame)
        write("episode_step", ros_io.diagnostic_array("episode_step", report.step,
                                                      report.frame.stamp_ns))
        if report.step["step"] % flush_every == 0:
            bag.flush()
        steering.append(report.step["steering"])
        speed.append(report.step["speed"])
        frame = report.frame
        if report.outcome:
            o = report.outcome
            write("episode_outcome", ros_io.diagnostic_array("episode_outcome", o,
                                                             frame.stamp_ns))
            meta.outcome(o)
            records.append(EpisodeRecord(o["outcome"], o["reward"], o["route_completion"],
                                         np.array(steering), np.array(speed),
                                         map_seed=o["map_seed"]))
            steering, speed = [], []
            if sim.episodes < episodes:
                frame = sim.reset()
                write("road_markers", markers.road_markers(sim.env.world, frame.stamp_ns))
                obs = write_frame(frame)
    for name, values in meta.records().items():
        bag.set_metadata(name, values)
    bag.close()
    return records
