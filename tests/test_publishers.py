"""fleet_common.publishers: counted publishers, and topics sent only while read."""
import time
from types import SimpleNamespace

import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header

from fleet_common import publishers
from fleet_common.messages import stamp_msg
from fleet_common.publishers import PUBLISHED, READ_CHECK_PERIOD, counted_publisher
from fleet_common.qos import LOCKSTEP_QOS
from helpers import wait_until


def test_a_per_tick_topic_is_sent_only_while_someone_reads_it(rclpy_context):
    writer = rclpy.create_node('unread_writer', context=rclpy_context)
    reader = rclpy.create_node('late_reader', context=rclpy_context)
    publisher = counted_publisher(writer, Header, 'unread_topic', LOCKSTEP_QOS, True, only_when_read=True)
    received = []
    try:
        for tick in range(3):
            publisher.publish(Header(stamp=stamp_msg(tick)))
        assert PUBLISHED[publisher.topic] == 0  # no one read them: none sent, none counted
        reader.create_subscription(Header, 'unread_topic', received.append, LOCKSTEP_QOS)
        assert wait_until(lambda: publisher.get_subscription_count() == 1)
        time.sleep(READ_CHECK_PERIOD)  # what DDS said is kept that long: then the reader is seen
        executor = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(reader)
        for tick in range(3, 6):
            publisher.publish(Header(stamp=stamp_msg(tick)))
        deadline = time.monotonic() + 5.0
        while len(received) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert [m.stamp.nanosec for m in received] == [3, 4, 5]
        assert PUBLISHED[publisher.topic] == 3
        executor.shutdown()
    finally:
        writer.destroy_node()
        reader.destroy_node()


def test_whether_a_topic_is_read_is_asked_of_dds_once_per_period(rclpy_context, monkeypatch):
    writer = rclpy.create_node('asking_writer', context=rclpy_context)
    try:
        publisher = counted_publisher(writer, Header, 'asked_topic', LOCKSTEP_QOS, True, only_when_read=True)
        asked = []
        monkeypatch.setattr(publisher, 'publisher', SimpleNamespace(
            get_subscription_count=lambda: asked.append(1) or 0, publish=None))
        monkeypatch.setattr(publishers, 'READ_CHECK_PERIOD', 3600.0)
        for _ in range(100):
            assert not publisher.read() and not publisher.wanted()
        assert len(asked) == 1
        monkeypatch.setattr(publishers, 'READ_CHECK_PERIOD', 0.0)  # the period over
        publisher.read()
        assert len(asked) == 2
    finally:
        writer.destroy_node()


def test_only_a_volatile_writer_may_skip_unread_messages(rclpy_context):
    writer = rclpy.create_node('latched_writer', context=rclpy_context)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    try:
        with pytest.raises(ValueError, match='latched_topic: only_when_read needs a volatile writer'):
            counted_publisher(writer, Header, 'latched_topic', latched, True, only_when_read=True)
    finally:
        writer.destroy_node()
