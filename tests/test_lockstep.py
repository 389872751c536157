"""fleet_common.lockstep: the lockstep protocol's bookkeeping, tick by tick."""
import numpy as np
import pytest

from fleet_common.lockstep import (
    BurstMeter,
    ControllerLockstep,
    DynamicsLockstep,
    ObserverAcks,
    PlannerBarrier,
    TickRows,
    acknowledged_planner_tick,
    observer_lag_ticks,
)
from fleet_common.timing import SimClock, WallClockSteps
from fleet_common.validation import ConfigError

CLOCK = SimClock(1_000_000, planner_period_ticks=10)


def test_timing_is_integer_exact():
    clock = SimClock.from_seconds(0.002, 0.02)
    assert clock.planner_period_ticks == 10
    assert clock.stamp_ns(12345) == 24_690_000_000
    assert clock.tick_of(clock.stamp_ns(777)) == 777
    assert clock.tick_of(1_500_001) is None
    assert clock.ticks_for(2.0) == 1000


def test_dynamics_advances_once_per_tick():
    lockstep = DynamicsLockstep(CLOCK, ticks=3)
    assert lockstep.on_command(CLOCK.stamp_ns(0)) == 'advance'
    lockstep.advanced()
    assert lockstep.on_command(CLOCK.stamp_ns(0)) == 'old'
    assert lockstep.on_command(CLOCK.stamp_ns(5)) == 'unexpected'
    assert lockstep.on_command(CLOCK.stamp_ns(1) + 1) == 'unexpected'
    lockstep.advanced()
    lockstep.advanced()
    assert lockstep.finished
    assert lockstep.on_command(CLOCK.stamp_ns(3)) == 'unexpected'


def test_controller_waits_for_reference_on_planner_ticks_only():
    lockstep = ControllerLockstep(CLOCK)
    assert lockstep.on_odometry(CLOCK.stamp_ns(0), 'odom0') == 'wait'
    assert lockstep.on_reference(CLOCK.stamp_ns(0), 'ref0') == 'step'
    tick, measurement, reference = lockstep.take()
    assert (tick, measurement, reference) == (0, 'odom0', 'ref0')
    lockstep.answered(0, 'cmd0')
    assert lockstep.on_odometry(CLOCK.stamp_ns(0), 'odom0') == 'repeat'
    assert lockstep.on_odometry(CLOCK.stamp_ns(1), 'odom1') == 'step'  # held reference
    assert lockstep.take()[2] == 'ref0'
    lockstep.answered(1, 'cmd1')
    assert lockstep.on_odometry(CLOCK.stamp_ns(3), 'odom3') == 'unexpected'  # tick 2 is not answered yet
    for tick in range(2, 10):
        assert lockstep.on_odometry(CLOCK.stamp_ns(tick), f'odom{tick}') == 'step'
        lockstep.answered(*lockstep.take()[:2])
    assert lockstep.on_odometry(CLOCK.stamp_ns(10), 'odom10') == 'wait'
    assert lockstep.on_reference(CLOCK.stamp_ns(3), 'bad') == 'unexpected'  # not a planner tick
    assert lockstep.on_reference(CLOCK.stamp_ns(10), 'ref10') == 'step'
    assert lockstep.take()[2] == 'ref10'
    assert 0 not in lockstep.references


def test_planner_barrier_needs_every_vehicle():
    barrier = PlannerBarrier(CLOCK, ('a', 'b'), ticks=20)
    assert barrier.on_odometry('a', CLOCK.stamp_ns(0), 1) == 'collecting'
    assert barrier.missing() == ['b']
    assert barrier.on_odometry('b', CLOCK.stamp_ns(3), 1) == 'ignore'
    assert barrier.on_odometry('b', CLOCK.stamp_ns(0), 2) == 'ready'
    barrier.published('refs0')
    assert barrier.tick == 10
    assert barrier.on_odometry('a', CLOCK.stamp_ns(0), 1) == 'repeat'
    assert barrier.on_odometry('z', CLOCK.stamp_ns(10), 1) == 'unexpected'  # not a vehicle of the fleet
    assert barrier.on_odometry('a', CLOCK.stamp_ns(20), 1) == 'unexpected'  # a planner tick not reached
    assert barrier.on_odometry('a', CLOCK.stamp_ns(30), 1) == 'unexpected'
    assert barrier.on_odometry('a', CLOCK.stamp_ns(10) + 1, 1) == 'unexpected'  # off the tick grid
    barrier.on_odometry('a', CLOCK.stamp_ns(10), 1)
    barrier.on_odometry('b', CLOCK.stamp_ns(10), 1)
    barrier.published('refs10')
    assert barrier.finished


def test_a_resumed_barrier_takes_a_vehicle_one_tick_ahead_at_its_first_tick_only():
    """The dead planner sent tick 20's reference to 'a' only: 'a' waits at 30, 'b' at 20."""
    barrier = PlannerBarrier(CLOCK, ('a', 'b'), ticks=100, tick=20, resumed_at=20)
    assert barrier.on_odometry('a', CLOCK.stamp_ns(40), 'a40') == 'unexpected'  # two ahead
    assert barrier.on_odometry('a', CLOCK.stamp_ns(30), 'a30') == 'collecting'
    assert barrier.on_odometry('a', CLOCK.stamp_ns(30), 'a30') == 'unexpected'  # its stand-in is taken
    assert barrier.on_odometry('b', CLOCK.stamp_ns(20), 'b20') == 'ready'
    assert barrier.poses == {'a': 'a30', 'b': 'b20'}
    barrier.published('refs20')
    assert barrier.on_odometry('a', CLOCK.stamp_ns(30), 'a30') == 'collecting'  # sent again while it waits
    assert barrier.on_odometry('b', CLOCK.stamp_ns(40), 'b40') == 'unexpected'  # past the first tick: never
    assert barrier.on_odometry('b', CLOCK.stamp_ns(30), 'b30') == 'ready'


def test_burst_meter_counts_a_sliding_window():
    meter = BurstMeter(limit=3, window=1.0)
    assert not any(meter.hit(t) for t in (0.0, 0.1, 0.2))
    assert meter.hit(0.3)  # a fourth within one second
    assert not meter.hit(1.35)  # 0.0-0.3 have left the window


def test_the_planner_runs_ahead_of_the_slowest_observer_only():
    acks = ObserverAcks()
    assert acks.held_ns == -1  # none heard: nothing held
    acks.update('host:1', 400)
    acks.update('host:2', 100)  # another fleet run's monitor (--only), behind
    assert acks.held_ns == 100
    acks.update('host:2', 80)  # an older ack arriving late changes nothing
    assert acks.held_ns == 100
    acks.update('host:2', 600)
    assert acks.held_ns == 400
    acks.update('host:3', 0)  # one that joins late holds the planner back from then on
    assert acks.held_ns == 0


def test_observers_may_lag_whole_planner_periods_within_half_their_history():
    assert observer_lag_ticks(10, 200) == 100  # the paper formation: 2 ms ticks, 20 ms planner period
    assert observer_lag_ticks(20, 200) == 100
    assert observer_lag_ticks(30, 200) == 90  # whole periods only
    assert observer_lag_ticks(150, 200) == 150  # never less than one period
    with pytest.raises(ValueError, match='planner_period_ticks'):
        observer_lag_ticks(0, 200)


def test_acknowledged_tick_is_the_newest_planner_tick_held_in_full():
    # holding ticks 0..held-1, planner period 10
    assert [acknowledged_planner_tick(held, 10) for held in (0, 1, 10, 11, 20, 25)] == [-1, 0, 0, 10, 10, 20]


def test_on_board_steps_fall_due_on_a_shared_wall_grid_and_a_late_run_catches_up_in_bursts():
    steps = WallClockSteps(2_000_000, burst=5)
    assert steps.due(10_500_000) == 1  # the step that began at 10 ms, on the 2 ms grid
    assert steps.stamp_ns() == 10_000_000
    steps.took()
    assert steps.due(11_900_000) == 0  # the next begins at 12 ms
    assert steps.due(12_000_000) == 1
    steps.took()
    # 21 ms late: steps 14 ... 34 ms are due, 5 per run, in order, the lag repaid
    taken = []
    for _ in range(5):
        for _ in range(steps.due(33_000_000)):
            taken.append(steps.stamp_ns())
            steps.took()
    assert taken == list(range(14_000_000, 34_000_000, 2_000_000))
    assert steps.due(33_000_000) == 0
    other = WallClockSteps(2_000_000)
    other.due(10_700_001)
    assert other.stamp_ns() == 10_000_000  # a second vehicle on the same grid
    with pytest.raises(ConfigError, match='burst.*0'):
        WallClockSteps(2_000_000, burst=0)


def test_tick_rows_hand_over_runs_of_consecutive_ticks():
    rows = TickRows(columns=2, capacity=3)
    assert rows.take() is None
    for tick in (10, 11):
        assert rows.add(tick, [tick, -tick], 100.0 + tick) is None
    first, values, answered = rows.take()
    assert first == 10 and values.tolist() == [[10, -10], [11, -11]] and answered.tolist() == [110.0, 111.0]
    assert rows.take() is None
    # a gap, or a full buffer, first hands over what came before
    assert rows.add(20, [1, 1], 0.0) is None
    first, values, _ = rows.add(22, [2, 2], 0.0)
    assert first == 20 and values.tolist() == [[1, 1]]
    for tick in (23, 24):
        assert rows.add(tick, [tick, tick], 0.0) is None
    first, values, _ = rows.add(25, [0, 0], 0.0)
    assert first == 22 and values.shape == (3, 2)
    taken = rows.take()
    assert taken[0] == 25 and np.array_equal(taken[1], [[0, 0]])
    with pytest.raises(ValueError, match='columns and capacity'):
        TickRows(0, 3)
