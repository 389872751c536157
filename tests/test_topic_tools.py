"""`fleet topic` against a live graph (a bag being played back on the test's domain)."""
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
