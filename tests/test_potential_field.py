import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from formation_planner.potential_field import (
    FormationParams,
    FormationPlanner,
    attractive_force,
    attractive_potential,
    formation_force,
    formation_radius,
    formation_spacing,
    repulsive_force,
    repulsive_potential,
)


def numerical_gradient(f, p, step=1e-6):
    grad = np.zeros_like(p)
    for i in range(p.size):
        e = np.zeros_like(p)
        e[i] = step
        grad[i] = (f(p + e) - f(p - e)) / (2 * step)
    return grad


def test_eq_47_paper_numbers():
    assert formation_spacing(1.5, 3) == pytest.approx(2.598, abs=1e-3)
    assert formation_radius(2.598076211353316, 3) == pytest.approx(1.5)
    assert formation_spacing(1.0, 6) == pytest.approx(1.0)


def test_attractive_force_is_negative_gradient_eq_64():
    p_i, p_o = np.array([1.0, 2.0, 0.5, 0.1]), np.array([-1.0, 0.0, 0.0, 0.0])
    grad = numerical_gradient(lambda p: attractive_potential(p, p_o, 1.5, 0.7), p_i)
    assert np.allclose(attractive_force(p_i, p_o, 1.5, 0.7), -grad, atol=1e-7)


def test_attractive_force_vanishes_on_the_circle():
    p_o = np.zeros(4)
    p_i = np.array([1.5, 0.0, 0.0, 0.0])
    assert np.allclose(attractive_force(p_i, p_o, 1.5, 1.0), 0.0)
    assert attractive_force(np.array([3.0, 0, 0, 0]), p_o, 1.5, 1.0)[0] < 0  # pulled in


def test_repulsive_force_is_eq_67_twice_the_gradient():
    p_i, p_j = np.array([0.5, 0.2, 0.0, 0.0]), np.array([0.0, 0.0, 0.1, 0.0])
    grad = numerical_gradient(lambda p: repulsive_potential(p, p_j, 2.598, 0.4), p_i)
    force = repulsive_force(p_i, p_j, 2.598, 0.4)
    assert np.allclose(force, -2.0 * grad, atol=1e-7)
    assert np.dot(force, p_i - p_j) > 0  # pushes apart


def test_repulsion_is_zero_at_or_beyond_d():
    assert np.allclose(repulsive_force(np.array([3.0, 0, 0, 0]), np.zeros(4), 2.598, 1.0), 0.0)


def test_neighbour_outside_sensing_range_is_ignored():
    params = FormationParams(radius=1.5, spacing=2.598, sensing_range=0.5, k_r=1.0)
    poses = np.array([[1.5, 0.0, 0.0, 0.0], [1.5, 1.0, 0.0, 0.0]])  # 1 m apart: inside d, outside D
    leader = np.zeros(4)
    alone = formation_force(0, poses[:1], leader, np.zeros(4), params)
    with_far = formation_force(0, poses, leader, np.zeros(4), params)
    assert np.array_equal(alone, with_far)
    near = FormationParams(radius=1.5, spacing=2.598, sensing_range=5.0, k_r=1.0)
    assert not np.allclose(formation_force(0, poses, leader, np.zeros(4), near), alone)


def test_damping_term_opposes_velocity():
    params = FormationParams(radius=1.5, spacing=2.598, damping=2.0)
    poses = np.array([[1.5, 0.0, 0.0, 0.0]])
    force = formation_force(0, poses, np.zeros(4), np.array([0.1, 0.0, 0.0, 0.0]), params)
    assert np.allclose(force, [-0.2, 0.0, 0.0, 0.0])


def test_planner_respects_speed_and_acceleration_limits():
    params = FormationParams(radius=1.5, spacing=2.598, k_a=50.0, max_speed=0.5, max_acceleration=2.0)
    planner = FormationPlanner(params, 1, period=0.02)
    poses = np.array([[10.0, 0.0, 0.0, 0.0]])
    previous = planner.update(poses, np.zeros(4)).copy()
    speeds, velocity_before = [], planner.velocity[0].copy()
    for _ in range(100):
        reference = planner.update(poses, np.zeros(4))
        speeds.append(np.linalg.norm(reference - previous) / 0.02)
        assert np.linalg.norm(planner.velocity[0] - velocity_before) <= 2.0 * 0.02 + 1e-12
        velocity_before = planner.velocity[0].copy()
        previous = reference.copy()
    assert max(speeds) <= 0.5 + 1e-12
    assert speeds[-1] == pytest.approx(0.5)


def test_invalid_follower_holds_its_reference_and_is_not_a_neighbour():
    params = FormationParams(radius=1.5, spacing=2.598, k_r=1.0)
    planner = FormationPlanner(params, 2, period=0.02)
    poses = np.array([[1.5, 0.0, 0.0, 0.0], [1.6, 0.1, 0.0, 0.0]])
    first = planner.update(poses, np.zeros(4))
    held = planner.update(poses, np.zeros(4), valid=np.array([True, False]))
    assert np.array_equal(held[1], first[1])


def test_inconsistent_radius_and_spacing_are_refused():
    with pytest.raises(ConfigError, match='spacing'):
        FormationParams.from_counts(3, radius=1.5, spacing=2.0)
    params = FormationParams.from_counts(3, radius=1.5)
    assert params.spacing == pytest.approx(2 * 1.5 * math.sin(math.pi / 3))
