import math

import numpy as np
import pytest

from fleet_common.state_odometry import (
    InvalidMeasurement,
    OdometryFields,
    measured_state,
    odometry_array,
    odometry_from_state,
    quaternion_from_euler,
    rotation_matrix,
    state_from_odometry,
    state_from_odometry_numbers,
)


def test_quaternion_matches_rotation_matrix():
    phi, theta, psi = 0.2, -0.3, 1.1
    x, y, z, w = quaternion_from_euler(phi, theta, psi)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(r, rotation_matrix(phi, theta, psi))


def test_round_trip_recovers_state():
    state = np.array([1, 2, 3, 0.1, -0.2, 0.5, 0.3, -0.4, 0.5, 0.6, -0.7, 0.8])
    assert np.allclose(measured_state(state), state, atol=1e-12)


def test_twist_is_in_body_frame():
    state = np.zeros(12)
    state[5] = math.pi / 2  # facing +y
    state[7] = 1.0  # moving +y in world
    fields = odometry_from_state(state)
    assert np.allclose(fields.linear_velocity_body, (1.0, 0.0, 0.0), atol=1e-12)


@pytest.mark.parametrize('orientation, fragment', [
    ((0.0, 0.0, 0.0, 0.0), 'norm'), ((0.0, 0.0, 0.0, 2.0), 'norm'),
    ((float('nan'), 0.0, 0.0, 1.0), 'orientation.x'),
])
def test_bad_orientation_is_rejected(orientation, fragment):
    fields = OdometryFields((0, 0, 0), orientation, (0, 0, 0), (0, 0, 0))
    with pytest.raises(InvalidMeasurement, match=fragment):
        state_from_odometry(fields)


def test_huge_values_are_rejected():
    fields = OdometryFields((1e308, 0, 0), (0, 0, 0, 1), (0, 0, 0), (0, 0, 0))
    with pytest.raises(InvalidMeasurement, match='position.x'):
        state_from_odometry(fields)


def test_an_array_and_a_tuple_of_the_numbers_give_the_same_state_and_the_same_error():
    """The fleet's own odometry arrives as an array, a message's fields as a tuple: both
    are checked by the one compiled check, to the same state bit for bit, and a bad value
    is named with its field."""
    rng = np.random.default_rng(3)
    for _ in range(500):
        state = rng.normal(size=12)
        state[3:6] *= 0.5
        numbers = odometry_array(state)
        assert state_from_odometry_numbers(numbers).tobytes() == \
            state_from_odometry_numbers(tuple(numbers.tolist())).tobytes()
    singular = odometry_array(np.array([0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0] + [0.0] * 6))
    for index, value, fragment in ((0, float('nan'), 'pose.position.x = nan'), (12, 2e6, 'twist.angular.z'),
                                   (6, 2.0, 'norm'), (None, None, 'Euler singularity')):
        numbers = singular.copy() if index is None else odometry_array(np.zeros(12))
        if index is not None:
            numbers[index] = value
        for given in (numbers, tuple(numbers.tolist())):
            with pytest.raises(InvalidMeasurement, match=fragment):
                state_from_odometry_numbers(given)


def test_a_wrong_count_of_numbers_is_refused():
    with pytest.raises(InvalidMeasurement, match='expected the 13 odometry numbers, got shape'):
        state_from_odometry_numbers([0.0] * 12)
