"""``fleet cmd takeoff|go-to|land|status``: command a running fleet (``FleetCommander``)."""
from __future__ import annotations

import argparse
import json


def cmd_cmd(args: argparse.Namespace) -> int:
    from fleet_bringup.commander import CommandRefused, FleetCommander
    try:
        with FleetCommander(args.domain_id, timeout=args.timeout) as fleet:
            if args.cmd_command == 'takeoff':
                fleet.takeoff(args.height, args.duration, args.vehicle)
            elif args.cmd_command == 'land':
                fleet.land(args.duration, args.vehicle)
                if args.wait:
                    fleet.wait_landed(args.wait)
            elif args.cmd_command == 'go-to':
                fleet.go_to(args.x, args.y, args.z, args.yaw, args.duration, args.speed)
                if args.wait:
                    result = fleet.wait(args.wait)
                    print(f'reached: {result.distance:.3f} m from the goal')
            else:
                print(json.dumps(fleet.status()))
                return 0
    except (CommandRefused, TimeoutError) as error:
        print(f'fleet cmd {args.cmd_command}: {error}')
        return 1
    print(f'fleet cmd {args.cmd_command}: accepted')
    return 0


def add_parser(sub) -> None:
    cmd = sub.add_parser('cmd', help='command a running fleet: take off, go to, land, status')
    verbs = cmd.add_subparsers(dest='cmd_command', required=True, metavar='VERB')

    def common(parser):
        parser.add_argument('--domain-id', type=int, help="ROS_DOMAIN_ID (default: the environment's)")
        parser.add_argument('--timeout', type=float, default=30.0, help='wait for the planner this long [s]')
        parser.set_defaults(func=cmd_cmd)
        return parser

    takeoff = common(verbs.add_parser('takeoff', help='the fleet (or --vehicle) rises to HEIGHT'))
    takeoff.add_argument('height', type=float)
    takeoff.add_argument('--duration', type=float, default=0.0, help='seconds to get there (0: a step)')
    takeoff.add_argument('--vehicle', default='', help='one follower alone (default: the fleet)')
    go_to = common(verbs.add_parser('go-to', help="the leader's goal (the formation follows)"))
    for axis in ('x', 'y', 'z'):
        go_to.add_argument(axis, type=float)
    go_to.add_argument('--yaw', type=float, default=0.0)
    go_to.add_argument('--duration', type=float, default=0.0, help='seconds to get there')
    go_to.add_argument('--speed', type=float, default=0.0, help='m/s (with no duration; neither: a step)')
    go_to.add_argument('--wait', type=float, default=0.0, help='wait this long [s] for the goal to be reached')
    land = common(verbs.add_parser('land', help='the fleet (or --vehicle) descends to the ground'))
    land.add_argument('--duration', type=float, default=0.0, help='seconds to get down (0: at 0.5 m/s)')
    land.add_argument('--vehicle', default='')
    land.add_argument('--wait', type=float, default=0.0, help='wait this long [s] for the leader to rest')
    common(verbs.add_parser('status', help="the leader's position and the goal in flight, as JSON"))
