"""The Foxglove WebSocket protocol on 127.0.0.1, served by the Foxglove SDK, as
foxglove_bridge serves it to the Foxglove app:

- every fleet topic is a channel with its ``ros2msg`` schema and ``cdr`` messages, as a
  bag holds them; a topic is read from ROS only while a client subscribes to it (the
  on-board layouts send per-tick topics only while someone reads them);
- the fleet nodes' parameters, named ``<node>.<parameter>`` (``/uav1/controller.fsmc.k_z``),
  are read and set through each node's parameter services, so a set takes the
  live-parameter path and a refusal reaches the client as a status message;
- a client may publish ``geometry_msgs/PoseStamped`` on ``/goal_pose`` (JSON or CDR), which
  the planner takes as the leader's goal;
- in lockstep the server's time is the fleet's ``/clock`` (sim time), and each message is
  logged at its stamp (at the last ``/clock`` if it has none).

``FoxgloveServer`` is a node on the caller's context, spun by its own executor thread.
"""
from __future__ import annotations

import json
import queue
import struct
import threading
from typing import Any, Mapping

import foxglove
import rclpy
from foxglove.websocket import Capability, Parameter, ServerListener, StatusLevel
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter as RosParameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from fleet_bringup.cli.graph_tools import parameter_value
from fleet_bringup.cli.message_text import TopicError, fill_message
from fleet_bringup.live import FOXGLOVE_PORT
from fleet_common.message_types import fleet_typestore, message_class

HOST = '127.0.0.1'  # never another address
# the server's time goes out at most once per this much of it: each is a control message,
# and a client behind by the SDK's queue (1024) of them is disconnected
TIME_STEP_NS = 10_000_000
# a bag's messages a client may fall behind by before the oldest is dropped (SDK: 1024)
BAG_BACKLOG = 100_000
CLIENT_TOPICS = {'/goal_pose': 'geometry_msgs/msg/PoseStamped'}  # what a client may publish
CALL_TIMEOUT = 5.0  # s for a node's parameter service to answer


def ros2msg_schema(typestore, msgtype: str):
    """The ``ros2msg`` schema of ``msgtype`` (its definition with its dependencies, as
    rosbag2's MCAP storage writes it)."""
    text, _ = typestore.generate_msgdef(msgtype, ros_version=2)
    return foxglove.Schema(name=msgtype, encoding='ros2msg', data=text.encode())


def starts_with_stamp(typestore, msgtype: str) -> bool:
    """Whether a ``msgtype`` message begins with a time (a Header's stamp, a Clock's clock)."""
    first = typestore.fielddefs[msgtype][1][0][1]
    return first[1] in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')


def cdr_stamp_ns(raw: bytes) -> int:
    """The leading time of a little-endian CDR message that begins with one (after the
    4-byte encapsulation header: int32 sec, uint32 nanosec)."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def split_parameter_name(full: str) -> tuple[str, str]:
    """``/uav1/controller.fsmc.k_z`` -> (``/uav1/controller``, ``fsmc.k_z``); ValueError
    for a name with no node."""
    node, dot, name = full.partition('.')
    if not node.startswith('/') or not dot or not name:
        raise ValueError(f'parameter {full!r}: expected <node>.<name>, e.g. /uav1/controller.fsmc.k_z')
    return node, name


class FoxgloveServer(ServerListener):
    """Serves ``topics`` ({topic: type}) of the fleet on ``port`` (0: any free one), with
    the parameters of ``nodes`` and client publishing on ``/goal_pose``."""

    def __init__(self, context, topics: Mapping[str, str], nodes: list[str], port: int = FOXGLOVE_PORT,
                 sim_time: bool = False) -> None:
        self.node = rclpy.create_node('fleet_foxglove', context=context)
        self.qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.types = dict(topics)
        store = fleet_typestore()
        self.channels = {topic: foxglove.Channel(topic, schema=ros2msg_schema(store, msgtype), message_encoding='cdr')
                         for topic, msgtype in self.types.items()}
        self.stamped = {topic for topic, msgtype in self.types.items() if starts_with_stamp(store, msgtype)}
        self.subscribed: dict[str, int] = {}
        self.subscriptions: dict[str, Any] = {}
        self.requests: queue.Queue = queue.Queue()  # (topic, +1 / -1) from the server's threads
        self.clock_ns = 0
        self.sim_time = sim_time
        self.clients = {name: (self.node.create_client(ListParameters, f'{name}/list_parameters'),
                               self.node.create_client(GetParameters, f'{name}/get_parameters'),
                               self.node.create_client(SetParameters, f'{name}/set_parameters'))
                        for name in nodes}
        self.publishers = {topic: self.node.create_publisher(message_class(msgtype), topic, 10)
                           for topic, msgtype in CLIENT_TOPICS.items()}
        self.client_channels: dict[tuple[int, int], tuple[str, str]] = {}  # (client, channel) -> topic, encoding
        if sim_time:
            self.node.create_subscription(message_class('rosgraph_msgs/msg/Clock'), '/clock', self._on_clock,
                                          self.qos, raw=True)
        self.node.create_timer(0.05, self._apply_requests)
        capabilities = [Capability.ClientPublish, Capability.Parameters] + ([Capability.Time] if sim_time else [])
        self.server = foxglove.start_server(name='fleet', host=HOST, port=port, capabilities=capabilities,
                                            server_listener=self, supported_encodings=['cdr', 'json'])
        self.port = self.server.port
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.spinner = threading.Thread(target=self._spin, daemon=True)
        self.spinner.start()

    @property
    def url(self) -> str:
        return f'ws://{HOST}:{self.port}'

    def _spin(self) -> None:
        while not self.stop.is_set() and self.node.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # the context shut down under us: the run is over
                return

    def close(self) -> None:
        self.server.stop()
        self.stop.set()
        self.spinner.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()

    # data: a ROS subscription per topic a client subscribes to, made on the executor's thread
    def on_subscribe(self, client, channel) -> None:
        self.requests.put((channel.topic, 1))

    def on_unsubscribe(self, client, channel) -> None:
        self.requests.put((channel.topic, -1))

    def _apply_requests(self) -> None:
        while not self.requests.empty():
            topic, change = self.requests.get_nowait()
            self.subscribed[topic] = max(self.subscribed.get(topic, 0) + change, 0)
            if self.subscribed[topic] and topic not in self.subscriptions:
                channel = self.channels[topic]
                stamped = topic in self.stamped
                self.subscriptions[topic] = self.node.create_subscription(
                    message_class(self.types[topic]), topic, lambda raw, c=channel, s=stamped: self._log(c, raw, s),
                    self.qos, raw=True)
            elif not self.subscribed[topic] and topic in self.subscriptions:
                self.node.destroy_subscription(self.subscriptions.pop(topic))

    def _log(self, channel, raw: bytes, stamped: bool) -> None:
        """Logged at its stamp in lockstep (sim time; else at the last /clock), on arrival
        in realtime."""
        raw = bytes(raw)
        if not self.sim_time:
            channel.log(raw, log_time=self.node.get_clock().now().nanoseconds)
        else:
            channel.log(raw, log_time=cdr_stamp_ns(raw) if stamped and raw[1] == 1 else self.clock_ns)

    def _on_clock(self, raw: bytes) -> None:
        stamp = deserialize_message(bytes(raw), message_class('rosgraph_msgs/msg/Clock')).clock
        self.clock_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        self.server.broadcast_time(self.clock_ns)

    # parameters: the nodes' own services, called from the server's thread
    def _call(self, client, request):
        if not client.service_is_ready():
            raise TimeoutError(f'{client.srv_name}: not offered')
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(CALL_TIMEOUT):
            client.remove_pending_request(future)
            raise TimeoutError(f'{client.srv_name}: no answer within {CALL_TIMEOUT:g} s')
        return future.result()

    def _node_parameters(self, node: str, names: list[str] | None = None) -> list:
        lister, getter, _ = self.clients[node]
        names = names if names is not None else list(self._call(lister, ListParameters.Request()).result.names)
        values = self._call(getter, GetParameters.Request(names=names)).values
        return [Parameter(f'{node}.{name}', value=parameter_value(value))
                for name, value in zip(names, values) if value.type != 0]

    def on_get_parameters(self, client, param_names: list[str], request_id: str | None = None) -> list:
        wanted: dict[str, list[str] | None] = {}
        if not param_names:
            wanted = {node: None for node in self.clients}
        for full in param_names:
            try:
                node, name = split_parameter_name(full)
            except ValueError:
                continue
            if node in self.clients:
                wanted.setdefault(node, []).append(name)
        found = []
        for node, names in wanted.items():
            try:
                found += self._node_parameters(node, names)
            except TimeoutError as error:
                self._status(str(error))
        return found

    def on_set_parameters(self, client, parameters: list, request_id: str | None = None) -> list:
        by_node: dict[str, list[tuple[str, Any]]] = {}
        for parameter in parameters:
            try:
                node, name = split_parameter_name(parameter.name)
                if node not in self.clients:
                    raise ValueError(f'parameter {parameter.name!r}: {node} is not a node of this fleet')
            except ValueError as error:
                self._status(str(error))
                continue
            by_node.setdefault(node, []).append((name, parameter.get_value()))
        result = []
        for node, items in by_node.items():
            try:
                current = {p.name.split('.', 1)[1]: p.get_value() for p in
                           self._node_parameters(node, [name for name, _ in items])}
                request = SetParameters.Request(parameters=[
                    RosParameter(name, value=float(value) if isinstance(current.get(name), float) and
                                 isinstance(value, int) else value).to_parameter_msg() for name, value in items])
                for (name, value), answer in zip(items, self._call(self.clients[node][2], request).results):
                    if not answer.successful:
                        self._status(f'{node}.{name} = {value!r} refused: {answer.reason}')
                result += self._node_parameters(node, [name for name, _ in items])
            except TimeoutError as error:
                self._status(str(error))
        return result

    def _status(self, message: str) -> None:
        self.node.get_logger().warning(f'foxglove: {message}')
        self.server.publish_status(message, StatusLevel.Error)

    # client publishing: /goal_pose only
    def on_client_advertise(self, client, channel) -> None:
        if channel.topic not in CLIENT_TOPICS:
            self._status(f'{channel.topic}: a client may publish on {sorted(CLIENT_TOPICS)} only; ignored')
            return
        self.client_channels[(client.id, channel.id)] = (channel.topic, channel.encoding)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self.client_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        found = self.client_channels.get((client.id, client_channel_id))
        if found is None:
            return
        topic, encoding = found
        try:
            if encoding == 'json':
                message = fill_message(message_class(CLIENT_TOPICS[topic])(), json.loads(bytes(data)))
                self.publishers[topic].publish(message)
            else:
                self.publishers[topic].publish(bytes(data))
        except (TopicError, ValueError) as error:
            self._status(f'{topic}: {error}; not published')


class TimeBroadcast:
    """Which times to send: the first, then one at least ``step_ns`` after the last sent
    (or earlier: a bag played again starts over)."""

    def __init__(self, step_ns: int = TIME_STEP_NS) -> None:
        self.step_ns, self.last_ns = step_ns, None

    def due(self, time_ns: int) -> bool:
        if self.last_ns is not None and 0 <= time_ns - self.last_ns < self.step_ns:
            return False
        self.last_ns = time_ns
        return True


class BagFoxgloveServer(ServerListener):
    """``fleet bag play --foxglove``: the bag's topics as channels with the schemas the bag
    holds, each message logged at its bag time (the server's time, too)."""

    def __init__(self, connections, port: int = FOXGLOVE_PORT) -> None:
        self.channels = {c.id: foxglove.Channel(c.topic, message_encoding='cdr', schema=foxglove.Schema(
            name=c.msgtype, encoding='ros2msg', data=c.msgdef.data.encode())) for c in connections}
        self.subscribed, self.left = threading.Event(), threading.Event()
        self.subscriptions = 0
        self.lock = threading.Lock()
        self.server = foxglove.start_server(name='fleet bag', host=HOST, port=port, capabilities=[Capability.Time],
                                            server_listener=self, message_backlog_size=BAG_BACKLOG)
        self.times = TimeBroadcast()
        self.url = f'ws://{HOST}:{self.server.port}'

    def on_subscribe(self, client, channel) -> None:
        with self.lock:
            self.subscriptions += 1
            self.left.clear()
        self.subscribed.set()

    def on_unsubscribe(self, client, channel) -> None:  # also when a client goes
        with self.lock:
            self.subscriptions -= 1
            if self.subscriptions <= 0:
                self.left.set()

    def log(self, connection_id: int, raw: bytes, timestamp: int) -> None:
        if self.times.due(timestamp):
            self.server.broadcast_time(timestamp)
        self.channels[connection_id].log(bytes(raw), log_time=timestamp)

    def close(self) -> None:
        self.server.stop()
