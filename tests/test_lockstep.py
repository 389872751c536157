import numpy as np
import pytest

from fleet_common.lockstep import (
    PENDING_REFERENCES,
    SINGLE_SOURCE_TIME_NS,
    BurstMeter,
    CommonInstant,
    ControllerLockstep,
    DynamicsLockstep,
    ObserverAcks,
    PlannerBarrier,
    ReferenceGuard,
    ReferenceSchedule,
    ScheduledReferences,
    StampSpacing,
    TickRows,
    acknowledged_planner_tick,
    observer_lag_ticks,
    realtime_stamp_verdict,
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
    assert barrier.on_odometry('a', CLOCK.stamp_ns(10) + 1, 1) == 'unexpected'  # off the tick grid
    barrier.on_odometry('a', CLOCK.stamp_ns(10), 1)
    barrier.on_odometry('b', CLOCK.stamp_ns(10), 1)
    barrier.published('refs10')
    assert barrier.finished


def test_realtime_stamp_verdicts():
    second = 1_000_000_000
    now = 100 * second
    assert realtime_stamp_verdict(now, None, now, second // 2) == 'ok'
    assert realtime_stamp_verdict(now + second, None, now, second // 2) == 'future'
    assert realtime_stamp_verdict(now - second, now - 2 * second, now, second // 2) == 'stale'
    assert realtime_stamp_verdict(now, now, now, second // 2) == 'duplicate'
    assert realtime_stamp_verdict(now - 10, now, now, second // 2) == 'out_of_order'


def test_burst_meter_counts_a_sliding_window():
    meter = BurstMeter(limit=3, window=1.0)
    assert not any(meter.hit(t) for t in (0.0, 0.1, 0.2))
    assert meter.hit(0.3)  # a fourth within one second
    assert not meter.hit(1.35)  # 0.0-0.3 have left the window


def test_stamp_spacing_is_the_mean_over_its_window():
    spacing = StampSpacing(window=4)
    assert [spacing.add(t) for t in (0, 10, 20)] == [None, None, None]
    assert spacing.add(30) == 10.0
    assert spacing.add(100) == (100 - 10) / 3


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


def test_a_second_reference_source_is_held_against_until_the_planner_is_alone_again():
    period, second = 20_000_000, 1_000_000_000
    guard = ReferenceGuard(planner_period_ns=period, max_age_ns=second // 2, window=5)
    now = 10 * second
    planner = [now + k * period for k in range(10)]
    assert [guard.verdict(t, t) for t in planner[:6]] == ['ok'] * 6 and guard.spacing_ns == period
    # a stranger sending fresh references between the planner's: mean spacing halves
    mixed = sorted(planner[6:] + [t + period // 2 for t in planner[6:]])
    verdicts = [guard.verdict(t, t) for t in mixed]
    assert verdicts[-1] == 'hold' and guard.holding and guard.spacing_ns == period / 2
    assert verdicts[:2] == ['ok', 'ok']  # detection needs a window's mean, not one early stamp
    # the stranger gone: held until the window's spacing has been the planner's for a second
    alone = [planner[-1] + k * period for k in range(1, 70)]
    verdicts = [guard.verdict(t, t) for t in alone]
    released = verdicts.index('ok')
    assert set(verdicts[:released]) == {'hold'} and set(verdicts[released:]) == {'ok'} and not guard.holding
    assert second <= alone[released] - alone[0] <= second + guard.window * period
    # stale and future stamps are rejected and not counted; a duplicate or an older stamp
    # is rejected but counted (one among a window's stamps does not make a second source)
    last = alone[-1]
    assert guard.verdict(last - second, last) == 'stale'
    assert guard.verdict(last + second, last) == 'future'
    assert not guard.holding
    guard = ReferenceGuard(planner_period_ns=period, max_age_ns=second // 2)  # the default window, 25
    stamps = [now + k * period for k in range(30)]
    assert [guard.verdict(t, t) for t in stamps] == ['ok'] * 30
    assert guard.verdict(stamps[-1], stamps[-1]) == 'duplicate'
    assert guard.verdict(stamps[-1] - 5, stamps[-1]) == 'out_of_order'
    assert guard.verdict(stamps[-1] + period, stamps[-1] + period) == 'ok' and not guard.holding
    for bad in ({'window': 1}, {'release_ns': -1}, {'planner_period_ns': 0.02}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            ReferenceGuard(**{'planner_period_ns': period, 'max_age_ns': second // 2, **bad})


@pytest.mark.parametrize('release_ns', [SINGLE_SOURCE_TIME_NS, 0], ids=['held', 'without_release_time'])
def test_a_hold_outlasts_a_stall_of_the_planner_in_which_the_second_source_sends_alone(release_ns):
    """A stranger stamping its own clock, a period behind the planner's stamps, so each of
    its references is out of order while the planner sends. The planner stalls for 0.6 s
    (a loaded host): the stranger alone comes at the planner's rate, and its references
    are in order. The hold goes on through the stall (without the release time, the
    stranger's references are followed); once the stranger stops it ends a second after the
    planner is alone."""
    period, second = 20_000_000, 1_000_000_000
    guard = ReferenceGuard(planner_period_ns=period, max_age_ns=second // 2, release_ns=release_ns)
    start = 10 * second
    arrivals = []  # (now, stamp, sender)
    for k in range(200):
        sent = start + k * period
        if not 60 * period <= sent - start < 90 * period:  # the planner's stall
            arrivals.append((sent, sent + period, 'planner'))
        if k < 120:
            arrivals.append((sent + period // 2, sent + period // 2, 'stranger'))
    verdicts = [(now, sender, guard.verdict(stamp, now)) for now, stamp, sender in sorted(arrivals)]
    followed = [now for now, sender, verdict in verdicts if sender == 'stranger' and verdict == 'ok']
    held_from = next(now for now, _, verdict in verdicts if verdict == 'hold')
    assert held_from < start + 20 * period
    if release_ns == 0:
        assert followed and min(followed) > start + 60 * period  # in the stall
        return
    assert followed == []
    last_stranger = start + 119 * period + period // 2
    released = next(now for now, _, verdict in verdicts if now > held_from and verdict == 'ok')
    assert last_stranger + second <= released <= last_stranger + second + guard.window * period
    assert not guard.holding


@pytest.mark.parametrize('offset', [-15_000_000, 30_000_000], ids=['behind', 'ahead'])
def test_a_second_source_is_held_against_whether_its_stamps_lag_or_lead_the_planners(offset):
    """The planner's references are stamped a period or more ahead (ReferenceSchedule): a
    stranger stamping its own clock is behind them, each of its references rejected as
    out of order; one stamping further ahead makes the planner's rejected. Either way the
    rejected stamps count, and the vehicle holds."""
    period, second = 20_000_000, 1_000_000_000
    guard = ReferenceGuard(planner_period_ns=period, max_age_ns=second // 2)
    sent = 10 * second
    verdicts = []
    for k in range(60):
        now = sent + k * period
        verdicts.append(guard.verdict(now + period, now))  # the planner's, in effect a period on
        verdicts.append(guard.verdict(now + period + offset, now + period // 2))  # the stranger's
    assert 'hold' not in verdicts[:20] and verdicts[-1] == 'hold' and guard.holding
    assert guard.spacing_ns < 0.7 * period


def test_a_plan_takes_effect_on_the_period_grid_at_least_the_lead_after_it_is_sent():
    period, lead = 20_000_000, 20_000_000
    schedule = ReferenceSchedule(period, lead)
    first = schedule.stamp_ns(1_000_003_000)  # the next grid instant at least a lead ahead
    assert first == 1_040_000_000
    # a timer run early or late by a little keeps the one-period spacing
    assert schedule.stamp_ns(1_018_000_000) == 1_060_000_000
    assert schedule.stamp_ns(1_041_000_000) == 1_080_000_000
    # a run too late for the next instant skips to the next one far enough ahead
    assert schedule.stamp_ns(1_085_000_000) == 1_120_000_000  # 1_100_000_000 only 15 ms ahead
    assert schedule.stamp_ns(1_200_000_001) == 1_240_000_000
    with pytest.raises(ConfigError, match='lead_ns'):
        ReferenceSchedule(period, 0)


def test_scheduled_references_take_effect_at_the_first_step_at_or_after_their_stamp():
    scheduled = ScheduledReferences()
    assert scheduled.due(100) is None
    scheduled.add(200, 'a')
    scheduled.add(220, 'b')
    assert scheduled.due(198) is None
    assert scheduled.due(200) == 'a'
    assert scheduled.due(202) is None  # handed out once
    scheduled.add(240, 'c')
    assert scheduled.due(250) == 'c'  # a late step takes the newest due, 'b' superseded
    scheduled.add(300, 'd')
    scheduled.clear()
    assert scheduled.due(400) is None
    for k in range(PENDING_REFERENCES + 10):  # a vehicle that stopped stepping
        scheduled.add(1000 + k, k)
    assert len(scheduled._pending) == PENDING_REFERENCES
    assert scheduled.due(10 ** 6) == PENDING_REFERENCES + 9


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


def test_the_realtime_planner_takes_every_vehicle_at_the_newest_instant_all_fresh_ones_have():
    instant = CommonInstant(depth=3)
    for stamp in (10, 20, 30):
        instant.add('uav0', stamp, stamp / 10, f'uav0@{stamp}')
    for stamp in (10, 20):
        instant.add('uav1', stamp, stamp / 10, f'uav1@{stamp}')
    instant.add('uav2', 5, 0.5, 'uav2@5')  # on a grid of its own
    assert instant.take(['uav0', 'uav1', 'uav2'], {'uav0', 'uav1'}) == {
        'uav0': (20, 2.0, 'uav0@20'), 'uav1': (20, 2.0, 'uav1@20'), 'uav2': (5, 0.5, 'uav2@5')}
    # a vehicle left out (stale) does not hold the others back
    assert instant.take(['uav0', 'uav1'], {'uav0'})['uav0'] == (30, 3.0, 'uav0@30')
    instant.add('uav1', 30, 3.0, 'uav1@30')
    instant.add('uav1', 40, 4.0, 'uav1@40')
    assert instant.take(['uav0', 'uav1'], {'uav0', 'uav1'})['uav1'] == (30, 3.0, 'uav1@30')
    assert instant.newest('uav1') == (40, 4.0, 'uav1@40') and instant.newest('uav9') is None
    assert [s[0] for s in instant.samples['uav1']] == [20, 30, 40]  # depth 3
    assert instant.take(['uav0'], set()) == {'uav0': (30, 3.0, 'uav0@30')}  # none fresh: each its newest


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
