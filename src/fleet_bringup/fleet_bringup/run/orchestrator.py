"""``fleet run``: the distributed fleet, one OS process per node, on an isolated domain.

Steps: validate the scenario (nothing starts on a bad file); choose a ROS_DOMAIN_ID
(``--domain-id`` or one reserved with ros-jazzy-domain-coordinator) and LOCALHOST
discovery; write one params file per node; start each node with ``--ros-args``; wait
for the graph; run with a progress bar; stop at the duration; shut down (SIGINT, then
SIGTERM, then SIGKILL, each child by PID); write metrics.json and figures.
Exit codes: 0 done, 1 a node crashed or stalled, 2 bad scenario, 130/143 interrupted.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback

from fleet_bringup.run.idle_spin import CHOICES as IDLE_CHOICES
from fleet_bringup.run.idle_spin import start_spinners, stop_spinners
from fleet_bringup.run.process_lifecycle import (
    ORCHESTRATOR,
    Interrupted,
    RunFailed,
    child_environment,
    cpu_by_process,
    cpu_seconds,
    logged_commands,
    logged_loop_timing,
    logged_parameter_changes,
    reserve_domain,
    start,
    stop_all,
    write_json,
    write_pids,
)
from fleet_bringup.run.process_plan import RunOptions, plan_processes, runs_onboard
from fleet_bringup.run.startup import (
    publish_start,
    wait_for_announcements,
    wait_for_graph,
    wait_for_peer_monitor,
    wait_for_peer_observers,
    wait_for_ready,
)
from fleet_bringup.run.supervision import drain, start_graph_watch, supervise
from fleet_common.publication_log import RECORD_DIR_VARIABLE, write_recorded_topics
from fleet_common.validation import ConfigError

FLYING = 'fleet: flying:'  # the line that says the start-up is over


def run_fleet(options: RunOptions) -> int:
    """Run the fleet; returns the process exit code."""
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        domain = options.domain_id
        if domain is None:
            domain = stack.enter_context(reserve_domain())
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        print(f'fleet: ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE='
              f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]} (inspect with: fleet topic list --domain-id {domain})',
              flush=True)
        return _run_on_domain(options, domain)


def _run_on_domain(options: RunOptions, domain: int) -> int:
    from fleet_common.dds_profile import remove_half_made_port_segments, use_fleet_dds_profile
    # this process's writers (/fleet/start, /fleet/ack) and its participant, which announces itself
    # often: a new process learns of the monitor at once, so its writers reach the graph watch first
    use_fleet_dds_profile(monitor=True)
    for name in remove_half_made_port_segments():  # else a participant given that port hangs
        print(f'fleet: removed /dev/shm/{name}, a Fast DDS port segment a killed process left half made',
              file=sys.stderr, flush=True)
    if options.cpu_idle not in IDLE_CHOICES:
        raise ConfigError(f'--cpu-idle: expected one of {list(IDLE_CHOICES)}, got {options.cpu_idle!r}')
    run = FleetRun(options, domain)
    try:
        try:
            run.bring_up()
            run.fly()
        except RunFailed as error:
            run.exit_code, run.failure = 1, str(error)
            # said the moment it is known, before the fleet is stopped and the report written
            print(f'fleet: run failed: {run.failure}', file=sys.stderr, flush=True)
        except Interrupted as error:
            run.exit_code, run.failure = error.exit_code, f'interrupted by {error} during {run.stage}'
        finally:
            run.shut_down()
        try:
            run.report()
        finally:
            run.release_ros()
    finally:
        run.restore_signal_handlers()
    if run.interrupted and run.exit_code == 0:  # a signal after the flight: still said by the exit code
        run.exit_code = 128 + run.interrupted[0]
    return run.exit_code


PUBLICATION_LOGS = 'publication_logs'  # in OUT, while a run that logs flies
ROS_RELEASE_LIMIT = 20.0  # s for the observers' nodes and ROS to shut down (FleetRun.release_ros)

# Stages of a run, in order; FLEET_INTERRUPT_AT=STAGE:SIGNAL[,...] makes `fleet run` send
# itself SIGNAL (INT or TERM) as it enters STAGE: how the suite interrupts each stage
# deterministically, the signal still arriving asynchronously through the kernel.
STAGES = ('start-up', 'flight', 'drain', 'stop', 'bag', 'report', 'figures')
INTERRUPT_AT_VARIABLE = 'FLEET_INTERRUPT_AT'


def interrupts_at(text: str) -> list[tuple[str, signal.Signals]]:
    """Parse ``FLEET_INTERRUPT_AT``; a bad item is named."""
    found = []
    for item in filter(None, (part.strip() for part in text.split(','))):
        stage, _, name = item.partition(':')
        if stage not in STAGES or name not in ('INT', 'TERM'):
            raise ConfigError(f'{INTERRUPT_AT_VARIABLE}: expected STAGE:INT or STAGE:TERM with STAGE one of '
                              f'{list(STAGES)}, got {item!r}')
        found.append((stage, signal.Signals[f'SIG{name}']))
    return found


class FleetRun:
    """One ``fleet run`` on its domain: the node processes, this process's observers
    (the monitor and, with ``--record``, the bag recorder) on their own executor thread,
    and the run's accounting (exit code, failure, CPU time, wall time)."""

    def __init__(self, options: RunOptions, domain: int) -> None:
        import rclpy

        from fleet_bringup.run.monitor import FleetMonitor
        from fleet_common.executor import make_executor
        self.options, self.domain, self.scenario, self.out = options, domain, options.scenario, options.out
        self.nodes = plan_processes(self.scenario, options.mode, self.out, options.only, options.layout,
                                    options.affinity, options.allowed_publishers)
        self.env = child_environment(domain)
        # each node process logs what it publishes of some topics (fleet_common.publication_log):
        # a recorded lockstep run of the whole fleet, the recorded topics, merged into the
        # bag at the end; a realtime run, the controller states, which complete the record
        self.bag_from_logs = options.record and options.mode == 'lockstep' and not options.only
        if self.bag_from_logs:
            logged = self._recorded_topics()
        elif options.mode == 'realtime':
            logged = [f'/{v.name}/controller_state' for v in self.scenario.vehicles]
        else:
            logged = []
        self.logs = self.out / PUBLICATION_LOGS if logged else None
        if self.logs is not None:
            shutil.rmtree(self.logs, ignore_errors=True)  # an interrupted run's, not this one's
            write_recorded_topics(self.logs, logged)
            self.env[RECORD_DIR_VARIABLE] = str(self.logs)
        self.interrupted: list[int] = []
        self.stage = STAGES[0]
        self.planned_interrupts = interrupts_at(os.environ.get(INTERRUPT_AT_VARIABLE, ''))
        # a signal only notes itself: each stage looks at the list when it may stop
        # (start-up and flight stop at once; stopping the fleet and closing the bag always
        # finish; a second signal skips the figures)
        self.interrupted_during: str | None = None  # the stage the first signal came in
        self.previous_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.monitor = FleetMonitor(self.scenario, options.mode, context=self.context,
                                    onboard=runs_onboard(options.layout),
                                    read_through=() if self.bag_from_logs else self._recorded_topics())
        self.executor = make_executor(self.context)
        from fleet_common.publishers import drop_qos_event_handlers
        drop_qos_event_handlers(self.monitor)  # as every node does (node_main.run_nodes)
        self.executor.add_node(self.monitor)
        self.stop_spinning = threading.Event()
        self.spinner = threading.Thread(target=_spin, args=(self.executor, self.context, self.stop_spinning),
                                        daemon=True)
        self.spinner.start()
        self.recorder = None
        self.foxglove = None
        self.exit_code, self.failure = 0, None
        self.started = time.monotonic()
        self.wall = 0.0
        self.cpu_at_start: dict[str, float | None] = {}
        self.cpu: dict[str, float | None] = {}
        self.cpu_run: dict[str, float] = {}
        self.spinners: list[subprocess.Popen] = []
        self.spin_at_start: list[float | None] = []
        self.spin_run = 0.0
        self.codes: dict[str, int | None] = {}
        self.bag_close: dict[str, float] = {}

    def _on_signal(self, signum: int, frame) -> None:
        if not self.interrupted:
            self.interrupted_during = self.stage
        self.interrupted.append(signum)

    def enter(self, stage: str) -> None:
        self.stage = stage
        for planned, sig in self.planned_interrupts:
            if planned == stage:
                os.kill(os.getpid(), sig)
                time.sleep(0.05)  # delivered to the main thread's handler before going on

    def restore_signal_handlers(self) -> None:
        for sig, handler in self.previous_handlers.items():
            signal.signal(sig, handler)

    def bring_up(self) -> None:
        """Observers, node processes, and the start-up handshake (startup.py)."""
        self.enter('start-up')
        options, out, monitor = self.options, self.out, self.monitor
        if options.cpu_idle == 'spin':
            cpus = sorted(os.sched_getaffinity(0))
            self.spinners = start_spinners(cpus)
            write_json(out / 'idle_spin_pids.json', {f'cpu{cpu}': p.pid for cpu, p in zip(cpus, self.spinners)})
        if options.record:
            self._start_recorder()
        if options.foxglove is not None:
            self._start_foxglove()
        start_graph_watch(monitor, self.scenario, options, lambda: [n.pid for n in self.nodes])  # from the start
        for node in self.nodes:
            start(node, self.env)
        write_pids(self.nodes, out)
        print(f'fleet: started {len(self.nodes)} node processes: '
              + ', '.join(f'{n.name} (pid {n.pid})' for n in self.nodes), flush=True)
        extra = self.recorder.subscriber_counts() if self.recorder is not None else {}
        observers = [monitor] + ([self.recorder.node] if self.recorder is not None else [])
        wait_for_graph(monitor, self.nodes, self.scenario, self.interrupted, extra, observers)
        if options.only:
            wait_for_peer_monitor(monitor, self.nodes, self.scenario, self.interrupted, extra, observers)
            wait_for_peer_observers(monitor, self.nodes, self.interrupted)
        wait_for_announcements(monitor, self.nodes, self.interrupted)  # no stranger unseen when it flies
        publish_start(monitor, extra)
        # each node opens its start gate once its endpoints are matched: wait for all of
        # them, the other orchestrators' too with --only, so nobody sends to an observer
        # that cannot hear it yet
        wait_for_ready(monitor, self.nodes, self.scenario, options.mode, self.interrupted)
        if self.recorder is not None:
            self.recorder.note_offered_qos()

    def _recorded_topics(self) -> list[str]:
        if not self.options.record:
            return []
        from fleet_bringup.record.bag_recorder import scenario_topics
        return self.options.record_topics or list(scenario_topics(self.scenario))

    def _start_recorder(self) -> None:

        from fleet_bringup.record.bag_recorder import BagRecorder
        self.recorder = recorder = BagRecorder(self.out / 'bag', context=self.context,
                                               topics=self.options.record_topics, mode=self.options.mode,
                                               scenario=self.scenario,
                                               compression=self.options.record_compression,
                                               taps=self.monitor.taps,
                                               logs=self.logs if self.bag_from_logs else None)
        from fleet_common.publishers import drop_qos_event_handlers
        drop_qos_event_handlers(recorder.node)
        self.executor.add_node(recorder.node)
        if recorder.progress_ns() is not None:
            sample_ns = self.scenario.clock.sample_time_ns
            self.monitor.observer_progress = lambda: max(recorder.progress_ns() // sample_ns + 1, 0)

    def _start_foxglove(self) -> None:
        from fleet_bringup.live.foxglove_server import FoxgloveServer
        from fleet_bringup.record.bag_recorder import scenario_topics
        nodes = [name for node in self.nodes for name in node.name.split(',')]
        self.foxglove = FoxgloveServer(self.context, scenario_topics(self.scenario), nodes, self.options.foxglove,
                                       sim_time=self.options.mode == 'lockstep')
        print(f'fleet: foxglove: {self.foxglove.url} (the Foxglove app: Open connection)', flush=True)

    def fly(self) -> None:
        """From the start to the end of the scenario, supervised (supervision.py)."""
        self.enter('flight')
        self.started = time.monotonic()
        self.cpu_at_start = cpu_by_process(self.nodes)
        self.spin_at_start = [cpu_seconds(p.pid) for p in self.spinners]
        print(f'{FLYING} every node ready, {self.scenario.duration:g} s in {self.options.mode}', flush=True)
        supervise(self.monitor, self.nodes, self.scenario, self.options, self.interrupted, self.env, self.started)

    def shut_down(self) -> None:
        """CPU accounting, then every child stopped by PID, the bag closed, the observers'
        executor stopped (their nodes and ROS go in :meth:`release_ros`)."""
        self.monitor.graph_watch = None  # the fleet's own nodes leave the graph now
        self.wall = time.monotonic() - self.started
        cpu_at_end = cpu_by_process(self.nodes)
        self.cpu = {name: value for name, value in cpu_at_end.items() if name != ORCHESTRATOR}
        self.cpu_run = {name: round(value - self.cpu_at_start[name], 3) for name, value in cpu_at_end.items()
                        if value is not None and self.cpu_at_start.get(name) is not None}
        ends = [cpu_seconds(p.pid) for p in self.spinners]
        self.spin_run = sum(end - begin for begin, end in zip(self.spin_at_start, ends)
                            if begin is not None and end is not None)
        if self.failure is None:  # the fleet is idle at its last tick: let in-flight messages land
            self.enter('drain')
            drain(self.monitor, self.recorder, interrupted=self.interrupted)
        self.enter('stop')
        self.codes = stop_all(self.nodes)  # interrupted or failed: stop the children first
        stop_spinners(self.spinners)
        if self.failure is not None:
            drain(self.monitor, self.recorder, limit=1.0)
        if self.recorder is not None:
            self.enter('bag')
            wall, cpu = time.monotonic(), time.thread_time()
            self.recorder.close(self.wall, keep_node=True)
            if self.bag_from_logs:
                shutil.rmtree(self.logs)  # all in the bag now
            # a recorded run's cost includes writing its bag (with logs, the merge)
            self.bag_close = {'bag_close_wall_s': round(time.monotonic() - wall, 3),
                              'bag_close_cpu_s': round(time.thread_time() - cpu, 3)}
        if self.foxglove is not None:
            self.foxglove.close()
        self.stop_spinning.set()
        self.spinner.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        if self.logs is not None and not self.bag_from_logs:  # the monitor's callbacks have stopped
            self.monitor.complete_from_logs(self.logs)
            shutil.rmtree(self.logs)  # all in the record now

    def release_ros(self) -> None:
        """The observers' nodes destroyed and ROS shut down, once the report and the bag are
        written: Fast DDS can wait here for ever (a destroyed publisher announces itself over
        shared memory, and a port segment that a killed process left half created is waited
        on without a timeout: a bench's orchestrator stood 7 minutes in it). After
        ``ROS_RELEASE_LIMIT`` seconds the process ends with exit 1 and every thread's stack
        printed."""
        import faulthandler

        import rclpy
        faulthandler.dump_traceback_later(ROS_RELEASE_LIMIT, exit=True)
        try:
            nodes = [self.monitor] + ([self.recorder.node] if self.recorder is not None else [])
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown(context=self.context)
        finally:
            faulthandler.cancel_dump_traceback_later()

    def report(self) -> None:
        """metrics.json and the figures (report.py), and the run's last lines."""
        from fleet_bringup.analysis.report import write_report
        self.enter('report')
        if self.interrupted and self.failure is None:  # the flight was over: the report is still written
            self.failure = f'interrupted by {signal.Signals(self.interrupted[0]).name} during {self.interrupted_during}'
        options, nodes, out = self.options, self.nodes, self.out
        record = self.monitor.build_record(self.wall)
        record.meta['parameter_changes'] = logged_parameter_changes(nodes)
        record.meta['commands'] = logged_commands(nodes)
        summary = {'exit_codes': self.codes, 'domain_id': self.domain, 'failure': self.failure,
                   'mode': options.mode, 'cpu_s': self.cpu, 'cpu_s_run': self.cpu_run, 'layout': options.layout,
                   'cpu_idle': options.cpu_idle, 'idle_spin_cpu_s_run': round(self.spin_run, 3),
                   'cpu_affinity': {n.name: list(n.cpus) for n in nodes if n.cpus is not None},
                   'nodes': [n.name for n in nodes], 'restarts': {n.name: n.restarts for n in nodes if n.restarts},
                   **self.bag_close}
        if options.mode == 'realtime':
            summary['loop_timing'] = logged_loop_timing(nodes)
        if record.leader.time.size > 1:
            def figures_wanted() -> bool:
                self.enter('figures')
                return options.figures and len(self.interrupted) < 2

            metrics = write_report(record, self.scenario, out, extra={'run': summary, **options.extra},
                                   figures_wanted=figures_wanted)
            if len(self.interrupted) >= 2:
                print('fleet: second interrupt: figures skipped (metrics.json and trajectory.npz written)',
                      file=sys.stderr, flush=True)
            print(json.dumps({k: metrics.get(k) for k in ('iae', 'max_final_leader_distance_error',
                                                           'max_final_pair_distance_error', 'realtime_factor')}))
        else:
            (out / 'metrics.json').write_text(json.dumps({'run': summary}, indent=2))
        if self.recorder is not None:
            repeats = sum(self.recorder.repeats.values())
            print(f'fleet: bag written to {out / "bag"} ({sum(self.recorder.counts.values())} messages'
                  + (f'; {repeats} lockstep repeats not recorded twice' if repeats else '') + ')')
        if self.failure:
            print(f'fleet: run failed: {self.failure.splitlines()[0]}', file=sys.stderr)
        else:
            print(f'fleet: done, report in {out}/metrics.json')


def _spin(executor, context, stop: threading.Event) -> None:
    """The observers' executor thread, until ``stop``: a node cannot be destroyed while an
    executor keeps taking its handle (rclpy's own spins on after ``shutdown``). An error
    in an observer's callback is printed at once: the run cannot be supervised without them."""
    try:
        while context.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except Exception:
        if context.ok() and not stop.is_set():
            print('fleet: the monitor/recorder thread failed:\n' + traceback.format_exc(), file=sys.stderr, flush=True)
