"""``fleet run``: its options, checked and turned into the run's options (``RunOptions``),
then the run (:func:`fleet_bringup.run.orchestrator.run_fleet`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from fleet_bringup.live import FOXGLOVE_PORT
from fleet_bringup.run.idle_spin import CHOICES as IDLE_CHOICES
from fleet_bringup.run.idle_spin import DEFAULT as IDLE_DEFAULT
from fleet_bringup.run.process_plan import AFFINITIES, LAYOUTS, RECORD_COMPRESSIONS, RunOptions
from fleet_bringup.scenario import load_scenario
from fleet_common.validation import ConfigError


def add_run_parser(sub) -> None:
    run = sub.add_parser('run', help='run a scenario as a distributed ROS 2 fleet (one process per node)')
    run.add_argument('scenario', help='shipped scenario name or path to a YAML file')
    run.add_argument('--out', default='runs/run', help='output directory (default runs/run)')
    run.add_argument('--duration', type=float, help='override the scenario duration [s]')
    run.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    run.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one is reserved)')
    run.add_argument('--only', help='comma-separated nodes to start here (e.g. planner,display,uav1): the rest runs elsewhere')
    run.add_argument('--params', help='controller params YAML (e.g. a tuned best_params.yaml)')
    run.add_argument('--processes', choices=LAYOUTS,
                     help='how nodes share OS processes (default: per-node in lockstep; per-vehicle in realtime, '
                          "each vehicle's controller stepped on board its dynamics)")
    run.add_argument('--cpu-affinity', choices=AFFINITIES, default='vehicle',
                     help="vehicle (default): a vehicle's processes share one CPU, vehicles take the CPUs in "
                          'turn; none: the scheduler places every process')
    run.add_argument('--cpu-idle', choices=IDLE_CHOICES, default=IDLE_DEFAULT,
                     help='sleep (default): leave idle CPUs alone; spin: a SCHED_IDLE busy loop per CPU keeps them '
                          'from halting between ticks (faster lockstep per-node runs on some VMs, slower with '
                          '--record; see README)')
    run.add_argument('--restart', action='store_true', help='restart a node that dies instead of failing')
    run.add_argument('--allow-publisher', action='append', default=[], metavar='NODE',
                     help='admit an outside node (e.g. /my_steering) as a publisher on the fleet\'s input topics; '
                          'any other ends the run (repeatable)')
    run.add_argument('--set', action='append', default=[], metavar='T:NODE:NAME=VALUE', dest='changes',
                     help='schedule a parameter change, e.g. 10:/uav1/controller:fsmc.k_z=3 (at the first '
                          'planner tick at or after T s; repeatable; as a scenario\'s parameter_changes)')
    run.add_argument('--record', action='store_true', help='record a rosbag2 (MCAP) bag in OUT/bag')
    run.add_argument('--topics', help='comma-separated topics to record (default: all fleet topics)')
    run.add_argument('--record-compression', choices=RECORD_COMPRESSIONS, default='zstd',
                     help="the bag's MCAP chunks: zstd (default, as rosbag2's MCAP storage) or none")
    run.add_argument('--display-rate', type=float, metavar='HZ',
                     help="the display node's frames per second of sim time (/fleet/markers, <ns>/pose); 0: no "
                          "display node (default: the scenario's display.rate, 20)")
    run.add_argument('--foxglove', nargs='?', type=int, const=FOXGLOVE_PORT, metavar='PORT',
                     help=f'serve the Foxglove WebSocket protocol on 127.0.0.1:PORT (default {FOXGLOVE_PORT}; 0: any '
                          'free port): every fleet topic, the nodes\' parameters, /goal_pose from the client')
    run.add_argument('--quiet', action='store_true', help='no progress bar')
    run.add_argument('--no-figures', action='store_false', dest='figures',
                     help='metrics.json and trajectory.npz only (`fleet report` draws the figures later from a bag)')
    run.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from fleet_common.parameter_changes import parse_set_option
    overrides = {} if args.display_rate is None else {'display.rate': args.display_rate}
    scenario = load_scenario(args.scenario, args.duration, args.params, overrides)
    scenario = scenario.with_parameter_changes([parse_set_option(text) for text in args.changes])
    if args.record and (Path(args.out) / 'bag').exists():
        raise ConfigError(f'--record: {Path(args.out) / "bag"} exists already; choose another --out or remove it')
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError(f'--domain-id: must be in [0, 232], got {args.domain_id}')
    options = RunOptions(scenario=scenario, out=Path(args.out), mode=args.mode, domain_id=args.domain_id,
                         only=args.only.split(',') if args.only else None, progress=not args.quiet,
                         restart=args.restart, record=args.record, layout=args.processes,
                         affinity=args.cpu_affinity, cpu_idle=args.cpu_idle,
                         record_topics=args.topics.split(',') if args.topics else None,
                         record_compression=args.record_compression, allowed_publishers=args.allow_publisher,
                         figures=args.figures, foxglove=args.foxglove)
    from fleet_bringup.run.orchestrator import run_fleet
    return run_fleet(options)
