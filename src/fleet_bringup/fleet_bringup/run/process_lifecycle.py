"""Node processes of a run: started with their environment and log, their CPU time,
stopped by PID (SIGINT, then SIGTERM, then SIGKILL), and the errors that end a run."""
from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

from fleet_bringup.run.process_plan import NodeProcess
from fleet_common.process_setup import CPU_AFFINITY_VARIABLE, FAST_EXIT_VARIABLE, PARENT_PID_VARIABLE

SHUTDOWN_STEPS = ((signal.SIGINT, 3.0), (signal.SIGTERM, 1.5), (signal.SIGKILL, 1.0))


@contextlib.contextmanager
def reserve_domain():
    """A ROS_DOMAIN_ID from 1 to 100 no other process holds (ros-jazzy-domain-coordinator),
    tried from a random one: the coordinator's own order hands out the lowest free id, so
    run after run would share a domain, and a run's participants that ended unannounced
    (a node killed) stay in the next one's discovery until their lease expires (the next
    run's start-up then counts subscribers that will never match)."""
    from domain_coordinator import domain_id
    first = random.randrange(100)
    candidates = iter(range(first, first + 100))
    with domain_id(selector=lambda: next(candidates) % 100 + 1) as domain:
        yield domain


class RunFailed(RuntimeError):
    pass


class Interrupted(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


def child_environment(domain: int) -> dict[str, str]:
    from fleet_common.dds_profile import node_dds_environment
    env = node_dds_environment(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['PYTHONUNBUFFERED'] = '1'
    env[PARENT_PID_VARIABLE] = str(os.getpid())  # the nodes end with this process (process_setup)
    env[FAST_EXIT_VARIABLE] = '1'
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


def cpu_by_process(nodes: list[NodeProcess]) -> dict[str, float | None]:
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


def logged_loop_timing(nodes: list[NodeProcess]) -> dict[str, dict]:
    """The realtime loops' timing each node logged at shutdown (``fleet_common.loop_timing``)."""
    from fleet_common.loop_timing import timing_from_log
    found: dict[str, dict] = {}
    for node in nodes:
        with contextlib.suppress(OSError):
            found.update(timing_from_log(node.log_path.read_text(errors='replace')))
    return found


def logged_parameter_changes(nodes: list[NodeProcess]) -> list[dict]:
    """The parameter changes the nodes applied, as they logged them, in time order."""
    from fleet_common.parameter_changes import changes_from_log
    found: list[dict] = []
    for node in nodes:
        with contextlib.suppress(OSError):
            found.extend(changes_from_log(node.log_path.read_text(errors='replace')))
    return sorted(found, key=lambda c: (c['time'], c['node'], c['name']))


def logged_commands(nodes: list[NodeProcess]) -> list[dict]:
    """The commands the planner applied, as it logged them, in order (a restarted
    planner's log holds its predecessor's too: each is counted once)."""
    from formation_planner.commands import commands_from_log
    found: list[dict] = []
    for node in nodes:  # the planner's process (one of a composed layout's)
        with contextlib.suppress(OSError):
            found.extend(commands_from_log(node.log_path.read_text(errors='replace')))
    unique = {(c['tick'], json.dumps(c, sort_keys=True)): c for c in found}
    return [unique[key] for key in sorted(unique, key=lambda k: k[0])]


def write_pids(nodes: list[NodeProcess], out: Path) -> None:
    """pids.json: every node process of the run by name (restarts update it; the
    ``--cpu-idle spin`` helpers are in idle_spin_pids.json)."""
    write_json(out / 'pids.json', {n.name: n.pid for n in nodes})


def write_json(path: Path, value) -> None:
    """Replaced whole, so a reader never sees half a file."""
    partial = path.with_name(path.name + '.partial')
    partial.write_text(json.dumps(value, indent=2))
    os.replace(partial, path)
