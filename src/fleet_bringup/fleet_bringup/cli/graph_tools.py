"""``fleet param list|get|set|describe|dump`` and ``fleet node list|info``: the ``ros2 param``
and ``ros2 node`` verbs on a running graph (``--domain-id`` or ROS_DOMAIN_ID, LOCALHOST
discovery), through the standard parameter services and the graph. Output shapes follow
the ``ros2`` verbs; an unknown node, a refused set or a missing service exits 1 with the
reason.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from fleet_bringup.cli.topic_tools import GraphClient, TopicError, run_on_graph
from fleet_bringup.run.node_params import params_file_text
from fleet_bringup.run.startup import FOREIGN_ANNOUNCEMENT_PERIOD

TYPE_NAMES = {1: 'boolean', 2: 'integer', 3: 'double', 4: 'string', 5: 'byte array', 6: 'boolean array',
              7: 'integer array', 8: 'double array', 9: 'string array'}
VALUE_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                8: 'double_array_value', 9: 'string_array_value'}


def parameter_value(value) -> Any:
    """The Python value of an rcl_interfaces/ParameterValue (None if not set)."""
    field = VALUE_FIELDS.get(value.type)
    if field is None:
        return None
    result = getattr(value, field)
    return list(result) if hasattr(result, '__len__') and not isinstance(result, str) else result


class ParameterClient:
    """The parameter services of ``node`` (a full name), waited for up to ``timeout``."""

    def __init__(self, client: GraphClient, node: str, timeout: float) -> None:
        from rclpy.parameter_client import AsyncParameterClient
        self.graph, self.node = client, node
        self.client = AsyncParameterClient(client.node, node)
        if not self.client.wait_for_services(timeout):
            raise TopicError(f'node {node!r} not found (no parameter services within {timeout:g} s)')

    def call(self, future, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            self.graph.executor.spin_once(timeout_sec=0.05)
        if not future.done():
            raise TopicError(f'{self.node}: no answer from its parameter service within {timeout:g} s')
        return future.result()

    def names(self) -> list[str]:
        return sorted(self.call(self.client.list_parameters()).result.names)

    def values(self, names: list[str]) -> dict[str, Any]:
        values = self.call(self.client.get_parameters(names)).values
        return {name: parameter_value(value) for name, value in zip(names, values)}

    def descriptors(self, names: list[str]):
        return self.call(self.client.describe_parameters(names)).descriptors


def typed_value(text: str, type_id: int) -> Any:
    """A command-line value for a parameter of type ``type_id`` (YAML, ints widened to double)."""
    value = yaml.safe_load(text)
    if type_id == 3 and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if type_id == 8 and isinstance(value, list):
        return [float(v) for v in value]
    return value


def parameters_for(node: str, document: Any) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` in a params YAML document (its full name, its
    name without the leading /, or ``/**``), nested mappings flattened to dotted names."""
    if not isinstance(document, dict):
        raise TopicError(f'params file: expected a mapping of node names, got {document!r}')
    found: dict[str, Any] = {}

    def flatten(prefix: str, values: Any) -> None:
        for key, value in values.items():
            if isinstance(value, dict):
                flatten(f'{prefix}{key}.', value)
            else:
                found[f'{prefix}{key}'] = value

    for key in ('/**', node.lstrip('/'), node):
        section = document.get(key)
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            flatten('', section['ros__parameters'])
    if not found:
        raise TopicError(f'params file: no ros__parameters for {node} (nor for /**)')
    return found


def cmd_param(args: argparse.Namespace, client: GraphClient) -> int:
    from rclpy.parameter import Parameter
    params = ParameterClient(client, args.node, args.timeout)
    if args.param_command == 'list':
        for name in params.names():
            print(f'  {name}')
    elif args.param_command == 'get':
        descriptor = params.descriptors([args.name])[0]
        value = params.values([args.name])[args.name]
        if value is None:
            raise TopicError(f'{args.node}: parameter {args.name!r} not set')
        print(f'{TYPE_NAMES[descriptor.type].capitalize()} value is: {value}')
    elif args.param_command == 'set':
        descriptor = params.descriptors([args.name])[0]
        if descriptor.type == 0:
            raise TopicError(f'{args.node}: no parameter {args.name!r}')
        value = typed_value(args.value, descriptor.type)
        result = params.call(params.client.set_parameters([Parameter(args.name, value=value)])).results[0]
        if not result.successful:
            print(f'Setting parameter failed: {result.reason}', file=sys.stderr)
            return 1
        print('Set parameter successful')
    elif args.param_command == 'load':
        wanted = parameters_for(args.node, yaml.safe_load(Path(args.file).read_text()))
        descriptors = dict(zip(wanted, params.descriptors(list(wanted))))
        failed = 0
        for name, value in wanted.items():  # one at a time, as ros2 param load: each answer printed
            result = params.call(params.client.set_parameters(
                [Parameter(name, value=typed_value(yaml.safe_dump(value), descriptors[name].type))])).results[0]
            print(f'Set parameter {name} successful' if result.successful
                  else f'Set parameter {name} failed: {result.reason}')
            failed += not result.successful
        return 1 if failed else 0
    elif args.param_command == 'describe':
        for descriptor in params.descriptors(args.names):
            print(describe_text(descriptor))
    elif args.param_command == 'dump':
        names = [n for n in params.names() if n != 'use_sim_time' or args.include_use_sim_time]
        text = params_file_text(args.node, params.values(names))
        if args.output:
            Path(args.output).write_text(text)
            print(f'parameters of {args.node} written to {args.output}')
        else:
            print(text, end='')
    return 0


def describe_text(descriptor) -> str:
    lines = [f'Parameter name: {descriptor.name}', f'  Type: {TYPE_NAMES.get(descriptor.type, "not set")}',
             f'  Description: {descriptor.description}', '  Constraints:']
    if descriptor.read_only:
        lines.append('    Read only: true')
    for limits in descriptor.floating_point_range or descriptor.integer_range:
        lines += [f'    Min value: {limits.from_value}', f'    Max value: {limits.to_value}']
    return '\n'.join(lines)


# s without a new node before the list is taken as complete: discovery comes in bursts, and
# a participant whose reply to this tool's first announcement was lost is learnt of at its
# own next announcement
NODE_SETTLE = FOREIGN_ANNOUNCEMENT_PERIOD + 0.5


def node_names(client: GraphClient, timeout: float) -> list[str]:
    """Fully qualified names of the graph's nodes (this tool's own left out), once no new
    one has appeared for ``NODE_SETTLE`` s (or at ``timeout``)."""
    deadline, last, stable_since = time.monotonic() + timeout, None, time.monotonic()
    while time.monotonic() < deadline:
        current = sorted(f'{ns.rstrip("/")}/{name}' for name, ns in client.node.get_node_names_and_namespaces()
                         if name != client.node.get_name())
        if current != last:
            last, stable_since = current, time.monotonic()
        elif current and time.monotonic() - stable_since >= NODE_SETTLE:
            break
        client.executor.spin_once(timeout_sec=0.1)
    return last or []


def cmd_node(args: argparse.Namespace, client: GraphClient) -> int:
    names = node_names(client, args.timeout)
    if args.node_command == 'list':
        for name in names:
            print(name)
        return 0
    if args.node not in names:
        raise TopicError(f'unknown node {args.node!r} (the graph has {", ".join(names) or "none"})')
    namespace, _, name = args.node.rpartition('/')
    namespace = namespace or '/'
    graph = client.node
    sections = (('Subscribers', graph.get_subscriber_names_and_types_by_node(name, namespace)),
                ('Publishers', graph.get_publisher_names_and_types_by_node(name, namespace)),
                ('Service Servers', graph.get_service_names_and_types_by_node(name, namespace)))
    print(args.node)
    for title, entries in sections:
        print(f'  {title}:')
        for topic, types in sorted(entries):
            print(f'    {topic}: {", ".join(types)}')
    return 0


def add_parsers(sub) -> None:
    def common(parser):
        parser.add_argument('--domain-id', type=int, help="ROS_DOMAIN_ID (default: the environment's)")
        parser.add_argument('--timeout', type=float, default=10.0, help='discovery / service time limit [s]')
        return parser

    param = sub.add_parser('param', help="a node's parameters on a running graph (as ros2 param)")
    param_sub = param.add_subparsers(dest='param_command', required=True, metavar='VERB')
    common(param_sub.add_parser('list', help='parameter names')).add_argument('node')
    get = common(param_sub.add_parser('get', help='one value'))
    get.add_argument('node')
    get.add_argument('name')
    setter = common(param_sub.add_parser('set', help='set one value (refused values print the reason, exit 1)'))
    setter.add_argument('node')
    setter.add_argument('name')
    setter.add_argument('value', help='YAML value, e.g. 3.0')
    load = common(param_sub.add_parser('load', help="set the node's values of a params YAML (as param dump writes)"))
    load.add_argument('node')
    load.add_argument('file')
    describe = common(param_sub.add_parser('describe', help='type, description, range, read-only'))
    describe.add_argument('node')
    describe.add_argument('names', nargs='+')
    dump = common(param_sub.add_parser('dump', help='every value as a params YAML (--params-file reads it)'))
    dump.add_argument('node')
    dump.add_argument('--output', help='write to this file instead of stdout')
    dump.add_argument('--include-use-sim-time', action='store_true')
    param.set_defaults(func=lambda args: run_on_graph(cmd_param, args, 'param'))

    node = sub.add_parser('node', help='nodes of a running graph (as ros2 node)')
    node_sub = node.add_subparsers(dest='node_command', required=True, metavar='VERB')
    common(node_sub.add_parser('list', help=f'fully qualified node names, once no new one has appeared for '
                                            f'{NODE_SETTLE:g} s'))
    common(node_sub.add_parser('info', help="a node's subscriptions, publications and services")).add_argument('node')
    node.set_defaults(func=lambda args: run_on_graph(cmd_node, args, 'node'))
