"""`fleet param`, `fleet node`, `fleet topic bw|pub` on a live `fleet run` (its own domain)."""
import signal

import pytest
import yaml
from std_msgs.msg import String

from fleet_bringup.cli.message_text import TopicError, fill_message
from helpers import BIN, OutputReader, RosProbe, fleet, fleets


def test_fill_message_takes_now_for_a_time_and_auto_for_a_header():
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Header

    def now():
        return Time(sec=7, nanosec=5)
    header = fill_message(Header(), {'stamp': 'now', 'frame_id': 'world'}, now=now)
    assert (header.stamp.sec, header.stamp.nanosec, header.frame_id) == (7, 5, 'world')
    pose = fill_message(PoseStamped(), {'header': 'auto'}, now=now)
    assert (pose.header.stamp.sec, pose.header.frame_id) == (7, '')
    with pytest.raises(TopicError, match=r'header\.: expected a mapping of fields, got .auto.'):
        fill_message(PoseStamped(), {'header': 'auto'})  # without a clock, auto is not a header


def test_fill_message_sets_nested_fields_and_names_a_bad_one():
    from geometry_msgs.msg import PoseStamped
    msg = fill_message(PoseStamped(), {'header': {'frame_id': 'world'}, 'pose': {'position': {'z': 2}}})
    assert msg.header.frame_id == 'world' and msg.pose.position.z == 2.0
    with pytest.raises(TopicError, match=r'pose.positon: no such field'):
        fill_message(PoseStamped(), {'pose': {'positon': {'z': 2}}})


def check_the_read_only_answers(answers: list[tuple[int, str]]) -> None:
    """node list, node info (a node and nobody), param list, get, describe, topic bw."""
    code, out = answers[0]
    assert code == 0, out
    nodes = out.split()
    assert {'/planner', '/uav1/controller', '/uav1/dynamics', '/fleet_monitor'} <= set(nodes), out
    code, out = answers[1]
    assert code == 0 and '/uav1/odom: nav_msgs/msg/Odometry' in out.split('Publishers:')[0], out
    assert '/uav1/cmd_wrench: geometry_msgs/msg/WrenchStamped' in out.split('Publishers:')[1], out
    code, out = answers[2]
    assert code == 1 and "unknown node '/nobody'" in out
    code, out = answers[3]
    assert code == 0 and 'fsmc.k_z' in out.split() and 'sample_time' in out.split(), out
    code, out = answers[4]
    assert code == 0 and 'Double value is: 2.0' in out, out
    code, out = answers[5]
    assert code == 0 and 'switching gain k_z' in out and 'Read only: true' in out and 'Min value: 0.0' in out, out
    code, out = answers[6]
    assert code == 0 and 'B/s from' in out and 'Message size mean' in out, out


def test_param_node_and_topic_verbs_on_a_live_run(tmp_path, ros_env, processes):
    domain = ['--domain-id', ros_env['ROS_DOMAIN_ID']]
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '600',
                                        '--out', str(tmp_path / 'run'), '--quiet', '--no-figures',
                                        *domain], ros_env))
    run.wait_until_flying(180)

    # the verbs that only read, at once (each waits for discovery on its own)
    answers = fleets([['node', 'list', *domain], ['node', 'info', '/uav1/controller', *domain],
                      ['node', 'info', '/nobody', *domain], ['param', 'list', '/uav1/controller', *domain],
                      ['param', 'get', '/uav1/controller', 'fsmc.k_z', *domain],
                      ['param', 'describe', '/uav1/controller', 'fsmc.k_z', 'sample_time', *domain],
                      ['topic', 'bw', '/uav0/odom', '--count', '1', *domain]], ros_env, processes)
    check_the_read_only_answers(answers)

    code, out = fleet(['param', 'set', '/uav1/controller', 'fsmc.k_z', '3', *domain], ros_env, processes)
    assert code == 0 and 'Set parameter successful' in out, out
    code, out = fleet(['param', 'set', '/uav1/controller', 'fsmc.k_z', '0', *domain], ros_env, processes)
    assert code == 1 and 'fsmc.k_z = 0.0 refused' in out, out
    code, out = fleet(['param', 'set', '/uav1/controller', 'sample_time', '0.01', *domain], ros_env, processes)
    assert code == 1 and 'read-only' in out, out
    dump = tmp_path / 'controller.yaml'
    code, out = fleet(['param', 'dump', '/uav1/controller', '--output', dump, *domain], ros_env, processes)
    assert code == 0, out
    dumped = yaml.safe_load(dump.read_text())['/uav1/controller']['ros__parameters']
    assert dumped['fsmc']['k_z'] == 3.0 and dumped['sample_time'] == 0.002
    # param load: each value set in turn, a read-only one refused with its reason
    loaded = tmp_path / 'load.yaml'
    loaded.write_text(yaml.safe_dump({'/uav1/controller': {'ros__parameters': {'fsmc': {'k_z': 4},
                                                                               'sample_time': 0.01}}}))
    code, out = fleet(['param', 'load', '/uav1/controller', loaded, *domain], ros_env, processes)
    assert code == 1 and 'Set parameter fsmc.k_z successful' in out and 'Set parameter sample_time failed' in out \
        and 'read-only' in out, out
    code, out = fleet(['param', 'get', '/uav1/controller', 'fsmc.k_z', *domain], ros_env, processes)
    assert 'Double value is: 4.0' in out, out

    probe = RosProbe(ros_env)
    try:
        heard = probe.listen(String, '/fleet_test/greeting')
        # at 10 Hz until stopped: what goes out before discovery has matched the probe is lost
        pub = processes.start([str(BIN / 'fleet'), 'topic', 'pub', '/fleet_test/greeting', 'std_msgs/msg/String',
                               '{data: hello}', '--rate', '10', '--wait-matching', '30', *domain], ros_env)
        assert probe.spin_until(lambda: len(heard) >= 3, 90), (heard, pub.poll())
        pub.send_signal(signal.SIGINT)
        assert pub.wait(timeout=30) == 0 and heard[0].data == 'hello'
    finally:
        probe.close()

    run.process.send_signal(signal.SIGINT)
    code, output = run.finish(timeout=120)
    assert code == 130, output
    # the dump is a params file the node reads as it is (same node name, on this domain)
    controller = processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav1',
                                  '--params-file', str(dump)], ros_env)
    code, out = fleet(['param', 'get', '/uav1/controller', 'fsmc.k_z', *domain], ros_env, processes)
    assert code == 0 and 'Double value is: 3.0' in out, out
    controller.send_signal(signal.SIGINT)
    assert controller.wait(timeout=20) == 0


def test_a_params_file_gives_the_nodes_values_flattened():
    from fleet_bringup.cli.graph_tools import parameters_for
    from fleet_bringup.cli.message_text import TopicError
    document = {'/**': {'ros__parameters': {'use_sim_time': True}},
                'uav1/controller': {'ros__parameters': {'fsmc': {'k_z': 4.0, 'k_phi': 5.0}}},
                '/planner': {'ros__parameters': {'formation': {'radius': 2.0}}}}
    assert parameters_for('/uav1/controller', document) == {'use_sim_time': True, 'fsmc.k_z': 4.0, 'fsmc.k_phi': 5.0}
    with pytest.raises(TopicError, match='no ros__parameters for /uav2/controller'):
        parameters_for('/uav2/controller', {'/planner': document['/planner']})
