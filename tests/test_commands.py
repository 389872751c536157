"""formation_planner.commands and FleetPlanner's command path: a mission and live requests
as the same commands, applied at planner ticks, refused by name."""
import math

import numpy as np
import pytest

from fleet_bringup.scenario import load_scenario
from fleet_common.validation import ConfigError
from formation_planner.commands import LIVE_GOAL_SPEED, Command, FlightVolume, Segment, replayable
from formation_planner.fleet_planner import FleetPlanner
from formation_planner.potential_field import FormationParams

GROUND = np.array([1.0, 2.0, 0.0, 0.0])


def leader_only(commands=(), volume=None) -> FleetPlanner:
    return FleetPlanner(None, 'uav0', [], None, 0.02, commands, volume)


def fly(planner: FleetPlanner, t: float, poses=None) -> dict:
    return planner.update(t, poses or {'uav0': GROUND}, tick=round(t / 0.002))


@pytest.mark.parametrize('name', ['paper_formation', 'paper_single'])
def test_a_mission_as_commands_gives_the_missions_references(name):
    """One path: the waypoints (and sines) become a take-off and go-tos, whose references
    at every planner tick equal the mission's own."""
    scenario = load_scenario(name)
    planner = FleetPlanner(scenario.mission, scenario.leader.name, [], None, 0.02)
    for t in np.arange(0.0, scenario.duration, 0.02):
        reference = planner.update(float(t), {scenario.leader.name: GROUND})[scenario.leader.name]
        assert np.array_equal(reference, scenario.mission.reference(float(t))), t
    kinds = [entry['request']['kind'] for entry in planner.fleet.applied]
    assert kinds == ['takeoff'] + ['go_to'] * len(scenario.mission.waypoints)


def test_without_a_mission_the_leader_waits_where_it_stands_for_a_takeoff():
    planner = leader_only()
    assert np.array_equal(fly(planner, 0.0)['uav0'], GROUND) and planner.fleet.phase == 'ground'
    planner.command(Command('takeoff', height=2.0, duration=1.0, source='service'))
    assert np.array_equal(fly(planner, 0.02)['uav0'], GROUND)  # the ramp starts at its tick
    assert fly(planner, 0.52)['uav0'][2] == pytest.approx(1.0)
    assert np.array_equal(fly(planner, 1.04)['uav0'], [1.0, 2.0, 2.0, 0.0])
    assert planner.fleet.applied[0] == {'tick': 10, 'time': 0.02, 'source': 'service',
                                        'request': {'kind': 'takeoff', 'height': 2.0, 'duration': 1.0, 'yaw': 0.0,
                                                    'speed': 0.0}}


def test_a_scenario_without_a_mission_rests_on_the_ground_until_its_takeoff():
    """The whole fleet, offline: nothing moves before the take-off; then the leader
    rises and the followers take up the formation around it; the holds lie between the
    go-tos."""
    from fleet_bringup.analysis.metrics import run_metrics
    from fleet_bringup.sim.offline import simulate
    scenario = load_scenario('paper_formation', duration=12.0, overrides={'mission': None, 'commands': [
        {'kind': 'takeoff', 'time': 1.0, 'height': 2.0, 'duration': 1.0, 'source': 'service'},
        {'kind': 'go_to', 'time': 6.0, 'position': [0.0, 0.0, 2.0], 'source': 'action'}]})
    assert scenario.mission is None and scenario.step_times() == [6.0]
    record = simulate(scenario)
    before = record.leader.time < 1.0
    for name, vehicle in record.vehicles.items():
        start = np.array(scenario.vehicle(name).initial_position)
        assert np.max(np.abs(vehicle.state[before, :3] - start)) < 1e-9, name  # at rest where it stands
    assert record.vehicles['uav0'].state[-1, :3] == pytest.approx([0.0, 0.0, 2.0], abs=0.05)
    found = run_metrics(record, scenario)
    assert [h['start'] for h in found['holds']] == [0.0, 6.0]
    assert found['max_final_leader_distance_error'] < 0.05  # in formation around the commanded goal


def test_go_to_by_speed_and_a_land_to_rest():
    planner = leader_only()
    fly(planner, 0.0)
    planner.command(Command('takeoff', height=2.0, source='service'))
    fly(planner, 0.02)
    planner.command(Command('go_to', position=(4.0, 6.0, 2.0), yaw=0.5, speed=2.5, source='action'))
    fly(planner, 0.04)  # 5 m at 2.5 m/s: 2 s
    assert np.allclose(fly(planner, 1.04)['uav0'], [2.5, 4.0, 2.0, 0.25])
    assert np.array_equal(fly(planner, 2.04)['uav0'], [4.0, 6.0, 2.0, 0.5])
    planner.command(Command('land', source='service'))  # no duration: 0.5 m/s, 4 s from 2 m
    fly(planner, 2.06)
    with pytest.raises(ConfigError, match='land: the fleet is landing'):
        planner.command(Command('land', source='service'))
    with pytest.raises(ConfigError, match='go_to: the fleet is landing'):
        planner.command(Command('go_to', position=(0.0, 0.0, 1.0), source='action'))
    assert np.array_equal(fly(planner, 6.06)['uav0'], [4.0, 6.0, 0.0, 0.5]) and planner.fleet.phase == 'landed'


@pytest.mark.parametrize('command, message', [
    (Command('go_to', position=(1.0, 1.0, 2.0), source='action'), 'go_to: the fleet is on the ground; take off first'),
    (Command('land', source='service'), 'land: the fleet is on the ground'),
    (Command('takeoff', vehicle='uav9', height=1.0, source='service'), "takeoff.vehicle: 'uav9' is not a vehicle"),
])
def test_a_request_the_fleet_cannot_take_is_refused_and_nothing_is_queued(command, message):
    planner = leader_only()
    fly(planner, 0.0)
    with pytest.raises(ConfigError, match=message):
        planner.command(command)
    assert planner.live == [] and np.array_equal(fly(planner, 0.02)['uav0'], GROUND)


@pytest.mark.parametrize('values, message', [
    ({'kind': 'go_to', 'position': (math.nan, 0.0, 1.0)}, r'command go_to.position.x: expected a finite number, got nan'),
    ({'kind': 'takeoff', 'height': -1.0}, r'command takeoff.height: must be > 0 m, got -1.0'),
    ({'kind': 'go_to', 'position': (0.0, 0.0, 1.0), 'duration': -2.0}, r'command go_to.duration: must be >= 0'),
    ({'kind': 'hover'}, r"command.kind: expected one of \['takeoff', 'land', 'go_to'\], got 'hover'"),
])
def test_a_malformed_request_is_refused_naming_the_field_and_the_value(values, message):
    with pytest.raises(ConfigError, match=message):
        Command(source='service', **values)


def test_a_goal_outside_the_flight_volume_is_refused():
    planner = leader_only(volume=FlightVolume((-5.0, -5.0, 0.0), (5.0, 5.0, 4.0)))
    fly(planner, 0.0)
    planner.command(Command('takeoff', height=2.0, source='service'))
    fly(planner, 0.02)
    with pytest.raises(ConfigError, match=r'go_to.position.z: 9.0 is outside the flight volume \[0.0, 4.0\]'):
        planner.command(Command('go_to', position=(0.0, 0.0, 9.0), source='action'))


def test_a_follower_lands_alone_out_of_the_formation_and_takes_off_into_it_again():
    params = FormationParams.from_counts(2, radius=1.5)
    planner = FleetPlanner(None, 'uav0', ['uav1', 'uav2'], params, 0.02)
    poses = {'uav0': np.zeros(4), 'uav1': np.array([1.5, 0.0, 0.0, 0.0]), 'uav2': np.array([-1.5, 0.0, 0.0, 0.0])}
    planner.update(0.0, poses)
    planner.command(Command('takeoff', height=2.0, source='service'))
    planner.update(0.02, poses)
    planner.command(Command('land', vehicle='uav2', duration=1.0, source='service'))
    landing_from = planner.update(0.04, poses)['uav2']
    assert planner.fleet.follower_phase == {'uav1': 'flying', 'uav2': 'landing'}
    assert np.array_equal(planner.update(1.06, poses)['uav2'], [*landing_from[:2], 0.0, landing_from[3]])
    assert planner.fleet.follower_phase['uav2'] == 'landed'
    planner.command(Command('takeoff', vehicle='uav2', height=2.0, source='service'))
    rejoined = planner.update(1.08, poses)['uav2']  # its point starts again where it stands
    assert planner.fleet.follower_phase['uav2'] == 'flying'
    assert np.linalg.norm(rejoined[:3] - poses['uav2'][:3]) < 0.1


def test_the_follower_set_lands_the_ones_left_out_and_reshapes_the_polygon_for_its_n():
    params = FormationParams.from_counts(3, radius=1.5)
    planner = FleetPlanner(None, 'uav0', ['uav1', 'uav2', 'uav3'], params, 0.02)
    poses = {'uav0': np.array([0.0, 0.0, 2.0, 0.0]), **{f'uav{i}': np.array([1.5 * math.cos(a), 1.5 * math.sin(a), 2.0, 0.0])
                                    for i, a in zip((1, 2, 3), (0.0, 2.1, 4.2))}}
    planner.update(0.0, poses)
    with pytest.raises(ConfigError, match='formation.followers: the fleet is on the ground'):
        planner.set_members(['uav1'])
    planner.command(Command('takeoff', height=2.0, source='service'))
    planner.update(0.02, poses)
    assert planner.members() == ['uav1', 'uav2', 'uav3']
    for bad, message in ((['uav1', 'uav9'], r"\['uav9'\] are not followers"), (['uav1', 'uav1'], 'at most once')):
        with pytest.raises(ConfigError, match=message):
            planner.set_members(bad)
    assert planner.live == []  # nothing queued by a refusal
    planner.set_members(['uav1', 'uav2'])
    planner.update(0.04, poses)
    assert planner.fleet.follower_phase['uav3'] == 'landing' and planner.members() == ['uav1', 'uav2']
    assert planner.formation.params.spacing == pytest.approx(3.0)  # Eq. 47, n = 2: d = 2 R
    assert planner.fleet.applied[-1]['source'] == 'parameter' and planner.fleet.applied[-1]['request']['kind'] == 'land'
    planner.update(8.0, poses)  # landed
    planner.set_members(['uav1', 'uav2', 'uav3'])
    planner.update(8.02, poses)
    assert planner.members() == ['uav1', 'uav2', 'uav3']
    assert planner.formation.params.spacing == pytest.approx(1.5 * math.sqrt(3.0))  # n = 3 again


def test_a_segment_ends_exactly_on_its_goal():
    segment = Segment(1.0, np.array([0.0, 0.0, 0.0, 0.0]), np.array([0.1, 0.2, 0.3, 0.0]), 0.3)
    assert segment.at(0.5).tolist() == [0.0, 0.0, 0.0, 0.0] and segment.at(1.3).tolist() == [0.1, 0.2, 0.3, 0.0]


def test_replayed_commands_give_the_same_references():
    planner = leader_only()
    fly(planner, 0.0)
    planner.command(Command('takeoff', height=2.0, duration=0.5, source='service'))
    live = [fly(planner, t)['uav0'] for t in np.arange(0.02, 1.0, 0.02)]
    planner.command(Command('go_to', position=(3.0, 1.0, 2.5), duration=0.7, source='action'))
    live += [fly(planner, t)['uav0'] for t in np.arange(1.0, 2.0, 0.02)]
    replay = leader_only([Command.from_dict(entry) for entry in replayable(planner.fleet.applied)])
    fly(replay, 0.0)
    again = [fly(replay, t)['uav0'] for t in [*np.arange(0.02, 1.0, 0.02), *np.arange(1.0, 2.0, 0.02)]]
    assert all(np.array_equal(a, b) for a, b in zip(live, again))


def test_a_restarted_planner_catches_up_on_the_mission_without_logging_it_again():
    """Restarted at tick 20 000 (t = 40 s) with no reference in force yet: the mission's
    commands up to then are applied (not counted as new) and the leader is where the
    mission has it."""
    scenario = load_scenario('paper_formation')
    planner = FleetPlanner(scenario.mission, 'uav0', [], None, 0.02)
    planner.catch_up(40.0, 20000)
    assert planner.caught_up == len(planner.fleet.applied) == 4  # the take-off and three steps
    reference = planner.update(40.0, {'uav0': GROUND}, tick=20000)['uav0']
    assert np.array_equal(reference, scenario.mission.reference(40.0))
    assert len(planner.fleet.applied) == 4


def test_a_restarted_planner_takes_up_the_live_commands_of_its_predecessor_at_their_ticks():
    """The live commands as the predecessor logged them (supervision.resume_arguments):
    caught up at their own times, the restarted planner's leader goes on as if nothing
    had happened, in the middle of a go-to by speed."""
    first = leader_only()
    fly(first, 0.0)
    first.command(Command('takeoff', height=2.0, duration=2.0, source='service'))
    fly(first, 1.0)
    first.command(Command('go_to', position=(5.0, 2.0, 2.0), speed=1.0, source='action'))
    for t in np.arange(3.02, 6.0, 0.02):
        last = fly(first, float(t))
    logged = [Command.from_dict({**e['request'], 'time': e['time'], 'source': e['source']}) for e in first.fleet.applied]
    second = leader_only(commands=logged)
    second.resume(last, held={'uav0': GROUND})
    second.catch_up(6.0, 3000)
    assert second.caught_up == 2 and second.fleet.phase == 'flying'
    for t in (6.0, 6.5, 8.0, 9.0):
        assert np.array_equal(fly(second, t)['uav0'], fly(first, t)['uav0']), t



def test_a_live_go_to_takes_the_fleet_over_from_the_mission_and_replays_so():
    """/goal_pose in the middle of the paper mission: the leader goes to the goal and stays
    there (the mission's next waypoints, at 20 s and on, are dropped), and the replay of
    the applied commands gives the same references."""
    scenario = load_scenario('paper_formation')
    live = FleetPlanner(scenario.mission, 'uav0', [], None, 0.02)
    times = np.arange(2000) * 0.02  # the planner's tick times, as the replay has them
    references = [live.update(float(t), {'uav0': GROUND})['uav0'] for t in times[:500]]
    live.command(Command('go_to', position=(0.5, 0.5, 3.0), source='goal_pose'))
    references += [live.update(float(t), {'uav0': GROUND})['uav0'] for t in times[500:]]
    assert np.array_equal(references[-1], [0.5, 0.5, 3.0, 0.0])  # not the mission's waypoint of 20 s
    assert [(e['source'], e['request']['kind']) for e in live.fleet.applied] == [
        ('mission', 'takeoff'), ('mission', 'go_to'), ('goal_pose', 'go_to')]
    assert live.scheduled == [] and live.plan_ended == (10.0, 'goal_pose', len(scenario.mission.waypoints) - 1)
    replay = FleetPlanner(scenario.mission, 'uav0', [], None, 0.02,
                          [Command.from_dict(entry) for entry in replayable(live.fleet.applied)])
    again = [replay.update(float(t), {'uav0': GROUND})['uav0'] for t in times]
    assert all(np.array_equal(a, b) for a, b in zip(references, again))


def test_a_goal_just_before_a_mission_step_no_longer_flips_the_leader():
    """A /goal_pose back (to 0.5, 0.5) 0.32 s before the mission's step to (2, 2):
    followed by that step against its motion, the leader rolled past 70 degrees and fell.
    The goal ends the mission, and the fleet holds at the goal (offline)."""
    from fleet_bringup.sim.offline import simulate
    goal = {'kind': 'go_to', 'position': [0.5, 0.5, 3.0], 'time': 19.68, 'source': 'goal_pose'}
    scenario = load_scenario('paper_formation', 30.0, overrides={'commands': [goal]})
    record = simulate(scenario)
    leader = record.vehicles['uav0'].state
    assert np.max(np.abs(leader[:, 3:5])) < math.radians(30)  # roll and pitch
    assert np.allclose(leader[-1, :3], [0.5, 0.5, 3.0], atol=0.01)
    assert not any(np.any(~np.isfinite(v.state)) for v in record.vehicles.values())


def test_two_quick_live_goals_in_opposite_directions_move_at_the_live_speed_and_do_not_flip_the_leader():
    """Two /goal_pose clicks 0.32 s apart, 4 m either way: as steps they flipped the
    leader; with neither duration nor speed a live goal moves at LIVE_GOAL_SPEED (offline)."""
    from fleet_bringup.sim.offline import simulate
    goals = [{'kind': 'go_to', 'position': [4.0, 2.0, 3.0], 'time': 30.0, 'source': 'goal_pose'},
             {'kind': 'go_to', 'position': [-2.0, 2.0, 3.0], 'time': 30.32, 'source': 'goal_pose'}]
    scenario = load_scenario('paper_formation', 45.0, overrides={'commands': goals})
    record = simulate(scenario)
    leader = record.vehicles['uav0']
    after = leader.time >= 30.0  # (the mission's step at 20 s tilts it to 57 degrees)
    assert np.max(np.abs(leader.state[after, 3:5])) < math.radians(15)  # roll and pitch
    assert np.allclose(leader.state[-1, :3], [-2.0, 2.0, 3.0], atol=0.01)
    # the reference moves at 1 m/s from where the first goal had taken it
    at = np.searchsorted(leader.time, [31.0, 32.0, 33.0])
    travelled = np.linalg.norm(np.diff(leader.reference[at, :3], axis=0), axis=1)
    assert travelled == pytest.approx([LIVE_GOAL_SPEED] * 2, rel=1e-9)
