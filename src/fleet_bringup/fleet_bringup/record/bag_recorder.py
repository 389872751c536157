"""rosbag2 recording with the rosbags library (MCAP storage, Jazzy message types).

Subscriptions are raw (serialized CDR bytes straight from DDS, never deserialized), so
the recorder costs little and stores exactly what was sent. Each topic's connection is
added when its first message arrives, with the QoS its publishers offer. The log time
of a message is its header stamp (all fleet messages are stamped; ``/clock`` carries
its time at the same place, a MarkerArray in its first marker), i.e. simulated time in
lockstep; there an event (``/diagnostics``, ``/parameter_events``) is logged at the sim
time the bag has reached when it arrives. In lockstep each topic
has one writer, whose stamps only grow, so a message stamped no later than the topic's
last one is a repeat (a resend after a stall, an answer repeated): the fleet's own
recorder counts it in ``repeats`` instead of recording it twice (``/diagnostics``, with
many writers, is kept whole; ``fleet record`` of any graph keeps every message).
MCAP chunks are zstd-compressed by default, as rosbag2's MCAP storage does
(``compression='none'`` writes them plain). ``close()`` finalizes ``metadata.yaml``;
the orchestrator calls it on every exit path, Ctrl-C included.

A recorded lockstep ``fleet run`` of the whole fleet gives the recorder ``logs``, the
directory of its nodes' publication logs (``fleet_common.publication_log``): every node
process writes what it publishes there, and ``close()`` merges the logs into the bag
(writers in the order they started, so a restarted node's repeats are repeats), with
the same rules as above. Over DDS the recorder then reads only what no fleet node
publishes, ``/diagnostics`` and ``/parameter_events``, and ``/clock`` for their log time.
"""
from __future__ import annotations

import sys
import threading
from array import array
from pathlib import Path
from typing import Any, Callable, Iterable

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import qos_profile_parameter_events as PARAMETER_EVENTS_QOS
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from fleet_bringup.run.process_plan import RECORD_COMPRESSIONS
from fleet_common.executor import BatchedSubscriptions
from fleet_common.lockstep import PER_TICK_TOPICS
from fleet_common.message_types import fleet_typestore, message_class
from fleet_common.publication_log import PublicationLogReader, publication_logs
from fleet_common.publishers import handlerless_subscription
from fleet_common.qos import CLOCK_QOS, DIAGNOSTICS_QOS, LOCKSTEP_QOS, OBSERVER_BATCH_PERIOD, REALTIME_QOS
from fleet_common.validation import ConfigError
from fleet_common.wire import raw_stamp_ns

VEHICLE_TOPICS = {'odom': 'nav_msgs/msg/Odometry', 'odom_throttle': 'nav_msgs/msg/Odometry',
                  'cmd_wrench': 'geometry_msgs/msg/WrenchStamped',
                  'reference_pose': 'geometry_msgs/msg/PoseStamped', 'rotor_speeds': 'sensor_msgs/msg/JointState',
                  'controller_state': 'fleet_msgs/msg/ControllerState'}
GLOBAL_TOPICS = {'/clock': 'rosgraph_msgs/msg/Clock', '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                 '/parameter_events': 'rcl_interfaces/msg/ParameterEvent'}
INFINITE = QosTime(2147483647, 4294967295)
TYPESTORE = fleet_typestore()


DISPLAY_TOPICS = {'/fleet/markers': 'visualization_msgs/msg/MarkerArray',
                  '/tf': 'tf2_msgs/msg/TFMessage'}  # and each vehicle's pose
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
# arrays of stamped messages, logged at their first element's stamp
ARRAY_TYPES = set(DISPLAY_TOPICS.values())
ARRAY_STAMP_OFFSET = 8  # CDR: encapsulation, sequence length, then the first element's stamp


def fleet_topics(vehicles: Iterable[str], display: bool = False) -> dict[str, str]:
    vehicles = list(vehicles)
    topics = {f'/{v}/{name}': msgtype for v in vehicles for name, msgtype in VEHICLE_TOPICS.items()}
    topics.update(GLOBAL_TOPICS)
    if display:
        topics.update(DISPLAY_TOPICS)
        topics.update({f'/{v}/pose': POSE_TYPE for v in vehicles})
    return topics


def scenario_topics(scenario) -> dict[str, str]:
    """Every topic a run of ``scenario`` has (its display's when it has one), with its type."""
    return fleet_topics((v.name for v in scenario.vehicles), scenario.display.enabled)


UNDEDUPLICATED_TOPICS = {'/diagnostics', '/parameter_events'}  # events, not one message per tick
UNLOGGED_TOPICS = UNDEDUPLICATED_TOPICS  # published by no fleet node (its nodes' parameter events are rclpy's)


def _duration(value) -> QosTime:
    ns = value.nanoseconds
    if ns <= 0 or ns >= 2 ** 62:
        return INFINITE if ns >= 2 ** 62 else QosTime(0, 0)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def rosbags_qos(profile: QoSProfile) -> Qos:
    return Qos(QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), _duration(profile.deadline), _duration(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), _duration(profile.liveliness_lease_duration), False)


class BagRecorder:
    def __init__(self, path: Path, context=None, topics: list[str] | None = None, mode: str = 'lockstep',
                 scenario=None, types: dict[str, str] | None = None, compression: str = 'zstd',
                 taps: dict[str, Callable[[bytes, Any], None]] | None = None, logs: Path | None = None) -> None:
        """``taps``: {topic: handler(data, message info)} called with every message of that
        topic this recorder takes, before it is recorded (the run's monitor reads through it).
        ``logs``: the directory of the fleet's publication logs (lockstep only): what they
        hold is not read over DDS but merged in at ``close()``."""
        if compression not in RECORD_COMPRESSIONS:
            raise ConfigError(f'--record-compression: expected one of {list(RECORD_COMPRESSIONS)}, '
                              f'got {compression!r}')
        if logs is not None and mode != 'lockstep':
            raise ValueError(f'publication logs: lockstep runs only, got mode {mode!r}')
        available = dict(types or {})
        if scenario is not None:
            available.update(scenario_topics(scenario))
        chosen = topics or list(available)
        unknown = [t for t in chosen if t not in available]
        if unknown:
            raise ValueError(f'record: unknown topic(s) {unknown}; known: {sorted(available)}')
        self.types = {t: available[t] for t in chosen}
        self.node = Node('fleet_recorder', context=context)
        self.writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':  # chunk compression, as rosbag2's MCAP storage (metadata says none)
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        if scenario is not None:
            import yaml
            self.writer.set_custom_data('fleet.scenario', yaml.safe_dump(scenario.to_dict()))
            self.writer.set_custom_data('fleet.mode', mode)
        self.writer.open()
        self.connections = {}
        self.counts: dict[str, int] = {}
        self.repeats: dict[str, int] = {}
        # the fleet's own lockstep bag; realtime stamps are wall clock, and `fleet record` of
        # any graph keeps everything, as `ros2 bag record` does
        self.deduplicate = scenario is not None and mode == 'lockstep'
        self.newest_stamp: dict[str, int] = {}  # per topic
        self.sim_now = 0  # lockstep: the newest stamp recorded, the sim time the bag has reached
        # newest stamp of each recorded per-tick vehicle topic (lockstep.PER_TICK_TOPICS)
        self.last_stamp = {t: -1 for t in self.types if t.rsplit('/', 1)[-1] in PER_TICK_TOPICS and t.count('/') == 2}
        self.lock = threading.Lock()
        self.closed = False
        self.logs = logs
        self.offered: dict[str, list[Qos]] = {}  # logged topics' publishers, as discovery tells (offered_qos)
        self.events: list[tuple[int, str, bytes]] = []  # logged runs: (log time, topic, message) read over DDS
        data_qos = LOCKSTEP_QOS if mode == 'lockstep' else REALTIME_QOS
        batch = BatchedSubscriptions(self.node, OBSERVER_BATCH_PERIOD)  # as the monitor: every message, in batches
        taps = taps or {}
        self.subscribed = {t: m for t, m in self.types.items() if logs is None or t in UNLOGGED_TOPICS}
        if logs is not None:
            self.last_stamp = {}  # the logs hold every tick: this recorder never holds the fleet back
            batch.add(handlerless_subscription(self.node, message_class(GLOBAL_TOPICS['/clock']), '/clock',
                                               self._on_clock, CLOCK_QOS, raw=True))
        for topic, msgtype in self.subscribed.items():
            qos = (CLOCK_QOS if topic == '/clock' else DIAGNOSTICS_QOS if topic == '/diagnostics'
                   else PARAMETER_EVENTS_QOS if topic == '/parameter_events' else data_qos)
            callback = (self._tapped(topic, taps[topic]) if topic in taps
                        else lambda raw, t=topic: self.on_message(t, raw))
            batch.add(handlerless_subscription(self.node, message_class(msgtype), topic, callback, qos, raw=True))

    def _tapped(self, topic: str, tap: Callable[[bytes, Any], None]) -> Callable[[bytes, Any], None]:
        def on_message(raw: bytes, info) -> None:
            tap(raw, info)
            self.on_message(topic, raw)
        return on_message

    def _stamp(self, topic: str, raw: bytes) -> int:
        if self.types[topic] not in ARRAY_TYPES:
            return raw_stamp_ns(raw)
        if len(raw) < ARRAY_STAMP_OFFSET + 8:  # an empty array has no stamp
            return self.newest_stamp.get(topic, 0)
        return raw_stamp_ns(raw, ARRAY_STAMP_OFFSET)

    def _on_clock(self, raw: bytes) -> None:
        self.sim_now = max(self.sim_now, raw_stamp_ns(raw))

    def on_message(self, topic: str, raw: bytes) -> None:
        with self.lock:
            if self.closed:
                return
            if self.logs is not None:  # an event: merged with the logs at close()
                self.events.append((self.sim_now, topic, bytes(raw)))
                return
            connection = self.connections.get(topic)
            if connection is None:
                offered = [rosbags_qos(info.qos_profile) for info in self.node.get_publishers_info_by_topic(topic)]
                connection = self.writer.add_connection(topic, self.types[topic], typestore=TYPESTORE,
                                                        offered_qos_profiles=offered)
                self.connections[topic] = connection
            stamp = self._stamp(topic, raw)
            if self.deduplicate and topic in UNDEDUPLICATED_TOPICS:
                # an event is logged when it arrives, on the sim clock (as rosbag2 on
                # sim time): a node's first parameter event is stamped before its clock
                # is on sim time, with the wall clock
                stamp = self.sim_now
            elif self.deduplicate:
                if stamp <= self.newest_stamp.get(topic, -1):
                    self.repeats[topic] = self.repeats.get(topic, 0) + 1
                    return
                self.newest_stamp[topic] = stamp
                self.sim_now = max(self.sim_now, stamp)
            self.writer.write(connection, stamp, raw)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            if topic in self.last_stamp:
                self.last_stamp[topic] = max(self.last_stamp[topic], stamp)

    def subscriber_counts(self) -> dict[str, int]:
        """The subscribers this recorder adds to the fleet's topics (the start gate waits for them)."""
        counts = {topic: 1 for topic in self.subscribed}
        if self.logs is not None:
            counts['/clock'] = 1
        return counts

    def note_offered_qos(self) -> None:
        """What discovery tells of the logged topics' publishers (for the bag's metadata, as
        of a recorder that read them): called while the fleet's nodes are up."""
        for topic in self.types:
            if topic not in self.subscribed:
                self.offered[topic] = [rosbags_qos(info.qos_profile)
                                       for info in self.node.get_publishers_info_by_topic(topic)]

    def _write_logged(self) -> None:
        """The publication logs and the events merged into the bag in log-time order (a
        message stamped as one before it after it, as the recorder would have read them).
        Where each message lies is kept in arrays, not objects: a 600 s soak logs 5 million."""
        import numpy as np
        readers, topics = [], list(self.types)
        topic_ids = {topic: index for index, topic in enumerate(topics)}
        stamps, sources, offsets, sizes, ids = (array('q'), array('i'), array('q'), array('q'), array('i'))
        arrays = {topic for topic in topics if self.types[topic] in ARRAY_TYPES}
        newest = self.newest_stamp
        for path in publication_logs(self.logs):
            try:
                reader = PublicationLogReader(path)
            except ValueError as error:
                print(f'fleet: bag: {error}; left out', file=sys.stderr, flush=True)
                continue
            readers.append(reader)
            source, buffer = len(readers) - 1, reader.buffer
            for topic, offset, size in reader.records():
                topic_id = topic_ids.get(topic)
                if topic_id is None:
                    continue
                if topic not in arrays:
                    stamp = raw_stamp_ns(buffer, 4, at=offset)
                elif size >= ARRAY_STAMP_OFFSET + 8:
                    stamp = raw_stamp_ns(buffer, ARRAY_STAMP_OFFSET, at=offset)
                else:  # an empty array has no stamp
                    stamp = newest.get(topic, 0)
                if stamp <= newest.get(topic, -1):
                    self.repeats[topic] = self.repeats.get(topic, 0) + 1
                    continue
                newest[topic] = stamp
                stamps.append(stamp)
                sources.append(source)
                offsets.append(offset)
                sizes.append(size)
                ids.append(topic_id)
        for index, (stamp, topic, _) in enumerate(self.events):  # source -1: the index of an event
            for column, value in zip((stamps, sources, offsets, sizes, ids), (stamp, -1, index, 0, topic_ids[topic])):
                column.append(value)
        connections, counts = [None] * len(topics), [0] * len(topics)
        write = self.writer.write
        for i in np.argsort(np.frombuffer(stamps, dtype=np.int64), kind='stable').tolist():
            topic_id, source = ids[i], sources[i]
            raw = self.events[offsets[i]][2] if source < 0 else readers[source].data(offsets[i], sizes[i])
            connection = connections[topic_id]
            if connection is None:
                topic = topics[topic_id]
                connection = connections[topic_id] = self.connections[topic] = self.writer.add_connection(
                    topic, self.types[topic], typestore=TYPESTORE, offered_qos_profiles=self.offered.get(topic, []))
            write(connection, stamps[i], raw)
            counts[topic_id] += 1
        self.counts.update({topic: count for topic, count in zip(topics, counts) if count})
        for reader in readers:
            reader.close()

    def progress_ns(self) -> int | None:
        """Stamp up to which the bag holds every recorded per-tick topic of every vehicle
        (-1: not yet; None: it records none, so it never holds the fleet back); as
        :meth:`RecordBuilder.answered_ticks`."""
        return min(self.last_stamp.values()) if self.last_stamp else None

    def close(self, wall_time_s: float | None = None, keep_node: bool = False) -> None:
        """Finalize the bag and destroy the node (``keep_node``: the caller destroys it,
        once whatever must be written is)."""
        with self.lock:
            if self.closed:
                return
            self.closed = True
            if wall_time_s is not None:
                self.writer.set_custom_data('fleet.wall_time_s', repr(float(wall_time_s)))
            if self.logs is not None:
                self._write_logged()
            self.writer.close()
        if not keep_node:
            self.node.destroy_node()
