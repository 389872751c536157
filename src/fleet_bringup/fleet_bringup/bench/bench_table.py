"""The table ``make bench`` prints: one row per figure of results.json, with its note."""
from __future__ import annotations


def host_and_offline_rows(results: dict) -> list[tuple[str, float, str]]:
    calibration = results['host_calibration']
    return [('host: python loop [Mit/s]', calibration['python_loop_iterations_per_s'] * 1e-6, 'fixed pure-Python loop'),
            ('host: rclpy exchange [1/s]', calibration['exchange']['round_trips_per_s'],
             f"odom -> wrench round trips; CPU {calibration['exchange']['cpu_s_per_round_trip'] * 1e3:.3f} ms each "
             f"(a plain rclpy vehicle tick)"),
            ('offline_single_rtf', results['offline_single_rtf'], 'x real time (goal >= 100)'),
            ('ga_candidates_per_s (batch)', results['ga_candidates_per_s'],
             f"{results['ga_batch_speedup']:.2f}x one at a time"),
            ('ga paper config projected [s]', results['ga_paper_config_projected_wall_s'], 'goal <= 900 s')]


def lockstep_rows(results: dict) -> list[tuple[str, float, str]]:
    rows = [('lockstep_formation_rtf', results['lockstep_formation_rtf'], 'x real time (goal >= 1)'),
            ('tick_latency_ms_median', results['tick_latency_ms_median'], f"p99 {results['tick_latency_ms_p99']:.2f} ms"),
            ('CPU s per simulated s (per-node)', results['cpu_s_per_sim_s'], '2 cores: 1.0x needs <= 2'),
            ('display node CPU share (per-node)', results['display_cpu_share'],
             "of the run's processes' CPU (goal < 0.05)")]
    rows += [(f'layout {k} rtf', v['rtf'], f"CPU s per sim s {v['cpu_s_per_sim_s']:.2f}; per vehicle tick "
              f"{v['cpu_s_per_vehicle_tick'] * 1e3:.3f} ms = {v['cpu_per_vehicle_tick_vs_exchange']:.2f}x the bare exchange")
             for k, v in results['lockstep_layouts'].items()]
    return rows


def side_by_side_rows(results: dict) -> list[tuple[str, float, str]]:
    recording = results['recording']
    return [('per-node, rclpy executor rtf', results['lockstep_formation_rtf_rclpy_executor'],
             f"PlainCallbackExecutor {results['plain_executor_speedup']:.2f}x faster"),
            ('per-node, --cpu-affinity none rtf', results['lockstep_formation_rtf_unpinned'],
             f"pinned {results['cpu_affinity_speedup']:.2f}x faster"),
            ('per-node, --cpu-idle spin rtf', results['lockstep_formation_rtf_cpu_spin'],
             f"{results['cpu_idle_spin_speedup']:.2f}x the default; CPU s per sim s "
             f"{results['cpu_s_per_sim_s_cpu_spin']:.2f}, the spinners {results['idle_spin_cpu_s_per_sim_s']:.2f} more"),
            ('per-node, --record CPU ratio', recording['cpu_ratio'],
             f"CPU s per sim s {recording['cpu_s_per_sim_s']:.2f} recorded (goal <= 1.3); rtf {recording['rtf']:.2f}, "
             f"{recording['slowdown']:.2f}x slower; the bag written in {recording['bag_close_wall_s']:.1f} s after "
             'the flight'),
            ('per-node, Fast DDS defaults rtf', results['lockstep_formation_rtf_fastdds_defaults'],
             f"the fleet's profile {results['dds_profile_speedup']:.2f}x faster; CPU s per sim s "
             f"{results['cpu_s_per_sim_s_fastdds_defaults']:.2f}")]


def scale_and_split_rows(results: dict, namespaces_missing: str | None) -> list[tuple[str, float, str]]:
    per_vehicle = results['lockstep_cost_per_vehicle']
    rows = [(f'followers {n} {layout} rtf', v, f"CPU per vehicle x{per_vehicle[layout][n]['vs_3_followers']:.2f} of "
             "3 followers'") for layout, found in results['lockstep_rtf_by_followers'].items() for n, v in found.items()]
    if 'scale_12_vs_per_node' in results:
        rows += [('12 followers vs paper per-node', results['scale_12_vs_per_node']['ratio'],
                  f"{results['scale_12_vs_per_node']['layout']} (goal >= 1)")]
    rows += [(f'{name} runs', min(values), f'to {max(values):.3g} ({len(values)} runs)')
             for name, values in results['lockstep_rtf_runs'].items() if len(values) > 1]
    splits = [name for name in results['split_rtf'] if not name.endswith('_vs_one_host')]
    rows += [(f'{name} rtf', results['split_rtf'][name],
              f"{results['split_rtf'].get(name + '_vs_one_host', float('nan')):.2f}x the one-host split")
             for name in splits]
    rows += [(f'{name} failed', float(len(reasons)), reasons[0])
             for name, reasons in results.get('split_failures', {}).items()]
    if namespaces_missing:
        rows += [('split over two namespaces', float('nan'), f'not measured: {namespaces_missing}')]
    return rows


def realtime_rows(results: dict) -> list[tuple[str, float, str]]:
    rows = [(f'realtime {layout} {kind} interval p99 [ms]', t['interval_p99_ms'],
             f"missed {t['deadline_misses']} of {t['runs']}; input age p99 {t['input_age_p99_ms']:.1f} ms")
            for layout, found in results['realtime_formation'].items() for kind, t in found['loop_timing'].items()]
    rows += [(f'realtime formation {layout}', float('nan'), found['failure'] or 'flew')
             for layout, found in results['realtime_formation'].items()]
    return rows


def print_table(results: dict, namespaces_missing: str | None) -> None:
    rows = (host_and_offline_rows(results) + lockstep_rows(results) + side_by_side_rows(results)
            + scale_and_split_rows(results, namespaces_missing) + realtime_rows(results))
    for name, value, note in rows:
        print(f'{name:34s} {value:10.4g}  {note}')
