"""``fleet topic list|info|echo|hz|bw|pub``: the ``ros2 topic`` verbs for a running fleet.

They join the graph of ``--domain-id`` (or ROS_DOMAIN_ID) with LOCALHOST discovery,
wait for discovery before answering, and exit 1 with a clear message for an unknown
topic or type.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import time
from collections import deque

import yaml

from .message_text import (
    TopicError,
    add_qos_arguments,
    fill_message,
    flatten,
    message_class,
    message_to_dict,
    qos_from_args,
    select_field,
)

OWN_TOPICS = {'/rosout', '/parameter_events'}


class GraphClient:
    def __init__(self, domain_id: int | None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        if domain_id is not None:
            os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'fleet_topic_{os.getpid()}', context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def topics(self, settle: float = 1.0, timeout: float = 5.0) -> dict[str, list[str]]:
        """Topic names and types once discovery has settled (stable for ``settle`` s)."""
        deadline = time.monotonic() + timeout
        last, stable_since = None, time.monotonic()
        while time.monotonic() < deadline:
            current = {n: t for n, t in self.node.get_topic_names_and_types() if n not in OWN_TOPICS}
            if current != last:
                last, stable_since = current, time.monotonic()
            elif current and time.monotonic() - stable_since >= settle:
                break
            time.sleep(0.1)
        return last or {}

    def wait_for_topic(self, topic: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for name, types in self.node.get_topic_names_and_types():
                if name == topic:
                    return types[0]
            time.sleep(0.1)
        raise TopicError(f'unknown topic {topic!r} (not seen within {timeout:g} s on ROS_DOMAIN_ID='
                         f'{os.environ.get("ROS_DOMAIN_ID", "0")})')

    def qos_for(self, topic: str):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        infos = self.node.get_publishers_info_by_topic(topic)
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos) and infos
        latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def cmd_list(args, client: GraphClient) -> int:
    topics = client.topics(timeout=args.timeout)
    if args.count_topics:
        print(len(topics))
        return 0
    for name in sorted(topics):
        print(f'{name} [{", ".join(topics[name])}]' if args.show_types else name)
    return 0


def _qos_text(profile) -> str:
    def name(value):
        return getattr(value, 'name', str(value))
    return (f'  QoS profile:\n    Reliability: {name(profile.reliability)}\n    History (Depth): '
            f'{name(profile.history)} ({profile.depth})\n    Durability: {name(profile.durability)}\n'
            f'    Lifespan: {profile.lifespan}\n    Deadline: {profile.deadline}\n'
            f'    Liveliness: {name(profile.liveliness)}\n')


def cmd_info(args, client: GraphClient) -> int:
    type_name = client.wait_for_topic(args.topic, args.timeout)
    publishers = client.node.get_publishers_info_by_topic(args.topic)
    subscriptions = [s for s in client.node.get_subscriptions_info_by_topic(args.topic)
                     if s.node_name != client.node.get_name()]
    print(f'Type: {type_name}\n\nPublisher count: {len(publishers)}\n')
    if args.verbose:
        for info in publishers:
            print(f'Node name: {info.node_name}\nNode namespace: {info.node_namespace}\nTopic type: {info.topic_type}\n'
                  f'Endpoint type: PUBLISHER\n' + _qos_text(info.qos_profile))
    print(f'Subscription count: {len(subscriptions)}\n')
    if args.verbose:
        for info in subscriptions:
            print(f'Node name: {info.node_name}\nNode namespace: {info.node_namespace}\nTopic type: {info.topic_type}\n'
                  f'Endpoint type: SUBSCRIPTION\n' + _qos_text(info.qos_profile))
    return 0


def _run_until(client: GraphClient, done, timeout: float | None) -> None:
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))
    deadline = None if timeout is None else time.monotonic() + timeout
    while not stop and not done() and (deadline is None or time.monotonic() < deadline):
        client.executor.spin_once(timeout_sec=0.1)


def cmd_echo(args, client: GraphClient) -> int:
    type_name = client.wait_for_topic(args.topic, args.discovery)
    kind = message_class(type_name)
    received = [0]

    def on_message(msg) -> None:
        if args.once and received[0]:
            return
        received[0] += 1
        value = select_field(msg, args.field)
        data = message_to_dict(value)
        if args.csv:
            print(','.join(flatten(data)), flush=True)
        else:
            text = yaml.safe_dump(data, sort_keys=False, default_flow_style=False) if isinstance(data, (dict, list)) \
                else f'{data}\n'
            print(text + '---', flush=True)

    client.node.create_subscription(kind, args.topic, on_message, qos_from_args(args, client.qos_for(args.topic)))
    _run_until(client, lambda: args.once and received[0] > 0, args.timeout)
    if args.once and not received[0]:
        print(f'fleet topic echo: no message on {args.topic} within {args.timeout} s', file=sys.stderr)
        return 1
    return 0


def cmd_type(args, client: GraphClient) -> int:
    print(client.wait_for_topic(args.topic, args.timeout))
    return 0


def cmd_find(args, client: GraphClient) -> int:
    for name, types in sorted(client.topics(timeout=args.timeout).items()):
        if args.type in types:
            print(name)
    return 0


def cmd_hz(args, client: GraphClient) -> int:
    from rclpy.parameter import Parameter
    type_name = client.wait_for_topic(args.topic, args.discovery)
    kind = message_class(type_name)
    sim_time = not args.wall_time and any(n == '/clock' for n, _ in client.node.get_topic_names_and_types())
    if sim_time:
        client.node.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
    clock = client.node.get_clock()
    arrivals: deque[float] = deque(maxlen=args.window + 1)
    last_print = [time.monotonic()]
    printed = [0]

    def on_message(msg) -> None:
        # on sim time the /clock only ticks every planner period: a stamped message
        # carries its exact sim time, so use it
        if sim_time and hasattr(msg, 'header'):
            arrivals.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        else:
            arrivals.append(clock.now().nanoseconds / 1e9)
        if time.monotonic() - last_print[0] >= 1.0:
            last_print[0] = time.monotonic()
            report()

    def report() -> None:
        intervals = [b - a for a, b in zip(arrivals, list(arrivals)[1:]) if b > a]  # repeats carry no interval
        if not intervals:
            return
        mean = statistics.fmean(intervals)
        deviation = statistics.pstdev(intervals) if len(intervals) > 1 else 0.0
        print(f'average rate: {1.0 / mean:.3f}{" (sim time)" if sim_time else ""}\n'
              f'\tmin: {min(intervals):.3f}s max: {max(intervals):.3f}s std dev: {deviation:.5f}s '
              f'window: {len(intervals) + 1}', flush=True)
        printed[0] += 1

    client.node.create_subscription(kind, args.topic, on_message, client.qos_for(args.topic))
    _run_until(client, lambda: args.count is not None and printed[0] >= args.count, args.timeout)
    if not printed[0]:
        report()
    return 0 if printed[0] else 1


def cmd_bw(args, client: GraphClient) -> int:
    """Bytes per second of the serialized messages, over the last ``--window`` messages."""
    type_name = client.wait_for_topic(args.topic, args.discovery)
    kind = message_class(type_name)
    arrivals: deque[tuple[float, int]] = deque(maxlen=args.window)
    last_print, printed = [time.monotonic()], [0]

    def on_message(data: bytes) -> None:
        arrivals.append((time.monotonic(), len(data)))
        if time.monotonic() - last_print[0] >= 1.0:
            last_print[0] = time.monotonic()
            report()

    def report() -> None:
        if len(arrivals) < 2:
            return
        span = arrivals[-1][0] - arrivals[0][0]
        sizes = [size for _, size in arrivals]
        rate = sum(sizes[1:]) / span if span > 0 else 0.0
        print(f'{_bytes(rate)}/s from {len(sizes)} messages\n\tMessage size mean: {_bytes(statistics.fmean(sizes))} '
              f'min: {_bytes(min(sizes))} max: {_bytes(max(sizes))}', flush=True)
        printed[0] += 1

    client.node.create_subscription(kind, args.topic, on_message, client.qos_for(args.topic), raw=True)
    _run_until(client, lambda: args.count is not None and printed[0] >= args.count, args.timeout)
    if not printed[0]:
        report()
    return 0 if printed[0] else 1


def _bytes(value: float) -> str:
    for unit in ('B', 'KB', 'MB'):
        if value < 1000.0 or unit == 'MB':
            return f'{value:.2f} {unit}'
        value /= 1000.0
    return f'{value:.2f} MB'


def cmd_pub(args, client: GraphClient) -> int:
    """Publish one message built from YAML ``--once``, or at ``--rate`` Hz (``--times`` or until Ctrl-C)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    kind = message_class(args.type)
    try:
        data = yaml.safe_load(args.values) if args.values else {}
    except yaml.YAMLError as error:
        raise TopicError(f'values: not valid YAML: {error}') from None
    def now():
        return client.node.get_clock().now().to_msg()

    msg = fill_message(kind(), data or {}, now=now)
    refresh = any(text in (args.values or '') for text in ('now', 'auto'))  # a stamp per message
    publisher = client.node.create_publisher(kind, args.topic, qos_from_args(args, QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE)))
    deadline = time.monotonic() + args.wait_matching
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        client.executor.spin_once(timeout_sec=0.05)
    times = 1 if args.once else args.times
    sent = 0
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))
    next_time = time.monotonic()
    while not stop and (times is None or sent < times):
        if refresh:
            msg = fill_message(kind(), data or {}, now=now)
        publisher.publish(msg)
        sent += 1
        print(f'publishing #{sent}: {message_to_dict(msg)}', flush=True)
        next_time += 1.0 / args.rate
        while not stop and time.monotonic() < next_time and (times is None or sent < times):
            client.executor.spin_once(timeout_sec=max(0.0, min(0.05, next_time - time.monotonic())))
    from rclpy.duration import Duration
    # reliable: until every matched reader has acknowledged (one that matched late asks again)
    publisher.wait_for_all_acked(Duration(seconds=2.0))
    return 0


def run_on_graph(handler, args: argparse.Namespace, tool: str) -> int:
    """``handler(args, client)`` on the graph of ``--domain-id``; a TopicError is printed
    as ``fleet TOOL: reason`` (exit 1); the client is closed on every path."""
    client = GraphClient(args.domain_id)
    try:
        return handler(args, client)
    except TopicError as error:
        print(f'fleet {tool}: {error}', file=sys.stderr)
        return 1
    finally:
        client.close()


def cmd_topic(args: argparse.Namespace) -> int:
    handlers = {'list': cmd_list, 'info': cmd_info, 'echo': cmd_echo, 'hz': cmd_hz, 'bw': cmd_bw, 'pub': cmd_pub,
                'type': cmd_type, 'find': cmd_find}
    return run_on_graph(handlers[args.topic_command], args, 'topic')


def add_parser(sub) -> None:
    topic = sub.add_parser('topic', help='list, inspect, echo and time topics of a running graph')
    topic_sub = topic.add_subparsers(dest='topic_command', required=True)

    def common(parser):
        parser.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: the environment\'s)')
        parser.set_defaults(func=cmd_topic)
        return parser

    listing = common(topic_sub.add_parser('list', help='topic names'))
    listing.add_argument('-t', '--show-types', action='store_true')
    listing.add_argument('-c', '--count-topics', action='store_true')
    listing.add_argument('--timeout', type=float, default=5.0, help='discovery time limit [s]')
    kind = common(topic_sub.add_parser('type', help="a topic's type"))
    kind.add_argument('topic')
    kind.add_argument('--timeout', type=float, default=5.0, help='discovery time limit [s]')
    find = common(topic_sub.add_parser('find', help='the topics of a type'))
    find.add_argument('type', help='e.g. nav_msgs/msg/Odometry')
    find.add_argument('--timeout', type=float, default=5.0, help='discovery time limit [s]')
    info = common(topic_sub.add_parser('info', help='type, publishers and subscriptions'))
    info.add_argument('topic')
    info.add_argument('-v', '--verbose', action='store_true')
    info.add_argument('--timeout', type=float, default=5.0)
    echo = common(topic_sub.add_parser('echo', help='print messages as YAML documents'))
    echo.add_argument('topic')
    echo.add_argument('--once', action='store_true')
    echo.add_argument('--field', help='print only this field, e.g. pose.pose.position')
    echo.add_argument('--csv', action='store_true')
    echo.add_argument('--timeout', type=float, help='stop after S seconds')
    echo.add_argument('--discovery', type=float, default=5.0)
    add_qos_arguments(echo)
    hz = common(topic_sub.add_parser('hz', help='publishing rate (sim time when /clock exists)'))
    hz.add_argument('topic')
    hz.add_argument('--window', type=int, default=10000)
    hz.add_argument('--wall-time', action='store_true')
    hz.add_argument('--timeout', type=float, help='stop after S seconds')
    hz.add_argument('--count', type=int, help='stop after N reports')
    hz.add_argument('--discovery', type=float, default=5.0)
    bw = common(topic_sub.add_parser('bw', help='bandwidth: bytes per second of the serialized messages'))
    bw.add_argument('topic')
    bw.add_argument('--window', type=int, default=100)
    bw.add_argument('--timeout', type=float, help='stop after S seconds')
    bw.add_argument('--count', type=int, help='stop after N reports')
    bw.add_argument('--discovery', type=float, default=5.0)
    pub = common(topic_sub.add_parser('pub', help='publish a message given as YAML (once or at a rate)'))
    pub.add_argument('topic')
    pub.add_argument('type', help='message type, e.g. geometry_msgs/msg/PoseStamped')
    pub.add_argument('values', nargs='?', help="YAML mapping of fields, e.g. \"{header: auto, pose: {position: {z: "
                     "2.0}}}\" (a Time given as now, a Header as auto: stamped now, as ros2 topic pub)")
    add_qos_arguments(pub)
    pub.add_argument('--once', action='store_true', help='publish one message and exit')
    pub.add_argument('-r', '--rate', type=float, default=1.0, help='messages per second (default 1)')
    pub.add_argument('-t', '--times', type=int, help='publish this many messages, then exit')
    pub.add_argument('--wait-matching', type=float, default=2.0,
                     help='wait up to S s for a subscription before the first message')
