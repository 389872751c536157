"""fleet_common.loop_timing: a realtime loop's intervals and input ages, by hand."""
import gc

import pytest

from fleet_common.loop_timing import GC_PAUSES, LOOP_TIMING, GcPauses, LoopTiming, loop_timing, timing_from_log, timing_log_line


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


def test_garbage_collections_are_counted_by_generation_while_watched():
    pauses = GcPauses()
    pauses.add(0, 0.001)
    pauses.add(0, 0.003)
    pauses.add(2, 0.040)
    assert pauses.summary() == {'gen0': {'collections': 2, 'max_ms': 3.0, 'total_ms': 4.0},
                                'gen1': {'collections': 0, 'max_ms': 0.0, 'total_ms': 0.0},
                                'gen2': {'collections': 1, 'max_ms': 40.0, 'total_ms': 40.0}}
    pauses = GcPauses()
    pauses.watch()
    try:
        gc.collect(2)
        gc.collect(1)
    finally:
        pauses.unwatch()
    assert pauses.collections[2] == 1 and pauses.collections[1] >= 1 and pauses.max_s[2] > 0.0
    assert pauses._on_phase not in gc.callbacks
    gc.collect(2)
    assert pauses.collections[2] == 1  # not watched any more


def test_each_loop_of_the_log_line_carries_its_process_collections():
    watched = GC_PAUSES.watching
    timing = loop_timing('/test/loop', 0.01)
    try:
        timing.ran(0.0)
        gc.collect(2)
        found = timing_from_log(timing_log_line())
    finally:
        del LOOP_TIMING['/test/loop']
        if not watched:
            GC_PAUSES.unwatch()
    assert found['/test/loop']['gc']['gen2']['collections'] >= 1 and found['/test/loop']['runs'] == 1
