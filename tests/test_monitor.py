"""The orchestrator's monitor (fleet_bringup.run.monitor): what it reads in each layout."""
import numpy as np
import pytest

from fleet_bringup.run.monitor import FleetMonitor
from fleet_bringup.scenario import load_scenario
from fleet_common.messages import stamp_msg
from fleet_msgs.msg import ControllerStateBatch
from fsmc_controller.law import CONTROLLER_STATE_FIELDS, CONTROLLER_STATE_MESSAGE_FIELDS
from fsmc_dynamics.model import initial_state

SCENARIO = load_scenario('paper_formation', 1.0)


@pytest.fixture
def monitor(rclpy_context):
    node = FleetMonitor(SCENARIO, 'lockstep', context=rclpy_context, onboard=True)
    yield node
    node.destroy_node()


def batch(first_tick: int, rows: np.ndarray, columns: int | None = None) -> ControllerStateBatch:
    msg = ControllerStateBatch(columns=rows.shape[1] if columns is None else columns, values=rows.ravel(),
                               answered_at=np.arange(len(rows), dtype=float))
    msg.header.stamp = stamp_msg(SCENARIO.clock.stamp_ns(first_tick))
    return msg


def state_rows(ticks: range) -> np.ndarray:
    return np.array([np.concatenate((np.full(len(CONTROLLER_STATE_FIELDS), 0.5),
                                     initial_state((0.0, 0.0, 1.0 + tick)), [13.0 + tick, 0.0, 0.0, 0.0]))
                     for tick in ticks])


def test_on_board_in_lockstep_it_reads_batches_instead_of_odometry_and_states(monitor):
    vehicle = SCENARIO.vehicles[1].name
    assert monitor.observed_topics()[:2] == [f'/{SCENARIO.vehicles[0].name}/controller_state_batch',
                                             f'/{SCENARIO.vehicles[0].name}/reference_pose']
    expected = monitor.expected_subscribers()
    assert expected[f'/{vehicle}/controller_state_batch'] == 1
    assert expected[f'/{vehicle}/controller_state'] == 0 and expected[f'/{vehicle}/odom'] == 0
    monitor.on_state_batch(vehicle, batch(10, state_rows(range(10, 20))))
    record = monitor.builder.records[vehicle]
    assert record.state[10:20, 2].tolist() == [1.0 + tick for tick in range(10, 20)]
    assert record.command[19, 0] == 32.0 and np.isnan(record.command[9, 0])
    assert monitor.builder.progress[vehicle]['controller_state'] == 19


def test_a_batch_of_another_shape_is_refused(monitor):
    vehicle = SCENARIO.vehicles[0].name
    rows = state_rows(range(0, 3))
    monitor.on_state_batch(vehicle, batch(0, rows, columns=len(CONTROLLER_STATE_MESSAGE_FIELDS) - 1))
    off_grid = batch(0, rows)
    off_grid.header.stamp.nanosec += 1
    monitor.on_state_batch(vehicle, off_grid)
    assert monitor.builder.progress[vehicle]['controller_state'] == -1


def test_per_node_and_realtime_it_reads_odometry_and_every_state(rclpy_context):
    for mode, onboard in (('lockstep', False), ('realtime', True)):
        node = FleetMonitor(SCENARIO, mode, context=rclpy_context, onboard=onboard)
        try:
            topics = node.observed_topics()
            assert f'/{SCENARIO.vehicles[0].name}/odom' in topics
            assert not any(topic.endswith('_batch') for topic in topics)
        finally:
            node.destroy_node()


def test_recorded_in_lockstep_it_reads_through_the_recorder(rclpy_context):
    """The topics the bag recorder reads come through the recorder's readers (taps): the
    monitor subscribes to none of them and counts one subscriber fewer on each."""
    from fleet_common.state_odometry import odometry_array
    from fleet_common.wire import odometry_layout
    plain = FleetMonitor(SCENARIO, 'lockstep', context=rclpy_context)
    shared = ['/uav0/odom', '/uav0/controller_state', '/uav0/reference_pose', '/uav1/odom']
    node = FleetMonitor(SCENARIO, 'lockstep', context=rclpy_context, read_through=shared + ['/clock'])
    realtime = FleetMonitor(SCENARIO, 'realtime', context=rclpy_context, read_through=shared)
    try:
        assert set(node.taps) == set(shared) and plain.taps == {} and realtime.taps == {}
        subscribed = {s.topic_name for s in node.subscriptions}
        assert not subscribed & set(shared) and '/uav1/controller_state' in subscribed
        assert all(topic in {s.topic_name for s in plain.subscriptions} for topic in shared)
        expected, before = node.expected_subscribers({t: 1 for t in shared}), plain.expected_subscribers()
        assert all(expected[t] == before[t] for t in shared)  # the recorder's reader instead of the monitor's
        state = initial_state((0.0, 0.0, 2.5))
        data = odometry_layout('uav1/base_link').encode(SCENARIO.clock.stamp_ns(3), odometry_array(state))
        node.taps['/uav1/odom'](data, {'source_timestamp': 0})
        tick, values = node.builder.last_odometry('uav1')
        assert tick == 3 and np.allclose(values, state)
    finally:
        for monitor in (plain, node, realtime):
            monitor.destroy_node()


def test_realtime_it_completes_the_record_from_the_controllers_publication_logs(rclpy_context, tmp_path):
    """The states a busy host did not deliver are read from the controllers' logs, as sent."""
    from fleet_common.messages import pose_message
    from fleet_common.publication_log import PublicationLog
    from fleet_common.wire import controller_state_layout
    node = FleetMonitor(SCENARIO, 'realtime', context=rclpy_context, onboard=True)
    try:
        h = SCENARIO.clock.sample_time_ns
        grid = 1_000_000 * h
        node.builder.on_reference('uav1', pose_message(np.array([0.0, 0.0, 1.0, 0.0]), grid))
        layout, rows = controller_state_layout('uav1/base_link'), state_rows(range(5))
        log = PublicationLog(tmp_path / '1-1.publog', {'/uav1/controller_state'})
        index = log.declare('/uav1/controller_state', 'fleet_msgs/msg/ControllerState')
        other = log.declare('/uav1/odom', 'nav_msgs/msg/Odometry')
        for k, row in enumerate(rows):
            log.write(index, layout.encode(grid + k * h, row))
            log.write(other, b'\0' * 8)  # another topic's record: not a state
        log.close()
        node.on_state('uav1', layout.encode(grid + 2 * h, rows[2]), {'source_timestamp': 5})
        (tmp_path / '2-2.publog').write_bytes(b'cut')  # unreadable: left out, with a warning
        node.complete_from_logs(tmp_path)
        record = node.builder.records['uav1']
        assert np.array_equal(record.state[:5], rows[:, len(CONTROLLER_STATE_FIELDS):-4])
        assert node.builder.taken_from_logs[1, :5].tolist() == [True, True, False, True, True]
    finally:
        node.destroy_node()


WARM_MONITOR = '''
import rclpy
from fleet_bringup.run.monitor import FleetMonitor
from fleet_bringup.scenario import load_scenario
from fleet_common.state_odometry import checked_state_from_numbers, euler_kernel
before = [len(k.signatures) for k in (euler_kernel, checked_state_from_numbers)]
context = rclpy.Context()
rclpy.init(context=context)
node = FleetMonitor(load_scenario('paper_formation', 1.0), 'realtime', context=context)
print(before, [len(k.signatures) for k in (euler_kernel, checked_state_from_numbers)])
node.destroy_node()
rclpy.try_shutdown(context=context)
'''


def test_a_new_monitor_has_its_callbacks_kernels_loaded(ros_env):
    """In a fresh process: numba loads a kernel on its first call, which on a busy host held
    the monitor's executor thread (and its graph watch) for seconds at the first reference."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-c', WARM_MONITOR], env=ros_env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split('\n')[0] == '[0, 0] [1, 1]', out.stdout
