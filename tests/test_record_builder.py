"""RecordBuilder bookkeeping the orchestrator acts on (fleet_bringup.record.record_builder)."""
import numpy as np
import pytest

from fleet_bringup.record.record_builder import RecordBuilder
from fleet_bringup.record.run_record import CONTROLLER_STATE_FIELDS
from fleet_bringup.scenario import load_scenario
from fleet_common.messages import odometry_message, pose_message
from fleet_common.state_odometry import odometry_from_state, odometry_values
from fsmc_controller.law import CONTROLLER_STATE_MESSAGE_FIELDS
from fsmc_dynamics.model import initial_state

SCENARIO = load_scenario('paper_formation', 1.0)  # h = 2 ms, a planner tick every 10 ticks
VEHICLES = [v.name for v in SCENARIO.vehicles]


def builder_with(references: dict[str, list[int]], odometry_ticks: list[int]) -> RecordBuilder:
    builder = RecordBuilder(SCENARIO)
    clock = SCENARIO.clock
    for index, name in enumerate(VEHICLES):
        for tick in odometry_ticks:
            state = initial_state((float(index), float(tick), 1.0))
            builder.on_odom(name, odometry_message(odometry_from_state(state), clock.stamp_ns(tick), f'{name}/base_link'))
        for tick in references.get(name, []):
            builder.on_reference(name, pose_message([0.0, 0.0, 1.0, 0.0], clock.stamp_ns(tick)))
    return builder


def test_a_planner_that_never_published_restarts_at_the_start():
    assert builder_with({}, [0, 1]).planner_resume() is None


def test_after_a_complete_planner_tick_the_next_one():
    builder = builder_with({name: [0, 10, 20] for name in VEHICLES}, list(range(25)))
    assert builder.planner_resume() == (30, {})


def odometry_until(builder: RecordBuilder, names: list[str], ticks: range) -> None:
    for index, name in enumerate(names):
        for tick in ticks:
            state = initial_state((float(index), float(tick), 1.0))
            builder.on_odom(name, odometry_message(odometry_from_state(state), SCENARIO.clock.stamp_ns(tick),
                                                   f'{name}/base_link'))


@pytest.mark.parametrize('recorded', ['those that got it', 'every vehicle'])
def test_a_tick_published_to_some_vehicles_only_is_planned_again_from_the_record(recorded):
    """Killed between its publishes of tick 20: two vehicles got theirs and moved on (their
    odometry of tick 20 will not come again), two wait at tick 20. The record may hold the
    references the two waiting ones never got (a reliable copy in flight when the planner
    died): their own progress decides, not the record's references."""
    references = {name: [0, 10, 20] if recorded == 'every vehicle' or name in VEHICLES[:2] else [0, 10]
                  for name in VEHICLES}
    builder = builder_with(references, list(range(21)))
    odometry_until(builder, VEHICLES[:2], range(21, 31))
    tick, states = builder.planner_resume()
    assert tick == 20
    assert sorted(states) == sorted(VEHICLES)
    for index, name in enumerate(VEHICLES):
        assert np.allclose(states[name][:3], [index, 20.0, 1.0])


def test_odometry_past_a_planner_tick_counts_as_its_reference_not_yet_received():
    """The planner died after publishing tick 20 to every vehicle; this record has not
    received those references yet, but two vehicles' odometry is past tick 20 (they got
    theirs): the restart plans tick 20 from the record only if someone still waits there."""
    references = {name: [0, 10] for name in VEHICLES}
    builder = builder_with(references, list(range(21)))
    odometry_until(builder, VEHICLES[:2], range(21, 26))
    tick, states = builder.planner_resume()
    assert tick == 20 and sorted(states) == sorted(VEHICLES)
    everyone_past = builder_with(references, list(range(31)))
    assert everyone_past.planner_resume() == (30, {})  # each vehicle waits at 30, having had 20


def test_the_record_is_quiet_once_no_vehicle_moves():
    builder = builder_with({}, [0, 1])
    assert not builder.wait_until_quiet(quiet=60.0, timeout=0.1)  # not quiet for a minute yet
    assert builder.wait_until_quiet(quiet=0.1, timeout=30.0)


def test_observers_hold_a_tick_once_every_per_tick_topic_of_every_vehicle_is_in():
    builder = RecordBuilder(SCENARIO)
    clock = SCENARIO.clock
    assert builder.answered_ticks() == 0
    for name in VEHICLES:
        for tick in range(5):
            builder.add_odometry(name, clock.stamp_ns(tick), np.zeros(13))
            builder.add_command(name, clock.stamp_ns(tick), np.zeros(4))
            builder.add_state(name, clock.stamp_ns(tick), np.zeros(len(CONTROLLER_STATE_FIELDS)))
    assert builder.answered_ticks() == 5
    # one vehicle's odometry of tick 5 in, the others' not: still 5
    builder.add_odometry(VEHICLES[0], clock.stamp_ns(5), np.zeros(13))
    assert builder.answered_ticks() == 5


def test_a_command_held_back_on_its_way_holds_the_observers_back():
    """The monitor lost a command in transport (a reliable reader then waits for it to be
    resent): controller_state and the next odometry of that tick arriving must not let the
    planner run on, or the writer's history drops the command before it is resent."""
    builder = RecordBuilder(SCENARIO)
    clock = SCENARIO.clock
    for name in VEHICLES:
        for tick in range(20):
            builder.add_odometry(name, clock.stamp_ns(tick), np.zeros(13))
            if not (name == VEHICLES[2] and tick >= 7):
                builder.add_command(name, clock.stamp_ns(tick), np.zeros(4))
            builder.add_state(name, clock.stamp_ns(tick), np.zeros(len(CONTROLLER_STATE_FIELDS)))
    assert builder.answered_ticks() == 7
    for tick in range(7, 20):  # resent
        builder.add_command(VEHICLES[2], clock.stamp_ns(tick), np.zeros(4))
    assert builder.answered_ticks() == 20


def message_values(state, command, row_value=0.5):
    """A controller_state message's values: the row, the measured state, the command."""
    return np.concatenate((np.full(len(CONTROLLER_STATE_FIELDS), row_value), state, command))


def test_controller_state_messages_carry_the_state_and_command_into_the_record():
    builder = RecordBuilder(SCENARIO, held_topics=('controller_state',))
    clock = SCENARIO.clock
    state = initial_state((1.0, 2.0, 3.0))
    assert len(message_values(state, np.zeros(4))) == len(CONTROLLER_STATE_MESSAGE_FIELDS)
    for name in VEHICLES:
        builder.add_state(name, clock.stamp_ns(0), message_values(state, np.array([13.7, 0.1, -0.1, 0.0])))
    record = builder.records[VEHICLES[0]]
    assert np.array_equal(record.state[0], state) and record.time[0] == 0.0
    assert np.array_equal(record.command[0], [13.7, 0.1, -0.1, 0.0])
    assert np.all(record.controller_state[0] == 0.5)
    # the monitor reads no command and no reliable odometry: controller_state alone holds ticks
    assert builder.answered_ticks() == 1
    assert builder.last_odometry(VEHICLES[0])[0] == 0
    # a rejected measurement (NaN state) leaves what odometry may have recorded
    builder.add_odometry(VEHICLES[0], clock.stamp_ns(1), odometry_values(odometry_from_state(state)))
    builder.add_state(VEHICLES[0], clock.stamp_ns(1), message_values(np.full(12, np.nan), np.zeros(4)))
    assert np.array_equal(record.state[1], state)
    # rows of older bags (no state or command) are still read
    assert builder.add_state(VEHICLES[1], clock.stamp_ns(1), np.zeros(len(CONTROLLER_STATE_FIELDS)))
    assert not builder.add_state(VEHICLES[1], clock.stamp_ns(2), np.zeros(7))


def test_a_restarted_dynamics_resumes_from_the_newest_tick_seen_on_odom_or_controller_state():
    builder = RecordBuilder(SCENARIO, held_topics=('controller_state',))
    clock = SCENARIO.clock
    name = VEHICLES[0]
    for tick in range(3):
        state = initial_state((float(tick), 0.0, 1.0))
        builder.add_state(name, clock.stamp_ns(tick), message_values(state, np.zeros(4)))
    builder.add_odometry(name, clock.stamp_ns(1), odometry_values(odometry_from_state(initial_state((1.0, 0, 1)))))
    tick, state = builder.last_odometry(name)  # odometry of tick 2 not seen (best-effort)
    assert tick == 2 and np.allclose(state[:3], [2.0, 0.0, 1.0])
    builder.add_odometry(name, clock.stamp_ns(3), odometry_values(odometry_from_state(initial_state((3.0, 0, 1)))))
    tick, state = builder.last_odometry(name)
    assert tick == 3 and np.allclose(state[:3], [3.0, 0.0, 1.0])


def test_when_each_source_was_last_heard_from():
    import time
    scenario = load_scenario('paper_formation', duration=1.0)
    numbers = odometry_values(odometry_from_state(initial_state((0.0, 0.0, 1.0))))
    lockstep = RecordBuilder(scenario, 'lockstep')
    before = time.monotonic()
    lockstep.add_odometry('uav2', scenario.clock.stamp_ns(3), numbers)  # simulation time: the arrival counts
    assert before <= lockstep.heard_at['uav2'] <= time.monotonic()
    assert 'planner' not in lockstep.heard_at
    realtime = RecordBuilder(scenario, 'realtime')
    sent = time.time() - 2.0  # a message sent 2 s ago, read late: it counts as 2 s old
    realtime.add_odometry('uav2', round(sent * 1e9), numbers)
    assert realtime.heard_at['uav2'] == pytest.approx(time.monotonic() - 2.0, abs=0.25)
    realtime.on_reference('uav2', pose_message(np.array([0.0, 0.0, 1.0, 0.0]), round(time.time() * 1e9)))
    assert realtime.heard_at['planner'] == pytest.approx(time.monotonic(), abs=0.25)
    # an older message read after a newer one does not move the time back
    realtime.add_odometry('uav2', round((sent - 5.0) * 1e9), numbers)
    assert realtime.heard_at['uav2'] == pytest.approx(time.monotonic() - 2.0, abs=0.25)


def test_controller_state_messages_of_both_kinds_are_read():
    """fleet_msgs/ControllerState, and the sensor_msgs/JointState of older bags (values in
    ``position``), give the same record."""
    from sensor_msgs.msg import JointState

    from fleet_common.messages import controller_state_message, stamp_msg
    state = initial_state((1.0, 2.0, 3.0))
    values = message_values(state, np.array([13.7, 0.1, -0.1, 0.0]))
    older = JointState(name=list(CONTROLLER_STATE_MESSAGE_FIELDS), position=values.tolist())
    older.header.stamp = stamp_msg(SCENARIO.clock.stamp_ns(0))
    records = []
    for msg in (controller_state_message(values, SCENARIO.clock.stamp_ns(0), 'uav0/base_link'), older):
        builder = RecordBuilder(SCENARIO, held_topics=('controller_state',))
        builder.on_message(f'/{VEHICLES[0]}/controller_state', msg)
        records.append(builder.records[VEHICLES[0]])
    for record in records:
        assert np.array_equal(record.state[0], state) and np.array_equal(record.command[0], values[-4:])
        assert np.all(record.controller_state[0] == 0.5)


def test_a_realtime_record_starts_at_the_first_reference_on_the_vehicles_grid():
    """Realtime: the vehicles rest until the planner's first reference, which is the
    mission's t = 0; a record from a vehicle's first odometry would count the rest of a
    vehicle that started early as ticks the others missed."""
    scenario = load_scenario('paper_formation', duration=1.0)
    h = scenario.clock.sample_time_ns
    numbers = odometry_values(odometry_from_state(initial_state((0.0, 0.0, 1.0))))
    builder = RecordBuilder(scenario, 'realtime')
    grid = 1_000_000 * h  # on-board vehicles stamp on the wall grid of h
    builder.add_odometry('uav2', grid - 7 * h, numbers)  # resting, before the mission
    assert builder.counts['/uav2/odom'] == 1 and builder.progress['uav2']['odom'] == -1
    builder.on_reference('uav2', pose_message(np.array([0.0, 0.0, 1.0, 0.0]), grid + h // 3))
    for k in range(5):
        builder.add_odometry('uav2', grid + k * h, numbers)
        builder.add_odometry('uav1', grid + (k + 2) * h, numbers)
    record = builder.records
    assert np.flatnonzero(np.isfinite(record['uav2'].time)).tolist() == [0, 1, 2, 3, 4]
    assert np.flatnonzero(np.isfinite(record['uav1'].time)).tolist() == [2, 3, 4, 5, 6]
    assert 0 in builder.references['uav2']


def test_a_stalled_lockstep_names_the_node_it_waits_on_not_the_controllers_waiting_for_the_planner():
    """Per node: at a planner tick the others' controllers wait for their reference, which
    waits for the stopped vehicle's odometry; they are not named, nor is a controller
    that has its reference. Between planner ticks a controller behind its odometry is."""
    builder = RecordBuilder(SCENARIO, held_topics=('controller_state',))
    clock, period = SCENARIO.clock, SCENARIO.clock.planner_period_ticks
    state, numbers = initial_state((1.0, 2.0, 3.0)), odometry_values(odometry_from_state(initial_state((1.0, 2.0, 3.0))))
    stuck, others = VEHICLES[1], [name for name in VEHICLES if name != VEHICLES[1]]
    for name in VEHICLES:  # every tick before the planner tick answered
        for tick in range(period):
            builder.add_odometry(name, clock.stamp_ns(tick), numbers)
            builder.add_state(name, clock.stamp_ns(tick), message_values(state, np.zeros(4)))
    for name in others:  # their odometry of the planner tick is out; the stuck one's is not
        builder.add_odometry(name, clock.stamp_ns(period), numbers)
    assert builder.lagging() == [f'/{stuck}/dynamics']
    builder.add_odometry(stuck, clock.stamp_ns(period), numbers)
    assert builder.lagging() == ['/planner']  # every odometry in, no reference out
    builder.on_reference(others[0], pose_message(np.array([0.0, 0.0, 1.0, 0.0]), clock.stamp_ns(period)))
    assert builder.lagging() == [f'/{others[0]}/controller']  # it has its reference and does not answer
    for name in VEHICLES:
        builder.add_state(name, clock.stamp_ns(period), message_values(state, np.zeros(4)))
        builder.add_odometry(name, clock.stamp_ns(period + 1), numbers)
    assert builder.lagging() == [f'/{name}/controller' for name in VEHICLES]  # between planner ticks


def test_on_board_a_vehicle_behind_the_others_is_named_by_its_process():
    builder = RecordBuilder(SCENARIO, held_topics=('controller_state',), pairs_onboard=True)
    clock = SCENARIO.clock
    state = initial_state((1.0, 2.0, 3.0))
    for name in VEHICLES:  # no odometry is read: progress is the controllers'
        for tick in range(10 if name == VEHICLES[2] else 20):
            builder.add_state(name, clock.stamp_ns(tick), message_values(state, np.zeros(4)))
    assert builder.lagging() == [f'/{VEHICLES[2]}/dynamics,/{VEHICLES[2]}/controller']
    for tick in range(10, 20):
        builder.add_state(VEHICLES[2], clock.stamp_ns(tick), message_values(state, np.zeros(4)))
    assert builder.lagging() == ['/planner']  # all level: waiting for the planner
    assert builder.last_odometry(VEHICLES[2])[0] == 19


def test_states_from_a_publication_log_fill_only_the_ticks_no_message_brought():
    """Realtime, after the run: the controllers' logged states complete the record; a tick
    the monitor received keeps its message (and its latency), and the counts say which is which."""
    builder = RecordBuilder(SCENARIO, 'realtime', held_topics=('controller_state',))
    h = SCENARIO.clock.sample_time_ns
    grid = 1_000_000 * h
    builder.on_reference('uav0', pose_message(np.array([0.0, 0.0, 1.0, 0.0]), grid))
    received, logged = initial_state((0.0, 0.0, 1.0)), initial_state((0.0, 0.0, 2.0))
    for k in (0, 2):
        assert builder.add_state('uav0', grid + k * h, message_values(received, np.zeros(4)), sent_at=10.0 + k)
    for k in range(4):
        filled = builder.add_state('uav0', grid + k * h, message_values(logged, np.ones(4)), logged=True)
        assert filled == (k in (1, 3))
    assert not builder.add_state('uav0', grid + h, message_values(logged, np.ones(4)), logged=True)  # once
    record = builder.records['uav0']
    assert [record.state[k][2] for k in range(4)] == [1.0, 2.0, 1.0, 2.0]
    assert np.isfinite(builder.answered_at[0, :4]).tolist() == [True, False, True, False]
    assert builder.counts['/uav0/controller_state'] == 2 and builder.progress['uav0']['controller_state'] == 3
    for name in VEHICLES[1:]:
        builder.add_state(name, grid + 3 * h, message_values(received, np.zeros(4)))
    meta = builder.build_record(None).meta
    assert meta['states_from_logs'] == {'/uav0/controller_state': 2}
    assert meta['message_counts']['/uav0/controller_state'] == 2
