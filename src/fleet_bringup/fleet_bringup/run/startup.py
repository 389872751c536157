"""The start-up handshake of ``fleet run`` over DDS: wait until the graph shows every
endpoint and the observers have matched them (with ``--only``, the other orchestrators'
observers too), send ``/fleet/start``, and wait until every node announces itself on
``/fleet/ready``."""
from __future__ import annotations

import json
import os
import sys
import time

from fleet_bringup.run.node_params import node_parameters
from fleet_bringup.run.process_lifecycle import Interrupted, RunFailed, log_tail
from fleet_bringup.run.supervision import check_intrusions
from fleet_bringup.scenario import Scenario

PEER_MONITOR_WAIT = 10.0  # s: --only, waiting to see the other orchestrator's monitor
# Fast DDS's default participant announcement period (leaseAnnouncement), and the time the
# graph watch then needs to read the node names of what it learnt (0.6 s seen under load)
FOREIGN_ANNOUNCEMENT_PERIOD, NAMING_MARGIN = 3.0, 1.0


def interrupted_waiting(interrupted: list[int], what: str) -> Interrupted:
    """The start-up's interruption, said with what it was waiting for (a start-up that
    hangs, stopped with Ctrl-C, tells why)."""
    print(f'fleet: start-up interrupted while waiting for {what}', file=sys.stderr, flush=True)
    return Interrupted(interrupted[0])


def publish_start(monitor, extra: dict[str, int]) -> None:
    """Latched /fleet/start; it carries the subscriber count of each fleet topic as this
    orchestrator sees it, the least each node's start gate waits to be matched to."""
    from std_msgs.msg import String

    from fleet_common.qos import START_QOS, START_TOPIC
    counts = {topic: monitor.count_subscribers(topic) for topic in monitor.expected_subscribers(extra)}
    publisher = monitor.create_publisher(String, START_TOPIC, START_QOS)
    publisher.publish(String(data=json.dumps({'subscribers': counts})))


def check_start_up(monitor, nodes) -> None:
    """A foreign publisher the graph watch found, or a node that exited, fails the start-up."""
    check_intrusions(monitor)
    for node in nodes:
        if node.process.poll() is not None:
            raise RunFailed(f'node {node.name} (pid {node.pid}) exited with code {node.process.returncode} '
                            f'during start-up; log tail:\n{log_tail(node)}')


def wait_for_announcements(monitor, nodes, interrupted, period: float = FOREIGN_ANNOUNCEMENT_PERIOD) -> None:
    """The fleet flies only once its monitor has been in the graph for ``period`` seconds
    and ``NAMING_MARGIN``. A participant that was in the graph before the monitor's (another
    process's) is learnt of, with all its publishers, only at its next announcement, up to
    ``period`` later; one made later announces itself as it starts. So a stranger's
    publisher made during the start-up is named before any vehicle moves, unless the
    monitor misses that announcement: then the first fleet node that met the stranger
    names it (``graph_watch.watch_own_inputs``), or a later announcement does."""
    while time.monotonic() < monitor.joined_graph + period + NAMING_MARGIN:
        if interrupted:
            raise interrupted_waiting(interrupted, "one announcement of every participant in the graph")
        check_start_up(monitor, nodes)
        time.sleep(0.05)


def wait_for_graph(monitor, nodes, scenario: Scenario, interrupted, extra_subscribers: dict, observers,
                    give_up: float | None = None) -> list[str]:
    """Every fleet topic has its publisher and subscribers, and this process's observers
    (monitor, recorder) have matched every publisher they see. After ``give_up`` seconds
    returns what is missing instead of failing the run."""
    from fleet_common.graph_watch import unmatched_endpoints
    started = time.monotonic()
    deadline = started + scenario.timeouts.startup
    missing: list[str] = ['the first look at the graph']
    while True:
        if interrupted:
            raise interrupted_waiting(interrupted, f'the graph: {missing}')
        check_start_up(monitor, nodes)
        complete, missing = monitor.graph_complete(extra_subscribers)
        if complete:
            missing = [f'{o.get_name()}: {m}' for o in observers for m in unmatched_endpoints(o)]
            if not missing:
                return []
        if give_up is not None and time.monotonic() > started + give_up:
            return missing
        if time.monotonic() > deadline:
            raise RunFailed(f'graph incomplete after {scenario.timeouts.startup} s: {missing}')
        time.sleep(0.05)


def wait_for_peer_monitor(monitor, nodes, scenario: Scenario, interrupted, extra: dict, observers) -> None:
    """With --only the rest of the fleet runs under another `fleet run --only`, whose
    monitor must hear every message as well: wait until this graph shows one more
    subscriber on every topic the monitor reads, so the /fleet/start sent from here counts
    it and no node starts before it is matched. Someone may run the rest without an
    orchestrator, so this gives up after PEER_MONITOR_WAIT seconds."""
    peer = dict(extra)
    for topic in monitor.observed_topics():
        peer[topic] = peer.get(topic, 0) + 1
    missing = wait_for_graph(monitor, nodes, scenario, interrupted, peer, observers, give_up=PEER_MONITOR_WAIT)
    if missing:
        print(f"fleet: no other orchestrator's monitor seen after {PEER_MONITOR_WAIT:.0f} s ({missing[0]}, ...); "
              'starting without it', file=sys.stderr, flush=True)


OBSERVERS_MATCHED = 'observers matched: '  # on /fleet/ready, then the orchestrator's host:pid


def wait_for_peer_observers(monitor, nodes, interrupted) -> None:
    """With --only, a node starts on whichever orchestrator's /fleet/start it sees first,
    and a volatile reader drops what a writer sent before the reader had matched it: so
    every orchestrator's observers must have matched the fleet's publishers before any
    /fleet/start goes out. Each orchestrator announces on /fleet/ready (latched) that its
    own have, then waits (up to PEER_MONITOR_WAIT seconds) until it has seen as many
    announcements as the graph shows monitors."""
    import socket

    from std_msgs.msg import String

    from fleet_common.qos import READY_QOS, READY_TOPIC
    monitor.observers_matched_pub = monitor.create_publisher(String, READY_TOPIC, READY_QOS)
    monitor.observers_matched_pub.publish(String(data=f'{OBSERVERS_MATCHED}{socket.gethostname()}:{os.getpid()}'))
    deadline = time.monotonic() + PEER_MONITOR_WAIT
    while True:
        if interrupted:
            raise interrupted_waiting(interrupted, "the other orchestrators' observers")
        check_start_up(monitor, nodes)
        monitors = sum(name == monitor.get_name() for name, _ in monitor.get_node_names_and_namespaces())
        announced = sum(entry.startswith(OBSERVERS_MATCHED) for entry in list(monitor.ready))
        if announced >= monitors:
            return
        if time.monotonic() > deadline:
            print(f'fleet: {announced} of {monitors} orchestrators announced their observers matched after '
                  f'{PEER_MONITOR_WAIT:.0f} s; starting anyway', file=sys.stderr, flush=True)
            return
        time.sleep(0.05)


def wait_for_ready(monitor, nodes, scenario: Scenario, mode: str, interrupted) -> None:
    """Every node of the fleet (started here or elsewhere) has announced /fleet/ready."""
    expected = set(node_parameters(scenario, mode))
    deadline = time.monotonic() + scenario.timeouts.startup
    while not expected <= monitor.ready:
        if interrupted:
            raise interrupted_waiting(interrupted, f'nodes ready: {sorted(expected - monitor.ready)}')
        check_start_up(monitor, nodes)
        if time.monotonic() > deadline:
            raise RunFailed(f'nodes not ready after {scenario.timeouts.startup} s (endpoints unmatched): '
                            f'{sorted(expected - monitor.ready)}')
        time.sleep(0.02)
