"""A node's watch of the graph: strangers publishing on the topics it reads, and its own
endpoints that are not matched yet."""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node

from .diagnostics import DiagnosticsReporter
from .qos import UNGATED_TOPICS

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
        if topic in UNGATED_TOPICS:
            continue
        need = max(node.count_subscribers(topic), (required or {}).get(topic, 0))
        if publisher.get_subscription_count() < need:
            missing.append(f'{topic} ({publisher.get_subscription_count()} of {need} subscribers)')
    for subscription in node.subscriptions:
        topic = subscription.topic_name
        if topic in UNGATED_TOPICS:
            continue
        need = node.count_publishers(topic)
        if subscription.get_publisher_count() < need:
            missing.append(f'{topic} ({subscription.get_publisher_count()} of {need} publishers)')
    return missing
