"""QoS profiles of the fleet's traffic, and the fleet's own control topics (start, ready, ack)."""
from __future__ import annotations

import copy

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Lockstep traffic must not lose a sample: reliable, deep enough for a planner period
# of bursts. Realtime traffic would rather drop than queue.
LOCKSTEP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=200, durability=DurabilityPolicy.VOLATILE)
# Lockstep readers that need not be reliable (writers are): the pair's own (odometry to
# the controller, command to the dynamics node; a lost one is recovered by the periodic
# resend) and the planner's. Each reliable reader costs its writer a timer restart on
# every sample (a wake-up of Fast DDS's event thread): about a fifth of the fleet's CPU
# (docs/performance.md). Observers read reliably what they must not lose.
LOCKSTEP_READER_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                                 depth=LOCKSTEP_QOS.depth, durability=DurabilityPolicy.VOLATILE)
# wall seconds between an observer's batches (executor.BatchedSubscriptions)
OBSERVER_BATCH_PERIOD = 0.002
REALTIME_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                          depth=5, durability=DurabilityPolicy.VOLATILE)
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
# /fleet/start is latched so a node that comes up late still sees it
START_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
START_TOPIC = '/fleet/start'
# each node of a `fleet run` announces (latched) that its endpoints are all matched
READY_TOPIC = '/fleet/ready'
# a reader's KEEP_LAST depth counts samples of all writers together: room for every node
READY_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# topics a start gate leaves out: ROS 2's own, and the gate's
UNGATED_TOPICS = ('/rosout', '/parameter_events', '/diagnostics', START_TOPIC, READY_TOPIC)
# observers (the run's monitor and recorder) acknowledge the last tick they hold in full;
# latched, so a restarted planner learns at once how far they are
ACK_TOPIC = '/fleet/ack'
ACK_QOS = START_QOS
DIAGNOSTICS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)
# /tf as tf2_ros's broadcasters offer it, which its listeners (RViz's) request
TF_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100,
                    durability=DurabilityPolicy.VOLATILE)


def qos_for(mode: str) -> QoSProfile:
    return LOCKSTEP_QOS if mode == 'lockstep' else REALTIME_QOS


def with_depth(qos: QoSProfile, depth: int) -> QoSProfile:
    """``qos`` with another KEEP_LAST depth."""
    copied = copy.copy(qos)
    copied.depth = depth
    return copied


def reader_qos_for(mode: str) -> QoSProfile:
    """The QoS of a fleet node's per-tick readers (see LOCKSTEP_READER_QOS)."""
    return LOCKSTEP_READER_QOS if mode == 'lockstep' else REALTIME_QOS
