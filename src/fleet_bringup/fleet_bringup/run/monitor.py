"""The orchestrator's own node: watches the fleet's topics and keeps the run's record.

It subscribes to every vehicle's controller state (which carries the tick's measured
state and command), odometry and reference and hands them to a :class:`RecordBuilder`
(one row per tick, the input of the metrics). Only controller_state and reference_pose
are read reliably: a reliable reader of odometry or commands would cost their writers a
fifth of the fleet's CPU (``qos.LOCKSTEP_READER_QOS``), and odometry is read only
to know how far each dynamics node has got, which is how a stalled node is named and
where a restarted one resumes. With the controllers on board in lockstep (a vehicle's
two nodes in one process) it reads neither: each controller sends its states once per
planner tick as ``controller_state_batch`` (the same values, one delivery instead of ten),
and a vehicle's progress is its controller's. In a recorded lockstep run, what the bag
recorder reads as well comes through the recorder's readers (``taps``): one delivery of
each message to this process instead of two. It acknowledges on ``/fleet/ack`` the last planner tick
up to which it (and the recorder) holds everything (``fleet_msgs/ObserverAck``, named
by this process): the planner does not run further ahead of the slowest observer than
the writers' history holds, so observers never lose a message they read reliably.
"""
from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Iterable, NamedTuple

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from fleet_bringup.record.record_builder import RecordBuilder
from fleet_bringup.scenario import Scenario
from fleet_common.executor import BatchedSubscriptions
from fleet_common.lockstep import acknowledged_planner_tick
from fleet_common.messages import stamp_msg, stamp_ns_of
from fleet_common.publication_log import PublicationLogReader, publication_logs
from fleet_common.publishers import handlerless_subscription
from fleet_common.qos import ACK_QOS, ACK_TOPIC, OBSERVER_BATCH_PERIOD, READY_QOS, READY_TOPIC, qos_for, reader_qos_for, with_depth
from fleet_common.state_odometry import euler_from_quaternion, state_from_odometry_numbers
from fleet_common.wire import WireReader, controller_state_reader, odometry_reader
from fleet_msgs.msg import ControllerState, ControllerStateBatch, ObserverAck
from fsmc_controller.law import CONTROLLER_STATE_MESSAGE_FIELDS

TOPICS = ('odom', 'controller_state', 'reference_pose')  # of each vehicle, read by the monitor
BATCHED_TOPICS = ('controller_state_batch', 'reference_pose')  # the same, lockstep on board
# the monitor's readers' history: lockstep, a margin over the planner's lag bound (half
# the writers' history), for a monitor busy for a moment; realtime, 4 s of a vehicle's samples
MONITOR_READER_DEPTH = 2000
GRAPH_WATCH_PERIOD = 0.1  # s between looks at the graph for publishers the fleet did not start


class VehicleReaders(NamedTuple):
    odometry: WireReader
    state: WireReader


class FleetMonitor(Node):
    # subscribers each topic needs before the run may start (this monitor included)
    EXPECTED_SUBSCRIBERS = {'odom': 2, 'odom_throttle': 1, 'cmd_wrench': 1, 'controller_state': 1,
                            'reference_pose': 2, 'rotor_speeds': 0}
    PUBLISHED = ('/odom', '/odom_throttle', '/cmd_wrench', '/controller_state', '/controller_state_batch',
                 '/reference_pose', '/pose',
                 '/fleet/markers', '/tf')
    # the display node's subscriptions and publications (scenario ``display``)
    DISPLAY_SUBSCRIBES = ('odom_throttle', 'reference_pose')
    DISPLAY_PUBLISHES = ('pose',)

    def __init__(self, scenario: Scenario, mode: str, context=None, onboard: bool = False,
                 read_through: Iterable[str] = ()) -> None:
        super().__init__('fleet_monitor', context=context)
        self.joined_graph = time.monotonic()  # its participant came with its context, just before
        # the kernels its callbacks call (odometry, references), loaded now: numba loads one
        # on its first call, and on a busy host that held the executor thread for seconds
        state_from_odometry_numbers([0.0] * 6 + [1.0] + [0.0] * 6)  # at rest, level
        euler_from_quaternion((0.0, 0.0, 0.0, 1.0))
        self.scenario = scenario
        self.mode = mode
        self.onboard = onboard  # controllers on board: no controller reads odom, no dynamics cmd_wrench
        self.batched = onboard and mode == 'lockstep'  # states read as controller_state_batch
        self.topics = BATCHED_TOPICS if self.batched else TOPICS
        self.builder = RecordBuilder(scenario, mode, held_topics=('controller_state',), pairs_onboard=self.batched)
        self.ack_pub = self.create_publisher(ObserverAck, ACK_TOPIC, ACK_QOS)
        self.observer = f'{socket.gethostname()}:{os.getpid()}'  # this fleet run, among --only's
        self.acked = -1
        self.observer_progress = None  # e.g. a recorder's: () -> ticks it holds in full
        # the run's graph watch (supervision.start_graph_watch), on this node's executor thread:
        # the orchestrator's main thread waits for the GIL behind it on a busy host
        self.graph_watch = None
        self.intrusions: list[str] = []  # foreign publishers it found, named
        self.create_timer(GRAPH_WATCH_PERIOD, lambda: self.graph_watch and self.graph_watch())
        self.ready: set[str] = set()  # nodes whose start gate has opened (/fleet/ready)
        self.create_subscription(String, READY_TOPIC, lambda m: self.ready.add(m.data), READY_QOS)
        # lockstep: 20x the planner's lag bound. Realtime (best effort): a deep history, so
        # a monitor busy for a moment loses none of what reached it (depth 5 lost half)
        qos, odometry_qos = with_depth(qos_for(mode), MONITOR_READER_DEPTH), reader_qos_for(mode)
        if mode == 'realtime':
            odometry_qos = with_depth(odometry_qos, MONITOR_READER_DEPTH)
        builder = self.builder
        # every message, but in batches (the planner lets observers lag, see
        # lockstep.observer_lag_ticks); taken raw, odometry and state read at the offsets
        # of the fleet's own messages (fleet_common.wire), references in full
        batch = BatchedSubscriptions(self, OBSERVER_BATCH_PERIOD, after=self.acknowledge)
        self.readers = {}
        raw_topics = {}  # topic: (type, handler(data, info), QoS)
        for vehicle in scenario.vehicles:
            name = vehicle.name
            frame = f'{name}/base_link'
            self.readers[name] = VehicleReaders(odometry_reader(frame), controller_state_reader(frame))
            if self.batched:
                batch.add(handlerless_subscription(self, ControllerStateBatch, f'/{name}/controller_state_batch',
                                                   lambda m, v=name: self.on_state_batch(v, m), qos))
            else:
                raw_topics[f'/{name}/odom'] = (Odometry, lambda data, info, v=name: self.on_odom(v, data),
                                               odometry_qos)
                raw_topics[f'/{name}/controller_state'] = (
                    ControllerState, lambda data, info, v=name: self.on_state(v, data, info), qos)
            raw_topics[f'/{name}/reference_pose'] = (
                PoseStamped, lambda data, info, v=name: builder.on_reference(v, deserialize_message(data, PoseStamped)),
                qos)
        # a topic the run's bag recorder reads is taken from it (one delivery, not two):
        # lockstep, where the recorder's reliable reader holds every message, as this one
        shared = set(read_through) if mode == 'lockstep' else set()
        self.taps = {topic: handler for topic, (_, handler, _) in raw_topics.items() if topic in shared}
        for topic, (msg_type, handler, topic_qos) in raw_topics.items():
            if topic not in self.taps:
                batch.add(handlerless_subscription(self, msg_type, topic, handler, topic_qos, raw=True))

    @property
    def ticks(self) -> int:
        return self.builder.ticks

    @property
    def counts(self) -> dict[str, int]:
        return self.builder.counts

    @property
    def last_progress_wall(self) -> float:
        return self.builder.last_progress_wall

    @last_progress_wall.setter
    def last_progress_wall(self, value: float) -> None:
        self.builder.last_progress_wall = value

    def completed_ticks(self) -> int:
        return self.builder.completed_ticks()

    def lagging(self) -> list[str]:
        return self.builder.lagging()

    def build_record(self, wall_time: float):
        return self.builder.build_record(wall_time)

    def on_state(self, vehicle: str, data: bytes, info: dict) -> None:
        state = self.readers[vehicle].state.read(data)
        # the publisher's clock: read in batches, the arrival time says little
        self.builder.add_state(vehicle, state.stamp_ns, state.values, info['source_timestamp'] * 1e-9)

    def on_state_batch(self, vehicle: str, msg: ControllerStateBatch) -> None:
        """Each row as the controller_state message of its tick; a batch of another shape
        (not the fleet's) is refused with a warning."""
        columns, rows, expected = msg.columns, len(msg.answered_at), len(CONTROLLER_STATE_MESSAGE_FIELDS)
        stamp = stamp_ns_of(msg.header.stamp)
        tick = self.scenario.clock.tick_of(stamp)
        if columns != expected or len(msg.values) != columns * rows or tick is None:
            self.get_logger().warning(
                f'/{vehicle}/controller_state_batch: ignored a batch with columns = {columns}, {len(msg.values)} '
                f'values, {rows} rows, stamp {stamp} ns (expected columns = {expected}, rows x columns values, '
                'a stamp on the tick grid)')
            return
        values = np.frombuffer(msg.values, dtype=np.float64).reshape(rows, columns)
        stamp_ns = self.scenario.clock.stamp_ns
        for row in range(rows):
            self.builder.add_state(vehicle, stamp_ns(tick + row), values[row], msg.answered_at[row])

    def complete_from_logs(self, directory: Path) -> None:
        """Realtime, after the run: each controller state this monitor did not receive
        (read best effort, on a host too busy to deliver them all) taken from the
        controllers' publication logs in ``directory``: the record then holds every tick
        the fleet flew, as the vehicles computed it (``RecordBuilder.add_state``)."""
        topics = {f'/{name}/controller_state': name for name in self.readers}
        for path in publication_logs(directory):
            try:
                log = PublicationLogReader(path)
            except ValueError as error:
                self.get_logger().warning(f'{error}; its controller states left out of the record')
                continue
            try:
                for topic, offset, size in log.records():
                    vehicle = topics.get(topic)
                    if vehicle is not None:
                        state = self.readers[vehicle].state.read(log.data(offset, size))
                        self.builder.add_state(vehicle, state.stamp_ns, state.values, logged=True)
            finally:
                log.close()

    def on_odom(self, vehicle: str, data: bytes) -> None:
        odometry = self.readers[vehicle].odometry.read(data)
        self.builder.add_odometry(vehicle, odometry.stamp_ns, odometry.values)

    def acknowledge(self) -> None:
        """Tell the planner the last planner tick up to which this process (monitor and
        recorder) holds everything: it waits on nothing finer, and each ack wakes it."""
        done = self.builder.answered_ticks()
        if self.observer_progress is not None:
            done = min(done, self.observer_progress())
        held = acknowledged_planner_tick(done, self.scenario.clock.planner_period_ticks)
        if held > self.acked:
            self.acked = held
            self.ack_pub.publish(ObserverAck(observer=self.observer, held=stamp_msg(self.scenario.clock.stamp_ns(held))))

    def observed_topics(self) -> list[str]:
        """The fleet topics this monitor reads."""
        return [f'/{v.name}/{topic}' for v in self.scenario.vehicles for topic in self.topics]

    def expected_subscribers(self, extra: dict[str, int] | None = None) -> dict[str, int]:
        """{topic: subscriptions required}; ``extra`` adds e.g. a recorder's."""
        expected = {f'/{v.name}/{topic}': count for v in self.scenario.vehicles
                    for topic, count in self.EXPECTED_SUBSCRIBERS.items()}
        if self.onboard:
            for v in self.scenario.vehicles:
                expected[f'/{v.name}/odom'] -= 1
                expected[f'/{v.name}/cmd_wrench'] -= 1
                if self.batched:  # this monitor reads the batches instead
                    expected[f'/{v.name}/odom'] -= 1
                    expected[f'/{v.name}/controller_state'] -= 1
                    expected[f'/{v.name}/controller_state_batch'] = 1
        if self.mode == 'lockstep':
            # every node runs on sim time (its /parameter_events and /diagnostics stamps too)
            expected['/clock'] = 2 * len(self.scenario.vehicles) + 1 + self.scenario.display.enabled
        if self.scenario.display.enabled:
            for v in self.scenario.vehicles:
                for topic in self.DISPLAY_SUBSCRIBES:
                    expected[f'/{v.name}/{topic}'] += 1
                for topic in self.DISPLAY_PUBLISHES:
                    expected.setdefault(f'/{v.name}/{topic}', 0)
            expected.setdefault('/fleet/markers', 0)
            expected.setdefault('/tf', 0)
        for topic in self.taps:  # read through the recorder, counted in ``extra``
            expected[topic] -= 1
        for topic, count in (extra or {}).items():
            expected[topic] = expected.get(topic, 0) + count
        return expected

    def graph_complete(self, extra: dict[str, int] | None = None) -> tuple[bool, list[str]]:
        """Every fleet topic has its publisher and all its subscribers."""
        missing = []
        for name, expected in self.expected_subscribers(extra).items():
            if name.endswith(self.PUBLISHED) and self.count_publishers(name) == 0:
                missing.append(f'{name} (no publisher)')
            elif self.count_subscribers(name) < expected:
                missing.append(f'{name} ({self.count_subscribers(name)} of {expected} subscribers)')
        return not missing, missing
