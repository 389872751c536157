"""Publishers that count what they send (a bag is checked against the counts), and
subscriptions without QoS event handlers."""
from __future__ import annotations

import json
import math
import time

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import serialize_message

from .publication_log import process_log
from .wire import raw_stamp_ns

READ_CHECK_PERIOD = 0.02  # wall s between asking DDS whether an only_when_read topic has a subscriber
PUBLISHED: dict[str, int] = {}  # messages this process published, per resolved topic
REPEATED: dict[str, int] = {}  # lockstep repeats of the message before, per topic


class CountingPublisher:
    """Wraps a publisher and counts what it sends (logged at shutdown, so a test can
    check that a bag holds exactly what was published). A serialized message stamped no
    later than the newest sent before is a lockstep repeat (a resend, or an answer
    repeated): counted apart, in ``REPEATED``, since a bag holds each tick's message once
    (the rule of ``fleet_bringup.record.bag_recorder``). ``only_when_read``: a message is sent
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
