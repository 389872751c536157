"""``make bench``: speed figures, each with a ratio measured side by side in this run.

Writes ``OUT/results.json`` and prints a table. Figures:
* ``offline_single_rtf``: the 50 s paper_single scenario offline, simulated s per wall s;
* ``ga_candidates_per_s``: batch evaluation of a population against one candidate at a
  time (ratio = batch speed-up), and the projected wall time of the paper's GA;
* ``lockstep_formation_rtf`` with tick latencies and CPU per process (during the run, the
  orchestrator's monitor included) for the distributed paper formation, in the per-node, per-vehicle and single-process layouts, and per-node
  on rclpy's SingleThreadedExecutor (ratio = the LeanExecutor's speed-up);
* ``lockstep_rtf_by_followers`` for 3, 6 and 12 followers (cost per vehicle as the ratio).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml


def offline_single(duration: float) -> dict:
    """The first, short run loads (or, after a change, compiles) the kernels: timed apart."""
    from .offline import simulate
    from .scenario import load_scenario
    started = time.perf_counter()
    simulate(load_scenario('paper_single', 0.01))
    load = time.perf_counter() - started
    scenario = load_scenario('paper_single', duration)
    started = time.perf_counter()
    simulate(scenario)
    wall = time.perf_counter() - started
    return {'offline_single_wall_s': wall, 'offline_single_sim_s': duration, 'offline_single_rtf': duration / wall,
            'kernel_load_s': load}


def ga_throughput(duration: float, population: int) -> dict:
    """The tuner's evaluator (the population split over both cores, each half one compiled
    batch) against one candidate at a time in one process."""
    from fsmc_controller import ga as ga_module
    from .tuning import Evaluator, candidate_costs
    from .scenario import load_scenario
    scenario = load_scenario('paper_single', duration)
    names = list(ga_module.PAPER_GENES)
    rng = np.random.default_rng(0)
    lower = np.array([b[0] for b in ga_module.PAPER_GENES.values()])
    upper = np.array([b[1] for b in ga_module.PAPER_GENES.values()])
    candidates = rng.uniform(lower, upper, size=(population, len(names)))
    evaluator = Evaluator('paper_single', duration, None, names, dict(ga_module.PAPER_FIXED), workers=2)
    try:
        evaluator(candidates[:2])  # workers up, kernels loaded
        started = time.perf_counter()
        evaluator(candidates)
        batch = population / (time.perf_counter() - started)
    finally:
        evaluator.close()
    singles = max(4, population // 10)
    started = time.perf_counter()
    for row in candidates[:singles]:
        candidate_costs(scenario, names, row[None, :], ga_module.PAPER_FIXED)
    one = singles / (time.perf_counter() - started)
    # the paper's run: 200 x 50 candidates of the 50 s scenario
    paper_s = 200 * 50 / (batch * duration / 50.0)
    return {'ga_candidates_per_s': batch, 'ga_candidates_per_s_one_at_a_time': one,
            'ga_batch_speedup': batch / one, 'ga_sim_seconds_per_candidate': duration,
            'ga_paper_config_projected_wall_s': paper_s}


def fleet_run(scenario: str | Path, duration: float, out: Path, layout: str = 'per-node',
              executor: str = 'lean') -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', FLEET_EXECUTOR=executor)
    fleet = str(Path(sys.executable).parent / 'fleet')
    subprocess.run([fleet, 'run', str(scenario), '--duration', str(duration), '--out', str(out), '--quiet',
                    '--processes', layout], env=env, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / 'metrics.json').read_text())


def followers_scenario(count: int, path: Path) -> Path:
    from .scenario import resolve_scenario_path
    spec = yaml.safe_load(resolve_scenario_path('paper_formation').read_text())
    spec['name'] = f'formation_{count}'
    spec['vehicles'] = [spec['vehicles'][0]] + [
        {'name': f'uav{i + 1}', 'role': 'follower', 'initial_position': [float(i % 4), float(i // 4) * 1.5, 0.0]}
        for i in range(count)]
    path.write_text(yaml.safe_dump(spec))
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--out', default='runs/bench')
    parser.add_argument('--lockstep-duration', type=float, default=4.0)
    parser.add_argument('--quick', action='store_true', help='shorter runs (for the test suite)')
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    results.update(offline_single(10.0 if args.quick else 50.0))
    results.update(ga_throughput(2.0 if args.quick else 5.0, 20 if args.quick else 100))
    duration = 1.0 if args.quick else args.lockstep_duration
    layouts = {}
    for layout in ('per-node',) if args.quick else ('per-node', 'per-vehicle', 'single'):
        metrics = fleet_run('paper_formation', duration, out / f'formation_{layout}', layout)
        cpu = metrics['run']['cpu_s_run']  # during the timed run, start-up excluded
        layouts[layout] = {'rtf': metrics['realtime_factor'], 'tick_latency_ms_median': metrics.get('tick_latency_ms_median'),
                           'tick_latency_ms_p99': metrics.get('tick_latency_ms_p99'), 'cpu_s': cpu,
                           'cpu_s_per_sim_s': sum(cpu.values()) / metrics['duration']}
    results['lockstep_formation_rtf'] = layouts['per-node']['rtf']
    results['tick_latency_ms_median'] = layouts['per-node']['tick_latency_ms_median']
    results['tick_latency_ms_p99'] = layouts['per-node']['tick_latency_ms_p99']
    results['cpu_s_per_process'] = layouts['per-node']['cpu_s']
    results['cpu_s_per_sim_s'] = layouts['per-node']['cpu_s_per_sim_s']
    results['lockstep_layouts'] = layouts
    # the same run on rclpy's SingleThreadedExecutor, side by side
    baseline = fleet_run('paper_formation', duration, out / 'formation_rclpy_executor', 'per-node', 'rclpy')
    results['lockstep_formation_rtf_rclpy_executor'] = baseline['realtime_factor']
    results['lean_executor_speedup'] = results['lockstep_formation_rtf'] / baseline['realtime_factor']
    by_followers = {}
    with tempfile.TemporaryDirectory() as tmp:
        for count in (3,) if args.quick else (3, 6, 12):
            path = followers_scenario(count, Path(tmp) / f'f{count}.yaml')
            metrics = fleet_run(path, duration, out / f'followers_{count}', 'per-vehicle')
            by_followers[count] = metrics['realtime_factor']
    results['lockstep_rtf_by_followers'] = by_followers
    base = by_followers[min(by_followers)]
    results['lockstep_cost_per_vehicle_ratio'] = {
        n: (base / rtf) / ((n + 1) / (min(by_followers) + 1)) for n, rtf in by_followers.items()}
    (out / 'results.json').write_text(json.dumps(results, indent=2, default=str) + '\n')
    rows = [('offline_single_rtf', results['offline_single_rtf'], 'x real time (goal >= 100)'),
            ('ga_candidates_per_s (batch)', results['ga_candidates_per_s'],
             f"{results['ga_batch_speedup']:.2f}x one at a time"),
            ('ga paper config projected [s]', results['ga_paper_config_projected_wall_s'], 'goal <= 900 s'),
            ('lockstep_formation_rtf', results['lockstep_formation_rtf'], 'x real time (goal >= 1)'),
            ('tick_latency_ms_median', results['tick_latency_ms_median'], f"p99 {results['tick_latency_ms_p99']:.2f} ms")]
    rows += [('CPU s per simulated s (per-node)', results['cpu_s_per_sim_s'], '2 cores: 1.0x needs <= 2')]
    rows += [(f'layout {k} rtf', v['rtf'], f"CPU s per sim s {v['cpu_s_per_sim_s']:.2f}") for k, v in layouts.items()]
    rows += [('per-node, rclpy executor rtf', results['lockstep_formation_rtf_rclpy_executor'],
              f"LeanExecutor {results['lean_executor_speedup']:.2f}x faster")]
    rows += [(f'followers {n} rtf', v, f"cost/vehicle x{results['lockstep_cost_per_vehicle_ratio'][n]:.2f}")
             for n, v in by_followers.items()]
    for name, value, note in rows:
        print(f'{name:34s} {value:10.4g}  {note}')
    print(f'results in {out}/results.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
