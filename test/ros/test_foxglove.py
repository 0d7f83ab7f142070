"""The live view: ``arl stack --foxglove PORT`` serves the running stack to a real WebSocket
client speaking the Foxglove protocol (``websockets``, not the SDK): it subscribes, receives
decodable odometry, /tf and /tf_static, reads the planner's parameters and calls ``~/retrain``."""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from std_srvs.srv import Trigger

from arl_planner.contract.topics import default_topics

websockets = pytest.importorskip("websockets.sync.client", reason="websockets is not installed "
                                 "(requirements-dev.txt)")
pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
TOPICS = default_topics()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Client:
    """The client side of the Foxglove WebSocket protocol, as far as the test needs it."""

    def __init__(self, port: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        self.exit = ExitStack()
        while True:  # the stack's nodes take a few seconds to start
            try:
                self.ws = self.exit.enter_context(websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=2,
                    max_size=None))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.data: dict[int, list[bytes]] = {}
        self.texts: list[dict[str, Any]] = []
        self.responses: list[bytes] = []

    def pump(self, until: Any, timeout: float) -> None:
        """Read messages until ``until()`` holds (or fail after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; channels {sorted(self.channels)}, data " \
                             f"{ {k: len(v) for k, v in self.data.items()} }, {self.texts[-3:]}"
            try:
                message = self.ws.recv(timeout=min(left, 0.5))
            except TimeoutError:
                continue
            if isinstance(message, str):
                body = json.loads(message)
                if body["op"] == "serverInfo":
                    self.info = body
                elif body["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in body["channels"]})
                elif body["op"] == "advertiseServices":
                    self.services.update({s["name"]: s for s in body["services"]})
                else:
                    self.texts.append(body)
            elif message[0] == 0x01:  # message data: subscription id, receive time, payload
                (sub,) = struct.unpack_from("<I", message, 1)
                self.data.setdefault(sub, []).append(bytes(message[13:]))
            elif message[0] == 0x03:  # service call response
                self.responses.append(bytes(message))

    def send(self, body: dict[str, Any]) -> None:
        self.ws.send(json.dumps(body))


def test_a_foxglove_client_watches_the_running_stack(ros_domain: int, tmp_path: Path,
                                                     checkpoint: Path) -> None:
    port = _free_port()
    argv = [sys.executable, "-m", "arl_planner.apps.cli", "stack", "--scenario", "s1",
            "--policy", str(checkpoint), "--episodes", "100000", "--no-record", "--no-adapter",
            "--domain-id", str(ros_domain), "--log-dir", str(tmp_path), "--foxglove", str(port)]
    stack = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), text=True)
    try:
        client = Client(port, timeout=30)
        odom, tf, road, static = (TOPICS.odom.name, "/tf", TOPICS.road_markers.name,
                                  "/tf_static")
        client.pump(lambda: {odom, tf, road, static} <= set(client.channels)
                    and TOPICS.services["retrain"].name in client.services, 30)
        assert {"parameters", "services"} <= set(client.info["capabilities"])
        # Every topic of topics.yaml, as CDR with its ros2msg schema.
        for spec in TOPICS.topics.values():
            channel = client.channels[spec.name]
            assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"]) == (
                "cdr", spec.type, "ros2msg"), channel
        assert client.channels[tf]["schemaName"] == "tf2_msgs/msg/TFMessage"
        assert client.channels[static]["schemaName"] == "tf2_msgs/msg/TFMessage"
        client.send({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": client.channels[t]["id"]} for i, t in
            enumerate((odom, tf, road, static))]})
        client.pump(lambda: all(len(client.data.get(i, [])) >= (1 if i >= 2 else 20)
                                for i in range(4)), 30)
        odoms = [deserialize_message(raw, Odometry) for raw in client.data[0]]
        assert {(o.header.frame_id, o.child_frame_id) for o in odoms} == {("map", "base_link")}
        store = get_typestore(Stores.ROS2_JAZZY)
        transforms = [store.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage").transforms[0]
                      for raw in client.data[1]]
        by_stamp = {(o.header.stamp.sec, o.header.stamp.nanosec): o for o in odoms}
        matched = [t for t in transforms
                   if (t.header.stamp.sec, t.header.stamp.nanosec) in by_stamp]
        assert matched, "a /tf message for the stamp of a received odometry"
        for t in matched:
            pose = by_stamp[(t.header.stamp.sec, t.header.stamp.nanosec)].pose.pose
            assert (t.transform.translation.x, t.transform.rotation.w) == (pose.position.x,
                                                                          pose.orientation.w)
        # The sensors' mounting, as the contract gives it (what the bags hold too).
        (mounts,) = {tuple((t.header.frame_id, t.child_frame_id, t.transform.translation.z)
                           for t in store.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
                           .transforms) for raw in client.data[3]}
        frames = TOPICS.frames
        assert mounts == tuple((frames.base, s.frame_id, s.height)
                               for s in frames.sensors.values())
        assert len(store.deserialize_cdr(client.data[2][-1],
                                         "visualization_msgs/msg/MarkerArray").markers) > 1
        # The planner's parameters, read through its parameter services.
        client.send({"op": "getParameters", "parameterNames": [], "id": "all"})
        client.pump(lambda: any(t["op"] == "parameterValues" for t in client.texts), 30)
        (values,) = [t for t in client.texts if t["op"] == "parameterValues"]
        names = {p["name"]: p.get("value") for p in values["parameters"]}
        assert names["/arl_planner.policy"] == str(checkpoint), names
        assert isinstance(names["/arl_planner.retrain.updates"], int)
        # ~/retrain as a service (its answer: too few transitions yet, or a session).
        service = client.services[TOPICS.services["retrain"].name]
        client.ws.send(struct.pack("<BIII", 0x02, service["id"], 42, 3) + b"cdr"
                       + b"\x00\x01\x00\x00\x00")
        client.pump(lambda: bool(client.responses) or any(
            t["op"] == "serviceCallFailure" for t in client.texts), 30)
        assert client.responses, client.texts
        response = client.responses[0]
        service_id, call_id, n = struct.unpack_from("<III", response, 1)
        assert (service_id, call_id, response[13:13 + n]) == (service["id"], 42, b"cdr")
        answer = deserialize_message(response[13 + n:], Trigger.Response)
        assert answer.message, "the planner's answer says what it did"
        client.exit.close()
    finally:
        if stack.poll() is None:
            stack.send_signal(signal.SIGINT)
        try:
            out, _ = stack.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            stack.kill()
            out, _ = stack.communicate()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted_by"] == "SIGINT" and summary["exit_codes"]["arl_foxglove"] == 0, (
        out[-2000:], (tmp_path / "arl_foxglove.log").read_text()[-2000:])


def test_the_relay_drops_what_it_cannot_convert_and_goes_on(
        in_process: Callable[..., Any]) -> None:
    # The bridge in this process, /tf derived from the odometry (the one relay that parses
    # what it relays), a client watching both; then any bytes on the odometry subscription.
    port = _free_port()
    env = in_process({"arl_foxglove": {"port": port, "tf_source": "odom"}})
    node = env.node("arl_planner.ros.foxglove_node", "FoxgloveBridge")
    client = Client(port, timeout=10)
    odom = TOPICS.odom.name
    client.pump(lambda: {odom, "/tf"} <= set(client.channels), 10)
    client.send({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": client.channels[t]["id"]} for i, t in enumerate((odom, "/tf"))]})
    env.spin_until(lambda: odom in {s.topic_name for s in node.subscriptions},
                   "the relay's odometry subscription")
    (sub,) = [s for s in node.subscriptions if s.topic_name == odom]

    @settings(max_examples=150, deadline=None, database=None)
    @given(st.binary(max_size=400))
    def fuzz(raw: bytes) -> None:
        sub.callback(raw)  # raises nothing, whatever the bytes

    fuzz()
    assert node.guard.dropped[odom] > 0  # malformed odometry was dropped, and counted
    good = Odometry()
    good.header.frame_id, good.child_frame_id = "map", "base_link"
    good.header.stamp.sec, good.pose.pose.position.x = 4242, 1.5
    sub.callback(serialize_message(good))
    store = get_typestore(Stores.ROS2_JAZZY)

    def relayed() -> bool:
        return any(t.header.stamp.sec == 4242 and t.transform.translation.x == 1.5
                   for raw in client.data.get(1, [])
                   for t in store.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage").transforms)

    client.pump(relayed, 10)  # the relay goes on: the good odometry's /tf reached the client
    client.exit.close()
