"""`make bench` runs and writes every figure with its baseline (quick mode, small runs)."""
import json
import sys

import pytest

from fleet_bringup.bench.speed_bench import failure_line, median_run, summarise_splits


def test_bench_quick_writes_results(tmp_path, ros_env, processes):
    process = processes.start([sys.executable, '-m', 'fleet_bringup.bench', '--quick', '--repeats', '1', '--out',
                               str(tmp_path)], ros_env)
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output
    results = json.loads((tmp_path / 'results.json').read_text())
    for key in ('offline_single_rtf', 'ga_candidates_per_s', 'ga_candidates_per_s_one_at_a_time', 'ga_batch_speedup',
                'lockstep_formation_rtf', 'tick_latency_ms_median', 'tick_latency_ms_p99', 'cpu_s_per_process',
                'lockstep_rtf_by_followers', 'lockstep_formation_rtf_rclpy_executor', 'plain_executor_speedup',
                'cpu_s_per_sim_s', 'lockstep_formation_rtf_unpinned', 'cpu_affinity_speedup',
                'lockstep_formation_rtf_cpu_spin', 'cpu_idle_spin_speedup', 'idle_spin_cpu_s_per_sim_s',
                'cpu_s_per_sim_s_cpu_spin', 'lockstep_formation_rtf_fastdds_defaults', 'dds_profile_speedup',
                'cpu_s_per_sim_s_fastdds_defaults'):
        assert key in results, key
    assert results['offline_single_rtf'] > 0.5
    assert results["ga_candidates_per_s"] > 0 and results["ga_batch_speedup"] > 0
    assert all(cpu and cpu > 0 for cpu in results['cpu_s_per_process'].values())
    assert any(name.startswith('fleet (orchestrator') for name in results['cpu_s_per_process'])
    assert results['cpu_s_per_sim_s'] > 0
    cpu = results['cpu_s_per_process']  # the display node's share, of the same run
    assert results['display_cpu_share'] == cpu['/display'] / sum(cpu.values()) and 0 < results['display_cpu_share'] < 1
    # one run of each lockstep configuration (the median of several: test_median_run_is_the_middle_real_time_factor)
    runs = results['lockstep_rtf_runs']
    splits = {'split_one_host', 'split_two_hosts'}  # quick: no lossy link
    assert set(runs) == {'formation_per-node', 'formation_recorded', 'formation_rclpy_executor', 'formation_unpinned',
                         'formation_cpu_spin', 'formation_fastdds_defaults', 'followers_3_single'} | splits
    assert all(len(values) == 1 for values in runs.values()) and results['lockstep_repeats'] == 1
    assert results['split_two_hosts'] == 'measured'
    assert results['split_rtf']['split_two_hosts_vs_one_host'] == runs['split_two_hosts'][0] / runs['split_one_host'][0]
    assert results['lockstep_formation_rtf'] == min(runs['formation_per-node'])
    assert results['lockstep_rtf_by_followers']['single']['3'] == min(runs['followers_3_single'])
    assert results['lockstep_cost_per_vehicle']['single']['3']['vs_3_followers'] == 1.0
    assert results['lockstep_formation_rtf_unpinned'] == min(runs['formation_unpinned'])
    assert results['cpu_affinity_speedup'] == results['lockstep_formation_rtf'] / min(runs['formation_unpinned'])
    assert results['cpu_idle_spin_speedup'] == min(runs['formation_cpu_spin']) / results['lockstep_formation_rtf']
    assert results['idle_spin_cpu_s_per_sim_s'] > 0  # the side-by-side runs spun
    check_the_recorded_run(results, runs, tmp_path)
    check_the_host_calibration_and_realtime(results, cpu, output)
    assert 'offline_single_rtf' in output and 'display node CPU share' in output



def check_the_recorded_run(results: dict, runs: dict, tmp_path) -> None:
    recorded = results['recording']  # the per-node run with its bag, side by side
    assert recorded['rtf'] == min(runs['formation_recorded']) and recorded['cpu_s_per_sim_s'] > 0
    assert recorded['cpu_ratio'] == recorded['cpu_s_per_sim_s'] / results['cpu_s_per_sim_s']
    assert recorded['bag_close_wall_s'] > 0 and recorded['bag_close_cpu_s'] > 0  # the merge of the logs
    median_recorded = next(m for m in (json.loads(p.read_text()) for p in
                                       (tmp_path / 'formation_recorded').glob('run*/metrics.json'))
                           if m['realtime_factor'] == recorded['rtf'])
    run = median_recorded['run']  # the bag's writing counted with the flight
    assert recorded['cpu_s_per_sim_s'] == pytest.approx(
        (sum(run['cpu_s_run'].values()) + run['bag_close_cpu_s']) / median_recorded['duration'])
    assert recorded['slowdown'] == results['lockstep_formation_rtf'] / recorded['rtf']
    assert (tmp_path / 'formation_recorded' / 'run0' / 'bag' / 'metadata.yaml').exists()
    assert results['dds_profile_speedup'] == results['lockstep_formation_rtf'] / min(runs['formation_fastdds_defaults'])


def check_the_host_calibration_and_realtime(results: dict, cpu: dict, output: str) -> None:
    # the host's own exchange, measured in the same run, and each layout against it
    calibration = results['host_calibration']
    assert calibration['python_loop_iterations_per_s'] > 0
    assert calibration['exchange']['round_trips'] == 500 and calibration['exchange']['round_trips_per_s'] > 0
    exchange_cpu = calibration['exchange']['cpu_s_per_round_trip']
    per_node = results['lockstep_layouts']['per-node']
    assert per_node['cpu_s_per_vehicle_tick'] == sum(cpu.values()) / (1.0 / 0.002 * 4)  # 1 sim s, 4 vehicles
    assert per_node['cpu_per_vehicle_tick_vs_exchange'] == per_node['cpu_s_per_vehicle_tick'] / exchange_cpu > 0
    assert 'rclpy exchange' in output and 'x the bare exchange' in output
    assert set(results['realtime_formation']) == {'per-vehicle', 'per-node'}
    for layout, found in results['realtime_formation'].items():
        assert set(found['loop_timing']) == {'dynamics', 'controller', 'planner'}, layout
        assert found['loop_timing']['dynamics']['runs'] > 100 and found['loop_timing']['dynamics']['interval_p99_ms'] > 0.0


def test_median_run_is_the_middle_real_time_factor():
    runs = [{'realtime_factor': value, 'index': i} for i, value in enumerate([0.5, 0.3, 0.9, 0.4])]
    assert median_run(runs)['index'] == 3  # 0.3 0.4 | 0.5 0.9: the lower middle
    assert median_run(runs[:3])['index'] == 0


def test_a_split_none_of_whose_runs_flew_has_no_figure_and_says_why():
    error = 'split run, side a: exit 1\nfleet: flying\nfleet: run failed: lost contact with uav2 at t = 3.96 s\n'
    assert failure_line(error) == 'fleet: run failed: lost contact with uav2 at t = 3.96 s'
    assert failure_line('no output') == 'no output'
    results: dict = {}
    median = {'split_one_host': {'realtime_factor': 0.8}, 'split_two_hosts': {'realtime_factor': 0.4}}
    splits = dict.fromkeys(('split_one_host', 'split_two_hosts', 'split_two_hosts_loss'))
    summarise_splits(results, median, splits, None)
    assert results['split_rtf'] == {'split_one_host': 0.8, 'split_two_hosts': 0.4, 'split_one_host_vs_one_host': 1.0,
                                    'split_two_hosts_vs_one_host': 0.5}
