import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from formation_planner.potential_field import (
    SAFETY_BAND,
    FormationParams,
    FormationPlanner,
    attractive_force,
    attractive_potential,
    formation_force,
    formation_radius,
    formation_spacing,
    measured_repulsion_offsets,
    repulsive_force,
    repulsive_potential,
    within_lead,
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


def test_repulsive_force_of_several_neighbours_is_one_force_per_row():
    p_i = np.array([0.5, 0.2, 0.0, 0.1])
    neighbours = np.array([[0.0, 0.0, 0.1, 0.0],  # inside d
                           [4.0, 0.0, 0.0, 0.0],  # beyond d: no force
                           [0.5, 0.2, 0.0, 0.1]])  # coincident: no force
    forces = repulsive_force(p_i, neighbours, 2.598, 0.4)
    assert forces.shape == (3, 4)
    r = math.dist(p_i, neighbours[0])  # Eq. 67 by hand
    assert np.allclose(forces[0], -0.4 * (r - 2.598) / r * 2.0 * (p_i - neighbours[0]), rtol=1e-15, atol=0)
    assert np.array_equal(forces[1:], np.zeros((2, 4)))
    assert np.array_equal(forces[0], repulsive_force(p_i, neighbours[0], 2.598, 0.4))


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
    params = FormationParams(radius=1.5, spacing=2.598, k_a=50.0, max_speed=0.5, max_acceleration=2.0,
                             reference='second_order', field_at='measured', leader_feedforward=False,
                             tracking_integral=0.0)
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


def _single(**options) -> FormationPlanner:
    values = dict(radius=1.5, spacing=2.598, k_a=2.0, max_speed=10.0, tracking_integral=0.0, max_lead=0.0,
                  measured_repulsion=0.0)
    values.update(options)
    return FormationPlanner(FormationParams(**values), 1, period=0.02)


def test_gradient_flow_moves_the_point_by_the_force_times_the_period():
    planner = _single(reference='gradient_flow', field_at='measured', leader_feedforward=False)
    poses = np.array([[3.5, 0.0, 0.0, 0.0]])  # r = 3.5, R = 1.5: F = -k_a (r - R) = -4 along x
    planner.update(poses, np.zeros(4))
    reference = planner.update(poses, np.zeros(4))
    # first tick from rest at the measured pose, then one more: two steps of F T each
    assert np.allclose(reference[0], [3.5 - 2 * 4.0 * 0.02, 0.0, 0.0, 0.0])


def test_gradient_flow_speed_is_clipped():
    planner = _single(reference='gradient_flow', field_at='measured', leader_feedforward=False, max_speed=0.5)
    poses = np.array([[10.0, 0.0, 0.0, 0.0]])
    first = planner.update(poses, np.zeros(4)).copy()
    second = planner.update(poses, np.zeros(4))
    assert np.linalg.norm(second - first) / 0.02 == pytest.approx(0.5)


def test_field_at_the_reference_points_ignores_where_the_vehicle_is():
    planner = _single(reference='gradient_flow', field_at='reference', leader_feedforward=False)
    start = np.array([[3.5, 0.0, 0.0, 0.0]])
    planner.update(start, np.zeros(4))
    elsewhere = planner.update(start + [[0.0, 1.0, 0.0, 0.0]], np.zeros(4)).copy()
    planner = _single(reference='gradient_flow', field_at='reference', leader_feedforward=False)
    planner.update(start, np.zeros(4))
    assert np.allclose(planner.update(start, np.zeros(4)), elsewhere)
    # the point follows its own gradient flow: r - R decays by (1 - k_a T) per period
    for _ in range(50):
        reference = planner.update(start, np.zeros(4))
    assert reference[0, 0] - 1.5 == pytest.approx(2.0 * (1 - 2.0 * 0.02) ** 52)


def test_leader_feedforward_translates_a_settled_point_with_the_leader():
    planner = _single(reference='gradient_flow', field_at='reference', leader_feedforward=True)
    on_circle = np.array([[1.5, 0.0, 0.0, 0.0]])
    planner.update(on_circle, np.zeros(4))
    step = np.array([0.3, -0.2, 0.1, 0.0])
    reference = planner.update(on_circle, step)
    assert np.allclose(reference[0], on_circle[0] + step)


def test_tracking_integral_learns_a_steady_offset_inside_its_window_only():
    planner = _single(reference='gradient_flow', field_at='reference', leader_feedforward=False,
                      tracking_integral=2.0)
    on_circle = np.array([[1.5, 0.0, 0.0, 0.0]])
    planner.update(on_circle, np.zeros(4))
    lagging = on_circle - [[0.0, 0.02, 0.0, 0.0]]  # 2 cm short of the reference in y
    reference = planner.update(lagging, np.zeros(4))
    assert np.allclose(reference[0], on_circle[0] + [0.0, 0.02 * 0.02 / 2.0, 0.0, 0.0])
    far = on_circle - [[0.0, 0.5, 0.0, 0.0]]  # a transient, beyond TRACKING_INTEGRAL_WINDOW
    assert np.allclose(planner.update(far, np.zeros(4)), reference)


@pytest.mark.parametrize('key, value, message', [
    ('reference', 'third_order', "reference: expected one of ['second_order', 'gradient_flow'], got 'third_order'"),
    ('field_at', 'leader', "field_at: expected one of ['measured', 'reference'], got 'leader'"),
    ('leader_feedforward', 'yes', "leader_feedforward: expected true or false, got 'yes'"),
    ('tracking_integral', -1.0, 'tracking_integral'),
    ('repulsion_at', 'leader', "repulsion_at: expected one of ['field_at', 'measured', 'reference'], got 'leader'"),
    ('max_lead', -0.5, 'max_lead'),
    ('measured_repulsion', -0.5, 'measured_repulsion'),
    ('measured_repulsion_reach', float('nan'), 'measured_repulsion_reach'),
    ('measured_repulsion_lookahead', -0.1, 'measured_repulsion_lookahead'),
])
def test_bad_reference_options_are_refused_by_name(key, value, message):
    with pytest.raises(ConfigError) as error:
        FormationParams(radius=1.5, spacing=2.598, **{key: value})
    assert message in str(error.value)


def test_a_resumed_planner_takes_up_from_the_last_references_not_the_vehicles():
    planner = _single(reference='gradient_flow', field_at='reference', leader_feedforward=True, max_speed=1.5)
    last = np.array([[1.4, 0.3, 2.0, 0.0]])
    planner.resume(last)
    far = np.array([[0.0, -1.0, 0.5, 0.0]])  # the vehicle lags its reference by 2 m
    reference = planner.update(far, np.array([0.0, 0.0, 2.0, 0.0]))
    assert np.linalg.norm(reference[0] - last[0]) <= 1.5 * 0.02 + 1e-12  # one period of flow, no jump


def test_a_follower_not_yet_heard_from_starts_its_point_where_it_is_first_measured():
    """Two followers whose odometry has not come by the first plan (realtime) must not
    both start at the placeholder pose: coincident points feel no repulsion and stay
    together."""
    params = FormationParams(radius=1.5, spacing=2.598, k_r=8.0, k_a=4.0, reference='gradient_flow',
                             field_at='reference', leader_feedforward=True, measured_repulsion=0.0)
    planner = FormationPlanner(params, 3, period=0.02)
    leader = np.array([0.0, 0.0, 0.0, 0.0])
    placeholder = np.zeros((3, 4))
    placeholder[0] = [1.0, 0.0, 0.0, 0.0]  # only the first follower measured
    planner.update(placeholder, leader, valid=np.array([True, False, False]))
    poses = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [-1.0, 0.5, 0.0, 0.0]])
    moved = leader + [0.1, 0.0, 0.0, 0.0]  # the leader moved meanwhile: no step for the new ones
    reference = planner.update(poses, moved)
    assert not np.allclose(reference[1], reference[2])
    assert np.linalg.norm(reference[1] - poses[1]) < 0.2 and np.linalg.norm(reference[2] - poses[2]) < 0.2
    for _ in range(1500):  # 30 s: the polygon forms, no two points together
        reference = planner.update(reference, moved)
    spacing = [np.linalg.norm(reference[i, :3] - reference[j, :3]) for i, j in ((0, 1), (0, 2), (1, 2))]
    assert min(spacing) == pytest.approx(2.598, abs=0.01), spacing


def _pair(**options) -> tuple[FormationPlanner, np.ndarray]:
    """Two followers settled on the circle R = 1.5 around the origin, d = 2.598 apart."""
    values = dict(radius=1.5, spacing=2.598, k_a=4.0, k_r=2.0, max_speed=10.0, tracking_integral=0.0,
                  reference='gradient_flow', field_at='reference', leader_feedforward=False, measured_repulsion=0.0,
                  measured_repulsion_lookahead=0.0)
    values.update(options)
    planner = FormationPlanner(FormationParams(**values), 2, period=0.02)
    settled = np.array([[1.5, 0.0, 0.0, 0.0], [-1.5, 0.0, 0.0, 0.0]])
    planner.update(settled, np.zeros(4))
    return planner, settled


def test_repulsion_on_measured_positions_moves_a_neighbours_point_away_from_a_vehicle_that_comes_close():
    planner, settled = _pair(repulsion_at='measured', max_lead=0.0)
    pushed = settled.copy()
    pushed[1, 0] = -0.5  # the second vehicle knocked 1 m towards the first; both points still settled
    reference = planner.update(pushed, np.zeros(4))
    # one period of Eq. 67 on the measured positions, r_ij = 2.0 < d: F = -k_r (r - d) 2 (P_i - P_j) / r
    force = -2.0 * (2.0 - 2.598) * 2.0 * np.array([2.0, 0.0, 0.0, 0.0]) / 2.0
    assert np.allclose(reference[0], settled[0] + force * 0.02)
    assert np.allclose(reference[1], settled[1] - force * 0.02)  # and the pushed one's point away from the first


def test_repulsion_on_the_reference_points_ignores_the_vehicles():
    planner, settled = _pair(repulsion_at='reference', max_lead=0.0)
    pushed = settled.copy()
    pushed[1, 0] = -0.5
    assert np.allclose(planner.update(pushed, np.zeros(4)), settled)


def test_measured_repulsion_takes_the_headings_of_the_reference_points():
    """A yaw the vehicles wobble by must not push the points' headings apart (Eq. 66's
    heading term): the points' own headings enter the distance."""
    planner, settled = _pair(repulsion_at='measured', max_lead=0.0)
    pushed = settled.copy()
    pushed[1, 0], pushed[1, 3] = -0.5, 0.3
    reference = planner.update(pushed, np.zeros(4))
    assert reference[0, 3] == 0.0 and reference[1, 3] == 0.0


def test_within_lead_moves_a_point_onto_the_circle_around_its_vehicle():
    assert np.allclose(within_lead(np.array([3.0, 4.0]), np.zeros(2), 1.0), [0.6, 0.8])
    assert np.allclose(within_lead(np.array([0.3, 0.4]), np.zeros(2), 1.0), [0.3, 0.4])


def test_a_point_never_leads_its_vehicle_by_more_than_max_lead_horizontally():
    planner, settled = _pair(repulsion_at='reference', max_lead=0.5)
    away = settled.copy()
    away[0, :3] = [1.5, 2.0, 1.0]  # the first vehicle 2 m off its point in y, 1 m in z
    reference = planner.update(away, np.zeros(4))
    assert np.linalg.norm(reference[0, :2] - away[0, :2]) == pytest.approx(0.5)
    assert reference[0, 2] == settled[0, 2]  # height is left to the field


def test_measured_repulsion_is_eq_67_on_the_measured_positions_below_d_less_the_band():
    params = FormationParams(radius=1.5, spacing=2.598, measured_repulsion=0.5)
    near = np.array([[1.5, 0.0, 0.0, 0.0], [-0.5, 0.0, 0.0, 0.0]])  # r_ij = 2.0, the leader at the origin
    offsets = measured_repulsion_offsets(near, np.array([-4.0, 0.0, 0.0, 0.0]), params, np.array([True, True]))
    gap = 2.598 - SAFETY_BAND - 2.0
    # F = -k (r - d') 2 (P_i - P_j) / r with k = 0.5: each reference moved by the gap, away from the other
    assert np.allclose(offsets, [[gap, 0.0, 0.0], [-gap, 0.0, 0.0]])
    inside_band = np.array([[1.5, 0.0, 0.0, 0.0], [1.5 - 2.598 + 0.04, 0.0, 0.0, 0.0]])
    assert np.allclose(measured_repulsion_offsets(inside_band, np.array([-4.0, 0, 0, 0]), params,
                                                  np.array([True, True])), 0.0)


def test_the_measured_leader_counts_as_a_neighbour_at_r():
    params = FormationParams(radius=1.5, spacing=2.598, measured_repulsion=0.5)
    one = np.array([[1.0, 0.0, 0.0, 0.0], [-9.0, 0.0, 0.0, 0.0]])  # the second far from everyone
    offsets = measured_repulsion_offsets(one, np.zeros(4), params, np.array([True, True]))
    assert np.allclose(offsets[0], [1.5 - SAFETY_BAND - 1.0, 0.0, 0.0]) and np.allclose(offsets[1], 0.0)


def test_an_invalid_or_out_of_range_neighbour_repels_nobody():
    params = FormationParams(radius=1.5, spacing=2.598, measured_repulsion=0.5, sensing_range=1.5)
    near = np.array([[1.5, 0.0, 0.0, 0.0], [-0.5, 0.0, 0.0, 0.0]])
    far_leader = np.array([-9.0, 0.0, 0.0, 0.0])
    assert np.allclose(measured_repulsion_offsets(near, far_leader, params, np.array([True, False])), 0.0)
    assert np.allclose(measured_repulsion_offsets(near, far_leader, params, np.array([True, True])), 0.0)  # r > D


def test_the_measured_repulsion_moves_the_published_references_within_reach():
    planner, settled = _pair(measured_repulsion=0.5, measured_repulsion_reach=0.7)
    pushed = settled.copy()
    pushed[1, 0] = -0.5  # the second vehicle 1 m towards the first: r_ij = 2.0
    reference = planner.update(pushed, np.zeros(4))
    gap = 2.598 - SAFETY_BAND - 2.0
    assert np.allclose(reference[0], settled[0] + [gap, 0, 0, 0])  # the neighbour gives way by the gap
    # the knocked vehicle is already 1 m off its point, beyond reach: its reference stays
    assert np.allclose(reference[1], settled[1])
    planner, settled = _pair(measured_repulsion=5.0, measured_repulsion_reach=0.3)
    reference = planner.update(pushed, np.zeros(4))
    assert np.linalg.norm(reference[0] - pushed[0]) == pytest.approx(0.3)  # shortened to the reach


def test_the_lookahead_sees_a_vehicle_closing_in_where_its_measured_velocity_takes_it():
    moving = np.array([[1.5, 0.0, 0.0, 0.0], [-1.1, 0.0, 0.0, 0.0]])  # 0.4 m closer in one period
    blind, settled = _pair(measured_repulsion=0.5)
    assert np.allclose(blind.update(moving, np.zeros(4))[0], settled[0])  # r = 2.6: outside d less the band
    ahead, settled = _pair(measured_repulsion=0.5, measured_repulsion_lookahead=0.02)  # one period ahead
    reference = ahead.update(moving, np.zeros(4))
    gap = 2.598 - SAFETY_BAND - 2.2  # seen at -0.7: r = 2.2
    assert np.allclose(reference[0], settled[0] + [gap, 0, 0, 0])
    # a follower not sensed in the last period is taken at rest
    ahead, settled = _pair(measured_repulsion=0.5, measured_repulsion_lookahead=0.02)
    ahead.update(np.array([settled[0], [np.nan] * 4]), np.zeros(4), valid=np.array([True, False]))
    assert np.allclose(ahead.update(moving, np.zeros(4))[0], settled[0])


def test_an_invalid_follower_keeps_its_offset_with_its_reference():
    planner, settled = _pair(measured_repulsion=0.5)
    pushed = settled.copy()
    pushed[1, 0] = -0.5
    held = planner.update(pushed, np.zeros(4)).copy()
    again = planner.update(np.full_like(pushed, np.nan), np.zeros(4), valid=np.array([False, False]))
    assert np.array_equal(again, held)
