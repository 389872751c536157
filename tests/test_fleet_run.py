"""End-to-end: `fleet run` starts real node processes on an isolated domain."""
import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Odometry

from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.offline import simulate
from fleet_common.qos import REALTIME_QOS
from helpers import (
    BIN,
    RosProbe,
    assert_equals_offline,
    fleet,
    leader_alone,
    metrics,
    published_counts,
    wait_until,
)
from run_files import assert_all_reaped, run_pids, write_variant


@pytest.mark.parametrize('cpu_idle, duration', [('sleep', 4.0), ('spin', 2.0)])
def test_lockstep_run_equals_offline_simulation(cpu_idle, duration, tmp_path, ros_env, processes):
    figures = cpu_idle == 'sleep'  # the other run without them (--no-figures)
    code, out = fleet(['run', 'paper_formation', '--duration', str(duration), '--out', tmp_path, '--quiet',
                       '--cpu-idle', cpu_idle, *([] if figures else ['--no-figures'])], ros_env, processes)
    assert code == 0, out
    assert 'ROS_DOMAIN_ID=' in out
    assert_all_reaped(tmp_path)
    assert_equals_offline(tmp_path, load_scenario('paper_formation', duration=duration))
    result = metrics(tmp_path)
    for key in ('max_final_leader_distance_error', 'max_final_pair_distance_error', 'holds',
                'min_pair_distance', 'iae', 'wall_time_s', 'realtime_factor'):
        assert key in result
    assert result['run']['failure'] is None
    assert result['run']['cpu_idle'] == cpu_idle
    if cpu_idle == 'spin':  # one spinner per CPU, reaped (above); the results as offline (above)
        assert len(json.loads((tmp_path / 'idle_spin_pids.json').read_text())) == len(os.sched_getaffinity(0))
        assert result['run']['idle_spin_cpu_s_run'] > 0
    else:
        assert not (tmp_path / 'idle_spin_pids.json').exists()
    if figures:
        assert (tmp_path / 'figures' / 'formation_paths.png').exists()
        assert (tmp_path / 'figures' / 'leader_distance.png').exists()
    else:
        assert (tmp_path / 'trajectory.npz').exists() and not (tmp_path / 'figures').exists()


@pytest.mark.parametrize('layout', ['per-vehicle', 'single'])
def test_process_layouts_give_identical_results(layout, tmp_path, ros_env, processes):
    # idle CPUs left to sleep (the default); the results do not depend on it
    code, out = fleet(['run', 'paper_formation', '--duration', '1', '--out', tmp_path, '--quiet', '--no-figures',
                       '--processes', layout], ros_env, processes)
    assert code == 0, out
    assert_all_reaped(tmp_path)
    assert_equals_offline(tmp_path, load_scenario('paper_formation', duration=1.0), tolerance=0.0)
    assert metrics(tmp_path)['run']['cpu_idle'] == 'sleep'
    assert not (tmp_path / 'idle_spin_pids.json').exists()


def test_six_followers(tmp_path, ros_env, processes):
    code, out = fleet(['run', 'formation_6', '--duration', '1', '--out', tmp_path, '--quiet', '--no-figures',
                       '--processes', 'per-vehicle', '--cpu-idle', 'spin'], ros_env, processes)
    assert code == 0, out
    assert metrics(tmp_path)['run']['cpu_idle'] == 'spin'
    assert_all_reaped(tmp_path)
    assert len(metrics(tmp_path)['followers']) == 6
    assert_equals_offline(tmp_path, load_scenario('formation_6', duration=1.0))


def test_neighbour_outside_sensing_range_is_ignored(tmp_path, ros_env, processes):
    # followers 1 m apart start well inside d = 2.6 m: with D = 0.5 m they do not repel. The
    # field acts on the measured poses here (the vehicles stay > 0.5 m apart for 2 s);
    # on the reference points they would flow within D in 0.2 s.
    measured = {'formation.reference': 'second_order', 'formation.field_at': 'measured',
                'formation.leader_feedforward': False, 'formation.tracking_integral': 0.0,
                'formation.k_a': 2.0, 'formation.k_r': 4.0, 'formation.measured_repulsion': 0.0}
    small_range = write_variant(tmp_path, 'paper_formation', {**measured, 'formation.sensing_range': 0.5})
    no_repulsion = write_variant(tmp_path, 'paper_formation', {**measured, 'formation.k_r': 0.0}, 'no_repulsion')
    sensing = write_variant(tmp_path, 'paper_formation', measured, 'sensing')
    code, out = fleet(['run', small_range, '--duration', '2', '--out', tmp_path / 'run', '--quiet', '--no-figures',
                       '--processes', 'single'], ros_env, processes)
    assert code == 0, out
    scenario = load_scenario(small_range, duration=2.0)
    assert_equals_offline(tmp_path / 'run', scenario)
    distributed = RunRecord.load(tmp_path / 'run' / 'trajectory.npz')
    ignored = simulate(load_scenario(no_repulsion, duration=2.0))
    sensed = simulate(load_scenario(sensing, duration=2.0))
    for name in ('uav1', 'uav2'):
        assert np.array_equal(distributed.vehicles[name].state, ignored.vehicles[name].state)
        assert not np.array_equal(distributed.vehicles[name].state, sensed.vehicles[name].state)


def test_rotor_envelope_in_the_dynamics_nodes_equals_offline(tmp_path, ros_env, processes):
    # the take-off thrust step already leaves the rotor envelope (t = 2 ms), so the runs differ;
    # 0.6 s: with the rotors' authority uav3 falls from t = 0.84 s (docs/formation-control.md)
    rotors = write_variant(tmp_path, 'paper_formation', {'vehicle_model.input_saturation': 'rotors'}, 'rotors')
    code, out = fleet(['run', rotors, '--duration', '0.6', '--out', tmp_path / 'run', '--quiet', '--no-figures',
                       '--processes', 'single'], ros_env, processes)
    assert code == 0, out
    scenario = load_scenario(rotors, duration=0.6)
    assert_equals_offline(tmp_path / 'run', scenario)
    wrench = simulate(load_scenario('paper_formation', duration=0.6))
    distributed = RunRecord.load(tmp_path / 'run' / 'trajectory.npz')
    assert not np.array_equal(distributed.vehicles['uav1'].state, wrench.vehicles['uav1'].state)


def test_tuned_formation_params_fly_in_the_distributed_run(tmp_path, ros_env, processes):
    import fleet_bringup
    params = Path(fleet_bringup.__file__).parent / 'params' / 'paper_formation_field_ga_20x10.yaml'
    code, out = fleet(['run', 'paper_formation', '--params', params, '--duration', '2', '--out', tmp_path / 'run',
                       '--quiet', '--no-figures', '--processes', 'single'], ros_env, processes)
    assert code == 0, out
    tuned = load_scenario('paper_formation', duration=2.0, params_file=params)
    assert tuned.formation.k_a == yaml.safe_load(params.read_text())['formation']['k_a']
    assert_equals_offline(tmp_path / 'run', tuned)
    hand = simulate(load_scenario('paper_formation', duration=2.0))
    distributed = RunRecord.load(tmp_path / 'run' / 'trajectory.npz')
    assert not np.array_equal(distributed.vehicles['uav1'].state, hand.vehicles['uav1'].state)


def test_leader_only_fleet_flies_its_mission(tmp_path, ros_env, processes):
    spec = {'name': 'leader_only', 'duration': 5.0, 'sample_time': 0.001, 'planner_period': 0.02,
            'vehicles': [{'name': 'solo', 'role': 'leader', 'initial_position': [0, 0, 0]}],
            'mission': {'waypoints': [{'time': 0, 'position': [0, 0, 0]}, {'time': 0.5, 'position': [0.5, -0.5, 1]}]}}
    path = tmp_path / 'leader_only.yaml'
    path.write_text(yaml.safe_dump(spec))
    code, out = fleet(['run', path, '--out', tmp_path / 'run', '--quiet', '--processes', 'single', '--no-figures'], ros_env, processes)
    assert code == 0, out
    record = RunRecord.load(tmp_path / 'run' / 'trajectory.npz')
    final = record.vehicles['solo'].state[-1, 0:3]
    assert np.allclose(final, [0.5, -0.5, 1.0], atol=0.03), final
    result = metrics(tmp_path / 'run')
    assert result['rise_time_z'] is not None and 'followers' not in result


def realtime_run_with_a_stop(path, out, args, stopped, seconds, ros_env, processes) -> tuple[int, str, tuple]:
    """A realtime `fleet run` of ``path`` whose process ``stopped`` (as the run names it,
    or 'fleet run' itself) is stopped (SIGSTOP) for ``seconds`` once the leader has climbed
    past 1 m; returns the exit code, the output and the stop's (start, end) wall-clock time
    (``time.time()``, as the nodes' log lines are stamped)."""
    process = processes.start([str(BIN / 'fleet'), 'run', str(path), '--mode', 'realtime', *args, '--out', str(out),
                               '--quiet', '--no-figures', '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env)
    probe = RosProbe(ros_env)
    try:
        odom = probe.listen(Odometry, '/uav0/odom_throttle', REALTIME_QOS)
        climbing = probe.spin_until(lambda: odom and odom[-1].pose.pose.position.z > 1.0, 120)
        victim = process.pid if stopped == 'fleet run' else run_pids(out)[stopped]
        if climbing:
            stop = time.time()
            os.kill(victim, signal.SIGSTOP)
            time.sleep(seconds)
            os.kill(victim, signal.SIGCONT)
            resumed = time.time()
    finally:
        probe.close()
    output, _ = process.communicate(timeout=120)
    assert climbing, f'the leader never climbed above 1 m; output:\n{output}'
    return process.returncode, output, (stop, resumed)


def test_realtime_mode_flies_on_wall_clock_through_a_controller_stall(tmp_path, ros_env, processes):
    """Realtime with a process per node, the leader alone on a 1.5 m vertical step, its
    controller stopped for 0.2 s in the climb: the dynamics applies the safe input after
    ``timeouts.command`` and the vehicle flies on. On the paper's first waypoint, which
    saturates the torques, a stall of 0.1 s flips the vehicle (docs/protocol.md, Realtime)."""
    out = tmp_path / 'run'
    code, output, stop = realtime_run_with_a_stop(leader_alone(tmp_path), out, ['--duration', '5', '--processes', 'per-node'],
                                            '/uav0/controller', 0.2, ros_env, processes)
    assert code == 0, output
    # the safe input during the stall itself (a timeout at shutdown, when the controller
    # stops first, would say nothing): the report's log stamp falls in the stop
    stamps = [float(m.group(1)) for m in re.finditer(r'\[WARN\] \[([0-9.]+)\] \[uav0\.dynamics\]: no fresh cmd_wrench',
                                                     (out / 'logs' / 'uav0_dynamics.log').read_text())]
    assert any(stop[0] < at < stop[1] + 0.1 for at in stamps), (stop, stamps)
    record = RunRecord.load(out / 'trajectory.npz')
    leader = record.vehicles['uav0'].state
    recorded = np.isfinite(leader[:, 2])
    # the last second of flight is in the record (how complete a realtime record is on a
    # loaded host is a distribution: make realtime-check)
    assert recorded[-500:].sum() >= 100, recorded.mean()
    valid = leader[recorded]
    assert np.min(valid[-100:, 2]) > 1.3 and np.max(valid[:, 2]) < 2.0, valid[-1]  # flies on at its waypoint
    # wall-clock paced (lockstep would fly this alone at several times real time)
    assert 0.8 < metrics(out)['realtime_factor'] < 1.2, metrics(out)['realtime_factor']
    assert metrics(out)['run']['cpu_idle'] == 'sleep'  # the default
    # each loop's timing: the 0.2 s stop is the controller's longest interval between
    # steps (a missed deadline); the dynamics applies commands whose stamp (the
    # odometry they answer) is a few ms old, and none older than max_stamp_age (0.5 s)
    # plus timeouts.command (50 ms: then the safe input instead)
    timing = metrics(out)['run']['loop_timing']
    assert set(timing) == {'/planner', '/uav0/dynamics', '/uav0/controller'}
    controller, dynamics = timing['/uav0/controller'], timing['/uav0/dynamics']
    assert controller['interval_ms']['max'] >= 190.0 and controller['deadline_misses'] >= 1, controller
    assert dynamics['input_age_ms']['p50'] < 10.0 and dynamics['input_age_ms']['max'] <= 550.0, dynamics
    assert dynamics['period_ms'] == 2.0 and 1.0 < dynamics['interval_ms']['p50'] < 4.0, dynamics
    # and its process's garbage-collector pauses, by generation (loop_timing.GcPauses)
    assert set(controller['gc']) == {'gen0', 'gen1', 'gen2'}, controller
    # the display draws on its own wall-clock timer, 20 Hz from its start to its stop,
    # through the stall as well
    published = published_counts(out / 'logs')
    assert published['/fleet/markers'] > 0.6 * 20 * 5, published
    assert published['/uav0/pose'] == published['/fleet/markers']
    assert dynamics['runs'] > 1000 and timing['/planner']['period_ms'] == 20.0
    assert_all_reaped(out)


def test_realtime_on_board_vehicle_flies_the_papers_first_waypoint_through_a_stop_of_its_process(
        tmp_path, ros_env, processes):
    """Realtime as shipped (a process per vehicle, its controller stepped on board), the
    leader alone on the paper's first waypoint, whose climb saturates the torques: its
    process stopped (SIGSTOP) for 1 s in the climb, five times the stall that flips a
    vehicle with a process per node. The vehicle's fixed steps are taken late, in order,
    and it flies on; the record holds every tick."""
    out = tmp_path / 'run'
    code, output, stop = realtime_run_with_a_stop(leader_alone(tmp_path, waypoint=[1.0, 1.0, 3.0]), out,
                                            ['--duration', '8'], '/uav0/dynamics,/uav0/controller', 1.0, ros_env,
                                            processes)
    assert code == 0, output
    record = RunRecord.load(out / 'trajectory.npz')
    leader = record.vehicles['uav0'].state
    recorded = np.isfinite(leader[:, 2])
    assert recorded.mean() >= 0.95, recorded.mean()
    valid = leader[recorded]
    assert np.linalg.norm(valid[-1, :3] - [1.0, 1.0, 3.0]) < 0.1, valid[-1]  # at its waypoint
    assert np.max(np.abs(valid[:, 3:5])) < 1.2, np.max(np.abs(valid[:, 3:5]))  # never near flipping
    timing = metrics(out)['run']['loop_timing']
    dynamics = timing['/uav0/dynamics']
    # the stop: the timer's longest interval, and steps taken up to 1 s after they fell due
    assert dynamics['interval_ms']['max'] >= 950.0 and dynamics['input_age_ms']['max'] >= 900.0, dynamics
    assert dynamics['input_age_ms']['p50'] < 5.0, dynamics  # on time otherwise
    assert_all_reaped(out)


def test_a_realtime_record_holds_the_ticks_its_monitor_missed(tmp_path, ros_env, processes):
    """Realtime as shipped, the leader alone: the orchestrator itself stopped for 1.5 s,
    its monitor's best-effort readers lose what the vehicle sent meanwhile; the record
    takes those states from the controller's publication log, and holds every tick from
    the vehicle's first step on. (The record starts at the first plan's stamp; a vehicle
    whose first reference came late rests until it did, and has no state before:
    docs/protocol.md, Realtime.)"""
    out = tmp_path / 'run'
    code, output, stop = realtime_run_with_a_stop(leader_alone(tmp_path), out, ['--duration', '6'], 'fleet run', 1.5,
                                            ros_env, processes)
    assert code == 0, output
    record = RunRecord.load(out / 'trajectory.npz')
    recorded = np.isfinite(record.vehicles['uav0'].time)
    first = int(np.argmax(recorded))
    from_logs = metrics(out).get('states_from_logs', {}).get('/uav0/controller_state', 0)
    received = metrics(out)['message_counts']['/uav0/controller_state']
    planner = metrics(out)['run']['loop_timing']['/planner']['interval_ms']['max']
    print(f'first step at t = {record.vehicles["uav0"].time[first]:.3f} s; the planner\'s longest interval '
          f'{planner} ms')
    flown = recorded[first:]
    assert flown.mean() >= 0.99 and from_logs > 0, (flown.mean(), first, from_logs, received, planner)
    assert np.isfinite(record.vehicles['uav0'].state[recorded]).all()
    assert not (out / 'publication_logs').exists()  # merged into the record, then removed
    assert_all_reaped(out)


def test_the_realtime_paper_formation_flies_beside_a_busy_loop_as_lockstep_does(tmp_path, ros_env, processes):
    """The four-vehicle paper formation in realtime as shipped, beside one CPU-bound
    process, through take-off, assembly and its first hold (18 s): judged as `make
    realtime-check` judges a run (every vehicle flying after take-off, at least 95 % of
    each vehicle's ticks recorded, final leader and pair distance errors within 3 times
    the lockstep run's, which are 0.1-0.5 mm here, far above the check's 1 um floor)."""
    import sys

    from fleet_bringup.analysis.metrics import run_metrics
    from fleet_bringup.bench.realtime_check import judge
    scenario = load_scenario('paper_formation', 18.0)
    lockstep = run_metrics(simulate(scenario), scenario)
    assert min(lockstep['max_final_leader_distance_error'], lockstep['max_final_pair_distance_error']) > 1e-5
    processes.start([sys.executable, '-c', 'while True: pass'], ros_env)  # the busy loop, reaped by the fixture
    out = tmp_path / 'run'
    code, output = fleet(['run', 'paper_formation', '--mode', 'realtime', '--duration', '18', '--out', out, '--quiet', '--no-figures'],
                         ros_env, processes)
    verdict = judge(out, code, lockstep, scenario.clock.ticks_for(scenario.duration))
    print({key: verdict.get(key) for key in ('recorded_share', 'lowest_after_take_off',
                                              'max_final_leader_distance_error_vs_lockstep',
                                              'max_final_pair_distance_error_vs_lockstep')})
    assert verdict['strict'], (verdict['problems'], output)
    assert metrics(out)['run']['layout'] == 'per-vehicle'
    assert_all_reaped(out)


def test_one_fleet_split_over_two_orchestrators(tmp_path, ros_env, processes):
    """--only: two `fleet run` share one domain, as two hosts would."""
    domain = ros_env['ROS_DOMAIN_ID']
    common = ['run', 'paper_formation', '--duration', '1', '--quiet', '--no-figures', '--domain-id', domain]
    first = processes.start([str(BIN / 'fleet'), *common, '--out', str(tmp_path / 'a'), '--only', 'planner,display,uav0'],
                            ros_env)
    second = processes.start([str(BIN / 'fleet'), *common, '--out', str(tmp_path / 'b'), '--only', 'uav1,uav2,uav3'],
                             ros_env)
    out_a, _ = first.communicate(timeout=300)
    out_b, _ = second.communicate(timeout=300)
    assert first.returncode == 0, out_a
    assert second.returncode == 0, out_b
    assert set(run_pids(tmp_path / 'a')) == {'/planner', '/display', '/uav0/dynamics', '/uav0/controller'}
    assert len(run_pids(tmp_path / 'b')) == 6
    assert_equals_offline(tmp_path / 'a', load_scenario('paper_formation', duration=1.0))
    assert_equals_offline(tmp_path / 'b', load_scenario('paper_formation', duration=1.0))


def test_fleet_readers_best_effort_writers_and_record_readers_reliable(tmp_path, ros_env, processes):
    """The QoS the fleet's endpoints show on a live graph (README, Topics): every writer
    reliable; the pair's, the planner's and the monitor's odometry readers best effort;
    the monitor's controller_state reader reliable (the record must not lose a tick), and
    the display's odometry reader (its frames wait for every vehicle's tick)."""
    out = tmp_path / 'run'
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '60', '--out', str(out),
                               '--quiet', '--no-figures', '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env)
    probe = RosProbe(ros_env)
    expected_readers = {'/uav1/odom': {('controller', 'BEST_EFFORT'), ('fleet_monitor', 'BEST_EFFORT')},
                        '/uav1/odom_throttle': {('planner', 'BEST_EFFORT'), ('display', 'RELIABLE')},
                        '/uav1/cmd_wrench': {('dynamics', 'BEST_EFFORT')},
                        '/uav1/controller_state': {('fleet_monitor', 'RELIABLE')}}

    def readers(topic):
        return {(info.node_name, info.qos_profile.reliability.name)
                for info in probe.node.get_subscriptions_info_by_topic(topic)}

    def writers():  # the graph learns each endpoint on its own: wait for every writer too
        return {topic: {info.qos_profile.reliability.name for info in probe.node.get_publishers_info_by_topic(topic)}
                for topic in expected_readers}

    try:
        complete = wait_until(lambda: all(readers(t) == r for t, r in expected_readers.items())
                              and all(writers().values()), 60)
        seen = {topic: readers(topic) for topic in expected_readers}
        written = writers()
    finally:
        probe.close()
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=60)
    assert complete, (seen, written)
    assert all(kinds == {'RELIABLE'} for kinds in written.values()), written
    assert process.returncode == 130, output
