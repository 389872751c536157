import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from fsmc_dynamics.model import Quadrotor, QuadrotorParams, initial_state, state_derivative
from fsmc_dynamics.perturbation import Perturbation

PARAMS = QuadrotorParams()
ZERO_NU = np.zeros(6)


def test_defaults_match_the_paper():
    assert PARAMS.mass == 1.4
    assert PARAMS.inertia == (0.02, 0.02, 0.04)
    assert PARAMS.thrust_limits == (0.0, 30.0)
    assert PARAMS.roll_torque_limits == (-10.0, 10.0)


@pytest.mark.parametrize('field, value, fragment, shown', [
    ('mass', 0.0, 'mass', '0.0'), ('mass', -1.0, 'mass', '-1.0'), ('mass', float('nan'), 'mass', 'nan'),
    ('inertia', (0.02, 0.0, 0.04), 'inertia.Iyy', '0.0'),
    ('inertia', (0.02, float('nan'), 0.04), 'inertia.Iyy', 'nan'),
    ('thrust_limits', (30.0, 0.0), 'thrust_limits', '[30.0, 0.0]'),
    ('yaw_torque_limits', (1.0, 1.0), 'yaw_torque_limits', '[1.0, 1.0]'),
    ('arm_length', -0.1, 'arm_length', '-0.1'),
])
def test_invalid_parameters_name_field_and_value(field, value, fragment, shown):
    with pytest.raises(ConfigError) as error:
        QuadrotorParams(**{field: value})
    assert fragment in str(error.value)
    assert shown in str(error.value)


def test_hover_is_an_equilibrium():
    state = initial_state((1.0, 2.0, 3.0), yaw=0.3)
    u = np.array([PARAMS.hover_thrust, 0.0, 0.0, 0.0])
    assert np.allclose(state_derivative(PARAMS, state, u, ZERO_NU), 0.0, atol=1e-12)


def test_free_fall_matches_closed_form():
    vehicle = Quadrotor(PARAMS, initial_state((0.0, 0.0, 10.0)))
    h, steps = 0.01, 100
    for k in range(steps):
        vehicle.advance(k * h, h, np.zeros(4))
    t = h * steps
    assert vehicle.state[2] == pytest.approx(10.0 - 0.5 * PARAMS.gravity * t * t, abs=1e-12)
    assert vehicle.state[8] == pytest.approx(-PARAMS.gravity * t, abs=1e-12)


def test_pure_roll_torque_matches_closed_form():
    # Eq. 9 with theta_dot = psi_dot = 0: phi = u2 t^2 / (2 Ixx)
    torque = 0.002
    vehicle = Quadrotor(PARAMS, initial_state((0.0, 0.0, 0.0)))
    h, steps = 0.001, 500
    for k in range(steps):
        vehicle.advance(k * h, h, np.array([PARAMS.hover_thrust, torque, 0.0, 0.0]))
    t = h * steps
    assert vehicle.state[3] == pytest.approx(torque * t * t / (2 * PARAMS.inertia[0]), rel=1e-10)
    assert vehicle.state[9] == pytest.approx(torque * t / PARAMS.inertia[0], rel=1e-10)


def test_gyroscopic_coupling_terms():
    state = np.zeros(12)
    state[9:12] = (0.5, -0.3, 0.2)
    d = state_derivative(PARAMS, state, np.array([PARAMS.hover_thrust, 0, 0, 0]), ZERO_NU)
    ixx, iyy, izz = PARAMS.inertia
    assert d[9] == pytest.approx(-0.3 * 0.2 * (iyy - izz) / ixx)
    assert d[10] == pytest.approx(0.5 * 0.2 * (izz - ixx) / iyy)
    assert d[11] == pytest.approx(0.0)


def test_perturbation_enters_as_acceleration():
    nu = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    hover = np.array([PARAMS.hover_thrust, 0, 0, 0])
    d = state_derivative(PARAMS, np.zeros(12), hover, nu)
    assert np.allclose(d[6:12], nu)


def test_translation_direction_follows_eqs_6_7():
    state = np.zeros(12)
    state[4] = 0.1  # pitch forward
    d = state_derivative(PARAMS, state, np.array([PARAMS.hover_thrust, 0, 0, 0]), ZERO_NU)
    assert d[6] == pytest.approx(math.sin(0.1) * PARAMS.gravity)
    assert d[7] == pytest.approx(0.0)
    state[4], state[3] = 0.0, 0.1  # roll right: -y
    d = state_derivative(PARAMS, state, np.array([PARAMS.hover_thrust, 0, 0, 0]), ZERO_NU)
    assert d[7] == pytest.approx(-math.sin(0.1) * PARAMS.gravity)


def test_rk4_is_fourth_order():
    u = np.array([PARAMS.hover_thrust * 1.1, 0.01, -0.02, 0.005])
    x0 = initial_state((0.0, 0.0, 1.0))
    x0[9:12] = (0.3, -0.2, 0.1)

    def solve(h):
        vehicle = Quadrotor(PARAMS, x0)
        for k in range(int(round(1.0 / h))):
            vehicle.advance(k * h, h, u)
        return vehicle.state

    fine = solve(1e-4)
    errors = [np.max(np.abs(solve(h) - fine)) for h in (0.04, 0.02, 0.01)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.7 < order < 4.3 for order in orders), orders


def test_saturation_limits():
    """Section III-B's limits, as the integration applies them (advance_kernel)."""
    vehicle = Quadrotor(PARAMS, np.zeros((2, 12)))
    vehicle.advance(0.0, 0.001, np.array([[50.0, -20.0, 20.0, 5.0], [-1.0, 0.5, -0.5, -5.0]]))
    assert np.allclose(vehicle.applied_input, [[30.0, -10.0, 10.0, 1.0], [0.0, 0.5, -0.5, -1.0]])


def test_batched_derivative_equals_single():
    rng = np.random.default_rng(1)
    states = rng.normal(size=(5, 12)) * 0.3
    inputs = rng.normal(size=(5, 4)) + [14, 0, 0, 0]
    nus = rng.normal(size=(5, 6))
    batch = state_derivative(PARAMS, states, inputs, nus)
    for i in range(5):
        assert np.array_equal(batch[i], state_derivative(PARAMS, states[i], inputs[i], nus[i]))


def test_substeps_equal_smaller_steps_and_the_perturbation_is_sampled_per_stage():
    nu = Perturbation.from_dict({'x': {'offset': 0.3, 'amplitude': 0.5, 'period': 0.7, 'start': 0.002}})
    x0 = initial_state((0.0, 0.0, 1.0))
    u = np.array([PARAMS.hover_thrust, 0.01, 0.0, 0.0])
    two_substeps = Quadrotor(PARAMS, x0, nu, substeps=2)
    halves = Quadrotor(PARAMS, x0, nu)
    for k in range(10):
        two_substeps.advance(k * 0.004, 0.004, u)
        halves.advance(k * 0.004, 0.002, u)
        halves.advance(k * 0.004 + 0.002, 0.002, u)
    assert np.allclose(two_substeps.state, halves.state, rtol=0, atol=1e-15)
    assert two_substeps.state[6] > 0.0  # the x perturbation acted
