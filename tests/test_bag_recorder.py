"""fleet_bringup.record.bag_recorder on its own: progress per topic, the tap, compressed
chunks, each stamp once."""
import time

import pytest
from mcap.reader import make_reader
from nav_msgs.msg import Odometry

from fleet_common.qos import LOCKSTEP_QOS
from helpers import synthetic_odometry


def test_recorder_progress_counts_every_recorded_per_tick_topic(tmp_path, rclpy_context):
    """What the recorder tells the planner it holds (orchestrator: the monitor's ack): the
    oldest newest-stamp of the per-tick topics it records; none recorded, no bound."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message

    from fleet_bringup.record.bag_recorder import BagRecorder
    from fleet_bringup.scenario import load_scenario
    from fleet_common.messages import stamp_msg
    from fleet_msgs.msg import ControllerState

    scenario = load_scenario('paper_formation', 1.0)
    sparse = BagRecorder(tmp_path / 'sparse', context=rclpy_context, topics=['/uav0/odom_throttle', '/clock'],
                         scenario=scenario)
    full = BagRecorder(tmp_path / 'full', context=rclpy_context, scenario=scenario)
    try:
        assert sparse.progress_ns() is None
        assert full.progress_ns() == -1

        def send(topic, message_type, stamp_ns):
            message = message_type()
            message.header.stamp = stamp_msg(stamp_ns)
            full.on_message(topic, serialize_message(message))

        for vehicle in scenario.vehicles:
            for stamp in (2_000_000, 4_000_000):
                send(f'/{vehicle.name}/odom', Odometry, stamp)
                send(f'/{vehicle.name}/controller_state', ControllerState, stamp)
                if vehicle.name != 'uav2' or stamp == 2_000_000:  # uav2's second command not in yet
                    send(f'/{vehicle.name}/cmd_wrench', WrenchStamped, stamp)
        assert full.progress_ns() == 2_000_000
        send('/uav2/cmd_wrench', WrenchStamped, 4_000_000)
        assert full.progress_ns() == 4_000_000
    finally:
        sparse.close()
        full.close()


def test_a_tap_gets_each_message_the_recorder_takes_before_it_is_recorded(tmp_path, rclpy_context):
    """The run's monitor reads through the recorder (``taps``): every message taken, a
    lockstep repeat included, goes to the tap, then to the bag (the repeat not twice)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from fleet_bringup.record.bag_recorder import BagRecorder
    from fleet_bringup.scenario import load_scenario
    from fleet_common.state_odometry import odometry_array
    from fleet_common.wire import odometry_layout
    from fsmc_dynamics.model import initial_state

    scenario = load_scenario('paper_formation', 1.0)
    seen = []
    recorder = BagRecorder(tmp_path / 'bag', context=rclpy_context, topics=['/uav0/odom'], scenario=scenario,
                           taps={'/uav0/odom': lambda data, info: seen.append(
                               (bytes(data), sum(recorder.counts.values()), info['source_timestamp']))})
    node = rclpy.create_node('tap_source', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(recorder.node)
    try:
        publisher = node.create_publisher(Odometry, '/uav0/odom', LOCKSTEP_QOS)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        layout, numbers = odometry_layout('uav0/base_link'), odometry_array(initial_state((0.0, 0.0, 1.0)))
        sent = [layout.encode(scenario.clock.stamp_ns(tick), numbers) for tick in (1, 2, 2)]
        for data in sent:
            publisher.publish(data)
        while len(seen) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert [data for data, _, _ in seen] == sent
        assert [recorded for _, recorded, _ in seen] == [0, 1, 2]  # tapped before it is recorded
        assert all(stamp > 0 for _, _, stamp in seen)  # with the message info
        assert recorder.counts == {'/uav0/odom': 2} and recorder.repeats == {'/uav0/odom': 1}
    finally:
        executor.shutdown()
        node.destroy_node()
        recorder.close()


@pytest.mark.parametrize('compression, chunk_compression', [('zstd', 'zstd'), ('none', '')])
def test_recorder_compresses_chunks_and_records_each_stamp_once(compression, chunk_compression, tmp_path,
                                                                 rclpy_context):
    from fleet_bringup.record.bag_recorder import BagRecorder
    from fleet_bringup.record.bags import stamp_defects
    from fleet_bringup.scenario import load_scenario

    recorder = BagRecorder(tmp_path / 'bag', context=rclpy_context, topics=['/uav0/odom'],
                           scenario=load_scenario('paper_formation', 1.0), compression=compression)
    try:
        for tick in range(500):
            recorder.on_message('/uav0/odom', synthetic_odometry(tick * 2_000_000))
            if tick % 100 == 0:  # a stalled tick's resends: the same message again
                for _ in range(3):
                    recorder.on_message('/uav0/odom', synthetic_odometry(tick * 2_000_000))
    finally:
        recorder.close()
    assert recorder.counts == {'/uav0/odom': 500} and recorder.repeats == {'/uav0/odom': 15}
    with open(tmp_path / 'bag' / 'bag.mcap', 'rb') as handle:
        summary = make_reader(handle).get_summary()
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {chunk_compression}
    assert summary.statistics.message_count == 500
    assert stamp_defects(tmp_path / 'bag') == {}
