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
