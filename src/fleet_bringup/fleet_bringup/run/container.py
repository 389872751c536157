"""``fleet_container``: several fleet nodes in one process sharing one executor.

The Python counterpart of a ROS 2 component container: ``fleet_container --nodes
/uav0/dynamics,/uav0/controller --ros-args --params-file A --params-file B``. Each node
keeps its own name, namespace and parameters, so topics and results are those of the
one-process-per-node layout.
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import functools
import sys

from fleet_common.node_main import run_nodes


def node_classes() -> dict:
    from fleet_display.display_node import DisplayNode
    from formation_planner.planner_node import PlannerNode
    from fsmc_controller.controller_node import ControllerNode
    from fsmc_dynamics.dynamics_node import DynamicsNode
    return {'dynamics': DynamicsNode, 'controller': ControllerNode, 'planner': PlannerNode, 'display': DisplayNode}


def parse_nodes(text: str) -> list[tuple[str, str]]:
    """'/uav0/dynamics,/planner' -> [('/uav0', 'dynamics'), ('/', 'planner')]."""
    specs = []
    for item in text.split(','):
        parts = item.strip().strip('/').split('/')
        kind = parts[-1]
        if kind not in ('dynamics', 'controller', 'planner', 'display') or len(parts) > 2:
            raise SystemExit(f'fleet_container: bad node {item!r}; expected [/NS/]dynamics|controller|planner|display')
        specs.append(('/' + parts[0] if len(parts) == 2 else '/', kind))
    return specs


def link_onboard(nodes) -> None:
    """On board: each vehicle's dynamics node steps its controller
    (``DynamicsNode.attach_controller``); both must be here with ``onboard`` set."""
    by_namespace: dict[str, dict] = {}
    for node in nodes:
        by_namespace.setdefault(node.get_namespace(), {})[node.get_name()] = node
    for namespace, kinds in by_namespace.items():
        pair = kinds.get('dynamics'), kinds.get('controller')
        flags = [getattr(node, 'onboard', False) for node in pair if node is not None]
        if not any(flags):
            continue
        if None in pair or not all(flags):
            raise SystemExit(f'fleet_container: onboard needs {namespace}/dynamics and {namespace}/controller in '
                             'one process, both with onboard:=true')
        pair[0].attach_controller(pair[1])


def main(args=None) -> None:
    argv = list(sys.argv[1:] if args is None else args)
    if '--nodes' not in argv:
        raise SystemExit('usage: fleet_container --nodes NS/KIND[,NS/KIND...] [--ros-args ...]')
    index = argv.index('--nodes')
    specs = parse_nodes(argv[index + 1])
    ros_args = argv[:index] + argv[index + 2:]
    classes = node_classes()
    factories = [functools.partial(classes[kind], namespace=namespace) for namespace, kind in specs]
    run_nodes(factories, ['fleet_container', *ros_args], link=link_onboard)


if __name__ == '__main__':
    main()
