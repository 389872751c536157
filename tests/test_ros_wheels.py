"""The ROS 2 wheels work on this machine: two processes exchange an Odometry message."""
import sys
import textwrap

LISTENER = textwrap.dedent('''
    import rclpy, sys
    from nav_msgs.msg import Odometry
    rclpy.init()
    node = rclpy.create_node('listener')
    got = []
    node.create_subscription(Odometry, 'odom_check', lambda m: got.append(m), 10)
    import time
    deadline = time.time() + 30
    while not got and time.time() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    print('RECEIVED', got[0].pose.pose.position.x, got[0].child_frame_id if got else None, flush=True)
    node.destroy_node(); rclpy.shutdown()
''')

TALKER = textwrap.dedent('''
    import rclpy, time
    from nav_msgs.msg import Odometry
    rclpy.init()
    node = rclpy.create_node('talker')
    pub = node.create_publisher(Odometry, 'odom_check', 10)
    msg = Odometry(); msg.pose.pose.position.x = 4.25; msg.child_frame_id = 'uav0/base_link'
    deadline = time.time() + 30
    while time.time() < deadline:
        pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node(); rclpy.shutdown()
''')


def test_odometry_between_two_processes(ros_env, processes):
    listener = processes.start([sys.executable, '-c', LISTENER], ros_env)
    processes.start([sys.executable, '-c', TALKER], ros_env)
    out, _ = listener.communicate(timeout=60)
    assert 'RECEIVED 4.25 uav0/base_link' in out, out
