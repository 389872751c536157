"""fleet_common.loop_timing: a realtime loop's intervals and input ages, by hand."""
import pytest

from fleet_common.loop_timing import LoopTiming, PhysicsClock, elapsed_periods, timing_from_log


def test_intervals_ages_and_missed_deadlines_of_a_known_loop():
    timing = LoopTiming(0.002)
    runs = [0.0, 0.002, 0.004, 0.010, 0.012]  # one interval of 6 ms: past 1.5 periods
    for at in runs:
        timing.ran(at)
    for age in (0.001, 0.003, 0.002):
        timing.used(age)
    summary = timing.summary()
    assert summary['runs'] == 5 and summary['deadline_misses'] == 1
    assert summary['interval_ms'] == {'p50': 2.0, 'p99': pytest.approx(5.88, abs=1e-9), 'max': 6.0}
    assert summary['input_age_ms'] == {'p50': 2.0, 'p99': pytest.approx(2.98, abs=1e-9), 'max': 3.0}
    assert summary['period_ms'] == 2.0


def test_a_loop_that_never_ran_twice_has_no_intervals():
    timing = LoopTiming(0.02)
    timing.ran(1.0)
    assert timing.summary()['interval_ms'] is None and timing.summary()['input_age_ms'] is None
    with pytest.raises(ValueError, match='period_s: must be > 0, got 0.0'):
        LoopTiming(0.0)


def test_the_log_line_is_read_back():
    line = 'fleet-timing {"/uav0/dynamics": {"runs": 3}}'
    assert timing_from_log(f'[INFO] up\n{line}\nfleet-published {{}}\n') == {'/uav0/dynamics': {'runs': 3}}


def test_the_physics_clock_integrates_every_elapsed_period_and_skips_beyond_its_limit():
    clock = PhysicsClock(2_000_000, max_steps=5)
    assert clock.due(100_000_000) == 1  # starts with one period
    assert clock.due(101_000_000) == 0  # half a period later: nothing elapsed
    assert clock.due(102_000_000) == 1
    assert clock.due(108_500_000) == 3  # late: 6.5 ms, three whole periods
    assert clock.reached_ns == 108_000_000
    assert clock.due(130_000_000) == 5  # 11 periods due, 5 integrated, 6 skipped
    assert clock.reached_ns == 130_000_000
    assert clock.summary() == {'steps': 10, 'late_runs': 2, 'skipped_s': pytest.approx(0.012)}
    with pytest.raises(ValueError, match='max_steps'):
        PhysicsClock(2_000_000, 0)


def test_a_dynamics_loop_reports_its_physics_with_its_timing():
    timing = LoopTiming(0.002)
    timing.physics = PhysicsClock(2_000_000, 5)
    timing.physics.due(0)
    assert timing.summary()['physics'] == {'steps': 1, 'late_runs': 0, 'skipped_s': 0.0}


def test_a_controller_advances_by_the_periods_between_stamps():
    assert elapsed_periods(10_000_000, None, 2_000_000, 50) == 1  # the first sample
    assert elapsed_periods(12_000_000, 10_000_000, 2_000_000, 50) == 1
    assert elapsed_periods(16_900_000, 10_000_000, 2_000_000, 50) == 3  # 3.45 periods late
    assert elapsed_periods(10_500_000, 10_000_000, 2_000_000, 50) == 1  # early: still one step
    assert elapsed_periods(1_010_000_000, 10_000_000, 2_000_000, 50) == 50  # a 1 s gap: capped
