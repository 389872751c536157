"""Recording a live fleet, bag tools, reports from bags, and an independent MCAP reader."""
import json
import os
import re
import signal
import time

import pytest
import yaml
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from fleet_common.messages import stamp_ns_of
from fleet_common.qos import CLOCK_QOS, LOCKSTEP_QOS, READY_QOS, READY_TOPIC, with_depth
from helpers import (
    BIN,
    RosProbe,
    bag_counts,
    finalized_bag_messages,
    fleet,
    metrics,
    published_counts,
    signal_and_time_the_stop,
    synthetic_odometry,
)
from run_files import write_variant

WALL_KEYS = {'wall_time_s', 'realtime_factor', 'tick_latency_ms_median', 'tick_latency_ms_p99', 'run'}


def test_bag_holds_exactly_what_was_published(recorded):
    published = published_counts(recorded / 'logs')
    in_bag = bag_counts(recorded / 'bag')
    lockstep = [t for t in published if re.search(r'/(odom|cmd_wrench|controller_state|reference_pose|rotor_speeds)$', t)]
    assert len(lockstep) == 4 * 5
    display = [t for t in published if re.search(r'^/fleet/markers$|/pose$', t)]
    assert len(display) == 1 + 4
    for topic in lockstep + display + ['/clock']:
        assert in_bag.get(topic) == published[topic], topic
    assert in_bag['/uav1/odom'] >= 1000


def test_bag_metadata_records_offered_qos(recorded):
    meta = yaml.safe_load((recorded / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap'
    # every message's log time is its stamp in sim time: 2 s of flight, nothing on the wall clock
    assert 1.9e9 <= meta['duration']['nanoseconds'] <= 2.0e9
    odom = next(t for t in meta['topics_with_message_count'] if t['topic_metadata']['name'] == '/uav0/odom')
    qos = odom['topic_metadata']['offered_qos_profiles'][0]
    # what discovery tells of the publisher (history depth is not propagated, as in ros2 bag)
    assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile'
    assert odom['topic_metadata']['type'] == 'nav_msgs/msg/Odometry'


def test_independent_mcap_reader_agrees(recorded):
    with open(recorded / 'bag' / 'bag.mcap', 'rb') as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        channels = summary.channels.values()
        counts = summary.statistics.channel_message_counts
    topics = {c.topic: c for c in channels}
    assert set(topics) == set(bag_counts(recorded / 'bag'))
    for topic, channel in topics.items():
        assert channel.message_encoding == 'cdr'
        schema = schemas[channel.schema_id]
        assert schema.encoding == 'ros2msg'
        assert counts[channel.id] == bag_counts(recorded / 'bag')[topic]
    assert schemas[topics['/uav0/odom'].schema_id].name == 'nav_msgs/msg/Odometry'
    assert 'geometry_msgs/PoseWithCovariance pose' in schemas[topics['/uav0/odom'].schema_id].data.decode()
    # the fleet's own message carries its definition: decoded from the bag's schema alone
    state_schema = schemas[topics['/uav1/controller_state'].schema_id]
    assert state_schema.name == 'fleet_msgs/msg/ControllerState'
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(state_schema.data.decode().split('=' * 80)[0], state_schema.name))
    with open(recorded / 'bag' / 'bag.mcap', 'rb') as handle:
        _, _, message = next(make_reader(handle).iter_messages(topics=['/uav1/controller_state']))
    state = store.deserialize_cdr(message.data, state_schema.name)
    assert state.header.frame_id == 'uav1/base_link' and state.safe_mode == 0.0 and state.u1 > 0


def test_report_from_bag_equals_run_metrics(recorded, tmp_path, ros_env, processes):
    code, out = fleet(['report', recorded / 'bag', '--out', tmp_path, '--animation'], ros_env, processes)
    assert code == 0, out
    live, replayed = metrics(recorded), metrics(tmp_path)
    assert live['iae'] is not None
    for key, value in live.items():
        if key not in WALL_KEYS | {'message_counts'}:
            assert replayed[key] == value, key
    # what each observer saw: the monitor reads no commands, and odometry best effort (it
    # may miss one); the topics it reads reliably agree with the bag, which holds each
    # message of a tick once: the live count less the lockstep resends the nodes logged
    reliable = {t: n for t, n in live['message_counts'].items() if t.endswith(('/controller_state', '/reference_pose'))}
    repeated = published_counts(recorded / 'logs', 'fleet-repeated')
    assert len(reliable) == 8
    assert {t: replayed['message_counts'][t] for t in reliable} == {t: n - repeated.get(t, 0) for t, n in reliable.items()}
    assert all(t in replayed['message_counts'] for t in live['message_counts'])
    assert (tmp_path / 'figures' / 'formation_paths.png').exists()
    # the animation: 2 s at 5 s per second of video and 10 frames per second, the last sample too
    from PIL import Image
    with Image.open(tmp_path / 'animation.gif') as gif:
        assert gif.n_frames == 5
    assert 'animation: ' in out


def test_bag_info_like_ros2(recorded, ros_env, processes):
    code, out = fleet(['bag', 'info', recorded / 'bag'], ros_env, processes)
    assert code == 0, out
    for field in ('Files:', 'Bag size:', 'Storage id:', 'Duration:', 'Messages:', 'Topic information:'):
        assert field in out
    assert 'Topic: /uav0/odom | Type: nav_msgs/msg/Odometry | Count:' in out


def test_bag_play_republishes_with_clock(recorded, ros_env, processes):
    probe = RosProbe(ros_env)
    try:
        # deep QoS: a test process that falls behind on a busy host must not drop any
        odom = probe.listen(Odometry, '/uav0/odom', with_depth(LOCKSTEP_QOS, 2000))
        clock = probe.listen(Clock, '/clock')
        player = processes.start([str(BIN / 'fleet'), 'bag', 'play', str(recorded / 'bag'), '--rate', '1',
                                  '--topics', '/uav0/odom,/clock', '--wait-for-subscribers', '60'], ros_env)
        started = time.monotonic()
        assert probe.spin_until(lambda: player.poll() is not None and len(odom) > 900, 120), \
            (player.poll(), len(odom), player.poll() is not None and player.stdout.read())
        assert len(clock) == bag_counts(recorded / 'bag')['/clock']
        # original timing: 2 s of bag at rate 1 take 2 s after discovery (1 s)
        assert time.monotonic() - started > 2.9
        stamps = [m.header.stamp.sec * 1e9 + m.header.stamp.nanosec for m in odom]
        assert stamps == sorted(stamps)
    finally:
        probe.close()


def test_record_from_a_running_graph(recorded, tmp_path, ros_env, processes):
    recorder = processes.start([str(BIN / 'fleet'), 'record', '/uav0/odom', '/clock', '--out', str(tmp_path / 'bag'),
                                '--duration', '20'], ros_env)
    player = processes.start([str(BIN / 'fleet'), 'bag', 'play', str(recorded / 'bag'), '--rate', '2',
                              '--topics', '/uav0/odom,/clock', '--wait-for-subscribers', '15'], ros_env)
    player.wait(timeout=60)
    output, _ = recorder.communicate(timeout=60)
    assert recorder.returncode == 0, output
    counts = bag_counts(tmp_path / 'bag')
    assert counts['/uav0/odom'] == bag_counts(recorded / 'bag')['/uav0/odom']
    assert '/clock' in counts


def logged_messages(directory) -> int:
    """Messages the node processes have written to their publication logs so far."""
    from fleet_common.publication_log import PublicationLogReader, publication_logs
    total = 0
    for path in publication_logs(directory) if directory.exists() else []:
        try:
            reader = PublicationLogReader(path)
        except ValueError:  # just created
            continue
        total += sum(1 for _ in reader.records())
        reader.close()
    return total


def test_ctrl_c_finalizes_the_bag_and_reaps_every_node(tmp_path, ros_env, processes):
    from helpers import OutputReader, pid_alive, wait_until
    out = tmp_path / 'run'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '600', '--out',
                                        str(out), '--record', '--processes', 'single', '--no-figures'], ros_env))
    run.wait_until_flying()
    # flying and recording: the nodes have logged what they published (publication logs)
    assert wait_until(lambda: logged_messages(out / 'publication_logs') > 1000, 120), run.output
    pids = list(json.loads((out / 'pids.json').read_text()).values())
    children_gone, output = signal_and_time_the_stop(run, signal.SIGINT, pids, timeout=60)
    assert run.process.returncode == 130, output
    assert not [p for p in pids if pid_alive(p)]
    assert finalized_bag_messages(out / 'bag') > 1000  # summary and metadata read back
    assert metrics(out)['run']['failure'] == 'interrupted by SIGINT during flight'


def test_recording_some_topics_only_does_not_hold_the_fleet_back(tmp_path, ros_env, processes):
    """A bag without controller_state: the recorder holds none of the per-tick topics, so it never holds the planner back."""
    out = tmp_path / 'run'
    code, output = fleet(['run', 'paper_formation', '--duration', '1', '--out', out, '--quiet', '--processes',
                          'single', '--no-figures', '--record',
                          '--topics', '/uav0/odom,/clock'], ros_env, processes)
    assert code == 0, output
    counts = bag_counts(out / 'bag')
    assert sorted(counts) == ['/clock', '/uav0/odom']
    assert counts['/uav0/odom'] == published_counts(out / 'logs')['/uav0/odom']


def test_bag_info_reports_duplicates_and_gaps(tmp_path, ros_env, processes):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from fleet_bringup.record.bag_recorder import TYPESTORE
    from fleet_bringup.scenario import load_scenario

    bag = tmp_path / 'bag'
    writer = Writer(bag, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data('fleet.scenario', yaml.safe_dump(load_scenario('paper_formation', 1.0).to_dict()))
    writer.set_custom_data('fleet.mode', 'lockstep')
    writer.open()
    odom = writer.add_connection('/uav1/odom', 'nav_msgs/msg/Odometry', typestore=TYPESTORE)
    for tick in (0, 1, 2, 2, 3, 5, 6):  # tick 2 twice, tick 4 missing
        writer.write(odom, tick * 2_000_000, synthetic_odometry(tick * 2_000_000))
    writer.close()
    code, output = fleet(['bag', 'info', bag], ros_env, processes)
    assert code == 0, output
    assert 'Stamps:            /uav1/odom: 1 duplicates, 1 gaps' in output, output


def test_a_stalled_lockstep_is_recorded_without_its_resends(tmp_path, ros_env, processes, probe):
    """A controller stopped for 2 s in a recorded run: its dynamics node re-sends the
    odometry of the waiting tick every 0.25 s and the planner its references every 0.5 s.
    The bag holds every tick once (no duplicates, no gaps) and exactly what the nodes
    published, their repeats counted apart."""
    out = tmp_path / 'run'
    ready = probe.listen(String, READY_TOPIC, READY_QOS)  # whose start gate has opened
    # the stop is not to be named: a step timeout far from the 2 s (the controller's backlog
    # after it takes seconds on a busy host)
    scenario = write_variant(tmp_path, 'paper_formation', {'timeouts.step': 30.0})
    process = processes.start([str(BIN / 'fleet'), 'run', str(scenario), '--duration', '6', '--out', str(out),
                               '--quiet', '--no-figures', '--record', '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env)
    # stopped before its dynamics node flies, the controller would stall nothing to resend
    assert probe.spin_until(lambda: any(m.data == '/uav1/dynamics' for m in ready), 90)
    time.sleep(1.0)
    victim = json.loads((out / 'pids.json').read_text())['/uav1/controller']
    os.kill(victim, signal.SIGSTOP)
    time.sleep(2.0)  # 7-8 resend periods: at least 3 resends even when the resend timer runs late
    os.kill(victim, signal.SIGCONT)
    output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output
    repeated = {}
    for log in (out / 'logs').glob('*.log'):
        for line in log.read_text().splitlines():
            if line.startswith('fleet-repeated '):
                repeated.update(json.loads(line[len('fleet-repeated '):]))
    assert repeated.get('/uav1/odom', 0) >= 3, repeated  # the resends happened
    published, in_bag = published_counts(out / 'logs'), bag_counts(out / 'bag')
    for topic in ('/uav1/odom', '/uav1/cmd_wrench', '/uav1/controller_state', '/uav1/reference_pose', '/clock'):
        assert in_bag[topic] == published[topic], topic
    from fleet_bringup.record.bags import stamp_defects
    assert stamp_defects(out / 'bag') == {}
    assert 'lockstep repeats not recorded twice' in output


def stamped_messages(bag, topics) -> dict[str, dict[int, bytes]]:
    """{topic: {stamp: the message's bytes}} of a bag (a stamp recorded twice keeps its first)."""
    from rosbags.rosbag2 import Reader

    from fleet_common.wire import raw_stamp_ns
    found = {topic: {} for topic in topics}
    with Reader(bag) as reader:
        for connection, _, raw in reader.messages():
            if connection.topic in found:
                found[connection.topic].setdefault(raw_stamp_ns(raw), bytes(raw))
    return found


JOIN_TRANSIENT_NS = 1_000_000_000  # simulated ns after a new reader's first message


def joined_in_full(ours: dict[int, bytes], theirs: dict[int, bytes]) -> int | None:
    """The earliest stamp from which ``theirs`` holds every message of ``ours`` to the end."""
    complete_from = None
    for stamp in sorted(ours, reverse=True):
        if stamp not in theirs:
            return complete_from
        complete_from = stamp
    return complete_from


def test_joined_in_full_is_the_start_of_the_complete_tail():
    ours = {k: bytes([k]) for k in range(10)}
    assert joined_in_full(ours, {k: ours[k] for k in (3, 5, 6, 7, 8, 9)}) == 5
    assert joined_in_full(ours, {k: ours[k] for k in range(8)}) is None  # the end missing


@pytest.mark.serial
def test_an_outside_recorder_beside_a_recorded_run_gets_every_message_once_it_has_joined(tmp_path, ros_env,
                                                                                          processes):
    """`fleet record` joins a recorded lockstep run in flight (the run's own bag comes from
    its nodes' publication logs, so the outside recorder is the only DDS reader of these
    topics besides the fleet's own): every message it holds is the run's, the same bytes,
    and from at most 1 s (simulated) after its first message on it holds every tick's, to
    the run's Ctrl-C, 3 s (simulated) after it first received both topics. While DDS
    completes the match of a new reader, a burst of samples can miss it (as with
    `ros2 bag record`). Serial: the fleet does not wait for an outside reader, which
    keeps up only on a host not loaded by another test."""
    from helpers import OutputReader, RosProbe
    topics = ('/uav1/odom', '/uav1/controller_state')
    out = tmp_path / 'run'
    run = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '600', '--out', str(out),
                           '--quiet', '--processes', 'single', '--no-figures', '--record', '--domain-id',
                           ros_env['ROS_DOMAIN_ID']], ros_env)
    reader = OutputReader(run)
    reader.wait_for('flying')
    outside = OutputReader(processes.start([str(BIN / 'fleet'), 'record', *topics, '--out', str(tmp_path / 'outside')],
                                           ros_env))
    probe = RosProbe(ros_env)
    try:
        clock = probe.listen(Clock, '/clock', CLOCK_QOS)
        for topic in topics:
            outside.wait_for(f'fleet record: receiving {topic}', 120)
        assert probe.spin_until(lambda: clock, 60)
        received_at = stamp_ns_of(clock[-1].clock)
        assert probe.spin_until(lambda: stamp_ns_of(clock[-1].clock) > received_at + 3_000_000_000, 120)
    finally:
        probe.close()
    run.send_signal(signal.SIGINT)
    code, output = reader.finish(timeout=300)
    assert code == 130, output
    outside = outside.process
    outside.send_signal(signal.SIGINT)
    outside.wait(timeout=60)
    assert outside.returncode == 130
    ours, theirs = stamped_messages(out / 'bag', topics), stamped_messages(tmp_path / 'outside', topics)
    for topic in topics:
        joined, last = min(theirs[topic]), max(theirs[topic])
        assert len(theirs[topic]) >= 500, (topic, len(theirs[topic]))  # it joined in flight, a second or more
        assert joined > min(ours[topic]), topic
        assert all(ours[topic].get(stamp) == data for stamp, data in theirs[topic].items()), topic
        # to the end: what the run sent as Ctrl-C stopped it may be in flight when it ends
        assert max(ours[topic]) - last <= 100_000_000, (topic, max(ours[topic]), last)
        ours[topic] = {stamp: data for stamp, data in ours[topic].items() if stamp <= last}
        complete_from = joined_in_full(ours[topic], theirs[topic])
        assert complete_from is not None and complete_from - joined <= JOIN_TRANSIENT_NS, (topic, joined, complete_from)
