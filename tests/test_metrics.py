import numpy as np
import pytest

from fleet_bringup.metrics import ring_neighbours, step_response


def test_step_response_of_first_order_lag():
    tau = 0.5
    t = np.arange(0.0, 10.0, 0.001)
    y = np.where(t >= 1.0, 1.0 - np.exp(-(t - 1.0) / tau), 0.0)
    response = step_response(t, y, 1.0, 0.0, 1.0)
    assert response['rise_time'] == pytest.approx(tau * np.log(9.0), abs=2e-3)  # 10-90 %
    assert response['settling_time'] == pytest.approx(tau * np.log(50.0), abs=2e-3)  # 2 % band
    assert response['overshoot'] == 0.0


def test_overshoot_in_percent():
    t = np.arange(0.0, 5.0, 0.001)
    # a unit step with a 10 % bump peaking at t = 2 s
    y = np.where(t >= 1.0, 1.0 + 0.1 * np.exp(-50.0 * (t - 2.0) ** 2), 0.0)
    assert step_response(t, y, 1.0, 0.0, 1.0)['overshoot'] == pytest.approx(10.0, abs=0.1)


def test_ring_neighbours_of_a_hexagon():
    angles = np.deg2rad([0, 60, 120, 180, 240, 300])
    positions = np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], 1)[[3, 0, 5, 1, 4, 2]]
    pairs = ring_neighbours(positions, np.zeros(3))
    assert len(pairs) == 6
    for i, j in pairs:
        assert np.linalg.norm(positions[i] - positions[j]) == pytest.approx(1.0)
