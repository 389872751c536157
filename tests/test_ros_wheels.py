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


def another_environments_variables(ros_env: dict, tmp_path) -> dict:
    """What a process started by another virtual environment's bootstrapped Python inherits."""
    other = tmp_path / 'other-venv'
    return {**ros_env, '_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1',
            'LD_LIBRARY_PATH': f'{other}/lib:{other}/lib/python3.11/site-packages/ros_rclpy.libs'}


def test_own_ros_library_path_puts_this_interpreters_libraries_first(tmp_path):
    from fleet_common.process_setup import own_ros_library_path
    prefix = tmp_path / 'venv'
    (prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages' /
     'ros_rclpy.libs').mkdir(parents=True)
    inherited = {'_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1', 'LD_LIBRARY_PATH': '/other/lib:/mine'}
    path = own_ros_library_path(inherited, str(prefix)).split(':')
    assert path[0] == str(prefix / 'lib') and path[1].endswith('ros_rclpy.libs') and path[2:] == ['/other/lib', '/mine']
    assert own_ros_library_path({'LD_LIBRARY_PATH': '/other/lib'}, str(prefix)) is None  # the hook will set it
    assert own_ros_library_path({**inherited, 'LD_LIBRARY_PATH': f'{prefix}/lib'}, str(prefix)) is None


def test_fleet_and_a_node_executable_start_from_another_environments_process(tmp_path, ros_env, processes, probe):
    """`fleet run` (a node process per node) and `dynamics_node` alone, with the variables
    of another environment's Python: each loads this environment's ROS libraries."""
    from helpers import BIN, fleet
    env = another_environments_variables(ros_env, tmp_path)
    code, output = fleet(['run', 'paper_single', '--duration', '0.5', '--out', tmp_path / 'run', '--quiet',
                          '--no-figures', '--processes', 'per-node'], env, processes)
    assert code == 0 and 'librcl' not in output and 'UnsupportedTypeSupport' not in output, output
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/elsewhere'], env)
    assert probe.spin_until(lambda: ('dynamics', '/elsewhere') in probe.node.get_node_names_and_namespaces(), 60)
    assert node.poll() is None
