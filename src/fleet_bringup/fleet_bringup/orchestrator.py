"""``fleet run``: the distributed fleet, one OS process per node, on an isolated domain.

Steps: validate the scenario (nothing starts on a bad file); choose a ROS_DOMAIN_ID
(``--domain-id`` or one reserved with ros-jazzy-domain-coordinator) and LOCALHOST
discovery; write one params file per node; start each node with ``--ros-args``; wait
for the graph; run with a progress bar; stop at the duration; shut down (SIGINT, then
SIGTERM, then SIGKILL, each child by PID); write metrics.json and figures.
Exit codes: 0 done, 1 a node crashed or stalled, 2 bad scenario, 130/143 interrupted.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fsmc_dynamics import CPU_AFFINITY_VARIABLE
from fsmc_dynamics.validation import ConfigError

from .idle_spin import CHOICES as IDLE_CHOICES, DEFAULT as IDLE_DEFAULT, start_spinners, stop_spinners
from .node_params import node_parameters, params_file_text
from .scenario import Scenario, load_scenario

SHUTDOWN_STEPS = ((signal.SIGINT, 3.0), (signal.SIGTERM, 1.5), (signal.SIGKILL, 1.0))
EXECUTABLES = {'dynamics': 'dynamics_node', 'controller': 'controller_node', 'planner': 'planner_node'}


class RunFailed(RuntimeError):
    pass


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


LAYOUTS = ('per-node', 'per-vehicle', 'single')
AFFINITIES = ('vehicle', 'none')
PEER_MONITOR_WAIT = 10.0  # s: --only, waiting to see the other orchestrator's monitor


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
                   layout: str = 'per-node', affinity: str = 'vehicle') -> list[NodeProcess]:
    if layout not in LAYOUTS:
        raise ConfigError(f'--processes: expected one of {list(LAYOUTS)}, got {layout!r}')
    if affinity not in AFFINITIES:
        raise ConfigError(f'--cpu-affinity: expected one of {list(AFFINITIES)}, got {affinity!r}')
    params_dir = out / 'params'
    logs = out / 'logs'
    params_dir.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    params_paths = {}
    for node, parameters in node_parameters(scenario, mode).items():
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


def child_environment(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def start(node: NodeProcess, env: dict[str, str], append: bool = False, extra_args: list[str] = ()) -> None:
    node.log = open(node.log_path, 'a' if append else 'w')
    if node.cpus is not None:
        env = {**env, CPU_AFFINITY_VARIABLE: ','.join(map(str, node.cpus))}
    node.process = subprocess.Popen([*node.args, *extra_args], env=env, stdout=node.log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a live process (Linux /proc)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


ORCHESTRATOR = 'fleet (orchestrator: monitor, recorder)'


def _cpu_by_process(nodes: list[NodeProcess]) -> dict[str, float | None]:
    """CPU seconds so far of each node process and of this one."""
    cpu = {n.name: cpu_seconds(n.pid) for n in nodes if n.process is not None}
    cpu[ORCHESTRATOR] = cpu_seconds(os.getpid())
    return cpu


def stop_all(nodes: list[NodeProcess]) -> dict[str, int | None]:
    """SIGINT, then SIGTERM, then SIGKILL, to each child by PID; returns exit codes."""
    running = [n for n in nodes if n.process is not None and n.process.poll() is None]
    for sig, grace in SHUTDOWN_STEPS:
        for node in running:
            with contextlib.suppress(ProcessLookupError):
                os.kill(node.process.pid, sig)
        deadline = time.monotonic() + grace
        for node in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                node.process.wait(timeout=max(0.0, deadline - time.monotonic()))
        running = [n for n in running if n.process.poll() is None]
        if not running:
            break
    for node in nodes:
        if node.log:
            node.log.close()
            node.log = None
    return {n.name: (n.process.returncode if n.process else None) for n in nodes}


def log_tail(node: NodeProcess, lines: int = 15) -> str:
    try:
        text = node.log_path.read_text(errors='replace').splitlines()
    except OSError:
        return '(no log)'
    return '\n'.join(text[-lines:])


class Interrupted(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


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
    layout: str = 'per-node'
    affinity: str = 'vehicle'
    cpu_idle: str = IDLE_DEFAULT  # 'spin': keep idle CPUs awake (fleet_bringup.idle_spin)
    extra: dict = field(default_factory=dict)


def run_fleet(options: RunOptions) -> int:
    """Run the fleet; returns the process exit code."""
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        domain = options.domain_id
        if domain is None:
            from domain_coordinator import domain_id
            domain = stack.enter_context(domain_id())
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        print(f'fleet: ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE='
              f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]} (inspect with: fleet topic list --domain-id {domain})',
              flush=True)
        return _run_on_domain(options, domain)


def _run_on_domain(options: RunOptions, domain: int) -> int:
    import rclpy
    from fsmc_dynamics.executor import make_executor
    from fsmc_dynamics.ros_common import drop_qos_event_handlers, use_fleet_dds_profile

    from .monitor import FleetMonitor
    from .report import write_report

    use_fleet_dds_profile()  # this process's writers (/fleet/start, /fleet/ack) and, inherited, the nodes'
    scenario, out = options.scenario, options.out
    nodes = plan_processes(scenario, options.mode, out, options.only, options.layout, options.affinity)
    cpu_idle = options.cpu_idle
    if cpu_idle not in IDLE_CHOICES:
        raise ConfigError(f'--cpu-idle: expected one of {list(IDLE_CHOICES)}, got {cpu_idle!r}')
    env = child_environment(domain)
    interrupted: list[int] = []

    def on_signal(signum, frame):
        interrupted.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    monitor = FleetMonitor(scenario, options.mode, context=context)
    executor = make_executor(context)
    drop_qos_event_handlers(monitor)  # as every node does (ros_common.run_nodes)
    executor.add_node(monitor)
    spinner = threading.Thread(target=_spin, args=(executor, context), daemon=True)
    spinner.start()
    recorder = None
    exit_code, failure = 0, None
    started = time.monotonic()
    cpu_at_start: dict[str, float | None] = {}
    spinners: list[subprocess.Popen] = []
    spin_at_start: list[float | None] = []
    try:
        if cpu_idle == 'spin':
            cpus = sorted(os.sched_getaffinity(0))
            spinners = start_spinners(cpus)
            write_json(out / 'idle_spin_pids.json', {f'cpu{cpu}': p.pid for cpu, p in zip(cpus, spinners)})
        if options.record:
            from .recorder import BagRecorder
            recorder = BagRecorder(out / 'bag', context=context, topics=options.record_topics,
                                   mode=options.mode, scenario=scenario)
            drop_qos_event_handlers(recorder.node)
            executor.add_node(recorder.node)
            if recorder.progress_ns() is not None:
                sample_ns = scenario.clock.sample_time_ns
                monitor.observer_progress = lambda: max(recorder.progress_ns() // sample_ns + 1, 0)
        for node in nodes:
            start(node, env)
        write_pids(nodes, out)
        print(f'fleet: started {len(nodes)} node processes: ' + ', '.join(f'{n.name} (pid {n.pid})' for n in nodes),
              flush=True)
        extra = {topic: 1 for topic in recorder.types} if recorder is not None else {}
        observers = [monitor] + ([recorder.node] if recorder is not None else [])
        _wait_for_graph(monitor, nodes, scenario, interrupted, extra, observers)
        if options.only:
            _wait_for_peer_monitor(monitor, nodes, scenario, interrupted, extra, observers)
            _wait_for_peer_observers(monitor, interrupted)
        _publish_start(monitor, extra)
        # each node opens its start gate once its endpoints are matched: wait for all of
        # them, the other orchestrators' too with --only, so nobody sends to an observer
        # that cannot hear it yet
        _wait_for_ready(monitor, nodes, scenario, options.mode, interrupted)
        started = time.monotonic()
        cpu_at_start = _cpu_by_process(nodes)
        spin_at_start = [cpu_seconds(p.pid) for p in spinners]
        _supervise(monitor, nodes, scenario, options, interrupted, env, started)
    except RunFailed as error:
        exit_code, failure = 1, str(error)
        # said the moment it is known, before the fleet is stopped and the report written
        print(f'fleet: run failed: {failure}', file=sys.stderr, flush=True)
    except Interrupted as error:
        exit_code, failure = error.exit_code, f'interrupted by {error}'
    finally:
        wall = time.monotonic() - started
        cpu_at_end = _cpu_by_process(nodes)
        cpu = {name: value for name, value in cpu_at_end.items() if name != ORCHESTRATOR}
        cpu_run = {name: round(value - cpu_at_start[name], 3) for name, value in cpu_at_end.items()
                   if value is not None and cpu_at_start.get(name) is not None}
        spin_run = sum(end - begin for begin, end in zip(spin_at_start, [cpu_seconds(p.pid) for p in spinners])
                       if begin is not None and end is not None)
        if failure is None:  # the fleet is idle at its last tick: let in-flight messages land
            _drain(monitor, recorder)
        codes = stop_all(nodes)  # interrupted or failed: stop the children first
        stop_spinners(spinners)
        if failure is not None:
            _drain(monitor, recorder, limit=1.0)
        if recorder is not None:
            recorder.close(wall)
        executor.shutdown(timeout_sec=1.0)
        monitor.destroy_node()
        rclpy.try_shutdown(context=context)
        spinner.join(timeout=2.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    record = monitor.build_record(wall)
    summary = {'exit_codes': codes, 'domain_id': domain, 'failure': failure, 'mode': options.mode,
               'cpu_s': cpu, 'cpu_s_run': cpu_run, 'layout': options.layout, 'cpu_idle': cpu_idle,
               'idle_spin_cpu_s_run': round(spin_run, 3),
               'cpu_affinity': {n.name: list(n.cpus) for n in nodes if n.cpus is not None},
               'nodes': [n.name for n in nodes], 'restarts': {n.name: n.restarts for n in nodes if n.restarts}}
    if record.leader.time.size > 1:
        metrics = write_report(record, scenario, out, extra={'run': summary, **options.extra})
        print(json.dumps({k: metrics.get(k) for k in ('iae', 'max_final_leader_distance_error',
                                                       'max_final_pair_distance_error', 'realtime_factor')}))
    else:
        (out / 'metrics.json').write_text(json.dumps({'run': summary}, indent=2))
    if recorder is not None:
        print(f'fleet: bag written to {out / "bag"} ({sum(recorder.counts.values())} messages)')
    if failure:
        print(f'fleet: run failed: {failure.splitlines()[0]}', file=sys.stderr)
    else:
        print(f'fleet: done, report in {out}/metrics.json')
    return exit_code


def _drain(monitor, recorder, quiet: float = 0.3, limit: float = 3.0) -> None:
    """Let in-flight messages land: wait until no count changes for ``quiet`` seconds."""
    deadline = time.monotonic() + limit

    def snapshot():
        return (sum(monitor.counts.values()), sum(recorder.counts.values()) if recorder else 0)

    last, since = snapshot(), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now = snapshot()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return


def _spin(executor, context) -> None:
    with contextlib.suppress(Exception):
        while context.ok():
            executor.spin_once(timeout_sec=0.1)


def resume_arguments(node: NodeProcess, monitor, params_dir: Path) -> list[str]:
    """Lockstep: a restarted dynamics node carries on from the last odometry the fleet saw
    (its tick and state), a restarted planner from the first planner tick a vehicle has
    no reference for (:meth:`RecordBuilder.planner_resume`), so the clock resumes where it
    stopped instead of at t = 0."""
    extra: list[str] = []
    for name in node.name.split(','):
        parts = name.strip('/').split('/')
        if parts == ['planner']:
            resume = monitor.builder.planner_resume()
            if resume is not None:
                tick, states = resume
                values: dict = {'resume_tick': int(tick)}
                if states:
                    values['resume_states'] = yaml.safe_dump(
                        {v: [float(x) for x in s] for v, s in states.items()}, default_flow_style=True).strip()
                path = params_dir / 'planner_resume.yaml'
                path.write_text(params_file_text(name, values))
                extra += ['--params-file', str(path)]
            continue
        if len(parts) != 2 or parts[1] != 'dynamics':
            continue
        last = monitor.builder.last_odometry(parts[0])
        if last is None or last[0] == 0:
            continue
        path = params_dir / f'{parts[0]}_dynamics_resume.yaml'
        path.write_text(params_file_text(name, {'resume_tick': int(last[0]),
                                                'resume_state': [float(v) for v in last[1]]}))
        extra += ['--params-file', str(path)]
    return extra


def write_pids(nodes: list[NodeProcess], out: Path) -> None:
    """pids.json: every node process of the run by name (restarts update it; the
    ``--cpu-idle spin`` helpers are in idle_spin_pids.json)."""
    write_json(out / 'pids.json', {n.name: n.pid for n in nodes})


def write_json(path: Path, value) -> None:
    """Replaced whole, so a reader never sees half a file."""
    partial = path.with_name(path.name + '.partial')
    partial.write_text(json.dumps(value, indent=2))
    os.replace(partial, path)


def _check_processes(nodes: list[NodeProcess], options: RunOptions, env: dict[str, str], monitor) -> None:
    for node in nodes:
        code = node.process.poll()
        if code is None:
            continue
        if options.restart:
            node.restarts += 1
            extra = resume_arguments(node, monitor, options.out / 'params') if options.mode == 'lockstep' else []
            print(f'fleet: {node.name} (pid {node.pid}) exited with {code}; restarting', file=sys.stderr, flush=True)
            start(node, env, append=True, extra_args=extra)
            write_pids(nodes, options.out)
            continue
        raise RunFailed(f'node {node.name} (pid {node.pid}) exited with code {code}; log tail:\n{log_tail(node)}')


def _publish_start(monitor, extra: dict[str, int]) -> None:
    """Latched /fleet/start; it carries the subscriber count of each fleet topic as this
    orchestrator sees it, the least each node's start gate waits to be matched to."""
    from std_msgs.msg import String

    from fsmc_dynamics.ros_common import START_QOS, START_TOPIC
    counts = {topic: monitor.count_subscribers(topic) for topic in monitor.expected_subscribers(extra)}
    publisher = monitor.create_publisher(String, START_TOPIC, START_QOS)
    publisher.publish(String(data=json.dumps({'subscribers': counts})))


def _check_alive(nodes) -> None:
    for node in nodes:
        if node.process.poll() is not None:
            raise RunFailed(f'node {node.name} (pid {node.pid}) exited with code {node.process.returncode} '
                            f'during start-up; log tail:\n{log_tail(node)}')


def _wait_for_graph(monitor, nodes, scenario: Scenario, interrupted, extra_subscribers: dict, observers,
                    give_up: float | None = None) -> list[str]:
    """Every fleet topic has its publisher and subscribers, and this process's observers
    (monitor, recorder) have matched every publisher they see. After ``give_up`` seconds
    returns what is missing instead of failing the run."""
    from fsmc_dynamics.ros_common import unmatched_endpoints
    started = time.monotonic()
    deadline = started + scenario.timeouts.startup
    while True:
        if interrupted:
            raise Interrupted(interrupted[0])
        _check_alive(nodes)
        complete, missing = monitor.graph_complete(extra_subscribers)
        if complete:
            missing = [f'{o.get_name()}: {m}' for o in observers for m in unmatched_endpoints(o)]
            if not missing:
                return []
        if give_up is not None and time.monotonic() > started + give_up:
            return missing
        if time.monotonic() > deadline:
            raise RunFailed(f'graph incomplete after {scenario.timeouts.startup} s: {missing}')
        time.sleep(0.05)


def _wait_for_peer_monitor(monitor, nodes, scenario: Scenario, interrupted, extra: dict, observers) -> None:
    """With --only the rest of the fleet runs under another `fleet run --only`, whose
    monitor must hear every message as well: wait until this graph shows one more
    subscriber on every topic the monitor reads, so the /fleet/start sent from here counts
    it and no node starts before it is matched. Someone may run the rest without an
    orchestrator, so this gives up after PEER_MONITOR_WAIT seconds."""
    peer = dict(extra)
    for topic in monitor.observed_topics():
        peer[topic] = peer.get(topic, 0) + 1
    missing = _wait_for_graph(monitor, nodes, scenario, interrupted, peer, observers, give_up=PEER_MONITOR_WAIT)
    if missing:
        print(f"fleet: no other orchestrator's monitor seen after {PEER_MONITOR_WAIT:.0f} s ({missing[0]}, ...); "
              'starting without it', file=sys.stderr, flush=True)


OBSERVERS_MATCHED = 'observers matched: '  # on /fleet/ready, then the orchestrator's host:pid


def _wait_for_peer_observers(monitor, interrupted) -> None:
    """With --only, a node starts on whichever orchestrator's /fleet/start it sees first,
    and a volatile reader drops what a writer sent before the reader had matched it: so
    every orchestrator's observers must have matched the fleet's publishers before any
    /fleet/start goes out. Each orchestrator announces on /fleet/ready (latched) that its
    own have, then waits (up to PEER_MONITOR_WAIT seconds) until it has seen as many
    announcements as the graph shows monitors."""
    import socket

    from std_msgs.msg import String

    from fsmc_dynamics.ros_common import READY_QOS, READY_TOPIC
    monitor.observers_matched_pub = monitor.create_publisher(String, READY_TOPIC, READY_QOS)
    monitor.observers_matched_pub.publish(String(data=f'{OBSERVERS_MATCHED}{socket.gethostname()}:{os.getpid()}'))
    deadline = time.monotonic() + PEER_MONITOR_WAIT
    while True:
        if interrupted:
            raise Interrupted(interrupted[0])
        monitors = sum(name == monitor.get_name() for name, _ in monitor.get_node_names_and_namespaces())
        announced = sum(entry.startswith(OBSERVERS_MATCHED) for entry in list(monitor.ready))
        if announced >= monitors:
            return
        if time.monotonic() > deadline:
            print(f'fleet: {announced} of {monitors} orchestrators announced their observers matched after '
                  f'{PEER_MONITOR_WAIT:.0f} s; starting anyway', file=sys.stderr, flush=True)
            return
        time.sleep(0.05)


def _wait_for_ready(monitor, nodes, scenario: Scenario, mode: str, interrupted) -> None:
    """Every node of the fleet (started here or elsewhere) has announced /fleet/ready."""
    expected = set(node_parameters(scenario, mode))
    deadline = time.monotonic() + scenario.timeouts.startup
    while not expected <= monitor.ready:
        if interrupted:
            raise Interrupted(interrupted[0])
        _check_alive(nodes)
        if time.monotonic() > deadline:
            raise RunFailed(f'nodes not ready after {scenario.timeouts.startup} s (endpoints unmatched): '
                            f'{sorted(expected - monitor.ready)}')
        time.sleep(0.02)


def _supervise(monitor, nodes, scenario: Scenario, options: RunOptions, interrupted, env, started) -> None:
    from tqdm import tqdm
    total = monitor.ticks
    h = scenario.sample_time
    bar = tqdm(total=round(total * h, 3), unit='sim s', disable=not options.progress, file=sys.stderr,
               bar_format='{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}{postfix}]')
    monitor.last_progress_wall = time.monotonic()
    try:
        while True:
            if interrupted:
                raise Interrupted(interrupted[0])
            _check_processes(nodes, options, env, monitor)
            done = monitor.completed_ticks()
            elapsed = time.monotonic() - started
            bar.n = round(max(done, 0) * h, 3)
            bar.set_postfix_str(f'RTF {done * h / max(elapsed, 1e-9):.2f}', refresh=True)
            if options.mode == 'lockstep' and done >= total:
                return
            if options.mode == 'realtime' and elapsed >= scenario.duration:
                return
            stalled = time.monotonic() - monitor.last_progress_wall
            # a restarted node needs a few seconds to start and catch up
            limit = scenario.timeouts.step * (3.0 if options.restart else 1.0)
            if options.mode == 'lockstep' and stalled > limit:
                raise RunFailed(f'lockstep stalled at t = {max(done, 0) * h:.3f} s: no answer for {stalled:.1f} s '
                                f'from {monitor.lagging()}')
            time.sleep(0.1)
    finally:
        bar.close()


def add_run_parser(sub) -> None:
    run = sub.add_parser('run', help='run a scenario as a distributed ROS 2 fleet (one process per node)')
    run.add_argument('scenario', help='shipped scenario name or path to a YAML file')
    run.add_argument('--out', default='runs/run', help='output directory (default runs/run)')
    run.add_argument('--duration', type=float, help='override the scenario duration [s]')
    run.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    run.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one is reserved)')
    run.add_argument('--only', help='comma-separated nodes to start here (e.g. planner,uav1): the rest runs elsewhere')
    run.add_argument('--params', help='controller params YAML (e.g. a tuned best_params.yaml)')
    run.add_argument('--processes', choices=LAYOUTS, default='per-node',
                     help='how nodes share OS processes (default per-node)')
    run.add_argument('--cpu-affinity', choices=AFFINITIES, default='vehicle',
                     help="vehicle (default): a vehicle's processes share one CPU, vehicles take the CPUs in "
                          'turn; none: the scheduler places every process')
    run.add_argument('--cpu-idle', choices=IDLE_CHOICES, default=IDLE_DEFAULT,
                     help='sleep (default): leave idle CPUs alone; spin: a SCHED_IDLE busy loop per CPU keeps them '
                          'from halting between ticks (faster lockstep per-node runs on some VMs, slower with '
                          '--record; see README)')
    run.add_argument('--restart', action='store_true', help='restart a node that dies instead of failing')
    run.add_argument('--record', action='store_true', help='record a rosbag2 (MCAP) bag in OUT/bag')
    run.add_argument('--topics', help='comma-separated topics to record (default: all fleet topics)')
    run.add_argument('--quiet', action='store_true', help='no progress bar')
    run.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, args.duration, args.params)
    if args.record and (Path(args.out) / 'bag').exists():
        raise ConfigError(f'--record: {Path(args.out) / "bag"} exists already; choose another --out or remove it')
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError(f'--domain-id: must be in [0, 232], got {args.domain_id}')
    options = RunOptions(scenario=scenario, out=Path(args.out), mode=args.mode, domain_id=args.domain_id,
                         only=args.only.split(',') if args.only else None, progress=not args.quiet,
                         restart=args.restart, record=args.record, layout=args.processes,
                         affinity=args.cpu_affinity, cpu_idle=args.cpu_idle,
                         record_topics=args.topics.split(',') if args.topics else None)
    return run_fleet(options)
