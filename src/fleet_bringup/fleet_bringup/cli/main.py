"""``fleet``: the command line of the project (see ``fleet --help``)."""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import argparse
import csv
import json
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Sequence

from fleet_common.validation import ConfigError

EXIT_CONFIG_ERROR = 2
SWEEP_SHORTCUTS = {'alpha': 'controller.fsmc.alpha'}


def _parse_sweep(text: str) -> tuple[str, list[float]]:
    if '=' not in text:
        raise ConfigError(f'--sweep: expected KEY=V1,V2,..., got {text!r}')
    key, values = text.split('=', 1)
    try:
        numbers = [float(v) for v in values.split(',') if v.strip()]
    except ValueError:
        raise ConfigError(f'--sweep: values must be numbers, got {values!r}') from None
    if not numbers:
        raise ConfigError(f'--sweep: no values given for {key!r}')
    return key, numbers


def _sim_one(job: tuple[str, float | None, str | None, dict[str, Any], str | None, bool]):
    from fleet_bringup.analysis.report import write_report
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.sim.offline import simulate
    scenario_name, duration, params, overrides, out, progress = job
    scenario = load_scenario(scenario_name, duration, params, overrides)
    bar = None
    callback = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=scenario.clock.ticks_for(scenario.duration), unit='tick', desc=scenario.name,
                   mininterval=0.5, file=sys.stderr)

        def callback(k, total):
            bar.n = k
            bar.refresh()
    record = simulate(scenario, callback)
    if bar is not None:
        bar.n = bar.total
        bar.close()
    metrics = write_report(record, scenario, Path(out)) if out else None
    return record, metrics


def _changes_override(scenario, texts: Sequence[str]) -> dict[str, Any]:
    """``--set`` options as a ``parameter_changes`` override (after the scenario's own)."""
    from fleet_common.parameter_changes import parse_set_option
    if not texts:
        return {}
    changes = [*scenario.parameter_changes, *(parse_set_option(text) for text in texts)]
    return {'parameter_changes': [{'time': c.time, 'node': c.node, 'name': c.name, 'value': c.value}
                                  for c in changes]}


def _commands_override(path: str | None) -> dict[str, Any]:
    """A run's live commands (``--commands METRICS_JSON``) as a ``commands`` override."""
    from formation_planner.commands import replayable
    if path is None:
        return {}
    try:
        applied = json.loads(Path(path).read_text()).get('commands', [])
    except (OSError, json.JSONDecodeError, AttributeError) as error:
        raise ConfigError(f'--commands: cannot read the commands of {path!r}: {error}') from None
    return {'commands': replayable(applied)}


def cmd_sim(args: argparse.Namespace) -> int:
    from fleet_bringup.scenario import load_scenario
    out = Path(args.out)
    # validate everything before running anything
    changes = _changes_override(load_scenario(args.scenario, args.duration, args.params), args.changes)
    changes.update(_commands_override(args.commands))
    load_scenario(args.scenario, args.duration, args.params, changes)
    if not args.sweep:
        _, metrics = _sim_one((args.scenario, args.duration, args.params, changes, str(out), not args.quiet))
        print(json.dumps({k: metrics[k] for k in ('iae', 'wall_time_s', 'realtime_factor') if k in metrics}))
        print(f'report written to {out}/metrics.json')
        return 0
    key, values = _parse_sweep(args.sweep)
    dotted = SWEEP_SHORTCUTS.get(key, key)
    for value in values:
        load_scenario(args.scenario, args.duration, args.params, {**changes, dotted: value})
    jobs = [(args.scenario, args.duration, args.params, {**changes, dotted: value}, str(out / f'{key}_{value:g}'),
             False) for value in values]
    with ProcessPoolExecutor(max_workers=min(args.workers, len(jobs))) as pool:
        results = list(pool.map(_sim_one, jobs))
    rows = [_sweep_row(key, value, metrics) for value, (_, metrics) in zip(values, results)]
    _write_sweep(rows, key, out)
    from fleet_bringup.analysis.figures import single_vehicle_figures
    single_vehicle_figures({f'{key}={value:g}': record.leader for value, (record, _) in zip(values, results)},
                           out / 'figures')
    print(_format_table(rows))
    print(f'sweep written to {out}/sweep.csv and {out}/sweep.json')
    return 0


def _sweep_row(key: str, value: float, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {key: value}
    for name in ('iae', 'iae_x', 'iae_y', 'iae_z', 'rise_time_z', 'settling_time_z', 'overshoot_z', 'diverged'):
        row[name] = metrics.get(name)
    for axis, error in (metrics.get('max_abs_error_after_perturbation') or {}).items():
        row[f'max_err_after_pert_{axis}'] = error
    row['control_effort'] = (metrics.get('control_effort') or {}).get('total')
    row['wall_time_s'] = metrics.get('wall_time_s')
    return row


def _write_sweep(rows: list[dict[str, Any]], key: str, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / 'sweep.json').write_text(json.dumps(rows, indent=2) + '\n')
    with open(out / 'sweep.csv', 'w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _format_table(rows: list[dict[str, Any]]) -> str:
    keys = list(rows[0])
    lines = [' | '.join(keys)]
    for row in rows:
        lines.append(' | '.join('-' if row[k] is None else (f'{row[k]:.4g}' if isinstance(row[k], float) else str(row[k]))
                                for k in keys))
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='fleet', description='FSMC quadrotor fleet: simulate, run on ROS 2, record, report.')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')

    sim = sub.add_parser('sim', help='run a scenario offline (one process, no ROS)')
    sim.add_argument('scenario', help='shipped scenario name or path to a YAML file')
    sim.add_argument('--out', default='runs/sim', help='output directory (default runs/sim)')
    sim.add_argument('--duration', type=float, help='override the scenario duration [s]')
    sim.add_argument('--params', help='controller params YAML (e.g. a tuned best_params.yaml)')
    sim.add_argument('--sweep', help='KEY=V1,V2,...: one run per value (alpha, sample_time or a dotted key)')
    sim.add_argument('--workers', type=int, default=os.cpu_count() or 1, help='parallel runs for --sweep')
    sim.add_argument('--set', action='append', default=[], metavar='T:NODE:NAME=VALUE', dest='changes',
                     help='schedule a parameter change, as fleet run --set (repeatable)')
    sim.add_argument('--commands', metavar='METRICS_JSON',
                     help="replay a run's live commands (its metrics.json `commands`) at their planner ticks")
    sim.add_argument('--quiet', action='store_true', help='no progress bar')
    sim.set_defaults(func=cmd_sim)

    scenarios = sub.add_parser('scenarios', help='list the shipped scenarios')
    scenarios.set_defaults(func=cmd_scenarios)

    from fleet_bringup.analysis import formation_study
    from fleet_bringup.cli import cmd_verb, graph_tools, run_verb, topic_tools
    from fleet_bringup.record import bags
    from fleet_bringup.tune import tuning
    run_verb.add_run_parser(sub)
    tuning.add_tune_parser(sub)
    formation_study.add_parser(sub)
    bags.add_parsers(sub)
    topic_tools.add_parser(sub)
    graph_tools.add_parsers(sub)
    cmd_verb.add_parser(sub)
    return parser


def cmd_scenarios(args: argparse.Namespace) -> int:
    from fleet_bringup.scenario import load_scenario, shipped_scenarios
    for name in shipped_scenarios():
        print(f'{name:28s} {load_scenario(name).description}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as error:
        print(f'fleet: error: {error}', file=sys.stderr)
        return EXIT_CONFIG_ERROR
    except BrokenPipeError:  # the reader went away (fleet param list | head): nothing more to say
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:  # Ctrl-C where no command handles it (fleet run does): no traceback
        print('fleet: interrupted', file=sys.stderr)
        return 128 + signal.SIGINT


def entry() -> None:
    """The ``fleet`` executable: ``main``, then the end of the process without the
    interpreter's teardown (about a second here after a run; everything is written by then)."""
    from fleet_common.process_setup import end_without_teardown
    end_without_teardown(main())


if __name__ == '__main__':
    entry()
