import numpy as np
import pytest

from fsmc_dynamics.mixer import mixer_matrix, rotor_speeds_from_wrench, wrench_from_rotor_speeds
from fsmc_dynamics.model import QuadrotorParams

PARAMS = QuadrotorParams()


def test_matrix_is_the_papers():
    kf, km, arm = PARAMS.thrust_coefficient, PARAMS.drag_coefficient, PARAMS.arm_length
    m = mixer_matrix(PARAMS)
    assert np.allclose(m[0], [kf] * 4)
    assert np.allclose(m[1], [0, arm * kf, 0, -arm * kf])
    assert np.allclose(m[2], [-arm * kf, 0, arm * kf, 0])
    assert np.allclose(m[3], [km, -km, km, -km])


def test_round_trip():
    speeds = np.array([600.0, 650.0, 620.0, 640.0])
    u = wrench_from_rotor_speeds(PARAMS, speeds)
    back, clipped = rotor_speeds_from_wrench(PARAMS, u)
    assert not clipped
    assert np.allclose(back, speeds, rtol=1e-12)


def test_hover_speed_is_plausible():
    speeds, clipped = rotor_speeds_from_wrench(PARAMS, np.array([PARAMS.hover_thrust, 0, 0, 0]))
    assert not clipped
    assert np.allclose(speeds, speeds[0])
    assert 500.0 < speeds[0] < 800.0  # rad/s, about 6000 rpm


def test_negative_squared_speed_is_clipped_and_flagged():
    # a big roll torque at low thrust needs rotor 4 to spin backwards
    speeds, clipped = rotor_speeds_from_wrench(PARAMS, np.array([2.0, 0.5, 0.0, 0.0]))
    assert clipped
    assert np.all(speeds >= 0.0)
    assert speeds[3] == 0.0
    realised = wrench_from_rotor_speeds(PARAMS, speeds)
    # dropping rotor 4's negative share adds thrust and removes part of the roll torque
    assert realised[0] > 2.0 and realised[1] < 0.5
    assert realised[2] == pytest.approx(0.0, abs=1e-12) and realised[3] != pytest.approx(0.0, abs=1e-9)


def test_rotor_envelope_leaves_a_feasible_wrench_alone():
    from fsmc_dynamics.model import envelope_table, saturate_input
    params = QuadrotorParams(input_saturation='rotors')
    low, high = params.input_limits
    command = np.array([13.734, 0.5, -0.4, 0.05])
    applied = np.empty(4)
    saturate_input(command, low, high, envelope_table(params), applied)
    assert np.allclose(applied, command, rtol=1e-12, atol=1e-12)


def test_rotor_envelope_is_what_the_clipped_rotors_produce():
    from fsmc_dynamics.model import envelope_table, saturate_input
    params = QuadrotorParams(input_saturation='rotors')
    low, high = params.input_limits
    command = np.array([13.734, 10.0, 0.0, 0.0])  # the paper's roll limit, at hover thrust
    applied = np.empty(4)
    saturate_input(command, low, high, envelope_table(params), applied)
    squared = np.linalg.solve(mixer_matrix(params), command)
    clipped = np.clip(squared, 0.0, params.rotor_speed_limit ** 2)
    assert np.allclose(applied, mixer_matrix(params) @ clipped)
    # rotor 4 stops, rotor 2 runs at the limit (7.5 N = 30 N / 4): u2 = arm * 7.5 N
    assert applied[1] == pytest.approx(0.25 * 7.5)
    assert params.rotor_speed_limit == pytest.approx(np.sqrt(30.0 / (4 * 8.55e-6)))


def test_paper_wrench_saturation_clips_each_input_alone():
    from fsmc_dynamics.model import envelope_table, saturate_input
    params = QuadrotorParams()
    low, high = params.input_limits
    applied = np.empty(4)
    saturate_input(np.array([40.0, 12.0, -3.0, -2.0]), low, high, envelope_table(params), applied)
    assert np.array_equal(applied, [30.0, 10.0, -3.0, -1.0])


def test_unknown_input_saturation_is_refused_by_name():
    from fleet_common.validation import ConfigError
    with pytest.raises(ConfigError, match=r"input_saturation: expected one of \['wrench', 'rotors'\], got 'motors'"):
        QuadrotorParams(input_saturation='motors')


def test_the_inverse_mixer_is_m_inverse_and_a_vehicle_holds_it():
    from fsmc_dynamics.mixer import inverse_mixer_matrix
    from fsmc_dynamics.model import Quadrotor, initial_state
    inverse = inverse_mixer_matrix(PARAMS)
    assert np.allclose(inverse @ mixer_matrix(PARAMS), np.eye(4), atol=1e-12)
    stronger = QuadrotorParams(thrust_coefficient=PARAMS.thrust_coefficient * 2.0)
    assert np.allclose(inverse_mixer_matrix(stronger) @ mixer_matrix(stronger), np.eye(4), atol=1e-12)
    assert not np.allclose(inverse_mixer_matrix(stronger), inverse)
    vehicle = Quadrotor(stronger, initial_state((0.0, 0.0, 1.0)))
    assert np.array_equal(vehicle.inverse_mixer, inverse_mixer_matrix(stronger))
    u = np.array([stronger.hover_thrust, 0.01, -0.02, 0.003])
    held, clipped = rotor_speeds_from_wrench(stronger, u, vehicle.inverse_mixer)
    assert not clipped and np.array_equal(held, rotor_speeds_from_wrench(stronger, u)[0])
    assert np.allclose(wrench_from_rotor_speeds(stronger, held), u, rtol=1e-10)
