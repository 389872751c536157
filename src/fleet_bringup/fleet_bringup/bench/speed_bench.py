"""``make bench``: speed figures, each with a ratio measured side by side in this run.

Writes ``OUT/results.json`` and prints a table. Figures:
* ``host_calibration``: the host itself, without the fleet's code
  (``fleet_bringup.bench.calibration``): a fixed pure-Python loop's rate and a bare two-process
  rclpy exchange of Odometry and WrenchStamped (round trips per second, CPU per round
  trip: one vehicle's lockstep tick done the plain rclpy way); each layout's CPU per
  vehicle tick is also given as a multiple of it (``cpu_per_vehicle_tick_vs_exchange``);
* ``offline_single_rtf``: the 50 s paper_single scenario offline at h = 1 ms (a fixed
  workload: ``SINGLE_WORKLOAD``), simulated s per wall s;
* ``ga_candidates_per_s``: batch evaluation of a population against one candidate at a
  time (ratio = batch speed-up), and the projected wall time of the paper's GA (same
  workload);
* ``lockstep_formation_rtf`` with tick latencies and CPU per process (during the run, the
  orchestrator's monitor included) for the distributed paper formation, in the per-node,
  per-vehicle and single-process layouts, and per-node on rclpy's SingleThreadedExecutor
  (ratio = the PlainCallbackExecutor's speed-up), and per-node with ``--cpu-affinity none`` (ratio =
  the gain of pinning each vehicle's two processes to one CPU), and per-node with
  ``--cpu-idle spin`` (ratio = the gain of keeping idle CPUs awake, ``fleet_bringup.run.idle_spin``),
  and per-node on Fast DDS's own defaults (``FLEET_DDS_PROFILE=fastdds``; ratio = the gain of
  the fleet's profile, ``fleet_common/fastdds_profile.xml``);
* ``recording``: the per-node paper formation with its bag (``--record``, every topic,
  zstd): CPU per simulated second, writing the bag included, against the unrecorded
  run's (``cpu_ratio``, goal at most 1.3), how much slower it flies (``slowdown``, the RTF
  ratio) and the bag's writing after the flight (``bag_close_wall_s``, ``bag_close_cpu_s``);
* ``display_cpu_share``: the display node's CPU in the median per-node run, as a
  fraction of every process's (the orchestrator's included);
* scale: ``lockstep_rtf_by_followers`` (the per-vehicle and single layouts at 3, 6, 12 and
  24 followers) and ``lockstep_cost_per_vehicle`` (CPU s per vehicle and simulated s, and
  its ratio to that at 3 followers: 1.0 is linear growth); ``scale_12_vs_per_node``: 12
  followers in the faster of the two layouts against the paper formation per-node;
* ``realtime_formation``: the paper formation once in realtime as shipped (a process per
  vehicle, its controller on board) and once with a process per node: each loop's timing
  (the worst vehicle's p99 interval, missed deadlines, p99 input age per node kind) and
  whether it flew;
* ``split_rtf``: the paper formation split over two ``fleet run --only`` on this host, and
  (when network namespaces can be made: root, iproute2) across two namespaces over UDP
  without and with 2 % packet loss (``fleet_bringup.run.two_hosts``; ratios to the one-host
  split).
Each lockstep configuration runs ``--repeats`` times, interleaved with the others; the
median run is reported and every run's real-time factor is kept (``lockstep_rtf_runs``).
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import argparse
import contextlib
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

SPLIT_LOSS = 0.02  # packets dropped on the two-host link, each way
SINGLE_WORKLOAD = {'sample_time': 0.001}  # the single-vehicle workload of the figures, fixed across commits


def offline_single(duration: float) -> dict:
    """The first, short run loads (or, after a change, compiles) the kernels: timed apart."""
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.sim.offline import simulate
    started = time.perf_counter()
    simulate(load_scenario('paper_single', 0.01, overrides=SINGLE_WORKLOAD))
    load = time.perf_counter() - started
    scenario = load_scenario('paper_single', duration, overrides=SINGLE_WORKLOAD)
    started = time.perf_counter()
    simulate(scenario)
    wall = time.perf_counter() - started
    return {'offline_single_wall_s': wall, 'offline_single_sim_s': duration, 'offline_single_rtf': duration / wall,
            'kernel_load_s': load}


def ga_throughput(duration: float, population: int) -> dict:
    """The tuner's evaluator (the population split over both cores, each half one compiled
    batch) against one candidate at a time in one process."""
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.tune.tuning import Evaluator, candidate_costs
    from fsmc_controller import ga as ga_module
    scenario = load_scenario('paper_single', duration, overrides=SINGLE_WORKLOAD)
    names = list(ga_module.PAPER_GENES)
    rng = np.random.default_rng(0)
    lower = np.array([b[0] for b in ga_module.PAPER_GENES.values()])
    upper = np.array([b[1] for b in ga_module.PAPER_GENES.values()])
    candidates = rng.uniform(lower, upper, size=(population, len(names)))
    evaluator = Evaluator('paper_single', duration, None, names, dict(ga_module.PAPER_FIXED), workers=2,
                          overrides=SINGLE_WORKLOAD)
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
              environment: dict[str, str] | None = None, affinity: str = 'vehicle',
              cpu_idle: str | None = None, mode: str = 'lockstep', record: bool = False) -> dict:
    """One ``fleet run``; ``environment``: variables set for it (``FLEET_EXECUTOR``, say);
    ``cpu_idle`` None: the CLI's default; ``record``: with its bag (``--record``). A
    realtime run may fail (a vehicle lost): its metrics say why; a lockstep one must not."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **(environment or {}))
    fleet = str(Path(sys.executable).parent / 'fleet')
    extra = (['--cpu-idle', cpu_idle] if cpu_idle else []) + (['--record'] if record else [])
    subprocess.run([fleet, 'run', str(scenario), '--duration', str(duration), '--out', str(out), '--quiet',
                    '--no-figures', '--processes', layout, '--cpu-affinity', affinity, '--mode', mode, *extra], env=env,
                   check=mode == 'lockstep', stdout=subprocess.DEVNULL)
    return json.loads((out / 'metrics.json').read_text())


def realtime_timing(metrics: dict) -> dict:
    """A realtime run's loop timing by node kind: the worst of its vehicles' p99 interval,
    missed deadlines and p99 input age (fleet_common.loop_timing)."""
    kinds: dict[str, dict] = {}
    for node, timing in metrics['run'].get('loop_timing', {}).items():
        kind = node.rsplit('/', 1)[-1]
        worst = kinds.setdefault(kind, {'interval_p99_ms': 0.0, 'deadline_misses': 0, 'runs': 0, 'input_age_p99_ms': 0.0})
        worst['interval_p99_ms'] = max(worst['interval_p99_ms'], (timing['interval_ms'] or {}).get('p99', 0.0))
        worst['input_age_p99_ms'] = max(worst['input_age_p99_ms'], (timing['input_age_ms'] or {}).get('p99', 0.0))
        worst['deadline_misses'] = max(worst['deadline_misses'], timing['deadline_misses'])
        worst['runs'] = max(worst['runs'], timing['runs'])
    return kinds


def cpu_per_sim_s(metrics: dict) -> float:
    """CPU seconds of the run's processes (start-up excluded) per simulated second, a
    recorded run's writing of its bag included."""
    run = metrics['run']
    return (sum(run['cpu_s_run'].values()) + run.get('bag_close_cpu_s', 0.0)) / metrics['duration']


def cpu_per_vehicle_tick(metrics: dict) -> float:
    """CPU seconds of the run's processes per tick of one vehicle (every process's share,
    planner and observers included)."""
    vehicles = 1 + len(metrics['followers'])  # the leader and its followers
    ticks = metrics['duration'] / metrics['sample_time'] * vehicles
    return sum(metrics['run']['cpu_s_run'].values()) / ticks


def median_run(runs: list[dict]) -> dict:
    """The run whose real-time factor is the median (the lower one of an even count)."""
    ordered = sorted(runs, key=lambda metrics: metrics['realtime_factor'])
    return ordered[(len(ordered) - 1) // 2]


SCALE_LAYOUTS = ('per-vehicle', 'single')


def followers_scenario(count: int, path: Path) -> Path:
    from fleet_bringup.scenario import resolve_scenario_path
    spec = yaml.safe_load(resolve_scenario_path('paper_formation').read_text())
    spec['name'] = f'formation_{count}'
    spec['vehicles'] = [spec['vehicles'][0]] + [
        {'name': f'uav{i + 1}', 'role': 'follower', 'initial_position': [float(i % 4), float(i // 4) * 1.5, 0.0]}
        for i in range(count)]
    path.write_text(yaml.safe_dump(spec))
    return path


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--out', default='runs/bench')
    parser.add_argument('--lockstep-duration', type=float, default=4.0)
    parser.add_argument('--quick', action='store_true', help='shorter runs (for the test suite)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='runs of each lockstep configuration; the median is reported (default 3)')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f'--repeats: must be >= 1, got {args.repeats}')
    return args


def lockstep_configs(layout_names: tuple[str, ...], counts: tuple[int, ...], scale_layouts: tuple[str, ...],
                     tmp: Path) -> dict[str, tuple]:
    """Each lockstep configuration: (scenario, layout, environment, affinity, cpu_idle, record)."""
    configs = {f'formation_{layout}': ('paper_formation', layout, None, 'vehicle', None, False)
               for layout in layout_names}
    # the same run with its bag (every topic, --record), side by side
    configs['formation_recorded'] = ('paper_formation', 'per-node', None, 'vehicle', None, True)
    configs['formation_rclpy_executor'] = ('paper_formation', 'per-node', {'FLEET_EXECUTOR': 'rclpy'}, 'vehicle',
                                           None, False)
    configs['formation_unpinned'] = ('paper_formation', 'per-node', None, 'none', None, False)
    configs['formation_cpu_spin'] = ('paper_formation', 'per-node', None, 'vehicle', 'spin', False)
    configs['formation_fastdds_defaults'] = ('paper_formation', 'per-node', {'FLEET_DDS_PROFILE': 'fastdds'},
                                             'vehicle', None, False)
    for count, layout in itertools.product(counts, scale_layouts):
        configs[f'followers_{count}_{layout}'] = (followers_scenario(count, tmp / f'f{count}.yaml'), layout,
                                                  None, 'vehicle', None, False)
    return configs


def fly_every_configuration(args: argparse.Namespace, out: Path, duration: float, plan: dict,
                            results: dict) -> tuple[dict[str, list[dict]], dict[str, tuple], str | None]:
    """The host calibration, then every configuration once per round, rounds interleaved
    (this machine's speed drifts, and the median of runs spread over the whole bench is
    what is reported), then the realtime runs. Returns the runs, the splits flown and why
    the two-namespace split was not (None if it was)."""
    from fleet_bringup.bench.calibration import exchange, python_loop_rate
    from fleet_bringup.run.process_lifecycle import reserve_domain
    from fleet_bringup.run.two_hosts import TwoHosts, split_fleet_run, unavailable_reason
    namespaces_missing = unavailable_reason()
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        link = None if namespaces_missing else TwoHosts()
        if link is not None:
            stack.enter_context(link)
        domain = stack.enter_context(reserve_domain())
        results['host_calibration'] = {
            'python_loop_iterations_per_s': python_loop_rate(),
            'exchange': exchange(500 if args.quick else 3000,
                                 dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))}
        splits = {'split_one_host': (None, 0.0)}
        if link is not None:
            splits['split_two_hosts'] = (link, 0.0)
            if not args.quick:
                splits['split_two_hosts_loss'] = (link, SPLIT_LOSS)
        configs = lockstep_configs(plan['layouts'], plan['counts'], plan['scale_layouts'], Path(tmp))
        runs: dict[str, list[dict]] = {name: [] for name in configs}
        for round_index in range(args.repeats):
            for name, (scenario, layout, environment, affinity, cpu_idle, record) in configs.items():
                runs[name].append(fleet_run(scenario, duration, out / name / f'run{round_index}', layout, environment,
                                            affinity, cpu_idle, record=record))
            for name, (hosts, loss) in splits.items():
                if args.quick and round_index > 0:
                    break  # quick: one run of each split (two fleet runs each)
                try:
                    runs.setdefault(name, []).append(split_fleet_run(duration, out / name / f'run{round_index}',
                                                                     domain, hosts, loss)[0])
                except RuntimeError as error:  # a failed split is a finding of the bench, not its end
                    results.setdefault('split_failures', {}).setdefault(name, []).append(failure_line(str(error)))
        # the paper formation in realtime: how each loop keeps time (and whether it flew)
        realtime = {layout: fleet_run('paper_formation', duration, out / f'realtime_formation_{layout}', layout,
                                      mode='realtime') for layout in ('per-vehicle', 'per-node')}
    results['realtime_formation'] = {layout: {'failure': found['run']['failure'], 'loop_timing': realtime_timing(found)}
                                     for layout, found in realtime.items()}
    return runs, splits, namespaces_missing


def summarise_layouts(results: dict, median: dict, rtf_runs: dict, layout_names: tuple[str, ...]) -> None:
    layouts = {}
    exchange_cpu = results['host_calibration']['exchange']['cpu_s_per_round_trip']
    for layout in layout_names:
        metrics = median[f'formation_{layout}']
        cpu = metrics['run']['cpu_s_run']  # during the timed run, start-up excluded
        per_vehicle_tick = cpu_per_vehicle_tick(metrics)
        layouts[layout] = {'rtf': metrics['realtime_factor'], 'rtf_runs': rtf_runs[f'formation_{layout}'],
                           'tick_latency_ms_median': metrics.get('tick_latency_ms_median'),
                           'tick_latency_ms_p99': metrics.get('tick_latency_ms_p99'), 'cpu_s': cpu,
                           'cpu_s_per_sim_s': cpu_per_sim_s(metrics), 'cpu_s_per_vehicle_tick': per_vehicle_tick,
                           'cpu_per_vehicle_tick_vs_exchange': per_vehicle_tick / exchange_cpu}
    results['lockstep_formation_rtf'] = layouts['per-node']['rtf']
    results['tick_latency_ms_median'] = layouts['per-node']['tick_latency_ms_median']
    results['tick_latency_ms_p99'] = layouts['per-node']['tick_latency_ms_p99']
    results['cpu_s_per_process'] = layouts['per-node']['cpu_s']
    results['cpu_s_per_sim_s'] = layouts['per-node']['cpu_s_per_sim_s']
    # the display node's part of the fleet's CPU in the same (median per-node) run
    results['display_cpu_share'] = layouts['per-node']['cpu_s'].get('/display', 0.0) / sum(
        layouts['per-node']['cpu_s'].values())
    results['lockstep_layouts'] = layouts


def summarise_side_by_side(results: dict, median: dict) -> None:
    """The per-node run against itself with one thing changed, each in the same bench."""
    # the same run on rclpy's SingleThreadedExecutor
    results['lockstep_formation_rtf_rclpy_executor'] = median['formation_rclpy_executor']['realtime_factor']
    results['plain_executor_speedup'] = (results['lockstep_formation_rtf']
                                        / results['lockstep_formation_rtf_rclpy_executor'])
    # the same run with the scheduler placing every process
    results['lockstep_formation_rtf_unpinned'] = median['formation_unpinned']['realtime_factor']
    results['cpu_affinity_speedup'] = results['lockstep_formation_rtf'] / results['lockstep_formation_rtf_unpinned']
    # the same run with idle CPUs kept awake (--cpu-idle spin)
    spinning = median['formation_cpu_spin']
    results['lockstep_formation_rtf_cpu_spin'] = spinning['realtime_factor']
    results['cpu_s_per_sim_s_cpu_spin'] = cpu_per_sim_s(spinning)
    results['idle_spin_cpu_s_per_sim_s'] = spinning['run']['idle_spin_cpu_s_run'] / spinning['duration']
    results['cpu_idle_spin_speedup'] = results['lockstep_formation_rtf_cpu_spin'] / results['lockstep_formation_rtf']
    # the same run recorded: what the bag costs in CPU and in speed
    recorded = median['formation_recorded']
    results['recording'] = {'rtf': recorded['realtime_factor'], 'cpu_s_per_sim_s': cpu_per_sim_s(recorded),
                            'cpu_ratio': cpu_per_sim_s(recorded) / results['cpu_s_per_sim_s'],
                            'slowdown': results['lockstep_formation_rtf'] / recorded['realtime_factor'],
                            'bag_close_wall_s': recorded['run']['bag_close_wall_s'],
                            'bag_close_cpu_s': recorded['run']['bag_close_cpu_s']}
    # the same run on Fast DDS's defaults instead of the fleet's profile
    defaults = median['formation_fastdds_defaults']
    results['lockstep_formation_rtf_fastdds_defaults'] = defaults['realtime_factor']
    results['cpu_s_per_sim_s_fastdds_defaults'] = cpu_per_sim_s(defaults)
    results['dds_profile_speedup'] = (results['lockstep_formation_rtf']
                                      / results['lockstep_formation_rtf_fastdds_defaults'])


def summarise_scale(results: dict, median: dict, counts: tuple[int, ...], scale_layouts: tuple[str, ...]) -> None:
    by_followers = {layout: {count: median[f'followers_{count}_{layout}']['realtime_factor'] for count in counts}
                    for layout in scale_layouts}
    results['lockstep_rtf_by_followers'] = by_followers
    cost = {layout: {count: cpu_per_sim_s(median[f'followers_{count}_{layout}']) / (count + 1) for count in counts}
            for layout in scale_layouts}
    results['lockstep_cost_per_vehicle'] = {
        layout: {count: {'cpu_s_per_vehicle_sim_s': value, 'vs_3_followers': value / found[min(counts)]}
                 for count, value in found.items()} for layout, found in cost.items()}
    if 12 in counts:
        fastest = max(scale_layouts, key=lambda layout: by_followers[layout][12])
        results['scale_12_vs_per_node'] = {'layout': fastest, 'ratio': by_followers[fastest][12]
                                           / results['lockstep_formation_rtf']}


def failure_line(error: str) -> str:
    """The line of a failed split run's output that says why (its first line if none does)."""
    lines = error.splitlines()
    return next((line for line in lines if 'run failed' in line), lines[0] if lines else error)


def summarise_splits(results: dict, median: dict, splits: dict, namespaces_missing: str | None) -> None:
    """Each split's median RTF and its ratio to the one-host split's; a split none of whose
    runs flew has no figure (its failures are in ``split_failures``)."""
    flown = [name for name in splits if name in median]
    results['split_rtf'] = {name: median[name]['realtime_factor'] for name in flown}
    results['split_two_hosts'] = namespaces_missing or 'measured'
    for name in flown if 'split_one_host' in flown else ():
        results['split_rtf'][f'{name}_vs_one_host'] = median[name]['realtime_factor'] / results['split_rtf'][
            'split_one_host']


def main(argv=None) -> int:
    from fleet_bringup.bench.bench_table import print_table
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    results.update(offline_single(10.0 if args.quick else 50.0))
    results.update(ga_throughput(2.0 if args.quick else 5.0, 20 if args.quick else 100))
    duration = 1.0 if args.quick else args.lockstep_duration
    plan = {'layouts': ('per-node',) if args.quick else ('per-node', 'per-vehicle', 'single'),
            'counts': (3,) if args.quick else (3, 6, 12, 24),
            'scale_layouts': ('single',) if args.quick else SCALE_LAYOUTS}
    runs, splits, namespaces_missing = fly_every_configuration(args, out, duration, plan, results)
    median = {name: median_run(found) for name, found in runs.items()}
    rtf_runs = {name: [m['realtime_factor'] for m in found] for name, found in runs.items()}
    results['lockstep_repeats'] = args.repeats
    summarise_layouts(results, median, rtf_runs, plan['layouts'])
    summarise_side_by_side(results, median)
    summarise_scale(results, median, plan['counts'], plan['scale_layouts'])
    results['lockstep_rtf_runs'] = rtf_runs
    summarise_splits(results, median, splits, namespaces_missing)
    (out / 'results.json').write_text(json.dumps(results, indent=2, default=str) + '\n')
    print_table(results, namespaces_missing)
    print(f'results in {out}/results.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
