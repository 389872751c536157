"""fleet_common.publication_log: a process's record of what it publishes, and the bag
merged from such logs (fleet_bringup.record.bag_recorder)."""
import os
import signal
import struct
import subprocess
import sys
import time

import pytest

from fleet_common import publication_log
from fleet_common.publication_log import (
    GROWTH,
    HEADER,
    LOG_SUFFIX,
    PublicationLog,
    PublicationLogReader,
    publication_logs,
    write_recorded_topics,
)


def stamped(stamp_ns: int, body: bytes = b'') -> bytes:
    """A little-endian CDR message that starts with its header stamp."""
    return b'\x00\x01\x00\x00' + struct.pack('<iI', stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000) + body


def read_all(path) -> list[tuple[str, bytes]]:
    reader = PublicationLogReader(path)
    try:
        return [(topic, reader.data(offset, size)) for topic, offset, size in reader.records()]
    finally:
        reader.close()


def test_records_come_back_in_order_with_their_topics_and_types(tmp_path):
    log = PublicationLog(tmp_path / f'a{LOG_SUFFIX}')
    odom, cmd = log.declare('/uav0/odom', 'nav_msgs/msg/Odometry'), log.declare('/uav0/cmd_wrench', 'x/msg/Y')
    assert (odom, cmd) == (0, 1) and log.declare('/uav0/odom', 'nav_msgs/msg/Odometry') == 0
    log.write(odom, stamped(2_000_000, b'one'))
    log.write(cmd, bytearray(stamped(2_000_000, b'two')))
    log.write(odom, memoryview(stamped(4_000_000, b'three')))
    log.close()
    assert read_all(tmp_path / f'a{LOG_SUFFIX}') == [('/uav0/odom', stamped(2_000_000, b'one')),
                                                     ('/uav0/cmd_wrench', stamped(2_000_000, b'two')),
                                                     ('/uav0/odom', stamped(4_000_000, b'three'))]
    reader = PublicationLogReader(tmp_path / f'a{LOG_SUFFIX}')
    list(reader.records())
    assert reader.types() == {'/uav0/odom': 'nav_msgs/msg/Odometry', '/uav0/cmd_wrench': 'x/msg/Y'}
    reader.close()


def test_the_log_grows_past_its_first_mapping(tmp_path):
    log = PublicationLog(tmp_path / f'big{LOG_SUFFIX}')
    index = log.declare('/t', 'a/msg/B')
    payload = bytes(range(256)) * 4000  # 1 MB
    count = GROWTH // len(payload) + 3
    for i in range(count):
        log.write(index, payload[i:] + payload[:i])
    log.close()
    found = read_all(tmp_path / f'big{LOG_SUFFIX}')
    assert len(found) == count
    assert all(data == payload[i:] + payload[:i] for i, (_, data) in enumerate(found))


def test_what_a_killed_writer_wrote_is_read_back(tmp_path):
    """SIGKILL: no close, no flush; the pages of the mapping are the kernel's."""
    path = tmp_path / f'killed{LOG_SUFFIX}'
    code = (f'import sys, time; from fleet_common.publication_log import PublicationLog\n'
            f'log = PublicationLog({str(path)!r}); i = log.declare("/t", "a/msg/B")\n'
            f'for n in range(1000): log.write(i, n.to_bytes(4, "little") * 10)\n'
            f'print("written", flush=True); time.sleep(60)\n')
    child = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'written'
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    found = read_all(path)
    assert [data for _, data in found] == [n.to_bytes(4, 'little') * 10 for n in range(1000)]


def test_a_record_cut_short_is_left_out(tmp_path):
    """A record's length is written last: a writer killed while copying leaves length 0."""
    path = tmp_path / f'cut{LOG_SUFFIX}'
    log = PublicationLog(path)
    index = log.declare('/t', 'a/msg/B')
    log.write(index, b'whole')
    end = log._end
    log.write(index, b'cut short')
    log._map[end:end + 4] = b'\0\0\0\0'  # as if killed before the length was written
    log.close()
    assert read_all(path) == [('/t', b'whole')]


def test_bad_logs_are_named(tmp_path):
    (tmp_path / f'short{LOG_SUFFIX}').write_bytes(b'FLEET')
    with pytest.raises(ValueError, match=r'short.publog: not a publication log \(5 bytes\)'):
        PublicationLogReader(tmp_path / f'short{LOG_SUFFIX}')
    (tmp_path / f'magic{LOG_SUFFIX}').write_bytes(b'NOTALOG!' + bytes(40))
    with pytest.raises(ValueError, match=r'magic.publog: not a publication log \(no magic number\)'):
        PublicationLogReader(tmp_path / f'magic{LOG_SUFFIX}')
    path = tmp_path / f'undeclared{LOG_SUFFIX}'
    log = PublicationLog(path)
    log.write(7, b'data')
    log.close()
    with pytest.raises(ValueError, match='undeclared topic index 7'):
        read_all(path)


def test_logs_are_listed_in_the_order_their_writers_started(tmp_path):
    for name in ('b', 'a', 'c'):  # named against their order
        PublicationLog(tmp_path / f'{name}{LOG_SUFFIX}').close()
        time.sleep(0.01)
    assert [p.stem for p in publication_logs(tmp_path)] == ['b', 'a', 'c']
    started = [HEADER.unpack((tmp_path / f'{n}{LOG_SUFFIX}').read_bytes()[:HEADER.size])[1] for n in 'bac']
    assert started == sorted(started)


def test_a_process_logs_only_under_fleet_record_dir_and_only_the_recorded_topics(tmp_path, monkeypatch):
    monkeypatch.setattr(publication_log, '_PROCESS_LOG', [])
    monkeypatch.delenv(publication_log.RECORD_DIR_VARIABLE, raising=False)
    assert publication_log.process_log() is None
    monkeypatch.setattr(publication_log, '_PROCESS_LOG', [])
    write_recorded_topics(tmp_path, ['/uav0/odom'])
    monkeypatch.setenv(publication_log.RECORD_DIR_VARIABLE, str(tmp_path))
    log = publication_log.process_log()
    assert log is publication_log.process_log()  # one per process
    assert log.path.parent == tmp_path and log.path.name.startswith(f'{os.getpid()}-')
    assert log.records('/uav0/odom') and not log.records('/uav0/controller_state_batch')
    log.close()


def test_counting_publisher_logs_what_it_sends_and_an_unread_topic_too(tmp_path, monkeypatch, rclpy_context):
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from fleet_common.publishers import counted_publisher, ros_type_name
    from fleet_common.qos import LOCKSTEP_QOS

    write_recorded_topics(tmp_path, ['/uav0/odom', '/clock'])
    monkeypatch.setenv(publication_log.RECORD_DIR_VARIABLE, str(tmp_path))
    monkeypatch.setattr(publication_log, '_PROCESS_LOG', [])
    node = Node('logging_publisher', namespace='/uav0', context=rclpy_context)
    try:
        odom = counted_publisher(node, Odometry, 'odom', LOCKSTEP_QOS, True, only_when_read=True)
        clock = counted_publisher(node, Clock, '/clock', LOCKSTEP_QOS, True)
        unrecorded = counted_publisher(node, Odometry, 'odom_throttle', LOCKSTEP_QOS, True, only_when_read=True)
        assert odom.get_subscription_count() == 0 and odom.wanted() and not unrecorded.wanted()
        odom.publish(stamped(2_000_000, b'odometry'))  # no subscriber: not sent, but logged
        message = Clock()
        message.clock.nanosec = 2_000_000
        clock.publish(message)  # a message object: logged serialized
        unrecorded.publish(stamped(2_000_000, b'nobody'))
        publication_log.process_log().close()
    finally:
        node.destroy_node()
    (path,) = publication_logs(tmp_path)
    assert read_all(path) == [('/uav0/odom', stamped(2_000_000, b'odometry')), ('/clock', serialize_message(message))]
    assert ros_type_name(Odometry) == 'nav_msgs/msg/Odometry'



def test_a_message_is_logged_before_it_is_sent(tmp_path, monkeypatch, rclpy_context):
    """A process killed between the two steps must not have sent what its log lacks: a
    send that never returns (here, one that raises) finds the message already logged."""
    from rclpy.node import Node
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from fleet_common.publishers import counted_publisher
    from fleet_common.qos import LOCKSTEP_QOS

    write_recorded_topics(tmp_path, ['/clock'])
    monkeypatch.setenv(publication_log.RECORD_DIR_VARIABLE, str(tmp_path))
    monkeypatch.setattr(publication_log, '_PROCESS_LOG', [])
    node = Node('killed_publisher', context=rclpy_context)
    try:
        clock = counted_publisher(node, Clock, '/clock', LOCKSTEP_QOS, True)

        def killed(msg):
            raise SystemExit('killed while sending')
        monkeypatch.setattr(clock.publisher, 'publish', killed)
        message = Clock()
        message.clock.nanosec = 4_000_000
        with pytest.raises(SystemExit):
            clock.publish(message)
        publication_log.process_log().close()
    finally:
        node.destroy_node()
    (path,) = publication_logs(tmp_path)
    assert read_all(path) == [('/clock', serialize_message(message))]


def write_log(path, messages) -> None:
    log = PublicationLog(path)
    for topic, msgtype, data in messages:
        log.write(log.declare(topic, msgtype), data)
    log.close()


def test_bag_from_logs_keeps_each_stamp_once_in_log_time_order(tmp_path, rclpy_context):
    """Two writers of one topic, the second a restarted node resuming two ticks back: its
    repeats are repeats. A composed process's vehicles interleave their ticks; the bag is
    in stamp order. Events read over DDS go in at the sim time they came."""
    from rosbags.rosbag2 import Reader

    from fleet_bringup.record.bag_recorder import BagRecorder

    odom, cmd = 'nav_msgs/msg/Odometry', 'geometry_msgs/msg/WrenchStamped'
    logs = tmp_path / 'logs'
    logs.mkdir()
    ms = 1_000_000
    write_log(logs / f'first{LOG_SUFFIX}', [('/uav0/odom', odom, stamped(t * ms, b'first')) for t in (0, 2, 4, 4, 6)])
    time.sleep(0.01)
    write_log(logs / f'restarted{LOG_SUFFIX}', [('/uav0/odom', odom, stamped(t * ms, b'second')) for t in (4, 6, 8)])
    time.sleep(0.01)
    write_log(logs / f'composed{LOG_SUFFIX}', [('/uav1/cmd_wrench', cmd, stamped(t * ms)) for t in (0, 2, 4)]
              + [('/uav2/cmd_wrench', cmd, stamped(t * ms)) for t in (0, 2, 4)])
    recorder = BagRecorder(tmp_path / 'bag', context=rclpy_context, mode='lockstep', logs=logs,
                           types={'/uav0/odom': odom, '/uav1/cmd_wrench': cmd, '/uav2/cmd_wrench': cmd,
                                  '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                                  '/clock': 'rosgraph_msgs/msg/Clock'})
    assert set(recorder.subscribed) == {'/diagnostics'}  # what no fleet node logs
    assert recorder.subscriber_counts() == {'/diagnostics': 1, '/clock': 1} and recorder.progress_ns() is None
    recorder._on_clock(stamped(5 * ms))
    recorder.on_message('/diagnostics', b'\x00\x01\x00\x00' + bytes(12))  # an empty DiagnosticArray
    recorder.close()
    with Reader(tmp_path / 'bag') as reader:
        found = [(c.topic, t // ms, bytes(raw)[12:]) for c, t, raw in reader.messages()]
    assert [t for _, t, _ in found] == sorted(t for _, t, _ in found)
    assert [(t, body) for topic, t, body in found if topic == '/uav0/odom'] == [
        (0, b'first'), (2, b'first'), (4, b'first'), (6, b'first'), (8, b'second')]
    assert [t for topic, t, _ in found if topic == '/uav2/cmd_wrench'] == [0, 2, 4]
    assert [t for topic, t, _ in found if topic == '/diagnostics'] == [5]
    assert recorder.repeats == {'/uav0/odom': 3} and recorder.counts['/uav0/odom'] == 5


def test_a_bad_log_is_named_and_the_rest_recorded(tmp_path, rclpy_context, capsys):
    from rosbags.rosbag2 import Reader

    from fleet_bringup.record.bag_recorder import BagRecorder

    logs = tmp_path / 'logs'
    logs.mkdir()
    write_log(logs / f'good{LOG_SUFFIX}', [('/uav0/odom', 'nav_msgs/msg/Odometry', stamped(0))])
    (logs / f'empty{LOG_SUFFIX}').write_bytes(b'')  # a writer killed before its header
    recorder = BagRecorder(tmp_path / 'bag', context=rclpy_context, mode='lockstep', logs=logs,
                           types={'/uav0/odom': 'nav_msgs/msg/Odometry'})
    recorder.close()
    assert 'empty.publog: not a publication log (0 bytes); left out' in capsys.readouterr().err
    with Reader(tmp_path / 'bag') as reader:
        assert reader.message_count == 1
    with pytest.raises(ValueError, match="lockstep runs only, got mode 'realtime'"):
        BagRecorder(tmp_path / 'bag2', context=rclpy_context, mode='realtime', logs=logs,
                    types={'/uav0/odom': 'nav_msgs/msg/Odometry'})
