"""Pre-serialized messages (fsmc_dynamics.wire) against rclpy's own serialization."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from fsmc_controller.fsmc import CONTROLLER_STATE_FIELDS
from fsmc_dynamics.frames import odometry_from_state, odometry_values
from fsmc_dynamics.messages import named_values_message, odometry_message, wrench_message
from fsmc_dynamics.wire import named_values_layout, odometry_layout, wrench_layout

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


def test_controller_state_with_nan_and_flags():
    names = list(CONTROLLER_STATE_FIELDS)
    values = np.linspace(-3.0, 3.0, len(names))
    values[2] = math.nan
    data = named_values_layout(names, 'uav0/base_link').encode(STAMP, values)
    msg = deserialize_message(data, JointState)
    expected = named_values_message(names, values, STAMP, 'uav0/base_link')
    assert msg.name == expected.name and msg.header == expected.header
    assert np.array_equal(np.array(msg.position), values, equal_nan=True)
    assert len(msg.velocity) == 0 and len(msg.effort) == 0


def test_wrong_number_of_values_is_refused_by_name():
    with pytest.raises(ValueError, match='WrenchStamped: expected 4 values'):
        wrench_layout('uav1/base_link').encode(0, [1.0, 2.0])


def test_bytes_are_exact_cdr_that_rosbags_reads_from_a_bag():
    """rclpy's serialize_message pads a JointState with empty sequences by 8 bytes past its
    CDR end; rosbags (fleet report BAG) refuses that, so the templates must be exact."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    names = list(CONTROLLER_STATE_FIELDS)
    values = np.arange(len(names), dtype=float)
    state = store.deserialize_cdr(named_values_layout(names, 'uav0/base_link').encode(STAMP, values),
                                  'sensor_msgs/msg/JointState')
    assert list(state.name) == names and np.array_equal(state.position, values)
    assert state.header.stamp.sec * 10 ** 9 + state.header.stamp.nanosec == STAMP
    odom = store.deserialize_cdr(odometry_layout('uav2/base_link').encode(STAMP, np.arange(13.0)),
                                 'nav_msgs/msg/Odometry')
    assert odom.child_frame_id == 'uav2/base_link' and odom.twist.twist.angular.z == 12.0
    command = store.deserialize_cdr(wrench_layout('uav2/base_link').encode(STAMP, [1.0, 2.0, 3.0, 4.0]),
                                    'geometry_msgs/msg/WrenchStamped')
    assert (command.wrench.force.z, command.wrench.torque.z) == (1.0, 4.0)
