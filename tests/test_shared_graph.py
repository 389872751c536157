"""A shared ROS graph: a node the fleet did not start publishing on one of its input
topics is found from the graph (the monitor's, or that of a fleet node reading the topic)
and ends the run, named; one admitted with ``--allow-publisher`` is not. The expected
publishers themselves are a pure table."""
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped

from fleet_common.dds_profile import FASTDDS_PROFILES_FILE_VARIABLE
from fleet_common.graph_guard import (
    UNKNOWN_NODE,
    PublisherWatch,
    expected_on_inputs,
    expected_publishers,
    parse_writers,
    publishers_text,
    unnamed_writer,
    writer_pid_bits,
    writers_text,
)
from fleet_common.messages import pose_message
from fleet_common.qos import DIAGNOSTICS_QOS, LOCKSTEP_QOS
from helpers import BIN, OutputReader, RosProbe, leader_alone, wait_until


def test_every_input_topic_has_the_fleets_own_publishers_only():
    expected = expected_publishers(['uav0', 'uav1'])
    assert expected['/uav1/reference_pose'] == {'/planner'}
    assert expected['/uav1/odom'] == expected['/uav1/odom_throttle'] == {'/uav1/dynamics'}
    assert expected['/uav0/cmd_wrench'] == {'/uav0/controller'}
    assert expected['/clock'] == {'/planner'} and expected['/fleet/ack'] == {'/fleet_monitor'}
    assert '/uav1/controller' in expected['/fleet/ready'] and '/stranger' not in expected['/fleet/ready']


def test_a_node_expects_on_the_topics_it_reads_what_the_run_expects_there():
    # a controller's subscriptions (its start gate's and its sim-time clock's among them)
    expected = expected_on_inputs(['/uav3/odom', '/uav3/reference_pose', '/clock', '/fleet/start', '/parameter_events'])
    assert expected == {'/uav3/odom': {'/uav3/dynamics'}, '/uav3/reference_pose': {'/planner'},
                        '/clock': {'/planner'}, '/fleet/start': {'/fleet_monitor'}}
    assert expected_on_inputs(['/uav0/odom_throttle', '/uav1/odom_throttle', '/fleet/ack']) == {
        '/uav0/odom_throttle': {'/uav0/dynamics'}, '/uav1/odom_throttle': {'/uav1/dynamics'},
        '/fleet/ack': {'/fleet_monitor'}}
    assert publishers_text([('/uav0/odom', '/a'), ('/clock', '/b')]) == '/a on /uav0/odom, /b on /clock'


class FakeGraph:
    """What a node's graph shows: publishers (namespace, name, the id of the process that
    made the writer) per topic; counts looks."""

    def __init__(self, publishers):
        self.publishers, self.named_looks = publishers, 0

    def count_publishers(self, topic):
        return len(self.publishers.get(topic, []))

    def get_publishers_info_by_topic(self, topic):
        from types import SimpleNamespace
        self.named_looks += 1
        return [SimpleNamespace(node_namespace=ns, node_name=name, endpoint_gid=fake_gid(topic, pid))
                for ns, name, pid in self.publishers.get(topic, [])]


def fake_gid(topic: str, pid: int) -> list[int]:
    """A Fast DDS writer GID: vendor, host, the process id's low 16 bits, then the rest."""
    return [1, 15, 0x78, 0xfd, pid & 0xFF, pid >> 8 & 0xFF, 7, 7, 0, 0, 0, 0, 0, 0, len(topic), 3]


def test_the_watch_names_strangers_and_reads_names_only_where_a_count_changed():
    graph = FakeGraph({'/uav0/reference_pose': [('/', 'planner', 11)], '/uav0/odom': [('/uav0', 'dynamics', 12)]})
    watch = PublisherWatch({'/uav0/reference_pose': {'/planner'}, '/uav0/odom': {'/uav0/dynamics'}},
                           allowed=['steering'])
    assert watch.foreign_publishers(graph) == [] and graph.named_looks == 2
    assert watch.foreign_publishers(graph) == [] and graph.named_looks == 2  # counts unchanged: no names read
    graph.publishers['/uav0/reference_pose'].append(('/', UNKNOWN_NODE, 13))  # its node not discovered yet
    assert watch.foreign_publishers(graph) == []
    graph.publishers['/uav0/reference_pose'][-1] = ('/', 'stranger', 13)
    assert watch.foreign_publishers(graph) == [('/uav0/reference_pose', '/stranger')]
    graph.publishers['/uav0/reference_pose'][-1] = ('/', 'steering', 13)  # admitted
    assert watch.foreign_publishers(graph) == []
    looks = graph.named_looks
    assert watch.foreign_publishers(graph) == [] and graph.named_looks == looks


def test_a_writer_left_unnamed_is_judged_by_the_process_that_made_it():
    topic = '/uav0/reference_pose'
    graph = FakeGraph({topic: [('/', 'planner', 0x1_2345), ('/', UNKNOWN_NODE, 0x2_2345),  # a restarted planner
                               ('/', UNKNOWN_NODE, 0x0777)]})  # a stranger
    fleet_pids = {0x1_2345, 0x2_2345}
    watch = PublisherWatch({topic: {'/planner'}}, fleet_writer=lambda gid: writer_pid_bits(gid) in
                           {pid & 0xFFFF for pid in fleet_pids}, unnamed_grace=0.3)
    assert watch.foreign_publishers(graph, now=10.0) == []
    assert watch.foreign_publishers(graph, now=10.29) == []
    label = unnamed_writer(fake_gid(topic, 0x0777))
    assert watch.foreign_publishers(graph, now=10.3) == [(topic, label)]
    # what a node's watch, which judges none, reports for the monitor to judge
    assert watch.long_unnamed == sorted([(topic, bytes(fake_gid(topic, 0x2_2345))), (topic, bytes(fake_gid(topic, 0x0777)))])
    assert parse_writers(writers_text(watch.long_unnamed)) == watch.long_unnamed
    assert parse_writers('zz on /clock, 12 on /clock, ' + writers_text(watch.long_unnamed[:1]) + ', x') == watch.long_unnamed[:1]
    assert label == 'unnamed node (writer 010f78fd77070707000000000000' + f'{len(topic):02x}03)'
    graph.publishers[topic][-1] = ('/', 'stranger', 0x0777)  # its name came
    assert watch.foreign_publishers(graph, now=10.4) == [(topic, '/stranger')]
    graph.publishers[topic][-1] = ('/', UNKNOWN_NODE, 0x0777)  # unnamed again: a new grace
    assert watch.foreign_publishers(graph, now=10.5) == []
    assert watch.foreign_publishers(graph, now=10.8) == [(topic, label)]
    for unjudging in (PublisherWatch({topic: {'/planner'}}),  # a node's own watch
                      PublisherWatch({topic: {'/planner'}}, allowed=['steering'], fleet_writer=lambda gid: False)):
        assert unjudging.foreign_publishers(graph, now=0.0) == unjudging.foreign_publishers(graph, now=5.0) == []


def test_a_writers_gid_carries_the_low_bits_of_its_process_id(rclpy_context):
    import os

    import rclpy
    node = rclpy.create_node('gid_probe', context=rclpy_context)
    try:
        node.create_publisher(PoseStamped, '/uav0/reference_pose', LOCKSTEP_QOS)
        [info] = node.get_publishers_info_by_topic('/uav0/reference_pose')
        assert writer_pid_bits(info.endpoint_gid) == os.getpid() & 0xFFFF
    finally:
        node.destroy_node()


LAYOUT = {'lockstep': ['--processes', 'single'], 'realtime': []}  # realtime: its default, per-vehicle


@pytest.mark.parametrize('mode, vehicle, stage', [('lockstep', 'uav1', 'flight'), ('realtime', 'uav0', 'flight'),
                                                   ('lockstep', 'uav1', 'start-up')])
def test_a_foreign_publisher_on_a_reference_topic_ends_the_run_named(mode, vehicle, stage, tmp_path, ros_env,
                                                                      processes):
    """A stranger node in a process already in the graph (this test's), made in flight or
    before the fleet starts (each fleet process then meets it at that participant's next
    announcement, every 3 s here, Fast DDS's default), is named in the run's output and on
    /diagnostics, and the run ends with exit 1. An admitted node (``--allow-publisher
    /steering``) on another vehicle's reference topic all along is never named: the
    stranger is the positive control. How soon it is named: `make latency-check`."""
    scenario = 'paper_formation' if mode == 'lockstep' else leader_alone(tmp_path)
    topic = f'/{vehicle}/reference_pose'
    probe = RosProbe(ros_env)  # in the graph before the monitor: learnt of at its next announcement
    admitted_topic = '/uav2/reference_pose' if vehicle == 'uav1' else '/uav0/odom_throttle'
    probe.create_node('steering').create_publisher(PoseStamped, admitted_topic, LOCKSTEP_QOS)  # sends nothing

    matched: list[float] = []  # when the stranger's publisher first matched a reader (the fleet's)
    names = [f'/stranger on {topic}']  # or by its GID, where the fleet has its writer but not yet its name

    def stranger_publishes() -> float:
        message = pose_message([0.0, 0.0, 6.0, 0.0], 0)  # first, as it may load a kernel
        stranger = probe.create_node('stranger')
        appeared = time.monotonic()  # before its publisher: a fleet node may name it as it is made
        publisher = stranger.create_publisher(PoseStamped, topic, LOCKSTEP_QOS)
        names.extend(f'{unnamed_writer(i.endpoint_gid)} on {topic}' for i in stranger.get_publishers_info_by_topic(topic)
                     if i.node_name == 'stranger')
        publisher.publish(message)
        threading.Thread(target=lambda: matched.append(first_match(publisher, 30)), daemon=True).start()
        return appeared
    try:
        if stage == 'start-up':
            stranger_publishes()  # timed from the nodes' start below: it comes before the monitor
        run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', str(scenario), '--duration', '60', '--mode', mode,
                                            *LAYOUT[mode], '--out', str(tmp_path / 'run'), '--quiet', '--no-figures', '--domain-id',
                                            ros_env['ROS_DOMAIN_ID'], '--allow-publisher', '/steering'], ros_env))
        diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        if stage == 'flight':
            run.wait_for('fleet: started', 120)  # the node processes exist, none is up yet
            assert probe.spin_until(lambda: probe.node.count_publishers(topic) >= 1, 120)
            run.wait_until_flying(120)
            time.sleep(1.0)
            assert run.process.poll() is None, run.output
            appeared = stranger_publishes()
        assert len(names) == 2, names
        named = run.wait_for(tuple(names), 30)
        if stage == 'flight':
            assert named > appeared, run.output
        else:  # in the graph before the fleet: named in start-up or in flight, as its next announcement
            # (up to 3 s) comes before or after the fleet's start-up ends
            # it reached a reader of the fleet (the match it is judged from)
            assert wait_until(lambda: bool(matched), 35) and matched[0] < float('inf'), run.output
        if stage == 'flight':  # /diagnostics is volatile and a start-up failure ends the run at once: a
            # listener matched only as the stranger was found may miss the one report
            assert probe.spin_until(lambda: any(
                s.name == '/fleet_monitor: foreign_publisher' and s.level == s.ERROR
                and any(name in s.message for name in names) for d in diagnostics for s in d.status), 10)
    finally:
        probe.close()
    code, output = run.finish(timeout=60)
    assert code == 1, output
    assert 'run failed: foreign publisher' in output
    assert '/steering' not in output, output  # admitted, and in the graph all along


def first_match(publisher, timeout: float) -> float:
    """When ``publisher`` first has a subscriber (time.monotonic(); inf if not within ``timeout``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if publisher.get_subscription_count() > 0:
            return time.monotonic()
        time.sleep(0.005)
    return float('inf')


@pytest.mark.parametrize('admitted', [False, True])
def test_a_fleet_node_names_a_foreign_publisher_on_what_it_reads(admitted, ros_env, processes, probe):
    """A controller, alone, watches the publishers of the topics it reads: a stranger on
    its reference topic is reported on /diagnostics (ERROR, naming node and topic), and
    again while it stays. Told to admit it (``allowed_publishers``, which
    ``--allow-publisher`` sets), it names only the other stranger beside it (the positive
    control), never the admitted one. How soon: `make latency-check`."""
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    admit = ['-p', 'allowed_publishers:=/stranger'] if admitted else []
    processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav8', *admit], ros_env)
    strangers = ['stranger', 'intruder'] if admitted else ['stranger']
    publishers = [probe.create_node(name).create_publisher(PoseStamped, '/uav8/reference_pose', LOCKSTEP_QOS)
                  for name in strangers]
    assert all(first_match(publisher, 60) < float('inf') for publisher in publishers), 'the controller never subscribed'
    named = '/intruder' if admitted else '/stranger'

    def reports():
        return [s for d in diagnostics for s in d.status if s.name == '/uav8/controller: foreign_publisher']

    def named_alone():  # the report names exactly the publishers that are not admitted
        return [s for s in reports() if {item.key: item.value for item in s.values}.get('publishers')
                == f'{named} on /uav8/reference_pose']
    assert probe.spin_until(lambda: bool(named_alone()), 30), [s.message for s in reports()]
    status = named_alone()[0]
    assert status.level == DiagnosticStatus.ERROR
    assert probe.spin_until(lambda: len(named_alone()) >= 2, 30)  # said again while it stays
    if admitted:
        assert all('/stranger' not in s.message for s in reports())


FOREIGN_PROCESS = str(Path(__file__).with_name('foreign_process.py'))
NAMELESS_PROFILE = Path(__file__).with_name('nameless_participant.xml')


def test_a_fleet_node_reports_a_writer_whose_node_stays_unknown(ros_env, processes, probe):
    """A controller, alone, with a nameless stranger (nameless_participant.xml) on its
    reference topic: it cannot judge the writer (it knows no process ids), so it reports it
    on /diagnostics (``unnamed_publisher``, WARN, its GID and topic) for the run's monitor to
    judge, and reports no foreign publisher by name."""
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav8'], ros_env)
    stranger_env = {**{k: v for k, v in ros_env.items() if k != FASTDDS_PROFILES_FILE_VARIABLE},
                    FASTDDS_PROFILES_FILE_VARIABLE: str(NAMELESS_PROFILE)}
    stranger = OutputReader(processes.start([sys.executable, FOREIGN_PROCESS, '/uav8/reference_pose'], stranger_env))
    stranger.wait_for('matched ', 60)
    gid = next(line for _, line in stranger.lines if line.startswith('gid ')).split()[1]

    def statuses(kind):
        return [s for d in diagnostics for s in d.status if s.name == f'/uav8/controller: {kind}']
    assert probe.spin_until(lambda: statuses('unnamed_publisher'), 10), 'no report from the controller'
    status = statuses('unnamed_publisher')[0]
    values = {item.key: item.value for item in status.values}
    assert status.level == DiagnosticStatus.WARN and values['writers'] == f'{gid} on /uav8/reference_pose'
    assert statuses('foreign_publisher') == []


@pytest.mark.parametrize('nameless', [False, True])
def test_a_new_process_that_publishes_at_once_is_named(nameless, tmp_path, ros_env, processes):
    """A stranger whose participant is created with its publisher, on Fast DDS's defaults,
    beside a lockstep fleet in flight: named in `fleet run`'s output, and the run ends
    with exit 1. Nameless (its node names reach no one: nameless_participant.xml), it is
    named by its writer's GID. How soon after its creation and its first match with a
    reader of the fleet: `make latency-check`."""
    topic = '/uav1/reference_pose'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '60',
                                        '--out', str(tmp_path / 'run'), '--quiet', '--processes', 'single',
                                        '--no-figures', '--domain-id',
                                        ros_env['ROS_DOMAIN_ID']], ros_env))
    run.wait_until_flying(120)
    stranger_env = {k: v for k, v in ros_env.items() if k != FASTDDS_PROFILES_FILE_VARIABLE}
    if nameless:
        stranger_env[FASTDDS_PROFILES_FILE_VARIABLE] = str(NAMELESS_PROFILE)
    stranger = OutputReader(processes.start([sys.executable, FOREIGN_PROCESS, topic], stranger_env))
    stranger.wait_for('gid ', 60)  # the run may name it and end before any reader of the fleet matches it
    created, gid = (next(line for _, line in stranger.lines if line.startswith(word)).split()[1]
                    for word in ('created ', 'gid '))
    created = float(created)
    by_gid = f'{unnamed_writer(bytes.fromhex(gid))} on {topic}'
    named = run.wait_for(by_gid if nameless else (f'/stranger on {topic}', by_gid), 30)
    assert named > created, run.output
    if nameless:  # the profile's own check: another participant has the writer, not its node's name
        probe = RosProbe(ros_env)
        try:
            def writers():
                return [i for i in probe.node.get_publishers_info_by_topic(topic) if bytes(i.endpoint_gid).hex() == gid]
            assert probe.spin_until(writers, 10)
            probe.spin_until(lambda: False, 1.0)
            assert [i.node_name for i in writers()] == [UNKNOWN_NODE]
        finally:
            probe.close()
    code, output = run.finish(timeout=60)
    assert code == 1, output
    assert 'run failed: foreign publisher' in output


def test_a_realtime_vehicle_holds_position_against_a_second_reference_source(tmp_path, ros_env, processes):
    """A node sending fresh references (z = 6 m) at the planner's rate beside it, admitted
    so that the run goes on: the controller sees the interleave (references twice as often
    as the planner sends them), reports it (ERROR) and holds the vehicle where it was for
    the 3 s it lasts (followed, the references would average 3.75 m and pull it up), then
    follows the planner again a second after it is alone. The planner is stopped (SIGSTOP)
    for 0.8 s of the 3 s: the stranger alone then comes at the planner's rate, and its
    references are in order, and the hold goes on through it."""
    from nav_msgs.msg import Odometry

    from fleet_common.qos import REALTIME_QOS
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', str(leader_alone(tmp_path)), '--duration', '14',
                                        '--mode', 'realtime', '--out', str(tmp_path / 'run'), '--quiet', '--no-figures',
                                        '--allow-publisher', '/stranger', '--domain-id', ros_env['ROS_DOMAIN_ID']],
                                       ros_env))
    probe = RosProbe(ros_env)

    def reported(level, text):
        return any(s.name == '/uav0/controller: second_reference_source' and s.level == level and text in s.message
                   for d in diagnostics for s in d.status)
    try:
        diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        odometry = probe.listen(Odometry, '/uav0/odom', REALTIME_QOS)
        run.wait_for('fleet: started', 120)
        assert probe.spin_until(lambda: odometry and odometry[-1].pose.pose.position.z > 1.3, 60), run.output
        stranger = probe.create_node('stranger')
        publisher = stranger.create_publisher(PoseStamped, '/uav0/reference_pose', LOCKSTEP_QOS)
        timer = stranger.create_timer(0.02, lambda: publisher.publish(
            pose_message([-1.0, 0.0, 6.0, 0.0], stranger.get_clock().now().nanoseconds)))
        start = len(odometry)
        assert probe.spin_until(lambda: reported(DiagnosticStatus.ERROR, 'holding position'), 10), run.output
        probe.spin_until(lambda: False, 1.0)  # the stranger keeps sending
        planner = json.loads((tmp_path / 'run' / 'pids.json').read_text())['/planner']
        os.kill(planner, signal.SIGSTOP)  # a stall: the stranger alone comes at the planner's rate
        try:
            probe.spin_until(lambda: False, 0.8)
        finally:
            os.kill(planner, signal.SIGCONT)
        probe.spin_until(lambda: False, 1.2)
        heights = [m.pose.pose.position.z for m in odometry[start:]]
        released_while_sent = reported(DiagnosticStatus.OK, 'following them')
        stranger.destroy_timer(timer)
        assert probe.spin_until(lambda: reported(DiagnosticStatus.OK, 'following them'), 10), run.output
    finally:
        probe.close()
    code, output = run.finish(timeout=60)
    assert code == 0, output
    z0 = odometry[start - 1].pose.pose.position.z
    print(f'z at the stranger\'s start {z0:.3f} m, then {min(heights):.3f}..{max(heights):.3f} m '
          f'over {len(heights)} odometry messages')
    assert not released_while_sent, 'the hold ended while the stranger was sending'
    # held: within 0.6 m of where it was (rises of 0.24-0.41 m seen); without the hold it rose to 13.9 m
    assert len(heights) > 500 and max(heights) - z0 < 0.6 and min(heights) > 0.5
