"""A run in flight: every child polled (a death fails the run, or restarts the node
with ``--restart``, resumed where the fleet stopped), the lockstep's progress watched
against ``timeouts.step``, the other orchestrators' vehicles (``--only``) heard from
within it, and in-flight messages drained at the end."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

import yaml

from fleet_bringup.run.node_params import params_file_text
from fleet_bringup.run.process_lifecycle import Interrupted, RunFailed, log_tail, logged_commands, start, write_pids
from fleet_bringup.run.process_plan import NodeProcess, RunOptions
from fleet_bringup.scenario import Scenario


def check_processes(nodes: list[NodeProcess], options: RunOptions, env: dict[str, str], monitor) -> None:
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


# wall s without progress after which a lockstep fleet is taken as stopped, and how long a
# restart waits for it. A vehicle that got the dead planner's last reference may not show
# it for a while: on board, its states reach the monitor once per planner period, and a
# process starved on a loaded host can show nothing for over 0.6 s. A planner resumed a
# period behind such a vehicle plans that tick from the vehicle's next pose instead of its
# recorded one (PlannerBarrier.resumed_at)
RESUME_QUIET = 2.0
RESUME_QUIET_TIMEOUT = 8.0


def resume_arguments(node: NodeProcess, monitor, params_dir: Path) -> list[str]:
    """Lockstep: a restarted dynamics node carries on from the last odometry the fleet saw
    (its tick and state), a restarted planner from the first planner tick a vehicle has
    no reference for (:meth:`RecordBuilder.planner_resume`), so the clock resumes where it
    stopped instead of at t = 0, with its followers' reference points where they were and
    the live commands its predecessor applied.
    Both are read once the fleet has stopped at the dead node's tick and the monitor holds
    what was in flight (``RESUME_QUIET``)."""
    extra: list[str] = []
    if not monitor.builder.wait_until_quiet(RESUME_QUIET, RESUME_QUIET_TIMEOUT):
        print(f'fleet: the fleet still moves {RESUME_QUIET_TIMEOUT:.0f} s after {node.name} ended; resuming from '
              'what the monitor holds', file=sys.stderr, flush=True)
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
                live = [{**c['request'], 'time': c['time'], 'source': c['source']} for c in logged_commands([node])
                        if c['source'] not in ('mission', 'schedule') and c['tick'] <= tick]
                if live:  # taken up again at their ticks, not lost with the planner
                    values['resume_commands'] = yaml.safe_dump(live, default_flow_style=True).strip()
                    values['resume_held'] = yaml.safe_dump({v: [float(x) for x in p] for v, p in
                                                            monitor.builder.start_poses().items()},
                                                           default_flow_style=True).strip()
                references = monitor.builder.references_before(tick)
                if references:
                    values['resume_references'] = yaml.safe_dump(
                        {v: [float(x) for x in r] for v, r in references.items()}, default_flow_style=True).strip()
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


GRAPH_CHECK_PERIOD = 0.5  # s between looks for lost vehicles


def nodes_findings_listener(monitor, publishers, fleet_writer: Callable[[bytes], bool],
                            found: Callable[[str, str], None]) -> Callable:
    """The monitor's reader of /diagnostics: a stranger a fleet node reports is the
    monitor's finding too, and a writer a node could not name is judged by its GID."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from fleet_common.graph_guard import parse_writers, publishers_text, unnamed_writer
    own_report = f'{monitor.get_fully_qualified_name()}: foreign_publisher'

    def on_diagnostics(array) -> None:
        if monitor.graph_watch is None:  # not yet, or the fleet is stopping
            return
        for status in array.status:
            node, _, kind = status.name.rpartition(': ')
            values = {item.key: item.value for item in status.values}
            if kind == 'foreign_publisher' and status.level == DiagnosticStatus.ERROR and status.name != own_report:
                found(values.get('publishers', status.message), node)
            elif kind == 'unnamed_publisher' and publishers.fleet_writer is not None:
                foreign = [(topic, unnamed_writer(gid)) for topic, gid in parse_writers(values.get('writers', ''))
                           if not fleet_writer(gid)]
                if foreign:
                    found(publishers_text(foreign), node)
    return on_diagnostics


def start_graph_watch(monitor, scenario: Scenario, options: RunOptions,
                      fleet_pids: Callable[[], Iterable[int | None]]) -> None:
    """The monitor's graph watch, from before the nodes start to the fleet's stop: a
    publisher the fleet did not start on one of its input topics is reported at once, on
    /diagnostics (ERROR) and in the run's output, naming node and topic, and noted in
    ``monitor.intrusions`` (the start-up's waits and ``supervise`` then end the run). A
    fleet node that finds one on the topics it reads (``graph_watch.watch_own_inputs``)
    reports it on /diagnostics, and the monitor takes that report as its own finding, and
    judges the writers whose node is not known that a node reports as it judges its own.
    ``fleet_pids()``: the node processes' ids as they are now; a writer whose node is not
    known is the fleet's if one of them, or this process, made it (``graph_guard``)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from fleet_common.diagnostics import DiagnosticsReporter
    from fleet_common.graph_guard import PublisherWatch, expected_publishers, intrusion_text, publishers_text, writer_pid_bits
    from fleet_common.publishers import handlerless_subscription
    from fleet_common.qos import DIAGNOSTICS_QOS
    pid_bits = {os.getpid() & 0xFFFF}  # every process of the run so far, a restarted node's earlier ones too

    def fleet_writer(gid: bytes) -> bool:
        return writer_pid_bits(gid) in pid_bits
    publishers = PublisherWatch(expected_publishers(v.name for v in scenario.vehicles), options.allowed_publishers,
                                None if options.only else fleet_writer)
    reporter = DiagnosticsReporter(monitor)

    def found(named: str, seen_by: str) -> None:
        if monitor.intrusions:
            return
        monitor.intrusions.append(named)
        print(f'fleet: {intrusion_text(named)}; seen by {seen_by}', file=sys.stderr, flush=True)
        reporter.report('foreign_publisher', f'publishers the fleet did not start: {named} (seen by {seen_by})',
                        level=DiagnosticStatus.ERROR, values={'publishers': named, 'seen_by': seen_by})

    def watch() -> None:
        pid_bits.update(pid & 0xFFFF for pid in fleet_pids() if pid)
        intruders = [] if monitor.intrusions else publishers.foreign_publishers(monitor)
        if intruders:
            found(publishers_text(intruders), monitor.get_fully_qualified_name())

    handlerless_subscription(monitor, DiagnosticArray, '/diagnostics',
                             nodes_findings_listener(monitor, publishers, fleet_writer, found), DIAGNOSTICS_QOS)
    monitor.graph_watch = watch


def check_intrusions(monitor) -> None:
    """What the graph watch found ends the run (the start-up's waits and ``supervise`` look)."""
    from fleet_common.graph_guard import intrusion_text
    if monitor.intrusions:
        raise RunFailed(intrusion_text(monitor.intrusions[0]))


def check_vehicles(monitor, scenario: Scenario) -> None:
    """A vehicle that is lost for good (``metrics.vehicle_lost``) ends the run, named,
    while it happens, not after the report."""
    from fleet_bringup.analysis.metrics import vehicle_lost
    for vehicle in scenario.vehicles:
        last = monitor.builder.last_odometry(vehicle.name)
        if last is None:
            continue
        tick, state = last
        reference = monitor.builder.latest_reference.get(vehicle.name)
        reason = vehicle_lost(state, vehicle.initial_position[2], None if reference is None else float(reference[2]))
        if reason is not None:
            raise RunFailed(f'{vehicle.name} {reason} at t = {tick * scenario.sample_time:.2f} s')


def remote_peers(scenario: Scenario, nodes: list[NodeProcess]) -> list[str]:
    """The planner and the vehicles none of whose nodes this orchestrator started: with
    ``--only`` they run under another one, maybe on another host."""
    here = {name.strip('/').split('/')[0] for node in nodes for name in node.name.split(',')}
    return [peer for peer in ('planner', *(v.name for v in scenario.vehicles)) if peer not in here]


def silent_peers(heard_at: dict[str, float], peers: list[str], now: float, since: float, limit: float) -> list[str]:
    """Peers nothing has been heard from for more than ``limit`` seconds (counted from
    ``since`` for one never heard)."""
    return [peer for peer in peers if now - heard_at.get(peer, since) > limit]


def lost_contact(peers: list[str], graph_nodes: set[str], t: float, silent_for: float) -> RunFailed:
    """The failure that names them: those whose nodes left the ROS graph (their host ended
    them) if any, else all of ``peers``."""
    gone = [p for p in peers if not any(n == f'/{p}' or n.startswith(f'/{p}/') for n in graph_nodes)]
    named = gone or peers
    how = 'their nodes left the ROS graph' if gone else 'their nodes are still in the graph but silent'
    return RunFailed(f'lost contact with {", ".join(named)} at t = {t:.2f} s: nothing heard for {silent_for:.1f} s, '
                     f'{how} (they run under another fleet run)')


def graph_node_names(node) -> set[str]:
    return {(ns.rstrip('/') + '/' + name) for name, ns in node.get_node_names_and_namespaces()}


def supervise(monitor, nodes, scenario: Scenario, options: RunOptions, interrupted, env, started) -> None:
    from tqdm import tqdm

    graph_checked = 0.0
    remote = remote_peers(scenario, nodes)
    # a restarted node needs a few seconds to start and catch up
    limit = scenario.timeouts.step * (3.0 if options.restart else 1.0)
    total = monitor.ticks
    h = scenario.sample_time
    bar = tqdm(total=round(total * h, 3), unit='sim s', disable=not options.progress, file=sys.stderr,
               bar_format='{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}{postfix}]')
    monitor.last_progress_wall = time.monotonic()
    try:
        while True:
            if interrupted:
                raise Interrupted(interrupted[0])
            check_processes(nodes, options, env, monitor)
            check_intrusions(monitor)
            if time.monotonic() - graph_checked >= GRAPH_CHECK_PERIOD:
                check_vehicles(monitor, scenario)
                graph_checked = time.monotonic()
                silent = silent_peers(monitor.builder.heard_at, remote, graph_checked, started, limit)
                if options.mode == 'realtime' and silent:
                    raise lost_contact(silent, graph_node_names(monitor), graph_checked - started, limit)
            done = monitor.completed_ticks()
            elapsed = time.monotonic() - started
            bar.n = round(max(done, 0) * h, 3)
            bar.set_postfix_str(f'RTF {done * h / max(elapsed, 1e-9):.2f}', refresh=True)
            if options.mode == 'lockstep' and done >= total:
                return
            if options.mode == 'realtime' and elapsed >= scenario.duration:
                return
            stalled = time.monotonic() - monitor.last_progress_wall
            if options.mode == 'lockstep' and stalled > limit and remote:
                raise lost_contact(remote, graph_node_names(monitor), max(done, 0) * h, stalled)
            if options.mode == 'lockstep' and stalled > limit:
                raise RunFailed(f'lockstep stalled at t = {max(done, 0) * h:.3f} s: no answer for {stalled:.1f} s '
                                f'from {monitor.lagging()}')
            time.sleep(0.1)
    finally:
        bar.close()


def drain(monitor, recorder, quiet: float = 0.3, limit: float = 3.0, interrupted=()) -> None:
    """Let in-flight messages land: wait until no count changes for ``quiet`` seconds
    (or a signal comes)."""
    deadline = time.monotonic() + limit

    def snapshot():
        return (sum(monitor.counts.values()), sum(recorder.counts.values()) if recorder else 0)

    last, since = snapshot(), time.monotonic()
    while time.monotonic() < deadline and not interrupted:
        time.sleep(0.05)
        now = snapshot()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return
