"""A peer of tests/test_shared_graph.py (not a test): a new process whose node
``/stranger`` publishes references (z = 6 m) on TOPIC as soon as its participant exists,
on Fast DDS's own defaults, as a process the fleet knows nothing of would. It prints
``created T`` (``time.monotonic()``, which all processes of the host share) right after
its publisher exists, ``gid HEX`` (its writer's), and ``matched T`` once it has its first subscriber (looked at every
5 ms), and publishes every 0.1 s until SIGINT."""
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException

from fleet_common.messages import pose_message
from fleet_common.qos import LOCKSTEP_QOS


def main() -> None:
    rclpy.init()
    node = rclpy.create_node('stranger')
    publisher = node.create_publisher(PoseStamped, sys.argv[1], LOCKSTEP_QOS)
    print(f'created {time.monotonic():.6f}', flush=True)
    gid = next(i.endpoint_gid for i in node.get_publishers_info_by_topic(sys.argv[1]) if i.node_name == 'stranger')
    print(f'gid {bytes(gid).hex()}', flush=True)

    def send() -> None:
        publisher.publish(pose_message([0.0, 0.0, 6.0, 0.0], 0))
    send()
    node.create_timer(0.1, send)

    def first_match() -> None:
        if publisher.get_subscription_count() > 0:
            print(f'matched {time.monotonic():.6f}', flush=True)
            node.destroy_timer(match_timer)
    match_timer = node.create_timer(0.005, first_match)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
