"""Which processes a ``fleet run`` starts: nodes grouped by layout (per-node,
per-vehicle, single), each group's command line and params files, and the CPU each
vehicle's processes are pinned to (``--cpu-affinity vehicle``)."""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from fleet_bringup.run.idle_spin import DEFAULT as IDLE_DEFAULT
from fleet_bringup.run.node_params import node_parameters, params_file_text
from fleet_bringup.scenario import Scenario
from fleet_common.validation import ConfigError

EXECUTABLES = {'dynamics': 'dynamics_node', 'controller': 'controller_node', 'planner': 'planner_node',
               'display': 'display_node'}


@dataclass
class NodeProcess:
    name: str  # fully qualified node name, e.g. /uav1/controller
    args: list[str]
    log_path: Path
    process: subprocess.Popen | None = None
    log: object = None
    restarts: int = 0
    cpus: tuple[int, ...] | None = None  # CPU affinity (None: the scheduler's choice)

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process else None


def executable(name: str) -> str:
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


RECORD_COMPRESSIONS = ('zstd', 'none')  # a bag's MCAP chunks (bag_recorder)
LAYOUTS = ('per-node', 'per-vehicle', 'single')


def default_layout(mode: str) -> str:
    """Lockstep: a process per node, the reference layout. Realtime: a process per
    vehicle with its controller on board (measured the most robust, docs/protocol.md)."""
    return 'per-vehicle' if mode == 'realtime' else 'per-node'


def runs_onboard(layout: str) -> bool:
    """Whether each vehicle's dynamics node steps its controller in its own process
    (``DynamicsNode.attach_controller``): wherever a vehicle's nodes share one."""
    return layout != 'per-node'


AFFINITIES = ('vehicle', 'none')


def group_nodes(names: list[str], layout: str) -> list[list[str]]:
    """Which nodes share a process: one each, one per vehicle (+ the planner), or all."""
    if layout == 'per-node':
        return [[name] for name in names]
    if layout == 'single':
        return [list(names)]
    groups: dict[str, list[str]] = {}
    for name in names:
        parts = name.strip('/').split('/')
        groups.setdefault(parts[0] if len(parts) == 2 else name, []).append(name)
    return list(groups.values())


def vehicle_of(group: list[str]) -> str | None:
    """The vehicle whose nodes a process hosts; None for the planner or several vehicles."""
    parts = [name.strip('/').split('/') for name in group]
    owners = {p[0] for p in parts if len(p) == 2}
    return owners.pop() if len(owners) == 1 and all(len(p) == 2 for p in parts) else None


def vehicle_cpus(groups: list[list[str]], vehicles: list[str], cpus: list[int]) -> list[int | None]:
    """The CPU of each process group (None: not pinned). A vehicle whose nodes run in
    several processes (per-node) gets all of them on one CPU, the vehicles taking the
    CPUs in turn: its dynamics and controller wake each other every tick, and a wake-up
    on the other core costs an inter-processor interrupt and a cold cache
    (docs/performance.md). The planner, processes of several vehicles, a vehicle in one
    process, and everything on fewer than two CPUs stay free."""
    owners = [vehicle_of(group) for group in groups]
    if len(cpus) < 2:
        return [None] * len(groups)
    return [cpus[vehicles.index(v) % len(cpus)] if v is not None and owners.count(v) > 1 else None
            for v in owners]


def plan_processes(scenario: Scenario, mode: str, out: Path, only: list[str] | None,
                   layout: str = 'per-node', affinity: str = 'vehicle',
                   allowed_publishers: Iterable[str] = ()) -> list[NodeProcess]:
    if layout not in LAYOUTS:
        raise ConfigError(f'--processes: expected one of {list(LAYOUTS)}, got {layout!r}')
    if affinity not in AFFINITIES:
        raise ConfigError(f'--cpu-affinity: expected one of {list(AFFINITIES)}, got {affinity!r}')
    params_dir = out / 'params'
    logs = out / 'logs'
    params_dir.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    params_paths = {}
    onboard = runs_onboard(layout)
    for node, parameters in node_parameters(scenario, mode, onboard, allowed_publishers).items():
        params_paths[node] = params_dir / f'{node.strip("/").replace("/", "_")}.yaml'
        params_paths[node].write_text(params_file_text(node, parameters))
    names = list(params_paths)
    if only:
        wanted = set()
        for item in only:
            item = item.strip().strip('/')
            matches = [n for n in names if n.strip('/') == item or n.strip('/').startswith(item + '/')]
            if not matches:
                raise ConfigError(f'--only: no node named {item!r}; nodes are {names}')
            wanted.update(matches)
        names = [n for n in names if n in wanted]
        halves = [v.name for v in scenario.vehicles if (f'/{v.name}/dynamics' in wanted) != (f'/{v.name}/controller' in wanted)]
        if onboard and halves:
            raise ConfigError(f'--only: with --processes {layout} a vehicle\'s controller runs on board its '
                              f'dynamics process; name both or neither of {halves[0]} (or use --processes per-node)')
    planned = []
    groups = group_nodes(names, layout)
    cpus = vehicle_cpus(groups, [v.name for v in scenario.vehicles], sorted(os.sched_getaffinity(0))) \
        if affinity == 'vehicle' else [None] * len(groups)
    for group, cpu in zip(groups, cpus):
        label = '_'.join(n.strip('/').replace('/', '_') for n in group) if len(group) < 4 else 'fleet'
        if len(group) == 1:
            parts = group[0].strip('/').split('/')
            namespace, kind = ('/' + parts[0], parts[1]) if len(parts) == 2 else ('/', parts[0])
            args = [executable(EXECUTABLES[kind]), '--ros-args', '-r', f'__ns:={namespace}', '-r', f'__node:={kind}',
                    '--params-file', str(params_paths[group[0]])]
        else:
            args = [executable('fleet_container'), '--nodes', ','.join(group), '--ros-args']
            for node in group:
                args += ['--params-file', str(params_paths[node])]
        planned.append(NodeProcess(','.join(group), args, logs / f'{label}.log', cpus=None if cpu is None else (cpu,)))
    return planned


@dataclass
class RunOptions:
    scenario: Scenario
    out: Path
    mode: str = 'lockstep'
    domain_id: int | None = None
    only: list[str] | None = None
    progress: bool = True
    restart: bool = False
    record: bool = False
    record_topics: list[str] | None = None
    record_compression: str = 'zstd'  # the bag's MCAP chunks: zstd or none
    allowed_publishers: list[str] = field(default_factory=list)  # outside nodes admitted on input topics
    layout: str | None = None  # None: default_layout(mode)
    affinity: str = 'vehicle'
    cpu_idle: str = IDLE_DEFAULT  # 'spin': keep idle CPUs awake (fleet_bringup.run.idle_spin)
    figures: bool = True  # False: the report without its figures (--no-figures)
    foxglove: int | None = None  # the port of a live Foxglove server on 127.0.0.1 (0: any free one)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.layout is None:
            self.layout = default_layout(self.mode)
