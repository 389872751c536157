"""rclpy helpers shared by the nodes: QoS profiles, parameter loading, diagnostics."""
from __future__ import annotations

import copy
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from .process_setup import FAST_EXIT_VARIABLE, end_without_teardown
from .publication_log import process_log
from .validation import ConfigError
from .wire import raw_stamp_ns

# Lockstep traffic must not lose a sample: reliable, deep enough for a planner period
# of bursts. Realtime traffic would rather drop than queue.
LOCKSTEP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=200, durability=DurabilityPolicy.VOLATILE)
# Lockstep readers that need not be reliable (writers are): the pair's own (odometry to
# the controller, command to the dynamics node; a lost one is recovered by the periodic
# resend) and the planner's. Each reliable reader costs its writer a timer restart on
# every sample (a wake-up of Fast DDS's event thread): about a fifth of the fleet's CPU
# (docs/performance.md). Observers read reliably what they must not lose.
LOCKSTEP_READER_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                                 depth=LOCKSTEP_QOS.depth, durability=DurabilityPolicy.VOLATILE)
# wall seconds between an observer's batches (executor.BatchedSubscriptions)
OBSERVER_BATCH_PERIOD = 0.002
REALTIME_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                          depth=5, durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
# /fleet/start is latched so a node that comes up late still sees it
START_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
START_TOPIC = '/fleet/start'
# each node of a `fleet run` announces (latched) that its endpoints are all matched
READY_TOPIC = '/fleet/ready'
# a reader's KEEP_LAST depth counts samples of all writers together: room for every node
READY_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# topics a start gate leaves out: ROS 2's own, and the gate's
_UNGATED_TOPICS = ('/rosout', '/parameter_events', '/diagnostics', START_TOPIC, READY_TOPIC)
# observers (the run's monitor and recorder) acknowledge the last tick they hold in full;
# latched, so a restarted planner learns at once how far they are
ACK_TOPIC = '/fleet/ack'
ACK_QOS = START_QOS
DIAGNOSTICS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)
# /tf as tf2_ros's broadcasters offer it, which its listeners (RViz's) request
TF_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100,
                    durability=DurabilityPolicy.VOLATILE)


READ_CHECK_PERIOD = 0.02  # wall s between asking DDS whether an only_when_read topic has a subscriber
PUBLISHED: dict[str, int] = {}  # messages this process published, per resolved topic
REPEATED: dict[str, int] = {}  # lockstep repeats of the message before, per topic


class CountingPublisher:
    """Wraps a publisher and counts what it sends (logged at shutdown, so a test can
    check that a bag holds exactly what was published). A serialized message stamped no
    later than the newest sent before is a lockstep repeat (a resend, or an answer
    repeated): counted apart, in ``REPEATED``, since a bag holds each tick's message once
    (the rule of ``fleet_bringup.bag_recorder``). ``only_when_read``: a message is sent
    only while the topic has a subscriber, which is asked of DDS at most every
    ``READ_CHECK_PERIOD`` (the question cost 5 us, several times a vehicle's tick): a
    reader matched since may miss what is sent until then, as it misses what was sent
    before it matched (the writer is volatile). Each message of a logged topic also
    goes into this process's publication log (``fleet_common.publication_log``), read or
    not: a recorded lockstep run's bag is made from the logs, a realtime run's record is
    completed from them."""

    def __init__(self, publisher, lockstep: bool, only_when_read: bool = False) -> None:
        self.publisher = publisher
        self.topic = publisher.topic_name
        self.lockstep = lockstep  # realtime stamps are wall clock: every message is new
        self.only_when_read = only_when_read
        self.last_stamp: int | None = None
        log = process_log()
        self.log = log if log is not None and log.records(self.topic) else None
        self.log_index = self.log.declare(self.topic, ros_type_name(publisher.msg_type)) if self.log else -1
        self._read, self._read_checked = False, -math.inf
        PUBLISHED.setdefault(self.topic, 0)

    def read(self) -> bool:
        """Whether the topic has a subscriber, as DDS said at most ``READ_CHECK_PERIOD`` ago."""
        now = time.monotonic()
        if now - self._read_checked >= READ_CHECK_PERIOD:
            self._read, self._read_checked = self.publisher.get_subscription_count() > 0, now
        return self._read

    def publish(self, msg) -> None:
        send = not self.only_when_read or self.read()
        if self.log is None and not send:
            return
        if self.log is not None:  # before sending: a process killed between the two sent nothing unlogged
            self.log.write(self.log_index, msg if isinstance(msg, (bytes, bytearray, memoryview))
                           else serialize_message(msg))
        if send:
            self.publisher.publish(msg)
        stamp = message_stamp_ns(msg) if self.lockstep else None
        if stamp is not None:
            if self.last_stamp is not None and stamp <= self.last_stamp:
                REPEATED[self.topic] = REPEATED.get(self.topic, 0) + 1
                return
            self.last_stamp = stamp
        PUBLISHED[self.topic] += 1

    def wanted(self) -> bool:
        """Whether a message sent now goes anywhere (a subscriber, or the publication log):
        a topic costly to build (``rotor_speeds``) is built only then."""
        return self.log is not None or self.read()

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


def ros_type_name(msg_class) -> str:
    """'nav_msgs/msg/Odometry' for nav_msgs.msg.Odometry."""
    return f"{msg_class.__module__.split('.')[0]}/msg/{msg_class.__name__}"


def message_stamp_ns(msg) -> int | None:
    """The stamp of a message as published (serialized bytes, or a message with a header
    or a Clock), None for one without."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return raw_stamp_ns(msg)
    stamp = getattr(getattr(msg, 'header', None), 'stamp', None) or getattr(msg, 'clock', None)
    return None if stamp is None else stamp.sec * 1_000_000_000 + stamp.nanosec


def counted_publisher(node: Node, msg_type, topic: str, qos: QoSProfile, lockstep: bool,
                      only_when_read: bool = False) -> CountingPublisher:
    """A counted publisher without QoS-event handlers: each handler is one more entity
    the executor rebuilds into its wait set on every wake-up (a measured hot spot).
    ``only_when_read`` (a volatile per-tick topic): nothing is sent while no one
    subscribes; with the controllers on board nothing reads ``odom``, ``cmd_wrench`` or
    ``controller_state`` unless a user or a recorder does, and a send to no one still
    cost a vehicle 12-14 us of CPU, a fifth of its tick."""
    if only_when_read and qos.durability != DurabilityPolicy.VOLATILE:
        raise ValueError(f'{topic}: only_when_read needs a volatile writer, got {qos.durability!r}')
    return CountingPublisher(node.create_publisher(
        msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(use_default_callbacks=False)), lockstep,
        only_when_read)


def log_published_counts() -> None:
    import sys
    print('fleet-published ' + json.dumps(PUBLISHED, sort_keys=True), file=sys.stderr, flush=True)
    print('fleet-repeated ' + json.dumps(REPEATED, sort_keys=True), file=sys.stderr, flush=True)
    from .loop_timing import timing_log_line
    line = timing_log_line()
    if line is not None:  # realtime loops only
        print(line, file=sys.stderr, flush=True)


def handlerless_subscription(node: Node, msg_type, topic: str, callback, qos: QoSProfile, raw: bool = False):
    return node.create_subscription(msg_type, topic, callback, qos, raw=raw,
                                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


def drop_qos_event_handlers(node: Node) -> None:
    """Remove the QoS-event handlers rclpy gives endpoints by default (a node's own
    /parameter_events publisher, say): each is a waitable an executor checks on every
    wake-up, four per node. The fleet's endpoints have none (see ``handlerless_subscription``);
    a mismatched QoS shows as an endpoint its start gate never sees matched."""
    for endpoint in (*node.publishers, *node.subscriptions):
        for handler in endpoint.event_handlers:
            node.remove_waitable(handler)
            handler.destroy()
        endpoint.event_handlers = []


def qos_for(mode: str) -> QoSProfile:
    return LOCKSTEP_QOS if mode == 'lockstep' else REALTIME_QOS


def with_depth(qos: QoSProfile, depth: int) -> QoSProfile:
    """``qos`` with another KEEP_LAST depth."""
    copied = copy.copy(qos)
    copied.depth = depth
    return copied


def reader_qos_for(mode: str) -> QoSProfile:
    """The QoS of a fleet node's per-tick readers (see LOCKSTEP_READER_QOS)."""
    return LOCKSTEP_READER_QOS if mode == 'lockstep' else REALTIME_QOS


class DiagnosticsReporter:
    """Rate-limited warnings plus a /diagnostics entry per bad-input event."""

    def __init__(self, node: Node, period: float = 2.0) -> None:
        self._node = node
        self._period = period
        self._last: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        # without QoS-event handlers, as every fleet endpoint (see counted_publisher): one made
        # after drop_qos_event_handlers would keep a waitable in the executor
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS,
                                          event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))

    def report(self, kind: str, message: str, level: bytes = DiagnosticStatus.WARN,
               values: dict[str, Any] | None = None) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) < self._period:
            return
        self._last[kind] = now
        self._node.get_logger().warning(f'{message} ({self.counts[kind]} so far)')
        self.announce(kind, message, level, values)

    def announce(self, kind: str, message: str, level: bytes = DiagnosticStatus.OK,
                 values: dict[str, Any] | None = None) -> None:
        """One /diagnostics entry, not rate-limited (an event each of which counts)."""
        self.counts.setdefault(kind, 0)
        status = DiagnosticStatus(level=level, name=f'{self._node.get_fully_qualified_name()}: {kind}',
                                  message=message, hardware_id=self._node.get_namespace())
        status.values = [KeyValue(key='count', value=str(self.counts[kind]))] + [
            KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(array)


INPUT_WATCH_PERIOD = 0.2  # s: a node's look at the publishers of the topics it reads
FOREIGN_REPEAT = 1.0  # s: a stranger still there is reported again (a report sent before the monitor matched is lost)


class _RepeatedReport:
    """When a report of a list of findings is due: at once when the list changes, again every
    ``FOREIGN_REPEAT`` seconds while it stays (a report sent before the monitor matched is
    lost), never for an empty list."""

    def __init__(self) -> None:
        self.said: list = []
        self.at = -math.inf

    def changed(self, items: list) -> bool:
        return bool(items) and items != self.said

    def due(self, items: list, now: float) -> bool:
        if not items or (items == self.said and now - self.at < FOREIGN_REPEAT):
            return False
        self.said, self.at = items, now
        return True


def watch_own_inputs(node: Node, diagnostics: DiagnosticsReporter, period: float = INPUT_WATCH_PERIOD):
    """The node's own graph watch over the fleet topics it reads (``graph_guard``): DDS
    introduces a stranger's participant to each fleet process on its own, and the run's
    monitor may learn of it later than a vehicle that it can already reach. A publisher
    neither expected nor admitted (parameter ``allowed_publishers``, ``fleet run
    --allow-publisher``) is logged and reported on /diagnostics (``<node>: foreign_publisher``,
    ERROR, the value ``publishers`` naming node and topic), which the monitor reads; a
    writer whose node stays unknown, as ``unnamed_publisher`` (WARN, the value ``writers``),
    for the monitor to judge. Called once the node's subscriptions exist; returns the
    (steady-clock) timer."""
    from rclpy.clock import Clock, ClockType

    from .graph_guard import PublisherWatch, expected_on_inputs, publishers_text, writers_text
    from .ros_parameters import declare
    allowed = [name.strip() for name in declare(
        node, 'allowed_publishers', '', 'nodes outside the fleet admitted on its input topics, comma-separated '
        '(fleet run --allow-publisher)').split(',') if name.strip()]
    watch = PublisherWatch(expected_on_inputs(s.topic_name for s in node.subscriptions), allowed)
    foreign_report, unnamed_report = _RepeatedReport(), _RepeatedReport()

    def look() -> None:
        found = watch.foreign_publishers(node)
        now = time.monotonic()
        unnamed = watch.long_unnamed  # the monitor judges them by the process that made them
        if unnamed_report.due(unnamed, now):
            diagnostics.announce('unnamed_publisher', 'writers whose node is not known on the topics this node reads',
                                 DiagnosticStatus.WARN, {'writers': writers_text(unnamed)})
        if foreign_report.changed(found):
            node.get_logger().error(f'publishers the fleet did not start on the topics this node reads: '
                                    f'{publishers_text(found)}')
        if foreign_report.due(found, now):
            named = publishers_text(found)
            diagnostics.announce('foreign_publisher', f'publishers the fleet did not start: {named}',
                                 DiagnosticStatus.ERROR, {'publishers': named})
    return node.create_timer(period, look, clock=Clock(clock_type=ClockType.STEADY_TIME))


def unmatched_endpoints(node: Node, required: dict[str, int] | None = None) -> list[str]:
    """Endpoints of ``node`` not yet matched to all their peers: a publisher to every
    subscriber its graph shows (and to at least ``required[topic]``), a subscription to
    every publisher. ROS 2's own topics and the start gate's are left out."""
    missing = []
    for publisher in node.publishers:
        topic = publisher.topic_name
        if topic in _UNGATED_TOPICS:
            continue
        need = max(node.count_subscribers(topic), (required or {}).get(topic, 0))
        if publisher.get_subscription_count() < need:
            missing.append(f'{topic} ({publisher.get_subscription_count()} of {need} subscribers)')
    for subscription in node.subscriptions:
        topic = subscription.topic_name
        if topic in _UNGATED_TOPICS:
            continue
        need = node.count_publishers(topic)
        if subscription.get_publisher_count() < need:
            missing.append(f'{topic} ({subscription.get_publisher_count()} of {need} publishers)')
    return missing


class StartGate:
    """Holds a node's output until ``/fleet/start`` and until all its endpoints are matched.

    A reliable, volatile writer delivers only to readers it has matched, and a reader
    only takes samples from writers it has matched; DDS matches endpoints pair by pair
    in each process, some time after a graph shows them. So under ``fleet run`` no node
    sends its first sample before each of its publishers is matched to every subscriber
    its graph shows (and to at least as many as the start message asks for: the
    orchestrator's own count, which includes other orchestrators' observers) and each of
    its subscriptions to every publisher. Then it publishes its name on ``/fleet/ready``
    (latched), which the orchestrators wait for. Callbacks that arrive while the gate is
    shut are kept and replayed in order when it opens. An endpoint that never matches
    (e.g. an observer asking for an incompatible QoS) delays the start by at most
    ``give_up`` seconds, with a warning naming it.
    """

    def __init__(self, node: Node, enabled: bool, on_open=None, poll_period: float = 0.02,
                 give_up: float = 10.0) -> None:
        from rclpy.clock import Clock, ClockType

        self._node = node
        self._on_open = on_open
        self._held: list[tuple] = []
        self._required: dict[str, int] = {}
        self._timer = None
        self._poll_period = poll_period
        self._give_up = give_up
        self._started_at = 0.0
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.started = not enabled
        self.open = not enabled
        if enabled:
            self._ready_pub = node.create_publisher(String, READY_TOPIC, READY_QOS)
            node.create_subscription(String, START_TOPIC, self._on_start, START_QOS)

    def hold(self, callback, *args) -> bool:
        """True (and the call is kept for later) while the gate is shut."""
        if self.open:
            return False
        self._held.append((callback, args))
        return True

    def _on_start(self, msg) -> None:
        try:
            required = json.loads(msg.data or '{}').get('subscribers', {})
        except (ValueError, AttributeError):
            required = {}
        for topic, count in required.items():
            if isinstance(count, int):
                self._required[topic] = max(self._required.get(topic, 0), count)
        if self.started:
            return
        self.started = True
        self._started_at = time.monotonic()
        self._timer = self._node.create_timer(self._poll_period, self._check, clock=self._steady)
        self._check()

    def unmatched(self) -> list[str]:
        return unmatched_endpoints(self._node, self._required)

    def _check(self) -> None:
        if self.open:
            return
        missing = self.unmatched()
        if missing:
            if time.monotonic() - self._started_at < self._give_up:
                return
            self._node.get_logger().warning(f'starting after {self._give_up:.0f} s with unmatched endpoints: '
                                            f'{missing}')
        self.open = True
        if self._timer is not None:
            self._timer.cancel()
            self._node.destroy_timer(self._timer)
            self._timer = None
        self._ready_pub.publish(String(data=self._node.get_fully_qualified_name()))
        if self._on_open is not None:
            self._on_open()
        held, self._held = self._held, []
        for callback, args in held:
            callback(*args)


# Fast DDS settings ROS QoS does not cover (see the file); FLEET_DDS_PROFILE chooses
DDS_PROFILE_VARIABLE = 'FLEET_DDS_PROFILE'
DDS_PROFILES = ('fleet', 'fastdds')  # the fleet's file, or Fast DDS's own defaults
FASTDDS_PROFILES_FILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
FLEET_DDS_PROFILE_FILE = Path(__file__).with_name('fastdds_profile.xml')
# the same, and the participant announces itself every 0.1 s: for the process that watches the graph
MONITOR_DDS_PROFILE_FILE = Path(__file__).with_name('fastdds_monitor_profile.xml')


def use_fleet_dds_profile(environ=None, monitor: bool = False) -> str | None:
    """Point Fast DDS at the fleet's XML profile (``fastdds_profile.xml``: a reliable
    writer's heartbeat every 50 ms; with ``monitor``, ``fastdds_monitor_profile.xml``,
    which also announces the participant every 0.1 s) before this process's first
    participant exists; returns the profiles file Fast DDS will read, if any. A profiles
    file the user chose (``FASTRTPS_DEFAULT_PROFILES_FILE`` already set) is kept;
    ``FLEET_DDS_PROFILE=fastdds`` leaves Fast DDS on its defaults (the bench's
    baseline)."""
    environ = os.environ if environ is None else environ
    choice = environ.get(DDS_PROFILE_VARIABLE, 'fleet')
    if choice not in DDS_PROFILES:
        raise ConfigError(f'{DDS_PROFILE_VARIABLE}: expected one of {list(DDS_PROFILES)}, got {choice!r}')
    if choice == 'fleet':
        environ.setdefault(FASTDDS_PROFILES_FILE_VARIABLE,
                           str(MONITOR_DDS_PROFILE_FILE if monitor else FLEET_DDS_PROFILE_FILE))
    return environ.get(FASTDDS_PROFILES_FILE_VARIABLE)


def node_dds_environment(environ: dict[str, str]) -> dict[str, str]:
    """A monitor's environment for the node processes it starts: the nodes' profile in
    place of the monitor's (any other profiles file is theirs too)."""
    if environ.get(FASTDDS_PROFILES_FILE_VARIABLE) == str(MONITOR_DDS_PROFILE_FILE):
        return {**environ, FASTDDS_PROFILES_FILE_VARIABLE: str(FLEET_DDS_PROFILE_FILE)}
    return dict(environ)


SHM_DIRECTORY = Path('/dev/shm')
SEGMENT_INITIALIZED = 2  # the state word boost.interprocess writes first in a segment it has made
HALF_MADE_AGE = 10.0  # s: a segment is made in milliseconds


def remove_half_made_port_segments(directory: Path = SHM_DIRECTORY, now: float | None = None) -> list[str]:
    """Delete Fast DDS shared-memory port segments (``fastrtps_port<N>``) that were left
    half made (their state word not "initialized" ``HALF_MADE_AGE`` seconds after they were
    written): a process killed while making one. Fast DDS waits on such a segment without a
    timeout, so every later participant given that port hangs (measured: a whole fleet's
    start-up failing, nodes never discovered, until the file was removed; Fast DDS's own
    ``fastdds shm clean`` leaves it). Returns the names removed."""
    import time
    now = time.time() if now is None else now
    removed = []
    for path in directory.glob('fastrtps_port*'):
        if path.name.endswith('_el'):
            continue
        try:
            with path.open('rb') as segment:
                state = int.from_bytes(segment.read(4), 'little')
            if state == SEGMENT_INITIALIZED or now - path.stat().st_mtime < HALF_MADE_AGE:
                continue
            path.unlink()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        (directory / f'sem.{path.name}_mutex').unlink(missing_ok=True)
        removed.append(path.name)
    return removed


def run_node(factory, args=None) -> None:
    """``main()`` body shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""
    run_nodes([factory], args)


def run_nodes(factories, args=None, link=None) -> None:
    """Nodes built by ``factories`` share one executor (``executor.make_executor``);
    ``link(nodes)``, if given, connects them once all are made.

    Publish counts are logged on the way out.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .executor import make_executor

    use_fleet_dds_profile()
    rclpy.init(args=args)
    nodes = []
    executor = make_executor()
    try:
        for factory in factories:
            nodes.append(factory())
            drop_qos_event_handlers(nodes[-1])
            executor.add_node(nodes[-1])
        if link is not None:
            link(nodes)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if rclpy.ok():
            raise
        # shutting down: rclpy may fail to take a message from a subscription that is
        # being torn down ("Unable to convert call argument"); that is not an error
    finally:
        log_published_counts()
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    if os.environ.get(FAST_EXIT_VARIABLE) == '1':
        end_without_teardown()
