"""Parameters: descriptors on every node, live changes through the standard services,
scheduled changes that make a distributed run equal the offline one, and their record."""
import json

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter, parameter_value_to_python

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate
from fleet_common.parameter_changes import (
    ChangeSchedule,
    ParameterChange,
    changes_from_log,
    log_line,
    parse_set_option,
)
from fleet_common.validation import ConfigError
from fsmc_controller.config import ControllerConfig, FsmcGains, PdGains
from fsmc_controller.fractional import GrunwaldLetnikovDerivative, OustaloupDerivative, grunwald_letnikov_weights
from fsmc_controller.fsmc import FsmcController
from fsmc_dynamics.model import QuadrotorParams
from helpers import BIN, OutputReader, RosProbe, assert_equals_offline, fleet, metrics

# --- pure: the schedule, the --set option, the log record -------------------------------------


def test_set_option_and_its_errors():
    assert parse_set_option('10:/uav1/controller:fsmc.k_z=3') == ParameterChange(10.0, '/uav1/controller',
                                                                                 'fsmc.k_z', 3.0)
    for bad, message in (('10:/uav1/controller:fsmc.k_z', 'expected T:NODE:NAME=VALUE'),
                         ('x:/uav1/controller:fsmc.k_z=3', 'time and value must be numbers'),
                         ('1:uav1/controller:fsmc.k_z=3', "expected a node's full name"),
                         ('-1:/uav1/controller:fsmc.k_z=3', 'finite time >= 0')):
        with pytest.raises(ConfigError, match=message):
            parse_set_option(bad)


def test_schedule_hands_out_changes_at_their_planner_tick():
    schedule = ChangeSchedule([ParameterChange(0.5, '/p', 'b', 2.0), ParameterChange(0.2, '/p', 'a', 1.0)])
    assert schedule.due(0.1) == []
    assert [c.name for c in schedule.due(0.2)] == ['a']
    assert schedule.due(0.4) == [] and [c.name for c in schedule.due(0.6)] == ['b'] and schedule.due(9.0) == []


def test_log_line_round_trip():
    text = 'noise\n[INFO] [1.0] [controller]: ' + log_line(1.02, '/uav1/controller', 'fsmc.k_z', 2.0, 3.0) + '\n'
    assert changes_from_log(text) == [{'time': 1.02, 'node': '/uav1/controller', 'name': 'fsmc.k_z',
                                       'old': 2.0, 'new': 3.0}]


@pytest.mark.parametrize('change, message', [
    ({'time': 1, 'node': '/uav9/controller', 'name': 'fsmc.k_z', 'value': 3}, 'no such node with live parameters'),
    ({'time': 1, 'node': '/uav1/controller', 'name': 'fsmc.k_z', 'value': -3},
     r'fsmc.k_z = -3.0 refused: k_z: must be > 0 and finite, got -3.0 \(allowed: > 0\)'),
    ({'time': 1, 'node': '/uav1/controller', 'name': 'sample_time', 'value': 0.01},
     'sample_time: not a parameter that can change in flight'),
    ({'time': 1, 'node': '/planner', 'name': 'formation.k_a', 'value': 0}, r'formation.k_a = 0.0 refused'),
    ({'time': 1, 'node': '/planner', 'name': 'sample_time', 'value': 0.01}, 'changes only formation'),
])
def test_a_bad_scheduled_change_refuses_the_scenario(change, message):
    with pytest.raises(ConfigError, match=message):
        load_scenario('paper_formation', overrides={'parameter_changes': [change]})


# --- pure: a controller's gains change in place ---------------------------------------------------


def test_member_gains_set_before_flight_equal_a_controller_built_with_them():
    params, base = QuadrotorParams(), ControllerConfig(sample_time=0.001)
    other = base.with_gains(k_z=3.0, lambda_phi=2.0, rho_theta=0.5, eps=0.01, kp_x=12.0, kd_y=3.0, alpha=0.3)
    batch = FsmcController(params, base, batch=2)
    batch.set_member_gains(1, other.fsmc, other.pd)
    alone = FsmcController(params, other)
    state = np.zeros(12)
    state[2] = 0.3
    for k in range(200):
        commands, _ = batch.step(np.stack([state, state]), np.array([[0.5, -0.2, 1.0, 0.1]] * 2))
        command, _ = alone.step(state, np.array([0.5, -0.2, 1.0, 0.1]))
        assert np.array_equal(commands[1], command), k
    assert not np.array_equal(commands[0], commands[1])


def test_grunwald_letnikov_alpha_change_keeps_the_history():
    h, samples = 0.01, np.sin(np.arange(30) * 0.3)
    operator = GrunwaldLetnikovDerivative(0.5, h, channels=1, memory=None)
    for value in samples[:-1]:
        operator.step(np.array([value]))
    operator.set_alpha(slice(0, 1), 0.3)
    out = operator.step(np.array([samples[-1]]))[0]
    weights = grunwald_letnikov_weights(0.3, samples.size)[0]
    assert out == pytest.approx(h ** -0.3 * np.dot(weights, samples[::-1]), rel=1e-12)


def test_oustaloup_alpha_change_restarts_its_states():
    changed = OustaloupDerivative(0.5, 0.001, channels=2)
    for _ in range(50):
        changed.step(np.array([1.0, 2.0]))
    changed.set_alpha(slice(1, 2), 0.3)
    fresh = OustaloupDerivative(0.3, 0.001)
    for _ in range(20):
        assert changed.step(np.array([1.0, 2.0]))[1] == fresh.step(np.array([2.0]))[0]
    assert np.all(changed.state[0] != 0.0)  # the other channel kept its memory


def test_invalid_alpha_is_refused_and_nothing_changes():
    operator = OustaloupDerivative(0.5, 0.001)
    with pytest.raises(ConfigError, match='alpha'):
        operator.set_alpha(slice(0, 1), 1.2)
    assert operator.alpha[0] == 0.5


def test_offline_schedule_applies_at_the_first_planner_tick_at_or_after_its_time():
    scenario = load_scenario('paper_formation', duration=2.0).with_parameter_changes(
        [parse_set_option('1.01:/uav1/controller:fsmc.k_z=3'), parse_set_option('0.5:/planner:formation.k_a=2')])
    record = simulate(scenario)
    assert record.meta['parameter_changes'] == [
        {'time': 0.5, 'node': '/planner', 'name': 'formation.k_a', 'old': 4.0, 'new': 2.0},
        {'time': 1.02, 'node': '/uav1/controller', 'name': 'fsmc.k_z', 'old': 2.0, 'new': 3.0}]
    plain = simulate(load_scenario('paper_formation', duration=2.0))
    changed_from = {name: np.flatnonzero(np.any(record.vehicles[name].state != plain.vehicles[name].state, axis=1))
                    for name in ('uav0', 'uav1')}
    assert changed_from['uav0'].size == 0  # the leader's mission does not read the field
    assert record.vehicles['uav1'].time[changed_from['uav1'][0]] > 0.5  # the field moved uav1's reference


# --- the nodes: descriptors, live sets, refusals --------------------------------------------------


READ_ONLY_TRIES = {'sample_time': 0.01, 'planner_period': 0.04, 'model.mass': 2.0}


def _call(probe, future, timeout=20.0):
    assert probe.spin_until(future.done, timeout), 'no answer from the parameter service'
    return future.result()


@pytest.mark.parametrize('executable, node, live, value, read_only', [
    ('controller_node', '/uav7/controller', 'fsmc.k_z', 3.0, 'sample_time'),
    ('planner_node', '/planner', 'formation.k_a', 2.0, 'planner_period'),
    ('dynamics_node', '/uav7/dynamics', None, None, 'model.mass'),
])
def test_node_parameters_are_described_live_ones_set_bad_ones_refused(executable, node, live, value, read_only,
                                                                       ros_env, processes):
    from rclpy.parameter_client import AsyncParameterClient
    args = [str(BIN / executable), '--ros-args']
    if executable != 'planner_node':
        args += ['-r', '__ns:=/uav7']
    else:
        args += ['-p', 'vehicles:=[uav0, uav1, uav2]']
    node_process = processes.start(args, ros_env)
    probe = RosProbe(ros_env)

    def value_of(name):
        return parameter_value_to_python(_call(probe, client.get_parameters([name])).values[0])
    try:
        client = AsyncParameterClient(probe.node, node)
        assert client.wait_for_services(30.0)
        names = _call(probe, client.list_parameters()).result.names
        described = _call(probe, client.describe_parameters(names)).descriptors
        ours = [d for d in described if d.name not in ('use_sim_time', 'start_type_description_service')]
        assert ours and all(d.description for d in ours), [d.name for d in ours if not d.description]
        by_name = {d.name: d for d in described}
        assert by_name[read_only].read_only
        before = value_of(read_only)
        refused = _call(probe, client.set_parameters([Parameter(read_only, value=READ_ONLY_TRIES[read_only])]))
        assert not refused.results[0].successful and 'read-only' in refused.results[0].reason
        assert value_of(read_only) == before != READ_ONLY_TRIES[read_only]  # read back: unchanged
        if live is None:
            assert all(d.read_only for d in ours)
            assert node_process.poll() is None, 'the node died after a refused set'
            return
        assert not by_name[live].read_only and by_name[live].floating_point_range[0].from_value == 0.0
        initial = value_of(live)
        bad = _call(probe, client.set_parameters([Parameter(live, value=0.0)])).results[0]
        assert not bad.successful and f'{live} = 0.0 refused' in bad.reason and 'allowed: > 0' in bad.reason
        below = _call(probe, client.set_parameters([Parameter(live, value=-1.0)])).results[0]
        assert not below.successful and 'out of range' in below.reason and 'Min: 0.0' in below.reason
        assert value_of(live) == initial != value  # both refusals changed nothing
        assert node_process.poll() is None, 'the node died after a refused set'
        good = _call(probe, client.set_parameters([Parameter(live, value=value)])).results[0]
        assert good.successful, good.reason
        assert value_of(live) == value  # and it still answers
    finally:
        probe.close()


def test_scheduled_changes_in_a_distributed_run_equal_offline(tmp_path, ros_env, processes):
    sets = ['1:/uav1/controller:fsmc.k_z=3', '1.5:/uav2/controller:fsmc.alpha=0.3', '2:/planner:formation.k_a=2']
    code, out = fleet(['run', 'paper_formation', '--duration', '3', '--out', tmp_path, '--quiet', '--processes', 'single', '--record',
                       *[item for text in sets for item in ('--set', text)]], ros_env, processes)
    assert code == 0, out
    scenario = load_scenario('paper_formation', duration=3.0).with_parameter_changes(
        [parse_set_option(text) for text in sets])
    assert_equals_offline(tmp_path, scenario, tolerance=0.0)
    offline = simulate(scenario).meta['parameter_changes']
    assert metrics(tmp_path)['parameter_changes'] == offline
    assert (tmp_path / 'figures' / 'leader_distance.png').exists()
    # the bag has them on /parameter_events and /diagnostics: `fleet report` finds the same
    from rosbags.rosbag2 import Reader

    from fleet_bringup.record.bag_recorder import TYPESTORE
    with Reader(tmp_path / 'bag') as reader:
        events = [c for c in reader.connections if c.topic == '/parameter_events']
        changed = [(TYPESTORE.deserialize_cdr(raw, c.msgtype)) for c, _, raw in reader.messages(connections=events)]
    names = {(e.node, p.name) for e in changed for p in e.changed_parameters}
    assert {('/uav1/controller', 'fsmc.k_z'), ('/uav2/controller', 'fsmc.alpha'), ('/planner', 'formation.k_a')} <= names
    code, out = fleet(['report', tmp_path / 'bag', '--out', tmp_path / 'again'], ros_env, processes)
    assert code == 0, out
    assert metrics(tmp_path / 'again')['parameter_changes'] == offline


def test_a_live_change_is_applied_at_a_planner_tick_recorded_and_replayable(tmp_path, ros_env, processes):
    """`ros2 param set` on a flying lockstep run: the change is on /parameter_events, in the
    node's log and metrics.json at a planner tick, and the offline run with that change
    scheduled at that tick is the distributed run, bit for bit."""
    from rclpy.parameter_client import AsyncParameterClient
    # 30 s of flight (5-30 s of wall time composed): the probe must find the node's
    # services while it flies, and a short flight can end first on a fast host
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '30',
                                        '--out', str(tmp_path), '--quiet', '--processes', 'single', '--no-figures',
                                        '--domain-id', ros_env['ROS_DOMAIN_ID']],
                                       ros_env))
    probe = RosProbe(ros_env)
    try:
        events = probe.listen(ParameterEvent, '/parameter_events')
        run.wait_until_flying(120)
        client = AsyncParameterClient(probe.node, '/uav1/controller')
        assert client.wait_for_services(30.0)
        result = _call(probe, client.set_parameters([Parameter('fsmc.k_z', value=3.0)])).results[0]
        assert result.successful, result.reason
        assert probe.spin_until(lambda: any(e.node == '/uav1/controller' and any(
            p.name == 'fsmc.k_z' and p.value.double_value == 3.0 for p in e.changed_parameters) for e in events), 10)
    finally:
        probe.close()
    code, output = run.finish(timeout=300)
    assert code == 0, output
    changes = metrics(tmp_path)['parameter_changes']
    assert [(c['node'], c['name'], c['old'], c['new']) for c in changes] == [('/uav1/controller', 'fsmc.k_z', 2.0, 3.0)]
    t = changes[0]['time']
    scenario = load_scenario('paper_formation', duration=30.0)
    period = scenario.clock.planner_period_ticks * scenario.sample_time
    assert 0.0 < t < 30.0 and abs(t / period - round(t / period)) < 1e-9  # a planner tick
    replay = scenario.with_parameter_changes([ParameterChange(t, '/uav1/controller', 'fsmc.k_z', 3.0)])
    assert_equals_offline(tmp_path, replay, tolerance=0.0)
    distributed = RunRecord.load(tmp_path / 'trajectory.npz')
    plain = simulate(scenario)
    assert not np.array_equal(distributed.vehicles['uav1'].state, plain.vehicles['uav1'].state)
    assert json.loads((tmp_path / 'metrics.json').read_text())['run']['failure'] is None


def test_gains_of_the_pure_parameter_tables_match_the_dataclasses():
    from formation_planner.potential_field import FORMATION_DESCRIPTIONS, LIVE_FORMATION_RANGES, FormationParams
    from fsmc_controller.config import LIVE_PARAMETERS, PARAMETER_DESCRIPTIONS, PARAMETER_RANGES
    gains = {f'fsmc.{name}' for name in FsmcGains.__dataclass_fields__} | {
        f'pd.{name}' for name in PdGains.__dataclass_fields__}
    assert set(LIVE_PARAMETERS) == gains == set(PARAMETER_RANGES) == set(PARAMETER_DESCRIPTIONS)
    assert set(LIVE_FORMATION_RANGES) < set(FormationParams.__dataclass_fields__) == set(FORMATION_DESCRIPTIONS)
