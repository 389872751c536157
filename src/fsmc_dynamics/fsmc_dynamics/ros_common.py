"""rclpy helpers shared by the nodes: QoS profiles, parameter loading, diagnostics."""
from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .model import QuadrotorParams

# Lockstep traffic must not lose a sample: reliable, deep enough for a planner period
# of bursts. Realtime traffic would rather drop than queue.
LOCKSTEP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=200, durability=DurabilityPolicy.VOLATILE)
REALTIME_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                          depth=5, durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
# /fleet/start is latched so a node that comes up late still sees it
START_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
START_TOPIC = '/fleet/start'
# observers (the run's monitor and recorder) acknowledge the last tick they hold in full;
# latched, so a restarted planner learns at once how far they are
ACK_TOPIC = '/fleet/ack'
ACK_QOS = START_QOS
DIAGNOSTICS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)


PUBLISHED: dict[str, int] = {}  # messages this process published, per resolved topic


class CountingPublisher:
    """Wraps a publisher and counts what it sends (logged at shutdown, so a test can
    check that a bag holds exactly what was published)."""

    def __init__(self, publisher) -> None:
        self.publisher = publisher
        self.topic = publisher.topic_name
        PUBLISHED.setdefault(self.topic, 0)

    def publish(self, msg) -> None:
        self.publisher.publish(msg)
        PUBLISHED[self.topic] += 1

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


def lean_publisher(node: Node, msg_type, topic: str, qos: QoSProfile) -> CountingPublisher:
    """A counted publisher without QoS-event handlers: each handler is one more entity
    the executor rebuilds into its wait set on every wake-up (a measured hot spot)."""
    return CountingPublisher(node.create_publisher(
        msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(use_default_callbacks=False)))


def log_published_counts() -> None:
    import json
    import sys
    print('fleet-published ' + json.dumps(PUBLISHED, sort_keys=True), file=sys.stderr, flush=True)


def lean_subscription(node: Node, msg_type, topic: str, callback, qos: QoSProfile, raw: bool = False):
    return node.create_subscription(msg_type, topic, callback, qos, raw=raw,
                                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


def qos_for(mode: str) -> QoSProfile:
    return LOCKSTEP_QOS if mode == 'lockstep' else REALTIME_QOS


MODEL_PARAMETERS = {
    'mass': 1.4, 'inertia': [0.02, 0.02, 0.04], 'gravity': 9.81, 'arm_length': 0.25,
    'thrust_coefficient': 8.55e-6, 'drag_coefficient': 1.37e-7, 'thrust_limits': [0.0, 30.0],
    'roll_torque_limits': [-10.0, 10.0], 'pitch_torque_limits': [-10.0, 10.0],
    'yaw_torque_limits': [-1.0, 1.0],
}


def declare_model(node: Node) -> QuadrotorParams:
    """Declare ``model.*`` parameters and build the validated model from them."""
    values = {}
    for name, default in MODEL_PARAMETERS.items():
        values[name] = node.declare_parameter(f'model.{name}', default).value
    for name, value in values.items():
        if isinstance(value, list):
            values[name] = tuple(float(v) for v in value)
    return QuadrotorParams(**values)


class DiagnosticsReporter:
    """Rate-limited warnings plus a /diagnostics entry per bad-input event."""

    def __init__(self, node: Node, period: float = 2.0) -> None:
        self._node = node
        self._period = period
        self._last: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)

    def report(self, kind: str, message: str, level: bytes = DiagnosticStatus.WARN,
               values: dict[str, Any] | None = None) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) < self._period:
            return
        self._last[kind] = now
        self._node.get_logger().warning(f'{message} ({self.counts[kind]} so far)')
        status = DiagnosticStatus(level=level, name=f'{self._node.get_fully_qualified_name()}: {kind}',
                                  message=message, hardware_id=self._node.get_namespace())
        status.values = [KeyValue(key='count', value=str(self.counts[kind]))] + [
            KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(array)


def run_node(factory, args=None) -> None:
    """``main()`` body shared by the nodes: init, spin, clean shutdown on SIGINT/SIGTERM."""
    run_nodes([factory], args)


def run_nodes(factories, args=None) -> None:
    """Nodes built by ``factories`` share one SingleThreadedExecutor in this process.

    rclpy's experimental EventsExecutor is faster but was seen here to ignore SIGTERM and
    spin at full CPU, so it is not used. Publish counts are logged on the way out.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=args)
    nodes = []
    executor = SingleThreadedExecutor()
    try:
        for factory in factories:
            nodes.append(factory())
            executor.add_node(nodes[-1])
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
