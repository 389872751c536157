"""``make realtime-check``: does the realtime fleet keep every vehicle flying on this host?

Runs ``fleet run SCENARIO --mode realtime`` (the paper formation, its full 120 s, by
default) ``--idle`` times on the host as it is and ``--busy`` times beside one CPU-bound
process (a Python busy loop, started and ended by PID), and judges each run against the
lockstep run of the same scenario (the offline simulation: the same code, and equal to the
distributed lockstep run to 1e-9 m, ``tests/test_fleet_run.py``):

* it flew: ``fleet run`` exited 0 with no failure, and no vehicle came below
  ``MIN_ALTITUDE`` after its take-off (the first sample above it);
* its final leader and pair distance errors are within ``ERROR_FACTOR`` times the
  lockstep run's (``max_final_leader_distance_error``, ``max_final_pair_distance_error``),
  or below ``ERROR_FLOOR``: lockstep's pair error at 120 s is 1e-10 m, a realtime run's
  1e-9 to 1e-8 m, and a factor between nanometres says nothing of the formation. Each
  run's ratios to lockstep are in the results, and the runs that pass without the floor
  are counted too (``strict``);
* its record holds at least ``MIN_RECORDED`` of each vehicle's ticks (the monitor's
  messages, completed from the controllers' publication logs: ``states_from_logs``).

Prints one line per run and ``n/N`` runs that pass; writes ``OUT/results.json`` (and each
run's directory, with what `fleet run` printed in ``fleet_run.log``). Exit
status 0 only if every run passed.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

MIN_ALTITUDE = 0.5  # m: below this after take-off a vehicle counts as fallen
ERROR_FACTOR = 3.0  # realtime final distance errors allowed, in multiples of lockstep's
ERROR_FLOOR = 1e-6  # m: final distance errors below this pass whatever lockstep's are
MIN_RECORDED = 0.95  # share of each vehicle's ticks the run's record must hold


def lowest_after_take_off(z: np.ndarray) -> float | None:
    """The lowest height after the first sample above ``MIN_ALTITUDE`` (missing samples
    skipped); None if the vehicle never took off."""
    z = z[np.isfinite(z)]
    above = np.flatnonzero(z > MIN_ALTITUDE)
    return float(np.min(z[above[0]:])) if above.size else None


def judge(run_dir: Path, code: int, lockstep: dict, ticks: int) -> dict:
    """One realtime run's verdict against the lockstep metrics."""
    from fleet_bringup.record.run_record import RunRecord
    result: dict = {'exit_code': code, 'failure': None, 'problems': [], 'passed': False, 'strict': False}
    metrics_path = run_dir / 'metrics.json'
    if not metrics_path.exists():
        result['problems'].append(f'no metrics.json (exit {code})')
        return result
    metrics = json.loads(metrics_path.read_text())
    result['failure'] = metrics['run']['failure']
    if code != 0 or metrics['run']['failure']:
        result['problems'].append(f"exit {code}: {metrics['run']['failure']}")
    if not (run_dir / 'trajectory.npz').exists():  # it failed before flying
        result['problems'].append('no trajectory.npz')
        return result
    record = RunRecord.load(run_dir / 'trajectory.npz')
    result['lowest_after_take_off'], result['recorded_share'] = {}, {}
    for name, vehicle in record.vehicles.items():
        lowest = lowest_after_take_off(vehicle.state[:, 2])
        result['lowest_after_take_off'][name] = lowest
        if lowest is None or lowest < MIN_ALTITUDE:
            result['problems'].append(f'{name}: lowest after take-off {lowest}')
        share = float(np.isfinite(vehicle.time).sum()) / ticks
        result['recorded_share'][name] = share
        if share < MIN_RECORDED:
            result['problems'].append(f'{name}: {share:.1%} of its ticks recorded')
    above_factor = []
    for key in ('max_final_leader_distance_error', 'max_final_pair_distance_error'):
        value, bound = metrics.get(key), ERROR_FACTOR * lockstep[key]
        result[key] = value
        result[f'{key}_vs_lockstep'] = None if value is None or not lockstep[key] else value / lockstep[key]
        if value is None or not value <= bound:
            above_factor.append(key)
            if value is None or not value < ERROR_FLOOR:
                result['problems'].append(f'{key} {value} > {ERROR_FACTOR:g} x lockstep {lockstep[key]:.3g}')
    result['loop_timing'] = metrics['run'].get('loop_timing', {})
    # the states the monitor missed, taken from the controllers' publication logs
    result['states_from_logs'] = metrics.get('states_from_logs', {})
    result['passed'] = not result['problems']
    result['strict'] = result['passed'] and not above_factor
    return result


@contextlib.contextmanager
def busy_loop(enabled: bool):
    """One CPU-bound child process while inside (none if not ``enabled``), ended by PID."""
    if not enabled:
        yield None
        return
    process = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        yield process
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('scenario', nargs='?', default='paper_formation')
    parser.add_argument('--duration', type=float, default=None, help="simulated s (default: the scenario's)")
    parser.add_argument('--idle', type=int, default=5, help='runs on the host as it is (default 5)')
    parser.add_argument('--busy', type=int, default=5, help='runs beside one busy-loop process (default 5)')
    parser.add_argument('--processes', default=None, help="fleet run's --processes (default: its realtime default)")
    parser.add_argument('--out', default='runs/realtime_check')
    args = parser.parse_args(argv)
    for name in ('idle', 'busy'):
        if getattr(args, name) < 0:
            parser.error(f'--{name}: must be >= 0, got {getattr(args, name)}')
    # SIGTERM ends the check as Ctrl-C does: the busy loop and the run in progress are ended
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        return check(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def ratio(result: dict, which: str) -> str:
    value = result.get(f'max_final_{which}_distance_error_vs_lockstep')
    return 'x ?' if value is None else f'{value:.3g} x lockstep'


def check(args: argparse.Namespace) -> int:
    """The runs ``args`` asks for, judged; 0 if every one passed."""
    from fleet_bringup.analysis.metrics import run_metrics
    from fleet_bringup.run.process_lifecycle import reserve_domain
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.sim.offline import simulate
    scenario = load_scenario(args.scenario, args.duration)
    lockstep = run_metrics(simulate(scenario), scenario)
    ticks = scenario.clock.ticks_for(scenario.duration)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fleet = str(Path(sys.executable).parent / 'fleet')
    runs = []
    plan = ['idle'] * args.idle + ['busy'] * args.busy
    # a domain id of its own for each run, all held to the end: a run's participants that
    # ended without saying so stay in the next run's discovery until their lease expires
    with contextlib.ExitStack() as domains:
        ids = [domains.enter_context(reserve_domain()) for _ in plan]
        for index, (load, domain) in enumerate(zip(plan, ids)):
            run_dir = out / f'run{index}_{load}'
            with busy_loop(load == 'busy'):
                env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
                started = time.monotonic()
                run_dir.mkdir(parents=True, exist_ok=True)
                with open(run_dir / 'fleet_run.log', 'w') as log:  # what `fleet run` printed
                    code = subprocess.run([fleet, 'run', args.scenario, '--mode', 'realtime', '--duration',
                                           str(scenario.duration), '--out', str(run_dir), '--quiet', '--no-figures', '--domain-id',
                                           str(domain), *(['--processes', args.processes] if args.processes else [])],
                                          env=env, stdout=log, stderr=subprocess.STDOUT).returncode
            result = {'run': run_dir.name, 'load': load, 'wall_s': time.monotonic() - started,
                      **judge(run_dir, code, lockstep, ticks)}
            runs.append(result)
            print(f"{run_dir.name:12s} {'pass' if result['passed'] else 'FAIL'}  leader error "
                  f"{result.get('max_final_leader_distance_error')} ({ratio(result, 'leader')}), pair error "
                  f"{result.get('max_final_pair_distance_error')} ({ratio(result, 'pair')}); "
                  f"{'; '.join(result['problems']) or 'flew'}", flush=True)
    passed, strict = sum(r['passed'] for r in runs), sum(r['strict'] for r in runs)
    summary = {'scenario': args.scenario, 'duration': scenario.duration, 'lockstep': {
        key: lockstep[key] for key in ('max_final_leader_distance_error', 'max_final_pair_distance_error')},
        'passed': passed, 'strict': strict, 'runs': runs}
    (out / 'results.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    print(f'realtime check: {passed}/{len(runs)} runs passed, {strict}/{len(runs)} within {ERROR_FACTOR:g} x '
          f'lockstep without the {ERROR_FLOOR:g} m floor (lockstep errors: leader '
          f"{lockstep['max_final_leader_distance_error']:.3g} m, pair {lockstep['max_final_pair_distance_error']:.3g} m);"
          f' results in {out}/results.json')
    return 0 if passed == len(runs) else 1


if __name__ == '__main__':
    sys.exit(main())
