"""fleet_common.realtime_inputs: stamps trusted, a second reference source held against,
references scheduled, the planner's common instant."""
import pytest

from fleet_common.realtime_inputs import (
    PENDING_REFERENCES,
    SINGLE_SOURCE_TIME_NS,
    CommonInstant,
    ReferenceGuard,
    ReferenceSchedule,
    ScheduledReferences,
    StampSpacing,
    realtime_stamp_verdict,
)
from fleet_common.validation import ConfigError


def test_realtime_stamp_verdicts():
    second = 1_000_000_000
    now = 100 * second
    assert realtime_stamp_verdict(now, None, now, second // 2) == 'ok'
    assert realtime_stamp_verdict(now + second, None, now, second // 2) == 'future'
    assert realtime_stamp_verdict(now - second, now - 2 * second, now, second // 2) == 'stale'
    assert realtime_stamp_verdict(now, now, now, second // 2) == 'duplicate'
    assert realtime_stamp_verdict(now - 10, now, now, second // 2) == 'out_of_order'


def test_stamp_spacing_is_the_mean_over_its_window():
    spacing = StampSpacing(window=4)
    assert [spacing.add(t) for t in (0, 10, 20)] == [None, None, None]
    assert spacing.add(30) == 10.0
    assert spacing.add(100) == (100 - 10) / 3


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
