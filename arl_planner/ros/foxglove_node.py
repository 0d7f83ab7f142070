"""``arl_foxglove`` node: a live view of the stack in Foxglove, over its WebSocket protocol.

``foxglove_bridge`` is a C++ ROS package that the pip wheels do not have; this node does its
job for the stack with the ``foxglove-sdk`` wheel's WebSocket server. It advertises every topic
of ``msg_configs/topics.yaml`` (every ``/arl`` topic and ``/clock``), ``/tf`` and ``/tf_static``
(and any other ``/arl`` topic that appears on the graph) as channels of ``cdr`` messages with
their ``ros2msg`` schemas (the same text the bags hold, from rosbags' Jazzy typestore), and
relays the raw CDR bytes of a topic, untouched, while a client is subscribed to it: a topic
nobody watches has no ROS subscription here, so an idle server costs the stack nothing but
discovery. Latched (transient_local) topics are subscribed with their own durability, so a
client that subscribes mid-episode still gets the road, the planner's status and the last
outcomes.

``/tf`` and ``/tf_static``: relayed where ``tf2_msgs`` can be imported (a full ROS install,
where the bridge publishes them); in the pip set-up, where it cannot, the node derives ``/tf``
(``map`` -> ``base_link``, one transform per odometry message) from ``/arl/ego/odom`` itself
(``tf_source``) and serves ``/tf_static`` (``base_link`` -> the sensor frames) from the
contract, with :mod:`arl_planner.ros.transforms` (what the recorder writes to bags), so the 3D
panel can follow the car and place the scans either way.

The planner's parameters are readable in Foxglove's Parameters panel (as
``/arl_planner.<name>``, read through the planner's own parameter services; setting is
refused: use ``arl retrain --updates`` or ``ros2 param set``), and its ``~/retrain`` is
callable as a Foxglove service (``std_srvs/srv/Trigger``, CDR).

The server binds to localhost; any other address needs ``allow_remote:=true`` as well.

In a namespace (``-r __ns:=/car1``) the node serves that one stack: it subscribes to the names
under it (``/car1/arl/ego/odom``, ``/car1/tf``...; :func:`~arl_planner.contract.topics.
namespaced`) and calls ``/car1/arl_planner/...``, while its channels, parameter names and
service keep the contract's names (``/arl/ego/odom``, ``/arl_planner.<name>``,
``/arl_planner/retrain``), so the shipped layout shows any car; ``arl stack --stacks N
--foxglove PORT`` serves car ``i`` on ``PORT + i - 1``. Topics of other namespaces are never
served.
"""

from __future__ import annotations

import ipaddress
import queue
import threading
from collections import Counter
from collections.abc import Callable
from functools import cache
from typing import Any

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener
from rcl_interfaces.msg import ParameterType as RosParameterType
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.serialization import serialize_message
from rclpy.subscription import Subscription
from rosbags.typesys import Stores, get_typestore
from std_srvs.srv import Trigger

from arl_planner.contract.topics import QosSpec, default_topics, namespaced, relative_to
from arl_planner.ros import params, ros_io
from arl_planner.ros.guard import CallbackGuard
from arl_planner.ros.node_main import run_node, spin_forgiving
from arl_planner.ros.params import Param
from arl_planner.ros.transforms import (
    TF,
    TF_QOS,
    TF_STATIC,
    TF_TYPE,
    static_transforms,
    tf2_importable,
    tf_from_odometry,
)

NODE_NAME = "arl_foxglove"
TF_SOURCES = ("auto", "ros", "odom")
REQUEST_PERIOD = 0.05
"""Seconds between looks at the clients' (un)subscriptions, which arrive on server threads."""
DISCOVER_PREFIX = "/arl/"
DISCOVER_PERIOD = 2.0
"""Seconds between looks at the graph for ``/arl`` topics beyond topics.yaml's."""
TRIGGER_SCHEMA = b"bool success\nstring message\n"


def _default_topics() -> list[str]:
    return [spec.name for spec in default_topics().topics.values()] + [TF, TF_STATIC]


PARAMS = {
    "port": Param("WebSocket port (0: any free port, logged at start)", 0, 65535,
                  read_only=True),
    "host": Param("address to bind; anything but localhost also needs allow_remote",
                  read_only=True),
    "allow_remote": Param("allow binding to an address other than localhost (the view then "
                          "reaches whoever reaches that address, unauthenticated)",
                          read_only=True),
    "planner": Param("node whose parameters are served and whose ~/retrain is offered",
                     read_only=True),
    "tf_source": Param("/tf from ROS ('ros': tf2_msgs must import), derived from the "
                       "odometry ('odom'), or 'auto': ros where tf2_msgs imports, else odom",
                       read_only=True),
    "call_timeout": Param("seconds to wait for the planner's answer to a parameter read or a "
                          "service call", 0.1, 120.0, read_only=True),
    "topics": Param("topics advertised (default: every topic of msg_configs/topics.yaml, /tf "
                    "and /tf_static); other /arl topics are added as they appear",
                    read_only=True, computed=_default_topics),
}
"""The node's parameters; their defaults are in msg_configs/params/arl_foxglove.yaml."""


def check_host(host: str, allow_remote: bool) -> str:
    """Return ``host`` if the server may bind to it: a loopback address or ``localhost``, or
    anything with ``allow_remote``.

    Raises:
        ValueError: For another address without ``allow_remote``.
    """
    if allow_remote or host == "localhost":
        return host
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ValueError(f"host {host!r} is not localhost: binding the live view to it serves "
                         "the stack to anyone who reaches that address; set allow_remote:=true "
                         "(arl stack --foxglove-host) to do so")
    return host


@cache
def ros2msg_schema(msgtype: str) -> bytes:
    """The ``ros2msg`` schema text of ``pkg/msg/Type`` (the message, then each type it uses),
    as MCAP files and Foxglove expect it.

    Raises:
        ValueError: If the type is not a ROS 2 Jazzy message type.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    if msgtype not in store.fielddefs:
        raise ValueError(f"message type {msgtype!r} is not a ROS 2 Jazzy message type")
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text.encode()


class FoxgloveBridge(Node):
    """Serves the stack's topics to Foxglove (see the module's docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        params.declare(self, PARAMS)
        value = self.get_parameter
        host = check_host(str(value("host").value), bool(value("allow_remote").value))
        self.call_timeout = float(value("call_timeout").value)
        self.planner = str(value("planner").value).rstrip("/") or "/arl_planner"
        tf_source = str(value("tf_source").value)
        if tf_source not in TF_SOURCES:
            raise ValueError(f"tf_source {tf_source!r}: expected one of {TF_SOURCES}")
        tf_importable = tf2_importable()
        if tf_source == "ros" and not tf_importable:
            raise ValueError("tf_source 'ros': tf2_msgs cannot be imported here (a pip set-up); "
                             "use 'auto' or 'odom'")
        self.derive_tf = tf_source == "odom" or (tf_source == "auto" and not tf_importable)
        self.topics = default_topics()
        self.guard = CallbackGuard(self)
        """Relays that raise (a /tf derived from a malformed odometry) drop their message."""
        self.known = {spec.name: (spec.type, spec.qos) for spec in self.topics.topics.values()}
        self.known.update({name: (TF_TYPE, qos) for name, qos in TF_QOS.items()})
        self.fox = foxglove.Context()
        self.channels: dict[str, tuple[foxglove.Channel, str, QosSpec]] = {}
        self.watchers: Counter[str] = Counter()
        self.subscriptions_by_topic: dict[str, Subscription] = {}
        self._pending: set[str] = set()
        """Topics of the ``topics`` parameter whose type is not known yet."""
        self._requests: queue.SimpleQueue[tuple[str, int]] = queue.SimpleQueue()
        # A timer, not a guard condition: the events executor has no guard conditions.
        self.create_timer(REQUEST_PERIOD, self._apply_requests)
        self.namespace = self.get_namespace()
        planner = namespaced(self.planner, self.namespace)
        self.get_params = self.create_client(GetParameters, f"{planner}/get_parameters")
        self.list_params = self.create_client(ListParameters, f"{planner}/list_parameters")
        self.retrain = self.create_client(
            Trigger, namespaced(self.topics.services["retrain"].name, self.namespace))
        for topic in value("topics").value:
            self._advertise_known(str(topic))
        self.server = foxglove.start_server(
            name="arl_stack", host=host, port=int(value("port").value), context=self.fox,
            capabilities=[Capability.Parameters, Capability.Services],
            supported_encodings=["cdr"], server_listener=_Listener(self),
            services=[self._retrain_service()])
        self.create_timer(DISCOVER_PERIOD, self._discover)
        tf_note = "derived from the odometry" if self.derive_tf else "relayed from ROS"
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.server.port} "
                               f"({len(self.channels)} channels; /tf {tf_note})")

    # Channels ---------------------------------------------------------------------------

    def _advertise_known(self, topic: str) -> None:
        known = self.known.get(topic)
        if known is None:
            self.get_logger().warning(f"topic {topic}: its type is not known yet; it is "
                                      "advertised once a publisher appears")
            self._pending.add(topic)
            return
        self._advertise(topic, *known)

    def _advertise(self, topic: str, msgtype: str, qos: QosSpec) -> None:
        if topic in self.channels:
            return
        try:
            schema = ros2msg_schema(msgtype)
            if not (topic in TF_QOS and self.derive_tf):
                ros_io.message_type(msgtype)  # subscribing needs the type installed here
        except ValueError as exc:
            self.get_logger().warning(f"not serving {topic}: {exc}")
            return
        channel = foxglove.Channel(
            topic, schema=foxglove.Schema(name=msgtype, encoding="ros2msg", data=schema),
            message_encoding="cdr", context=self.fox)
        self.channels[topic] = (channel, msgtype, qos)

    def _contract_name(self, ros_name: str) -> str | None:
        """The channel of a topic on the graph: its name relative to this node's namespace
        (None for a topic outside it, another stack's)."""
        topic = relative_to(ros_name, self.namespace)
        return topic if namespaced(topic, self.namespace) == ros_name else None

    def _discover(self) -> None:
        for ros_name, types in self.get_topic_names_and_types():
            topic = self._contract_name(ros_name)
            if topic is None or topic in self.channels or not types:
                continue
            if not (topic.startswith(DISCOVER_PREFIX) or topic in self._pending
                    or (topic in TF_QOS and not self.derive_tf)):
                continue
            publishers = self.get_publishers_info_by_topic(ros_name)
            qos = (ros_io.qos_spec(publishers[0].qos_profile) if publishers
                   else self.known.get(topic, (None, TF_QOS[TF]))[1])
            self._pending.discard(topic)
            self._advertise(topic, types[0], qos)

    # Subscriptions follow the clients' ----------------------------------------------------

    def request(self, topic: str, change: int) -> None:
        """A client (un)subscribed to ``topic`` (any thread): applied on the node's own
        within :data:`REQUEST_PERIOD`."""
        self._requests.put((topic, change))

    def _apply_requests(self) -> None:
        if self._requests.empty():
            return
        static_joined = False
        while True:
            try:
                topic, change = self._requests.get_nowait()
            except queue.Empty:
                break
            self.watchers[topic] = max(self.watchers[topic] + change, 0)
            static_joined |= topic == TF_STATIC and change > 0
        needed = {t for t, n in self.watchers.items() if n > 0 and t in self.channels}
        if self.derive_tf:
            if static_joined and TF_STATIC in needed:
                # From the contract, sent when a client subscribes, as a latched publisher
                # would (those already watching get it again: harmless for static transforms).
                self.channels[TF_STATIC][0].log(static_transforms())
            needed -= {TF_STATIC}
            if TF in needed:
                needed = (needed - {TF}) | {self.topics.odom.name}
        for topic in set(self.subscriptions_by_topic) - needed:
            self.destroy_subscription(self.subscriptions_by_topic.pop(topic))
        for topic in needed - set(self.subscriptions_by_topic):
            self.subscriptions_by_topic[topic] = self._subscribe(topic)

    def _subscribe(self, topic: str) -> Subscription:
        channel, msgtype, qos = self.channels[topic]
        sinks = [_relay(channel)]  # each sends only while a client is subscribed
        if self.derive_tf and topic == self.topics.odom.name and TF in self.channels:
            sinks.append(_relay(self.channels[TF][0], tf_from_odometry))

        def on_message(raw: bytes) -> None:
            for sink in sinks:
                sink(raw)

        # A viewer must not hold the stack up: volatile topics best effort (the publisher
        # keeps nothing for it); latched ones reliable, so that a late viewer gets them.
        profile = ros_io.qos_profile(qos if qos.durability == "transient_local" else QosSpec(
            reliability="best_effort", durability="volatile", history="keep_last",
            depth=qos.depth))
        return self.create_subscription(ros_io.message_type(msgtype),
                                        namespaced(topic, self.namespace),
                                        self.guard.wrap(topic, on_message),
                                        profile, raw=True, **ros_io.HOT_PATH_SUB)

    # Parameters and the service ------------------------------------------------------------

    def _wait(self, client: Any, request: Any) -> Any:
        """Call ``client`` (from a server thread) and wait for the answer the node's executor
        receives; None when there is none within ``call_timeout``."""
        if not client.service_is_ready():
            return None
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.call_timeout):
            future.cancel()
            return None
        return future.result()

    def planner_parameters(self, names: list[str]) -> list[foxglove.Parameter]:
        """The planner's parameters named ``names`` (``/arl_planner.<name>``; empty: all)."""
        prefix = f"{self.planner}."
        wanted = [n.removeprefix(prefix) for n in names if n.startswith(prefix)]
        if names and not wanted:
            return []
        if not wanted:
            listed = self._wait(self.list_params, ListParameters.Request())
            if listed is None:
                return []
            wanted = sorted(listed.result.names)
        got = self._wait(self.get_params, GetParameters.Request(names=wanted))
        if got is None:
            return []
        return [_parameter(prefix + name, value)
                for name, value in zip(wanted, got.values, strict=True)
                if value.type != RosParameterType.PARAMETER_NOT_SET]

    def _retrain_service(self) -> foxglove.Service:
        def schema(name: str, text: bytes) -> foxglove.MessageSchema:
            return foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
                name=name, encoding="ros2msg", data=text))

        def handler(_request: foxglove.ServiceRequest) -> bytes:
            answer = self._wait(self.retrain, Trigger.Request())
            if answer is None:
                raise RuntimeError(f"{self.topics.services['retrain'].name} did not answer "
                                   f"within {self.call_timeout} s (is the planner running?)")
            return bytes(serialize_message(answer))

        return foxglove.Service(
            self.topics.services["retrain"].name,
            schema=foxglove.ServiceSchema("std_srvs/srv/Trigger",
                                          request=schema("std_srvs/srv/Trigger_Request", b""),
                                          response=schema("std_srvs/srv/Trigger_Response",
                                                          TRIGGER_SCHEMA)),
            handler=handler)

    def destroy_node(self) -> None:
        """Stop the server, then the node."""
        server = getattr(self, "server", None)
        if server is not None:
            server.stop()
        super().destroy_node()


def _relay(channel: foxglove.Channel,
           convert: Callable[[bytes], bytes] | None = None) -> Callable[[bytes], None]:
    def sink(raw: bytes) -> None:
        if channel.has_sinks():
            channel.log(convert(raw) if convert is not None else raw)
    return sink


def _parameter(name: str, value: Any) -> foxglove.Parameter:
    native = parameter_value_to_python(value)
    if value.type == RosParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(native), type=foxglove.ParameterType.Float64)
    if value.type == RosParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(v) for v in native],
                                  type=foxglove.ParameterType.Float64Array)
    if value.type == RosParameterType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(native),
                                  type=foxglove.ParameterType.ByteArray)
    if isinstance(native, (list, tuple)) or hasattr(native, "tolist"):
        native = list(native)
    return foxglove.Parameter(name, value=native)


class _Listener(ServerListener):
    """The server's callbacks (on its own threads)."""

    def __init__(self, node: FoxgloveBridge) -> None:
        self.node = node

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.node.request(channel.topic, +1)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.node.request(channel.topic, -1)

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        return self.node.planner_parameters(param_names)

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        self.node.server.publish_status(
            "the planner's parameters are read-only here: use arl retrain --updates or ros2 "
            "param set", foxglove.StatusLevel.Warning)
        return self.node.planner_parameters([p.name for p in parameters])


def _spin(node: FoxgloveBridge, executor: Executor) -> None:
    """Spin on rclpy's events executor (C++; no wait set rebuilt for each message, which is
    most of what relaying costs with the default executor), logging and dropping an exception
    a callback raises, as every node does."""
    executor.remove_node(node)
    events = EventsExecutor(context=executor.context)
    events.add_node(node)
    try:
        spin_forgiving(node, events)
    finally:
        events.remove_node(node)
        events.shutdown()


def main(args: list[str] | None = None) -> None:
    """Run the Foxglove server node until shutdown."""
    run_node(NODE_NAME, FoxgloveBridge, args, spin=_spin)


if __name__ == "__main__":
    main()
