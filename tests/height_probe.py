"""A peer of tests/test_two_hosts.py (not a test): a node on one host of the pair that
reads TOPIC (nav_msgs/Odometry, the realtime QoS) for SECONDS once its first message
came, then prints ``z T VALUE`` (arrival, ``time.monotonic()``, which all processes of the
machine share) for every tenth message and ``done N`` (messages read)."""
import sys
import time

import rclpy
from nav_msgs.msg import Odometry

from fleet_common.qos import REALTIME_QOS


def main() -> None:
    topic, seconds = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('height_probe')
    heights: list[tuple[float, float]] = []
    node.create_subscription(Odometry, topic, lambda m: heights.append((time.monotonic(), m.pose.pose.position.z)),
                             REALTIME_QOS)
    first = None
    try:
        while first is None or time.monotonic() - first < seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
            if first is None and heights:
                first = time.monotonic()
                print('first', flush=True)
        for at, z in heights[::10]:
            print(f'z {at:.6f} {z:.4f}')
        print(f'done {len(heights)}', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
