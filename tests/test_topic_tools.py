"""`fleet topic` against a live graph (a bag being played back on the test's domain), and
`fleet bag play --loop --clock`."""
import signal
import time

import pytest
import yaml

from helpers import BIN, fleet


@pytest.fixture
def source(recorded, ros_env, processes):
    """The suite's recorded run (conftest.recorded), played back slowly on the test's domain."""
    processes.start([str(BIN / 'fleet'), 'bag', 'play', str(recorded / 'bag'), '--rate', '0.05'], ros_env)
    time.sleep(1.5)
    return recorded / 'bag'


def test_list_waits_for_discovery_and_shows_types(source, ros_env, processes):
    code, out = fleet(['topic', 'list', '-t'], ros_env, processes)
    assert code == 0, out
    assert '/uav0/odom [nav_msgs/msg/Odometry]' in out
    assert '/clock [rosgraph_msgs/msg/Clock]' in out
    code, out = fleet(['topic', 'list', '-c'], ros_env, processes)
    assert int(out.strip().splitlines()[-1]) >= 20


def test_echo_prints_yaml_documents_and_fields(source, ros_env, processes):
    code, out = fleet(['topic', 'echo', '/uav1/odom', '--once'], ros_env, processes)
    assert code == 0, out
    document = yaml.safe_load(out.split('---')[0])
    assert document['header']['frame_id'] == 'world' and document['child_frame_id'] == 'uav1/base_link'
    code, out = fleet(['topic', 'echo', '/uav1/odom', '--once', '--field', 'pose.pose.position'], ros_env, processes)
    assert set(yaml.safe_load(out.split('---')[0])) == {'x', 'y', 'z'}
    code, out = fleet(['topic', 'echo', '/uav1/cmd_wrench', '--once', '--csv'], ros_env, processes)
    assert len(out.strip().splitlines()[-1].split(',')) == 9


def test_hz_reports_rate_on_sim_time(source, ros_env, processes):
    code, out = fleet(['topic', 'hz', '/uav0/odom', '--count', '1', '--timeout', '10'], ros_env, processes)
    assert code == 0, out
    line = next(row for row in out.splitlines() if row.startswith('average rate'))
    assert 'sim time' in line
    assert float(line.split()[2]) == pytest.approx(500.0, rel=0.02)  # h = 2 ms
    assert 'std dev' in out and 'window' in out


def test_info_and_unknown_topic(source, ros_env, processes):
    code, out = fleet(['topic', 'info', '/uav0/odom', '-v'], ros_env, processes)
    assert code == 0 and 'Type: nav_msgs/msg/Odometry' in out and 'Publisher count: 1' in out
    assert 'Reliability: RELIABLE' in out
    code, out = fleet(['topic', 'echo', '/no/such/topic', '--once', '--discovery', '2'], ros_env, processes)
    assert code == 1 and "unknown topic '/no/such/topic'" in out


def test_type_and_find(source, ros_env, processes):
    code, out = fleet(['topic', 'type', '/uav0/odom'], ros_env, processes)
    assert code == 0 and out.strip().splitlines()[-1] == 'nav_msgs/msg/Odometry', out
    code, out = fleet(['topic', 'find', 'nav_msgs/msg/Odometry'], ros_env, processes)
    assert code == 0 and {f'/uav{i}/{t}' for i in range(4) for t in ('odom', 'odom_throttle')} <= set(out.split()), out


def test_echo_takes_the_qos_it_is_given(source, ros_env, processes):
    code, out = fleet(['topic', 'echo', '/uav1/odom', '--once', '--qos-reliability', 'best_effort', '--qos-depth',
                       '5'], ros_env, processes)
    assert code == 0 and 'uav1/base_link' in out, out
    # a transient-local reader does not match the volatile writer: nothing comes, as with ros2 topic echo
    code, out = fleet(['topic', 'echo', '/uav1/odom', '--once', '--qos-durability', 'transient_local', '--timeout',
                       '3'], ros_env, processes)
    assert code == 1 and 'no message on /uav1/odom' in out, out


def test_pub_stamps_now_and_auto(ros_env, processes, probe):
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    heard = probe.listen(PoseStamped, '/fleet_test/goal', QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    before = time.time()
    code, out = fleet(['topic', 'pub', '/fleet_test/goal', 'geometry_msgs/msg/PoseStamped',
                       '{header: auto, pose: {position: {z: 2.0}}}', '--times', '20', '--rate', '10',
                       '--qos-reliability', 'best_effort', '--wait-matching', '30'], ros_env, processes)
    assert code == 0, out
    assert probe.spin_until(lambda: len(heard) >= 2, 10)
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in heard]
    assert all(before - 1.0 < s < time.time() + 1.0 for s in stamps) and stamps == sorted(stamps) and \
        len(set(stamps)) == len(stamps)  # each message stamped when sent
    assert heard[0].header.frame_id == '' and heard[0].pose.position.z == 2.0


def test_bag_play_loops_and_publishes_its_clock(recorded, ros_env, processes, probe):
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    clocks, odometry = probe.listen(Clock, '/clock'), probe.listen(Odometry, '/uav1/odom')
    player = processes.start([str(BIN / 'fleet'), 'bag', 'play', str(recorded / 'bag'), '--loop', '--clock', '50',
                              '--rate', '0.5', '--topics', '/uav1/odom,/clock', '--wait-for-subscribers', '30'],
                             ros_env)

    def stamp(m):
        return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec

    def looped() -> bool:
        stamps = [stamp(m) for m in odometry]
        return any(b < a for a, b in zip(stamps, stamps[1:]))
    assert probe.spin_until(looped, 60), len(odometry)
    assert probe.spin_until(lambda: len(clocks) >= 10, 30)
    player.send_signal(signal.SIGINT)
    player.wait(timeout=30)  # it ends (Ctrl-C during a publish can still end it with exit 1)
    first, last = min(stamp(m) for m in odometry), max(stamp(m) for m in odometry)
    ticks = [c.clock.sec * 10 ** 9 + c.clock.nanosec for c in clocks]
    assert all(first - 10 ** 8 <= t <= last + 10 ** 8 for t in ticks)  # the bag's time, not the bag's /clock
