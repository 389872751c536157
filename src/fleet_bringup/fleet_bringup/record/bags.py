"""``fleet bag info|play``, ``fleet record`` and ``fleet report``: rosbag2 bags via rosbags."""
from __future__ import annotations

import argparse
import datetime
import json
import os
import signal
import sys
import time
from pathlib import Path

import yaml
from rosbags.rosbag2 import Reader

from fleet_bringup.live import FOXGLOVE_PORT
from fleet_bringup.run.process_plan import RECORD_COMPRESSIONS
from fleet_common.message_types import fleet_typestore, message_class
from fleet_common.validation import ConfigError


def _metadata(bag: Path) -> dict:
    path = Path(bag) / 'metadata.yaml'
    if not path.exists():
        raise ConfigError(f'bag: {str(bag)!r} is not a rosbag2 directory (no metadata.yaml)')
    return yaml.safe_load(path.read_text())['rosbag2_bagfile_information']


def _time_text(ns: int) -> str:
    moment = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return f'{moment:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000:09d} ({ns / 1e9:.9f})'


def bag_info(bag: Path) -> str:
    """The summary ``ros2 bag info`` prints."""
    meta = _metadata(bag)
    size = sum(p.stat().st_size for p in Path(bag).iterdir() if p.is_file())
    with Reader(bag) as reader:
        lines = [f'Files:             {", ".join(meta["relative_file_paths"])}',
                 f'Bag size:          {size / 2 ** 20:.1f} MiB',
                 f'Storage id:        {meta["storage_identifier"]}',
                 f'ROS Distro:        {meta.get("ros_distro", "")}',
                 f'Duration:          {reader.duration / 1e9:.9f}s',
                 f'Start:             {_time_text(reader.start_time)}',
                 f'End:               {_time_text(reader.end_time)}',
                 f'Messages:          {reader.message_count}',
                 'Topic information: ']
        for i, connection in enumerate(sorted(reader.connections, key=lambda c: c.topic)):
            prefix = 'Topic information: ' if i == 0 else '                   '
            line = (f'Topic: {connection.topic} | Type: {connection.msgtype} | Count: {connection.msgcount} | '
                    f'Serialization Format: {connection.ext.serialization_format}')
            if i == 0:
                lines[-1] = prefix + line
            else:
                lines.append(prefix + line)
    return '\n'.join(lines)


PER_TICK = {'odom', 'cmd_wrench', 'controller_state', 'rotor_speeds'}
PER_PLANNER_TICK = {'odom_throttle', 'reference_pose', 'clock'}


def expected_spacing(meta: dict) -> dict[str, int]:
    """Stamp spacing (ns) of each topic of a lockstep fleet bag, from its scenario; empty
    for other bags (their topics have no fixed spacing)."""
    custom = meta.get('custom_data') or {}
    if custom.get('fleet.mode', 'lockstep') != 'lockstep' or 'fleet.scenario' not in custom:
        return {}
    from fleet_bringup.scenario import parse_scenario
    clock = parse_scenario(yaml.safe_load(custom['fleet.scenario'])).clock
    spacing = {}
    for topic in (t['topic_metadata']['name'] for t in meta['topics_with_message_count']):
        name = topic.rsplit('/', 1)[-1]
        if name in PER_TICK:
            spacing[topic] = clock.sample_time_ns
        elif name in PER_PLANNER_TICK:
            spacing[topic] = clock.sample_time_ns * clock.planner_period_ticks
    return spacing


def stamp_defects(bag: Path) -> dict[str, dict[str, int]]:
    """Per topic, messages whose stamp repeats the one before (``duplicates``) and, in a
    lockstep fleet bag, steps longer than the topic's spacing (``gaps``: ticks missing).
    ``/diagnostics`` and ``/parameter_events`` (many writers, events) are not checked."""
    from fleet_bringup.record.bag_recorder import UNDEDUPLICATED_TOPICS
    spacing = expected_spacing(_metadata(bag))
    last: dict[str, int] = {}
    defects: dict[str, dict[str, int]] = {}
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic not in UNDEDUPLICATED_TOPICS]
        for connection, stamp, _ in reader.messages(connections=connections):
            topic = connection.topic
            previous = last.get(topic)
            if previous is not None:
                found = defects.setdefault(topic, {'duplicates': 0, 'gaps': 0})
                if stamp == previous:
                    found['duplicates'] += 1
                elif topic in spacing and stamp - previous > spacing[topic]:
                    found['gaps'] += 1
            last[topic] = stamp
    return {topic: found for topic, found in defects.items() if found['duplicates'] or found['gaps']}


PLAY_DEPTH = 2000  # samples each play publisher keeps for its reliable readers (4 s of odometry)


def _qos_from_offered(connection):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    offered = connection.ext.offered_qos_profiles
    reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    if offered:
        reliability = ReliabilityPolicy(offered[0].reliability.value)
        durability = DurabilityPolicy(offered[0].durability.value)
    # deep: a reliable reader that falls behind (a busy host) still gets every sample
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PLAY_DEPTH, reliability=reliability, durability=durability)


PLAY_SETTLE_S = 0.5
DEFAULT_WAIT_FOR_ALL_ACKED_MS = 10_000


class ClockPublisher:
    """``/clock`` at ``hz`` wall-clock rate during a playback, from the bag's time."""

    def __init__(self, node, hz: float, rate: float) -> None:
        from rosgraph_msgs.msg import Clock
        if hz <= 0:
            raise ConfigError(f'--clock: must be > 0 Hz, got {hz!r}')
        self.message, self.period, self.rate = Clock(), 1.0 / hz, rate
        self.publisher = node.create_publisher(Clock, '/clock', 10)
        self.next = 0.0  # the wall time of the next tick (set at each start)

    def publish_until(self, due: float, start_wall: float, start_bag: int) -> bool:
        """Publish the clock tick due before ``due`` (sleeping until it); False if none is."""
        if self.next >= due:
            return False
        time.sleep(max(0.0, self.next - time.monotonic()))
        bag_ns = start_bag + int(max(self.next - start_wall, 0.0) * self.rate * 1e9)
        self.message.clock.sec, self.message.clock.nanosec = divmod(bag_ns, 1_000_000_000)
        self.publisher.publish(self.message)
        self.next += self.period
        return True


def play(bag: Path, rate: float = 1.0, topics: list[str] | None = None, wait_for_subscribers: float = 0.0,
         wait_for_all_acked_ms: int = DEFAULT_WAIT_FOR_ALL_ACKED_MS, foxglove: int | None = None,
         loop: bool = False, clock_hz: float | None = None) -> int:
    """Republish the bag's serialized messages with their original spacing (``/clock`` too);
    at the end, wait up to ``wait_for_all_acked_ms`` (0: for ever, < 0: not at all) until
    every reliable subscriber has acknowledged every message, so that what a busy reader
    lost in transit is resent before the player's writers go. ``foxglove``: also serve them
    on that port (``live.foxglove_server``), from when a Foxglove client first subscribes
    until every client has left. ``loop``: again from the start until Ctrl-C. ``clock_hz``:
    ``/clock`` from the bag's time at that rate, instead of the bag's own ``/clock``."""
    import rclpy

    from fleet_common.dds_profile import use_fleet_dds_profile
    if rate <= 0:
        raise ConfigError(f'--rate: must be > 0, got {rate!r}')
    use_fleet_dds_profile()  # a reliable reader that misses a sample gets it back within 50 ms
    rclpy.init()
    node = rclpy.create_node('fleet_bag_player')
    published, server = [0], None
    try:
        with Reader(bag) as reader:
            connections = [c for c in reader.connections if (not topics or c.topic in topics)
                           and not (clock_hz and c.topic == '/clock')]
            publishers = {c.id: node.create_publisher(message_class(c.msgtype), c.topic, _qos_from_offered(c))
                          for c in connections}
            if foxglove is not None:
                from fleet_bringup.live.foxglove_server import BagFoxgloveServer
                server = BagFoxgloveServer(connections, foxglove)
                print(f'foxglove: {server.url}; playing once a client subscribes', flush=True)
                while not server.subscribed.wait(0.1):
                    pass
            time.sleep(1.0)  # discovery
            deadline = time.monotonic() + wait_for_subscribers
            while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in publishers.values()):
                time.sleep(0.05)
            if wait_for_subscribers > 0:
                # our writers have matched; a volatile reader drops what arrives before it
                # has matched us in turn, which DDS does a moment later in its own process
                time.sleep(PLAY_SETTLE_S)
            clock = ClockPublisher(node, clock_hz, rate) if clock_hz else None
            while True:
                _play_once(reader.messages(connections=connections), publishers, rate, clock, server, published)
                if not loop:
                    break
            if server is not None:  # what the server still holds reaches its clients
                print('foxglove: played; serving until every client has left', flush=True)
                while not server.left.wait(0.1):
                    pass
            _wait_for_acks(publishers.values(), wait_for_all_acked_ms)
    except (KeyboardInterrupt, Exception) as error:  # Ctrl-C, or a publish under the context it ended
        if not isinstance(error, KeyboardInterrupt) and rclpy.ok():
            raise
    finally:
        if server is not None:
            server.close()
        node.destroy_node()
        rclpy.try_shutdown()
    print(f'played {published[0]} messages')
    return 0


def _play_once(messages, publishers: dict, rate: float, clock, server, published: list[int]) -> None:
    """Each message at its bag time's offset from the first (divided by ``rate``), with the
    clock's ticks in between; ``published[0]`` counts them."""
    start_wall, start_bag = time.monotonic(), None
    if clock is not None:
        clock.next = start_wall
    for connection, timestamp, raw in messages:
        start_bag = timestamp if start_bag is None else start_bag
        due = start_wall + (timestamp - start_bag) / 1e9 / rate
        while clock is not None and clock.publish_until(due, start_wall, start_bag):
            pass
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publishers[connection.id].publish(bytes(raw))
        if server is not None:
            server.log(connection.id, raw, timestamp)
        published[0] += 1


def _wait_for_acks(publishers, wait_ms: int) -> None:
    """Up to ``wait_ms`` (0: for ever, < 0: not at all) until every reliable subscriber has
    acknowledged every message."""
    from rclpy.duration import Duration
    from rclpy.qos import ReliabilityPolicy
    if wait_ms < 0:
        return
    timeout = Duration(seconds=1e9) if wait_ms == 0 else Duration(nanoseconds=wait_ms * 1_000_000)
    for publisher in publishers:
        if publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE and not publisher.wait_for_all_acked(timeout):
            print(f'{publisher.topic_name}: not acknowledged by every subscriber within {wait_ms} ms', file=sys.stderr)


def report_from_bag(bag: Path, out: Path, animation: str | None = None, animation_speed: float = 5.0) -> dict:
    """metrics.json and figures from the bag alone (scenario from its custom data); with
    ``animation`` (gif or mp4) also OUT/animation.gif|mp4 (``fleet_bringup.analysis.animation``)."""
    from fleet_common.parameter_changes import change_from_status
    from formation_planner.commands import command_from_status

    TYPESTORE = fleet_typestore()
    from fleet_bringup.analysis.report import write_report
    from fleet_bringup.record.record_builder import RecordBuilder
    from fleet_bringup.scenario import parse_scenario
    meta = _metadata(bag)
    custom = meta.get('custom_data') or {}
    if 'fleet.scenario' not in custom:
        raise ConfigError(f'bag: {str(bag)!r} has no fleet.scenario custom data; it was not recorded by fleet run')
    scenario = parse_scenario(yaml.safe_load(custom['fleet.scenario']))
    builder = RecordBuilder(scenario, custom.get('fleet.mode', 'lockstep'))
    wanted = {'odom', 'cmd_wrench', 'controller_state', 'reference_pose'}
    changes, commands = [], []
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic.rsplit('/', 1)[-1] in wanted]
        for connection, _, raw in reader.messages(connections=connections):
            builder.on_message(connection.topic, TYPESTORE.deserialize_cdr(raw, connection.msgtype))
        diagnostics = [c for c in reader.connections if c.topic == '/diagnostics']
        # the applied parameter changes (an empty list would read every connection)
        for connection, _, raw in reader.messages(connections=diagnostics) if diagnostics else ():
            for status in TYPESTORE.deserialize_cdr(raw, connection.msgtype).status:
                values = {v.key: v.value for v in status.values}
                change = change_from_status(status.name, values)
                if change is not None:
                    changes.append(change)
                command = command_from_status(status.name, values)
                if command is not None:
                    commands.append(command)
    wall = float(custom['fleet.wall_time_s']) if 'fleet.wall_time_s' in custom else None
    record = builder.build_record(wall)
    record.meta['parameter_changes'] = sorted(changes, key=lambda c: (c['time'], c['node'], c['name']))
    record.meta['commands'] = sorted(commands, key=lambda c: c['tick'])
    metrics = write_report(record, scenario, out)
    if animation is not None:
        from fleet_bringup.analysis.animation import write_animation
        path = out / f'animation.{animation}'
        frames = write_animation(record, scenario, path, record.meta['parameter_changes'], speed=animation_speed,
                                 progress=sys.stderr.isatty())
        print(f'animation: {path} ({frames} frames, {animation_speed:g} s of the run per second)')
    return metrics


def cmd_bag(args: argparse.Namespace) -> int:
    if args.bag_command == 'info':
        print(bag_info(Path(args.bag)))
        defects = stamp_defects(Path(args.bag))
        if not defects:
            print('Stamps:            no duplicates, no gaps')
        for topic, found in sorted(defects.items()):
            print(f"Stamps:            {topic}: {found['duplicates']} duplicates, {found['gaps']} gaps")
        return 0
    return play(Path(args.bag), args.rate, args.topics.split(',') if args.topics else None, args.wait_for_subscribers,
                args.wait_for_all_acked, args.foxglove, args.loop, args.clock)


def cmd_report(args: argparse.Namespace) -> int:
    metrics = report_from_bag(Path(args.bag), Path(args.out), args.animation_format if args.animation else None,
                              args.animation_speed)
    print(json.dumps({k: metrics.get(k) for k in ('iae', 'max_final_leader_distance_error', 'max_final_pair_distance_error')}))
    print(f'report written to {args.out}/metrics.json')
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """Record chosen (or all) topics of any running ROS 2 graph until Ctrl-C or --duration."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from fleet_bringup.record.bag_recorder import BagRecorder
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: stop.append(s))
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    probe = rclpy.create_node('fleet_record_discovery', context=context)
    deadline = time.monotonic() + args.discovery
    types: dict[str, str] = {}
    while time.monotonic() < deadline and not stop:
        time.sleep(0.1)  # discovery runs in the background; the graph query needs no spinning
        types = {name: kinds[0] for name, kinds in probe.get_topic_names_and_types()}
        if args.topics and all(t in types for t in args.topics):
            break
    probe.destroy_node()
    missing = [t for t in args.topics if t not in types]
    if missing:
        print(f'fleet record: unknown topic(s) {missing}; seen: {sorted(types)}', file=sys.stderr)
        rclpy.try_shutdown(context=context)
        return 1
    recorder = BagRecorder(Path(args.out), context=context, topics=args.topics or None, types=types,
                           compression=args.record_compression)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder.node)
    print(f'fleet record: recording {len(recorder.subscribed)} topic(s) to {args.out}', flush=True)
    started, receiving = time.monotonic(), set()
    try:
        while not stop and (args.duration is None or time.monotonic() - started < args.duration):
            executor.spin_once(timeout_sec=0.1)
            for topic in sorted(set(recorder.counts) - receiving):  # its first message is here
                receiving.add(topic)
                print(f'fleet record: receiving {topic}', flush=True)
    finally:
        recorder.close()
        executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
    print(f'recorded {sum(recorder.counts.values())} messages to {args.out}')
    return 130 if stop and stop[0] == signal.SIGINT else 143 if stop else 0


def add_parsers(sub) -> None:
    bag = sub.add_parser('bag', help='inspect or replay a rosbag2 bag')
    bag_sub = bag.add_subparsers(dest='bag_command', required=True)
    info = bag_sub.add_parser('info', help='summary like `ros2 bag info`')
    info.add_argument('bag')
    info.set_defaults(func=cmd_bag)
    replay = bag_sub.add_parser('play', help='republish with the original timing (/clock included)')
    replay.add_argument('bag')
    replay.add_argument('--rate', type=float, default=1.0)
    replay.add_argument('--topics', help='comma-separated subset')
    replay.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='wait up to S seconds until every topic has a matched subscriber (then '
                             f'{PLAY_SETTLE_S} s more, for it to match back)')
    replay.add_argument('--wait-for-all-acked', type=int, default=DEFAULT_WAIT_FOR_ALL_ACKED_MS, metavar='MS',
                        help='at the end, wait up to MS ms until every reliable subscriber has acknowledged every '
                             'message (0: for ever; as ros2 bag play, whose default, unlike this one\'s '
                             f'{DEFAULT_WAIT_FOR_ALL_ACKED_MS}, is not to wait; -1: do not wait)')
    replay.add_argument('-l', '--loop', action='store_true', help='play again from the start until Ctrl-C')
    replay.add_argument('--clock', nargs='?', type=float, const=40.0, metavar='HZ',
                        help="publish /clock from the bag's time at HZ (default 40, as ros2 bag play), instead of "
                             "the bag's own /clock (a realtime run's bag has none)")
    replay.add_argument('--foxglove', nargs='?', type=int, const=FOXGLOVE_PORT, metavar='PORT',
                        help=f'also serve the Foxglove WebSocket protocol on 127.0.0.1:PORT (default {FOXGLOVE_PORT}; '
                             '0: any free port), playing once a client subscribes')
    replay.set_defaults(func=cmd_bag)

    record = sub.add_parser('record', help='record topics of a running ROS 2 graph into a bag')
    record.add_argument('topics', nargs='*', help='topics (default: every topic seen)')
    record.add_argument('--out', required=True, help='bag directory to create')
    record.add_argument('--domain-id', type=int)
    record.add_argument('--duration', type=float, help='stop after this many seconds')
    record.add_argument('--discovery', type=float, default=10.0, help='seconds to wait for the topics to appear (default 10)')
    record.add_argument('--record-compression', choices=RECORD_COMPRESSIONS, default='zstd',
                        help="the bag's MCAP chunks: zstd (default) or none")
    record.set_defaults(func=cmd_record)

    report = sub.add_parser('report', help='metrics.json and figures recomputed from a bag alone')
    report.add_argument('bag')
    report.add_argument('--out', required=True)
    report.add_argument('--animation', action='store_true',
                        help='also a top-view animation of the run, OUT/animation.gif (or .mp4)')
    report.add_argument('--animation-format', choices=('gif', 'mp4'), default='gif',
                        help='gif (default, through Pillow) or mp4 (needs ffmpeg)')
    report.add_argument('--animation-speed', type=float, default=5.0, metavar='X',
                        help='seconds of the run per second of animation (default 5)')
    report.set_defaults(func=cmd_report)
