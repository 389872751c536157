"""Pre-serialized messages (fleet_common.wire) against rclpy's own serialization."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from fleet_common.messages import (
    CONTROLLER_STATE_VALUES,
    controller_state_message,
    odometry_message,
    pose_message,
    pose_numbers,
    reference_from_pose_numbers,
    wrench_message,
)
from fleet_common.state_odometry import odometry_from_state, odometry_values
from fleet_common.wire import (
    controller_state_layout,
    controller_state_reader,
    odometry_layout,
    odometry_reader,
    pose_layout,
    pose_reader,
    wrench_layout,
    wrench_reader,
)
from fleet_msgs.msg import ControllerState
from fsmc_controller.law import CONTROLLER_STATE_MESSAGE_FIELDS

STAMP = 1_797_126_210_999_022_762  # a wall-clock stamp: sec and nanosec both large


def test_odometry_bytes_decode_to_the_message_rclpy_would_send():
    state = np.array([1.5, -2.0, 3.25, 0.1, -0.2, 2.9, 0.4, -0.5, 0.6, 1.7, -1.8, 1.9])
    fields = odometry_from_state(state)
    layout = odometry_layout('uav3/base_link')
    data = layout.encode(STAMP, odometry_values(fields))
    expected = odometry_message(fields, STAMP, 'uav3/base_link')
    assert len(data) <= len(serialize_message(expected))  # rclpy may add slack
    assert deserialize_message(data, Odometry) == expected
    assert deserialize_message(layout.encode(0, odometry_values(fields)), Odometry).header.stamp.sec == 0


def test_each_call_starts_from_the_template():
    layout = wrench_layout('uav1/base_link')
    first = layout.encode(7, [10.0, 1.0, 2.0, 3.0])
    layout.encode(8, [0.0, 0.0, 0.0, 0.0])
    assert deserialize_message(first, WrenchStamped) == wrench_message([10.0, 1.0, 2.0, 3.0], 7, 'uav1/base_link')


def test_controller_state_message_fields_are_the_laws_columns():
    """The message definition (src/fleet_msgs) and the controller's column names agree."""
    assert CONTROLLER_STATE_VALUES == CONTROLLER_STATE_MESSAGE_FIELDS
    assert all(kind == 'double' for name, kind in ControllerState.get_fields_and_field_types().items()
               if name != 'header')


def test_controller_state_with_nan_and_flags():
    values = np.linspace(-3.0, 3.0, len(CONTROLLER_STATE_VALUES))
    values[2] = math.nan
    data = controller_state_layout('uav0/base_link').encode(STAMP, values)
    msg = deserialize_message(data, ControllerState)
    expected = controller_state_message(values, STAMP, 'uav0/base_link')
    assert msg.header == expected.header and msg.header.frame_id == 'uav0/base_link'
    assert (msg.e_x, msg.e_y, msg.u4) == (values[0], values[1], values[-1]) and math.isnan(msg.e_z)
    assert np.array_equal([getattr(msg, name) for name in CONTROLLER_STATE_VALUES], values, equal_nan=True)
    with pytest.raises(ValueError, match='ControllerState: expected 41 values, got 3'):
        controller_state_message([1.0, 2.0, 3.0], STAMP, 'uav0/base_link')


def test_wrong_number_of_values_is_refused_by_name():
    with pytest.raises(ValueError, match='WrenchStamped: expected 4 values'):
        wrench_layout('uav1/base_link').encode(0, [1.0, 2.0])


def test_bytes_are_exact_cdr_that_rosbags_reads_from_a_bag():
    """rclpy's serialize_message pads a JointState with empty sequences by 8 bytes past its
    CDR end; rosbags (fleet report BAG) refuses that, so the templates must be exact."""
    from fleet_common.message_types import fleet_typestore
    store = fleet_typestore()
    values = np.arange(len(CONTROLLER_STATE_VALUES), dtype=float)
    state = store.deserialize_cdr(controller_state_layout('uav0/base_link').encode(STAMP, values),
                                  'fleet_msgs/msg/ControllerState')
    assert [getattr(state, name) for name in CONTROLLER_STATE_VALUES] == values.tolist()
    assert state.header.stamp.sec * 10 ** 9 + state.header.stamp.nanosec == STAMP
    odom = store.deserialize_cdr(odometry_layout('uav2/base_link').encode(STAMP, np.arange(13.0)),
                                 'nav_msgs/msg/Odometry')
    assert odom.child_frame_id == 'uav2/base_link' and odom.twist.twist.angular.z == 12.0
    command = store.deserialize_cdr(wrench_layout('uav2/base_link').encode(STAMP, [1.0, 2.0, 3.0, 4.0]),
                                    'geometry_msgs/msg/WrenchStamped')
    assert (command.wrench.force.z, command.wrench.torque.z) == (1.0, 4.0)


def test_the_fleets_own_bytes_are_read_at_their_offsets():
    state = np.array([1.5, -2.0, 3.25, 0.1, -0.2, 2.9, 0.4, -0.5, 0.6, 1.7, -1.8, 1.9])
    numbers = odometry_values(odometry_from_state(state))
    received = odometry_reader('uav3/base_link').read(odometry_layout('uav3/base_link').encode(STAMP, numbers))
    assert received.stamp_ns == STAMP and received.message is None
    assert received.values.tolist() == list(numbers)
    negative = odometry_reader('uav3/base_link').read(odometry_layout('uav3/base_link').encode(-3_500_000_000, numbers))
    assert negative.stamp_ns == -3_500_000_000
    command = wrench_reader('uav1/base_link').read(wrench_layout('uav1/base_link').encode(42, [9.0, 0.1, -0.2, 0.3]))
    assert (command.stamp_ns, command.values.tolist(), command.message) == (42, [9.0, 0.1, -0.2, 0.3], None)
    values = np.linspace(-1.0, 1.0, len(CONTROLLER_STATE_VALUES))
    row = controller_state_reader('uav0/base_link').read(controller_state_layout('uav0/base_link').encode(STAMP, values))
    assert row.message is None and np.array_equal(row.values, values)


@pytest.mark.parametrize('change', ['child_frame', 'frame', 'covariance', 'rclpy'])
def test_any_other_message_is_deserialized_in_full(change):
    """Other frames or a covariance: read by rclpy, so the node sees the frames it must
    refuse; the numbers are the same either way (rclpy's own bytes of an unchanged
    message may take either path)."""
    fields = odometry_from_state(np.array([0.5, 0.25, 1.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]))
    msg = odometry_message(fields, STAMP, 'uav3/base_link')
    if change == 'child_frame':
        msg.child_frame_id = 'uav4/base_link'
    elif change == 'frame':
        msg.header.frame_id = 'map'
    elif change == 'covariance':
        msg.pose.covariance[0] = 0.01
    received = odometry_reader('uav3/base_link').read(serialize_message(msg))
    if change != 'rclpy':
        assert received.message == msg
    assert received.stamp_ns == STAMP and received.values.tolist() == list(odometry_values(fields))
    if change in ('child_frame', 'frame', 'covariance'):  # the same change in the pre-serialized bytes
        data = bytearray(odometry_layout('uav3/base_link').encode(STAMP, odometry_values(fields)))
        if change == 'covariance':
            data[len(data) - 8] ^= 0x01  # the last twist covariance
        else:
            index = data.find(b'world' if change == 'frame' else b'uav3')
            data[index] = ord('W' if change == 'frame' else 'x')
        assert odometry_reader('uav3/base_link').read(bytes(data)).message is not None


@pytest.mark.parametrize('change', ['none', 'child_frame', 'frame', 'nan'])
def test_odometry_state_checks_frames_and_numbers(change):
    from fleet_common.state_odometry import InvalidMeasurement
    from fleet_common.wire import WrongFrame, odometry_state
    state = np.array([0.5, 0.25, 1.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    msg = odometry_message(odometry_from_state(state), STAMP, 'uav3/base_link')
    if change == 'child_frame':
        msg.child_frame_id = 'uav4/base_link'
    elif change == 'frame':
        msg.header.frame_id = 'map'
    elif change == 'nan':
        msg.pose.pose.position.z = math.nan
    received = odometry_reader('uav3/base_link').read(serialize_message(msg))
    if change == 'none':
        assert np.allclose(odometry_state(received, 'uav3/base_link'), state)
    elif change == 'nan':
        with pytest.raises(InvalidMeasurement):
            odometry_state(received, 'uav3/base_link')
    else:
        with pytest.raises(WrongFrame, match="'uav4/base_link'" if change == 'child_frame' else "'map'"):
            odometry_state(received, 'uav3/base_link')


def test_reference_pose_bytes_are_the_message_rclpy_would_send_and_read_back():
    reference = [1.5, -2.0, 3.25, 2.5]
    data = pose_layout().encode(STAMP, pose_numbers(reference))
    assert deserialize_message(data, PoseStamped) == pose_message(reference, STAMP)
    received = pose_reader().read(data)
    assert received.stamp_ns == STAMP and received.message is None
    assert np.allclose(reference_from_pose_numbers(received.values), reference, atol=1e-12)
    other = pose_message(reference, STAMP)
    other.header.frame_id = 'map'  # read in full, so the controller sees the frame it refuses
    assert pose_reader().read(serialize_message(other)).message.header.frame_id == 'map'


def test_reference_from_pose_numbers_against_hand_values():
    half = math.sqrt(0.5)  # a quarter turn about z: (0, 0, sin(pi/4), cos(pi/4))
    assert np.allclose(pose_numbers([1.0, 2.0, 3.0, math.pi / 2]), [1.0, 2.0, 3.0, 0.0, 0.0, half, half])
    assert np.allclose(reference_from_pose_numbers([1.0, 2.0, 3.0, 0.0, 0.0, half, half]),
                       [1.0, 2.0, 3.0, math.pi / 2])
    assert np.allclose(reference_from_pose_numbers([0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]), [0.0, 0.0, 1.0, math.pi])
    not_unit = reference_from_pose_numbers([1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.5])
    assert not_unit[:3].tolist() == [1.0, 2.0, 3.0] and math.isnan(not_unit[3])
    assert math.isnan(reference_from_pose_numbers([0.0, 0.0, 0.0, math.nan, 0.0, 0.0, 1.0])[3])


def test_rotor_speeds_bytes_are_the_joint_state_rclpy_would_send_and_rosbags_reads():
    from sensor_msgs.msg import JointState

    from fleet_common.message_types import fleet_typestore
    from fleet_common.messages import ROTOR_NAMES, rotor_speeds_message
    from fleet_common.wire import rotor_speeds_layout
    speeds = [610.5, 620.25, 0.0, 633.125]
    data = rotor_speeds_layout('uav1/base_link').encode(STAMP, speeds)
    sent = deserialize_message(data, JointState)
    expected = rotor_speeds_message(speeds, STAMP, 'uav1/base_link')
    assert sent == expected
    assert list(sent.name) == list(ROTOR_NAMES) and list(sent.velocity) == speeds
    stored = fleet_typestore().deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    assert stored.velocity.tolist() == speeds and len(stored.position) == len(stored.effort) == 0


@pytest.mark.parametrize('rows', [1, 10])
def test_controller_state_batch_bytes_are_the_message_rclpy_would_send(rows):
    from fleet_common.messages import stamp_msg
    from fleet_common.wire import controller_state_batch_layout
    from fleet_msgs.msg import ControllerStateBatch
    columns = 5
    values = np.arange(rows * columns, dtype=float).reshape(rows, columns) * 0.5 - 3.0
    values[0, 1] = np.nan
    answered = 1.7e9 + np.arange(rows) * 0.002
    data = controller_state_batch_layout('uav1/base_link', rows, columns).encode(
        STAMP, np.concatenate((values.ravel(), answered)))
    expected = ControllerStateBatch(columns=columns, values=values.ravel(), answered_at=answered)
    expected.header.stamp = stamp_msg(STAMP)
    expected.header.frame_id = 'uav1/base_link'
    sent = deserialize_message(data, ControllerStateBatch)
    assert sent.header == expected.header and sent.columns == columns
    assert np.array_equal(np.array(sent.values), values.ravel(), equal_nan=True)
    assert np.array_equal(np.array(sent.answered_at), answered)
    from fleet_common.message_types import fleet_typestore
    store, typename = fleet_typestore(), 'fleet_msgs/msg/ControllerStateBatch'
    assert bytes(store.serialize_cdr(store.deserialize_cdr(data, typename), typename)) == data  # exact CDR
