"""The start gate: a node waits for ``/fleet/start`` and for every endpoint matched."""
from __future__ import annotations

import json
import time

from rclpy.node import Node
from std_msgs.msg import String

from .graph_watch import unmatched_endpoints
from .qos import READY_QOS, READY_TOPIC, START_QOS, START_TOPIC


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
