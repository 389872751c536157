import numpy as np
import pytest

from fleet_bringup.analysis.metrics import (
    DIVERGENCE_LIMIT,
    FLIP_LIMIT,
    TRACK_LOSS_LIMIT,
    diverged,
    integral_absolute_error,
    ring_neighbours,
    step_response,
    vehicle_lost,
)
from fleet_bringup.record.run_record import VehicleRecord
from fsmc_controller.law import CONTROLLER_STATE_FIELDS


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


def record_with(errors: np.ndarray, h: float = 0.01, state: np.ndarray | None = None) -> VehicleRecord:
    """A record whose e_x, e_y, e_z columns are ``errors`` (n, 3), at rest at 1 m otherwise."""
    n = errors.shape[0]
    record = VehicleRecord.empty('uav0', 'leader', n)
    record.time[:] = np.arange(n) * h
    record.state[:] = 0.0
    record.state[:, 2] = 1.0
    if state is not None:
        record.state[:] = state
    for i, axis in enumerate('xyz'):
        record.controller_state[:, CONTROLLER_STATE_FIELDS.index(f'e_{axis}')] = errors[:, i]
    return record


def test_iae_of_a_known_error_record():
    # e_x = 0.5 (constant), e_y = -t (a ramp), e_z = 0 over t = 0, 0.01, ..., 0.99 (Eq. 12, rectangle rule)
    t = np.arange(100) * 0.01
    iae = integral_absolute_error(record_with(np.stack([np.full(100, 0.5), -t, np.zeros(100)], axis=1)))
    assert iae['iae_x'] == pytest.approx(0.5 * 100 * 0.01, rel=1e-12)
    assert iae['iae_y'] == pytest.approx(0.01 * 0.01 * 99 * 100 / 2, rel=1e-12)  # h * sum(k h), k < 100
    assert iae['iae_z'] == 0.0
    assert iae['iae'] == pytest.approx(0.5 + 0.495, rel=1e-12)
    # a missed sample (NaN) counts nothing, the others still count
    errors = np.stack([np.full(100, 0.5), np.zeros(100), np.zeros(100)], axis=1)
    errors[10, 0] = np.nan
    assert integral_absolute_error(record_with(errors))['iae_x'] == pytest.approx(0.5 * 99 * 0.01, rel=1e-12)
    # a realtime record that missed its first two samples (their time NaN as well)
    record = record_with(np.stack([np.full(100, 0.5), np.zeros(100), np.zeros(100)], axis=1))
    record.time[:2] = np.nan
    record.controller_state[:2] = np.nan
    assert integral_absolute_error(record)['iae_x'] == pytest.approx(0.5 * 98 * 0.01, rel=1e-12)


def test_divergence_is_leaving_the_track_not_only_passing_1_km():
    calm = np.zeros((50, 3))
    assert not diverged(record_with(calm))
    off_track = calm.copy()
    off_track[30, 0] = TRACK_LOSS_LIMIT + 0.1  # 10.1 m behind its reference, far inside 1 km
    assert diverged(record_with(off_track))
    lagging = calm.copy()
    lagging[:, 1] = TRACK_LOSS_LIMIT - 0.1
    assert not diverged(record_with(lagging))
    flipped = np.zeros((50, 12))
    flipped[:, 2] = 1.0
    flipped[40:, 3] = FLIP_LIMIT + 0.05  # rolled past 90 degrees
    assert diverged(record_with(calm, state=flipped))
    gone = np.zeros((50, 12))
    gone[45:, 0] = np.inf
    assert diverged(record_with(calm, state=gone))
    far = np.zeros((50, 12))
    far[:, 0] = 1.5 * DIVERGENCE_LIMIT
    assert diverged(record_with(calm, state=far))
    missing = calm.copy()
    missing[10:20] = np.nan  # missed samples are no evidence either way
    assert not diverged(record_with(missing))


def test_a_vehicle_is_lost_when_it_falls_below_its_start_and_reference_or_flips():
    state = np.zeros(12)
    state[2] = 4.4
    assert vehicle_lost(state, start_height=5.0) is not None  # 0.6 m below its start, no reference
    state[2] = 4.4
    assert vehicle_lost(state, start_height=5.0, reference_height=1.0) is None  # descending as asked
    state[2] = 0.6
    assert vehicle_lost(state, start_height=5.0, reference_height=1.0) is None  # 0.4 m below its reference
    state[2] = 0.4
    assert vehicle_lost(state, start_height=5.0, reference_height=1.0).startswith('fell (z = 0.40 m')
    state[2] = 0.45
    assert vehicle_lost(state, start_height=0.0) is None
    state[2] = -0.6
    assert vehicle_lost(state, start_height=0.0, reference_height=3.0).startswith('fell (z = -0.60 m')
    state[2], state[3] = 1.0, FLIP_LIMIT + 0.1
    assert 'left the flight envelope' in vehicle_lost(state, start_height=0.0)


def test_formation_metrics_of_one_follower_which_has_no_neighbours(tmp_path):
    from fleet_bringup.analysis.metrics import run_metrics
    from fleet_bringup.record.run_record import RunRecord
    scenario = formation_of(tmp_path, 2)
    n = 100
    leader = record_with(np.zeros((n, 3)))
    follower = record_with(np.zeros((n, 3)))
    follower.name, follower.role = 'uav1', 'follower'
    follower.state[:, 0] = np.linspace(2.5, 1.6, n)  # |r - R| from 1.0 m to 0.1 m
    metrics = run_metrics(RunRecord('pair', 0.01, {'uav0': leader, 'uav1': follower}), scenario)
    assert metrics['max_final_leader_distance_error'] == pytest.approx(0.1)
    assert metrics['pairs'] == {} and metrics['max_final_pair_distance_error'] == 0.0
    assert metrics['holds'][0]['time_to_R'] is None  # never inside the 5 cm band
    assert metrics['holds'][-1]['end_leader_distance_error'] == pytest.approx(0.1)
    assert metrics['holds'][0]['min_pair_distance'] is None and metrics['min_pair_distance'] is None
    # a realtime record misses samples: the final errors come from the last sample both have
    follower.state[-3:] = np.nan
    leader.state[-5, :] = np.nan
    metrics = run_metrics(RunRecord('pair', 0.01, {'uav0': leader, 'uav1': follower}), scenario)
    assert metrics['followers']['uav1']['final_leader_distance'] == pytest.approx(2.5 - 0.9 * 96 / 99)  # sample 96


def test_zero_crossings_count_ringing_not_noise():
    from fleet_bringup.analysis.metrics import zero_crossings
    assert zero_crossings([0.5, -0.3, 0.2, -0.1, 0.0]) == 3
    assert zero_crossings([0.004, -0.004, 0.003, -0.002]) == 0  # inside the 1 cm hysteresis
    assert zero_crossings([0.5, 0.005, -0.005, 0.3]) == 0  # dips into the hysteresis and back
    assert zero_crossings([0.5, 0.0, -0.02]) == 1


def test_hold_metrics_by_hand():
    from fleet_bringup.analysis.metrics import hold_metrics
    time = np.arange(10) * 1.0
    r_errors = np.array([0.0, 0.0, 0.5, -0.2, 0.1, 0.02, 0.0, 0.0, 0.03, 0.01])[:, None]
    d_errors = np.array([0.0, 0.0, 0.1, 0.06, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])[:, None]
    pairs = np.array([2.0, 2.0, 1.5, 1.8, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0])[:, None]
    hold = hold_metrics(time, r_errors, d_errors, pairs, ['uav1'], 2.0, 10.0)
    assert hold['time_to_R'] == 3.0 and hold['time_to_d'] == 2.0 and hold['settle_time'] == 3.0
    assert hold['crossings'] == {'uav1': 2} and hold['peak_excursion'] == {'uav1': 0.5}
    assert hold['min_pair_distance'] == 1.5
    assert hold['end_leader_distance_error'] == pytest.approx(0.01) and hold['end_pair_distance_error'] == 0.0


def test_hold_metrics_of_a_record_that_ends_in_unfilled_ticks():
    from fleet_bringup.analysis.metrics import hold_metrics
    time = np.array([0.0, 1.0, 2.0, np.nan, np.nan])  # a realtime record cut short
    r_errors = np.array([0.3, 0.2, 0.01, np.nan, np.nan])[:, None]
    pairs = np.array([2.0, 1.5, 1.8, np.nan, np.nan])[:, None]
    hold = hold_metrics(time, r_errors, r_errors, pairs, ['uav1'], 0.0, 2.0 + 1e-9)
    assert hold['peak_excursion'] == {'uav1': 0.3} and hold['min_pair_distance'] == 1.5
    assert hold['end'] == 2.0 and hold['end_leader_distance_error'] == 0.01
    empty = hold_metrics(time, r_errors, r_errors, pairs, ['uav1'], 5.0, 6.0)  # after the record ends
    assert empty['peak_excursion'] == {'uav1': None} and empty['end_leader_distance_error'] is None
    assert empty['min_pair_distance'] is None and empty['settle_time'] is None


def test_flight_starts_when_every_vehicle_is_half_a_metre_up():
    from fleet_bringup.analysis.metrics import flight_start
    heights = np.array([[0.0, 0.2, 0.6, 0.9, 1.0], [0.1, 0.1, 0.4, 0.7, 1.0]])
    assert flight_start(heights) == 3
    assert flight_start(np.array([[np.nan, 0.0, 0.4, 0.6]])) == 3  # an unfilled sample is not flight
    assert flight_start(np.full((2, 3), 3.0)) == 0  # started in the air
    assert flight_start(np.zeros((2, 4))) is None


def formation_of(tmp_path, vehicles: int):
    """paper_formation with its first ``vehicles`` vehicles, 1 s long."""
    import yaml

    from fleet_bringup.scenario import load_scenario, resolve_scenario_path
    spec = yaml.safe_load(resolve_scenario_path('paper_formation').read_text())
    spec.update(vehicles=spec['vehicles'][:vehicles], duration=1.0)
    (tmp_path / 'formation.yaml').write_text(yaml.safe_dump(spec))
    return load_scenario(str(tmp_path / 'formation.yaml'))


def test_the_closest_pair_counts_flight_only_and_says_when_and_which(tmp_path):
    from fleet_bringup.analysis.metrics import run_metrics
    from fleet_bringup.record.run_record import RunRecord
    scenario = formation_of(tmp_path, 3)
    n = 100
    height = np.minimum(np.arange(n) * 0.02, 1.0)  # 0.5 m up at sample 25
    records = {}
    for name, role, x in (('uav0', 'leader', 0.0), ('uav1', 'follower', 1.0), ('uav2', 'follower', 2.0)):
        record = record_with(np.zeros((n, 3)))
        record.name, record.role = name, role
        record.state[:, 0], record.state[:, 2] = x, height
        records[name] = record
    records['uav2'].state[:25, 0] = 1.2  # 0.2 m from uav1 on the ground: not counted
    records['uav2'].state[60, 0] = 1.7  # 0.7 m in flight, at t = 0.6 s
    metrics = run_metrics(RunRecord('three', 0.01, records), scenario)
    assert metrics['flight_start'] == 0.25
    assert metrics['min_pair_distance'] == pytest.approx(0.7) and metrics['min_pair'] == 'uav1-uav2'
    assert metrics['min_pair_time'] == pytest.approx(0.6)
    assert metrics['min_leader_distance'] == 1.0 and metrics['min_leader_distance_follower'] == 'uav1'
    hold = metrics['holds'][0]
    assert hold['min_pair_distance'] == pytest.approx(0.7) and hold['min_pair'] == 'uav1-uav2'
