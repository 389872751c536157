"""A node's reports on ``/diagnostics``: warnings rate-limited per kind, and events each announced."""
from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node

from .qos import DIAGNOSTICS_QOS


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
