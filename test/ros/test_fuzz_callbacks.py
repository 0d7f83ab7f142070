"""Property-based fuzzing of every node's subscription callbacks, in this process, with
discovery off: each node is built as ``python -m`` builds it (its parameter file plus
overrides), then every callback it subscribed (``node.subscriptions``) is called directly with
hypothesis-generated messages of its type, as they would arrive (serialised and read back, or as
bytes for raw subscriptions): arbitrary stamps (sec < 0, nanosec >= 1e9), NaN, inf and huge
floats, odd and huge strings, empty and huge arrays. Nothing may raise, and the planner answers
every complete frame with exactly one command. Only public rclpy API is used on the nodes
(``subscriptions``, ``publishers``), not their private methods.

Not fuzzed directly: ``/clock``, whose callback is rclpy's own TimeSource (use_sim_time): it
raises ``ValueError`` for a negative stamp, which only the nodes' spin
(``node_main.spin_forgiving``) catches; the DDS garbage test in test_ros_stack.py sends one.
"""

from __future__ import annotations

import importlib
import math
import os
import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Joy

from arl_planner.contract.topics import FRAME_TOPICS, default_topics
from arl_planner.ros import path_wire, ros_io

pytestmark = pytest.mark.ros

FUZZ = settings(
    # Derandomised (the same examples every run, so CI is repeatable); ARL_FUZZ_RANDOM=1 and
    # ARL_FUZZ_EXAMPLES=1000 search further.
    max_examples=int(os.environ.get("ARL_FUZZ_EXAMPLES", "60")),
    derandomize=not os.environ.get("ARL_FUZZ_RANDOM"), deadline=None, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.function_scoped_fixture, HealthCheck.large_base_example])
TOPICS = default_topics()
NOT_FUZZED = ("/clock",)
"""Subscriptions whose callback is rclpy's own (see the module docstring)."""

# --- message strategies, from each type's own field list ----------------------------------

_INTS = {f"{s}int{b}": ((0, 2**b - 1) if s else (-(2 ** (b - 1)), 2 ** (b - 1) - 1))
         for s in ("", "u") for b in (8, 16, 32, 64)}
_INTS["byte"] = (0, 255)
_BIG = (41, 4097, 100_000)
"""Sizes just above the caps and far above them."""
_TEXT = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"),
                max_size=12)
"""Strings as DDS can deliver them: valid UTF-8, no NUL."""
STRINGS = st.one_of(_TEXT, st.sampled_from(
    ["", "nan", "-nan", "inf", "1e39", "-1e39", "abc", "True", "False", "-1", "0",
     str(2**63), "9" * 5000, "x" * 20_000, "ü" * 300]))


def _ints(kind: str) -> st.SearchStrategy[int]:
    lo, hi = _INTS[kind]
    return st.one_of(st.integers(lo, hi), st.sampled_from(sorted({lo, hi, 0, max(lo, -1), 1})))


def _floats(width: int) -> st.SearchStrategy[float]:
    huge = 3.4e38 if width == 32 else 1.7e308
    return st.one_of(st.floats(width=width), st.sampled_from(
        [math.nan, math.inf, -math.inf, 0.0, -0.0, huge, -huge, 1e-45]))


def _sequence(element: st.SearchStrategy[Any], bound: int | None, primitive: bool
              ) -> st.SearchStrategy[list[Any]]:
    """Short lists; for numbers and strings also one value repeated to a size of ``_BIG``
    (within ``bound``). Messages stay short: a nested message each costs Python objects."""
    small = st.lists(element, max_size=min(bound or 6, 6))
    sizes = [n for n in _BIG if bound is None or n <= bound]
    if not primitive or not sizes:
        return small
    return st.one_of(small, small,
                     st.builds(lambda n, v: [v] * n, st.sampled_from(sizes), element))


def field_strategy(kind: str, depth: int) -> st.SearchStrategy[Any]:
    """A strategy for a field of rosidl type ``kind`` (``get_fields_and_field_types``)."""
    match = re.fullmatch(r"sequence<(.+?)(?:, (\d+))?>", kind)
    if match:
        inner = match.group(1)
        return _sequence(field_strategy(inner, depth), int(match.group(2) or 0) or None,
                         "/" not in inner)
    match = re.fullmatch(r"(.+)\[(\d+)\]", kind)
    if match:
        n = int(match.group(2))
        return st.lists(field_strategy(match.group(1), depth), min_size=n, max_size=n)
    if kind == "boolean":
        return st.booleans()
    if kind in ("octet", "char"):
        return st.binary(min_size=1, max_size=1) if kind == "octet" else _ints("uint8")
    if kind in _INTS:
        return _ints(kind)
    if kind in ("float", "double"):
        return _floats(32 if kind == "float" else 64)
    match = re.fullmatch(r"w?string(?:<=(\d+))?", kind)
    if match:
        bound = int(match.group(1) or 0)
        return STRINGS.map(lambda s: s[:bound]) if bound else STRINGS
    package, name = kind.split("/")
    cls = getattr(importlib.import_module(f"{package}.msg"), name)
    return message_strategy(cls, depth + 1)


def message_strategy(cls: type, depth: int = 0) -> st.SearchStrategy[Any]:
    """Arbitrary messages of ``cls``, nested messages included (default ones below depth 4)."""
    if depth > 4:
        return st.just(cls())
    fields = {name: field_strategy(kind, depth)
              for name, kind in cls.get_fields_and_field_types().items()}
    return st.builds(cls, **fields)


def on_the_wire(sub: Any, msg: Any) -> Any:
    """``msg`` as ``sub``'s callback gets it from DDS: its bytes for a raw subscription, else
    the message read back from them (float32 fields rounded, as the wire does)."""
    raw = serialize_message(msg)
    return raw if sub.raw else deserialize_message(raw, sub.msg_type)


# --- the nodes, in this process --------------------------------------------------------------

def capture(node: Any, topic: str) -> list[Any]:
    """Every message ``node`` publishes on ``topic`` from now on (its publishers wrapped)."""
    sent: list[Any] = []
    pubs = [p for p in node.publishers if p.topic_name == topic]
    assert pubs, f"{node.get_name()} has no publisher on {topic}"
    for pub in pubs:
        publish = pub.publish

        def wrapped(msg: Any, publish: Callable[[Any], None] = publish) -> None:
            sent.append(msg)
            publish(msg)

        pub.publish = wrapped
    return sent


def fuzzed_subscriptions(node: Any) -> list[Any]:
    subs = [s for s in node.subscriptions if s.topic_name not in NOT_FUZZED]
    assert subs, f"{node.get_name()} subscribed nothing"
    return subs


@pytest.fixture
def ros(tmp_path: Path, checkpoint: Path, in_process: Callable[..., Any]) -> Any:
    return in_process({
        "arl_planner": {"policy": str(checkpoint), "watchdog_timeout": 60.0},
        "arl_adapter": {"policy": str(checkpoint)},
        "sim_bridge": {"scenario": "straight", "seed": 1, "cmd_timeout": 60.0},
        "arl_recorder": {"bag_dir": str(tmp_path / "bags"), "run": "fuzz"},
    })


def _drive(subs: list[Any], data: st.DataObject) -> None:
    sub = data.draw(st.sampled_from(subs), label="subscription")
    if sub.raw and data.draw(st.booleans(), label="raw garbage"):
        msg: Any = data.draw(st.binary(max_size=64), label="bytes")
    else:
        msg = on_the_wire(sub, data.draw(message_strategy(sub.msg_type), label=sub.topic_name))
    sub.callback(msg)


# --- the tests -------------------------------------------------------------------------------

def _planner(env: Any) -> Any:
    node = env.node("arl_planner.ros.planner_node", "Planner")
    listener = env.add(rclpy.create_node("fuzz_cmd_listener"))
    listener.create_subscription(Joy, TOPICS.cmd.name, lambda _m: None, 10)
    names = {TOPICS.topics[k].name for k in FRAME_TOPICS}
    env.spin_until(lambda: names <= {s.topic_name for s in node.subscriptions},
                   "the planner's frame subscriptions (once /arl/cmd has a listener)")
    return node


def test_planner_callbacks_survive_anything(ros: Any) -> None:
    node = _planner(ros)
    subs = fuzzed_subscriptions(node)

    @FUZZ
    @given(st.data())
    def fuzz(data: st.DataObject) -> None:
        _drive(subs, data)

    fuzz()


_STAMPS = iter(range(10_000_000_000, 2**31 * 10**9, 1_000_000_007))


def _big_path(n: int, stamp_ns: int) -> bytes:
    still = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)
    two = path_wire.encode_path(still[:2], stamp_ns, ros_io.MAP_FRAME)
    stride = len(path_wire.encode_path(still, stamp_ns, ros_io.MAP_FRAME)) - len(two)
    raw = bytearray(two[:-stride] + two[-stride:] * (n - 1))
    raw[20:24] = n.to_bytes(4, "little")
    return bytes(raw)


def _part(data: st.DataObject, key: str, good: Any, stamp: int) -> Any:
    """Frame part ``key`` of stamp ``stamp``: as built, or with fuzzed fields, or a fuzzed
    message of its type, or (Paths) huge or garbage bytes; always stamped ``stamp``."""
    how = data.draw(st.sampled_from(["good", "fields", "message", "bytes"]), label=key)
    cls = PathMsg if isinstance(good, bytes) else type(good)
    if how == "good":
        return good
    if how == "bytes" and isinstance(good, bytes):
        n = data.draw(st.sampled_from([0, 5, 4097, 100_000]), label="poses")
        if n == 5:  # the header and then junk that no reader can make sense of
            return good[:20] + data.draw(st.binary(max_size=200), label="junk")
        return _big_path(n, stamp) if n else ros_io.path_bytes(np.zeros((0, 3)), stamp)
    msg = good if not isinstance(good, bytes) else deserialize_message(good, cls)
    if how == "fields":
        fields = cls.get_fields_and_field_types()
        for name in data.draw(st.lists(st.sampled_from(sorted(set(fields) - {"header"})),
                                       max_size=3, unique=True), label="fields"):
            setattr(msg, name, data.draw(field_strategy(fields[name], 0), label=name))
    else:
        msg = data.draw(message_strategy(cls), label=f"{key} message")
    msg.header.stamp = ros_io.to_time(stamp)
    raw = serialize_message(msg)
    return raw if isinstance(good, bytes) else deserialize_message(raw, cls)


def test_planner_answers_each_complete_frame_exactly_once(ros: Any) -> None:
    from arl_sim_bridge.env import ArlDrivingEnv

    node = _planner(ros)
    env = ArlDrivingEnv("straight")
    env.reset(seed=0)
    frame = env.last_frame()
    commands = capture(node, TOPICS.cmd.name)
    parts = {TOPICS.topics[k].name: k for k in FRAME_TOPICS}
    subs = {parts[s.topic_name]: s for s in node.subscriptions if s.topic_name in parts}

    @FUZZ
    @given(st.data())
    def fuzz(data: st.DataObject) -> None:
        stamp = next(_STAMPS)
        good = ros_io.frame_messages(replace(frame, stamp_ns=stamp))
        order = data.draw(st.permutations(FRAME_TOPICS), label="order")
        before = len(commands)
        for key in order:
            subs[key].callback(_part(data, key, getattr(good, key), stamp))
        answers = [c for c in commands[before:] if ros_io.from_time(c.header.stamp) == stamp]
        assert len(answers) == 1, f"frame {stamp}: {len(answers)} commands"
        axes = np.asarray(answers[0].axes)
        assert axes.shape == (2,) and np.all(np.abs(axes) <= 1.0)

    fuzz()


def test_adapter_callbacks_survive_anything(ros: Any) -> None:
    node = ros.node("arl_planner.ros.adapter_node", "Adapter")
    subs = fuzzed_subscriptions(node)
    keys = st.sampled_from(["episode", "outcome", "reward", "steps", "route_completion",
                            "training_state", "policy_version"])

    @FUZZ
    @given(st.data())
    def fuzz(data: st.DataObject) -> None:
        if data.draw(st.booleans(), label="report-like"):  # the keys the adapter reads
            values = data.draw(st.dictionaries(keys, STRINGS, max_size=7), label="values")
            stamp = data.draw(message_strategy(Time), label="stamp")
            msg = ros_io.diagnostic_array("x", values, 0)
            msg.header.stamp = stamp
            sub = data.draw(st.sampled_from(subs), label="subscription")
            sub.callback(on_the_wire(sub, msg))
        else:
            _drive(subs, data)

    fuzz()


def test_bridge_callbacks_survive_anything(ros: Any) -> None:
    node = ros.node("arl_sim_bridge.bridge_node", "SimBridge")
    # A stand-in planner: every frame topic and the step reports subscribed, /arl/cmd
    # published, so that the lockstep bridge starts and applies the commands it is given.
    peer = ros.add(rclpy.create_node("fuzz_peer"))
    for key in (*FRAME_TOPICS, "episode_step"):
        spec = TOPICS.topics[key]
        peer.create_subscription(ros_io.message_type(spec.type), spec.name, lambda _m: None,
                                 10, raw=True)
    peer.create_publisher(Joy, TOPICS.cmd.name, 10)
    frames = capture(node, TOPICS.odom.name)
    ros.spin_until(lambda: frames, "the bridge's first lockstep frame")
    subs = fuzzed_subscriptions(node)

    @FUZZ
    @given(st.data())
    def fuzz(data: st.DataObject) -> None:
        sub = data.draw(st.sampled_from(subs), label="subscription")
        msg = data.draw(message_strategy(sub.msg_type), label=sub.topic_name)
        if isinstance(msg, Joy) and data.draw(st.booleans(), label="answers the frame"):
            msg.header.stamp = frames[-1].header.stamp  # applied: the bridge steps with it
        sub.callback(on_the_wire(sub, msg))

    fuzz()
    assert len(frames) > 1  # some fuzzed commands were applied


def test_recorder_callbacks_survive_anything(ros: Any) -> None:
    node = ros.node("arl_planner.bag.recorder_node", "Recorder")
    subs = fuzzed_subscriptions(node)

    @FUZZ
    @given(st.data())
    def fuzz(data: st.DataObject) -> None:
        _drive(subs, data)

    fuzz()
