"""StartGate: holds a node's output until /fleet/start and matched endpoints, then announces it."""
import json
import threading
import time

import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32, String

from fleet_common.executor import PlainCallbackExecutor
from fleet_common.graph_watch import unmatched_endpoints
from fleet_common.qos import READY_QOS, READY_TOPIC, START_QOS, START_TOPIC
from fleet_common.start_gate import StartGate
from helpers import wait_until

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture
def spinning(rclpy_context):
    """A PlainCallbackExecutor spinning in a thread; ``spinning(name)`` adds a node to it."""
    executor = PlainCallbackExecutor(context=rclpy_context)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    nodes = []

    def add(name):
        node = rclpy.create_node(name, context=rclpy_context)
        executor.add_node(node)
        nodes.append(node)
        return node

    spinner.start()
    yield add
    executor.shutdown(timeout_sec=1.0)
    spinner.join(timeout=5)
    for node in nodes:
        node.destroy_node()


def test_the_gate_holds_calls_until_start_and_matched_then_replays_them_in_order(spinning):
    gated = spinning('gated')
    opened, handled = [], []
    gate = StartGate(gated, enabled=True, on_open=lambda: opened.append(True))
    gated.create_publisher(Int32, 'out', 10)
    observer = spinning('observer')
    ready = []
    observer.create_subscription(String, READY_TOPIC, lambda m: ready.append(m.data), READY_QOS)

    def handle(value):
        if not gate.hold(handle, value):
            handled.append(value)

    for value in (1, 2, 3):
        handle(value)
    assert not gate.open and handled == [] and not opened
    # the start message asks for two subscribers of /out: one is not enough
    starter = observer.create_publisher(String, START_TOPIC, START_QOS)
    starter.publish(String(data=json.dumps({'subscribers': {'/out': 2}})))
    observer.create_subscription(Int32, '/out', lambda m: None, 10)
    assert wait_until(lambda: gate.started)
    assert wait_until(lambda: any('/out (1 of 2 subscribers)' in m for m in gate.unmatched()))
    time.sleep(0.3)
    assert not gate.open
    spinning('second_observer').create_subscription(Int32, '/out', lambda m: None, 10)
    assert wait_until(lambda: gate.open)
    assert opened == [True]
    assert handled == [1, 2, 3]  # kept, then replayed in order
    handle(4)
    assert handled == [1, 2, 3, 4]
    assert wait_until(lambda: ready == ['/gated'])


def test_a_disabled_gate_is_open_and_holds_nothing(spinning):
    gate = StartGate(spinning('free'), enabled=False)
    assert gate.open and not gate.hold(print, 'x')


def test_a_gate_gives_up_on_an_endpoint_that_never_matches(spinning):
    node = spinning('stubborn')
    gate = StartGate(node, enabled=True, give_up=1.0)
    node.create_publisher(Int32, 'lonely', 10)
    starter = spinning('starter').create_publisher(String, START_TOPIC, START_QOS)
    starter.publish(String(data=json.dumps({'subscribers': {'/lonely': 1}})))
    assert wait_until(lambda: gate.started)
    assert not gate.open
    assert wait_until(lambda: gate.open, timeout=5.0)  # opened after give_up, with a warning


def test_unmatched_endpoints_names_endpoints_the_graph_shows_unmatched(spinning):
    # a best-effort writer and a reliable reader never match (incompatible QoS), yet the
    # graph shows both: the endpoint stays unmatched for as long as it is looked at
    node = spinning('listener')
    node.create_subscription(Int32, 'numbers', lambda m: None, RELIABLE)
    node.create_publisher(Int32, 'letters', BEST_EFFORT)
    assert unmatched_endpoints(node) == []  # nothing in the graph: nothing to wait for
    talker = spinning('talker')
    talker.create_publisher(Int32, 'numbers', BEST_EFFORT)
    talker.create_subscription(Int32, 'letters', lambda m: None, RELIABLE)
    assert wait_until(lambda: node.count_publishers('/numbers') == 1 and node.count_subscribers('/letters') == 1)
    time.sleep(0.5)
    assert unmatched_endpoints(node) == ['/letters (0 of 1 subscribers)', '/numbers (0 of 1 publishers)']
    # a compatible writer matches; the incompatible one is still missing
    talker.create_publisher(Int32, 'numbers', RELIABLE)
    assert wait_until(lambda: unmatched_endpoints(node) == ['/letters (0 of 1 subscribers)',
                                                            '/numbers (1 of 2 publishers)'])
    # a count asked for by /fleet/start above what the graph shows
    assert unmatched_endpoints(node, {'/letters': 0, '/numbers': 0}) == unmatched_endpoints(node)
    node.create_publisher(Int32, 'alone', RELIABLE)
    assert '/alone (0 of 3 subscribers)' in unmatched_endpoints(node, {'/alone': 3})
