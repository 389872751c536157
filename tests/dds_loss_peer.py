"""A peer of tests/test_dds_profile.py (not a test): ``writer BURST TOPIC`` publishes BURST
numbered messages each time a line comes on stdin and says when the reader has
acknowledged them; ``reader BURST TOPIC`` reads them reliably and reports, for each burst,
how long after its first message the last one arrived. Both choose the fleet's Fast DDS
profile the way the nodes do (``FLEET_DDS_PROFILE`` decides). SIGUSR1 prints the Python
stack of every thread (for a peer that does not end)."""
import faulthandler
import os
import signal
import sys
import time

from fleet_common.dds_profile import use_fleet_dds_profile

use_fleet_dds_profile()
import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import UInt32  # noqa: E402

# deep enough to keep a whole burst for resending; below the writer's max_samples, so
# the history never reports itself full (a full one sends a heartbeat with every sample)
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)


def writer(node, burst: int, topic: str) -> None:
    publisher = node.create_publisher(UInt32, topic, QOS)
    while publisher.get_subscription_count() < 1:
        time.sleep(0.05)
    print('matched', flush=True)
    sent = 0
    for _ in sys.stdin:
        for _ in range(burst):
            publisher.publish(UInt32(data=sent))
            sent += 1
        print(f'sent {sent}', flush=True)
        # the next burst starts from an acknowledged history: no burst is resent with another
        print(f'acked {sent} {publisher.wait_for_all_acked(Duration(seconds=20))}', flush=True)


def reader(node, burst: int, topic: str) -> None:
    received: set[int] = set()
    first = [None]  # arrival of the current burst's first message

    def on_message(msg) -> None:
        received.add(msg.data)
        if first[0] is None:
            first[0] = time.monotonic()
        if len(received) % burst == 0:
            print(f'complete {len(received)} {time.monotonic() - first[0]:.3f}', flush=True)
            first[0] = None

    node.create_subscription(UInt32, topic, on_message, QOS)
    while node.count_publishers(topic) < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('matched', flush=True)
    rclpy.spin(node)


if __name__ == '__main__':
    faulthandler.register(signal.SIGUSR1)
    role, size, topic = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    rclpy.init()
    node = rclpy.create_node(f'dds_loss_{role}')
    try:
        writer(node, size, topic) if role == 'writer' else reader(node, size, topic)
    except KeyboardInterrupt:
        pass
    sys.stdout.flush()
    # all it reports is written: end without the DDS teardown, which is not what the test
    # measures (the nodes' own clean exit is tested in test_executor.py); a peer that does
    # not end now is stuck in its work, and fails the test
    os._exit(0)
