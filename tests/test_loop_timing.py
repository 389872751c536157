"""fleet_common.loop_timing: a realtime loop's intervals and input ages, by hand."""
import pytest

from fleet_common.loop_timing import LoopTiming, timing_from_log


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
