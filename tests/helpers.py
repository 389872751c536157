"""Helpers shared by tests that run the ``fleet`` CLI."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is dead for our purposes
        with open(f'/proc/{pid}/stat') as handle:
            return handle.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


def process_table() -> dict[int, tuple[int, int]]:
    """{pid: (parent pid, start time in clock ticks)} of every process (Linux /proc)."""
    table = {}
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        table[int(stat.parent.name)] = (int(fields[1]), int(fields[19]))
    return table


def descendants(pids, table: dict[int, tuple[int, int]]) -> set[tuple[int, int]]:
    """(pid, start time) of every descendant of ``pids``: the start time tells a process
    from a later one that reuses its pid."""
    children: dict[int, list[int]] = {}
    for pid, (parent, _) in table.items():
        children.setdefault(parent, []).append(pid)
    found: set[tuple[int, int]] = set()
    todo = list(pids)
    while todo:
        for child in children.get(todo.pop(), []):
            if (child, table[child][1]) not in found:
                found.add((child, table[child][1]))
                todo.append(child)
    return found


class Processes:
    """Starts processes in their own process group and reaps them all, by PID: the
    processes a test started and every process those started (a `fleet run`'s nodes run
    in sessions of their own, so a watcher thread notes them while they run), on every
    path out of the test."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen] = []
        self.spawned: set[tuple[int, int]] = set()
        self.orphans: list[int] = []
        self._watching = threading.Event()
        self._watcher = threading.Thread(target=self._watch, daemon=True)
        self._watcher.start()

    def _watch(self) -> None:
        while not self._watching.wait(0.5):
            self.note_descendants()

    def note_descendants(self) -> None:
        running = [p.pid for p in self.started if p.poll() is None]
        if running:
            self.spawned |= descendants(running, process_table())

    def start(self, args, env, **kwargs) -> subprocess.Popen:
        kwargs.setdefault('stdout', subprocess.PIPE)
        kwargs.setdefault('stderr', subprocess.STDOUT)
        process = subprocess.Popen(args, env=env, start_new_session=True, text=True, **kwargs)
        self.started.append(process)
        return process

    def reap(self) -> None:
        self._watching.set()
        self._watcher.join()
        self.note_descendants()
        for process in self.started:
            if process.poll() is None:
                try:
                    os.killpg(process.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for process in self.started:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                process.wait(timeout=5.0)
        time.sleep(0.2)
        table = process_table()
        # still the same process (same start time), and not a zombie waiting for its parent
        self.orphans = [pid for pid, started in self.spawned
                        if table.get(pid, (None, None))[1] == started and pid_alive(pid)]
        for pid in self.orphans:  # left behind by a process of the test: end it, and fail
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for process in self.started:
            if process.stdout is not None:
                process.stdout.close()


def fleet(args, env, processes, timeout=600):
    """Run ``fleet ARGS`` as a reaped child; returns (exit code, combined output)."""
    return fleets([args], env, processes, timeout)[0]


def fleets(commands, env, processes, timeout=600) -> list[tuple[int, str]]:
    """``fleet ARGS`` for each ARGS of ``commands``, all at once; their (exit code, output)."""
    started = [processes.start([str(BIN / 'fleet'), *map(str, args)], env) for args in commands]
    answers = []
    for args, process in zip(commands, started):
        try:
            out, _ = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired as error:
            process.kill()
            out, _ = process.communicate()
            raise AssertionError(f'fleet {args} timed out; output:\n{out}') from error
        answers.append((process.returncode, out))
    return answers


class OutputReader:
    """A started process's output, read line by line as it comes (so no pipe fills),
    with each line's arrival time."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process = process
        self.lines: list[tuple[float, str]] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append((time.monotonic(), line))

    @property
    def output(self) -> str:
        return ''.join(line for _, line in self.lines)

    def first(self, text: str | tuple[str, ...]) -> float | None:
        """When the first line containing ``text`` (or one of several) arrived, if one did."""
        texts = (text,) if isinstance(text, str) else text
        return next((at for at, line in self.lines if any(t in line for t in texts)), None)

    def wait_for(self, text: str | tuple[str, ...], timeout: float = 240.0) -> float:
        deadline = time.monotonic() + timeout
        while self.first(text) is None:
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.reader.join(timeout=5)
                if self.first(text) is None:
                    raise AssertionError(f'no line with {text!r}; output:\n{self.output}')
            time.sleep(0.05)
        return self.first(text)

    def wait_until_flying(self, timeout: float = 240.0) -> float:
        """Until `fleet run` says its start-up is over (orchestrator.FLYING)."""
        return self.wait_for('fleet: flying:', timeout)

    def finish(self, timeout: float = 420.0) -> tuple[int, str]:
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'not finished in {timeout} s; output:\n{self.output}') from None
        self.reader.join(timeout=10)
        return self.process.returncode, self.output


def child_ends_with_killed_parent(parent_args: list[str], ready=lambda pid: True, timeout: float = 10.0) -> bool:
    """Start ``python PARENT_ARGS`` (it prints its child's PID as its first line), wait
    until ``ready(child)``, SIGKILL the parent; True if the child is gone within
    ``timeout``. Both are ended whatever happens."""
    parent = subprocess.Popen([sys.executable, *parent_args], stdout=subprocess.PIPE, text=True,
                              start_new_session=True)
    child = None
    try:
        child = int(parent.stdout.readline())
        assert wait_until(lambda: ready(child), timeout), f'child {child} never got ready'
        parent.kill()
        parent.wait(timeout=10)
        return wait_until(lambda: not pid_alive(child), timeout)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()
        if child is not None and pid_alive(child):
            os.kill(child, signal.SIGKILL)


def wait_until(condition, timeout: float = 10.0) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` seconds pass; its last value."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return bool(condition())


def assert_equals_offline(out, scenario, tolerance=1e-9) -> None:
    """A `fleet run`'s trajectory.npz is the offline simulation's, position and command."""
    import numpy as np

    from fleet_bringup.record.run_record import RunRecord
    from fleet_bringup.sim.offline import simulate
    distributed = RunRecord.load(Path(out) / 'trajectory.npz')
    offline = simulate(scenario)
    assert set(distributed.vehicles) == set(offline.vehicles)
    for name, vehicle in offline.vehicles.items():
        other = distributed.vehicles[name]
        assert other.state.shape == vehicle.state.shape, name
        assert np.max(np.abs(other.state[:, 0:3] - vehicle.state[:, 0:3])) <= tolerance, name
        assert np.max(np.abs(other.command - vehicle.command)) <= tolerance, name


def metrics(out_dir: Path) -> dict:
    return json.loads((Path(out_dir) / 'metrics.json').read_text())


class RosProbe:
    """An rclpy node inside the test process, on the test's isolated domain."""

    def __init__(self, env: dict) -> None:
        import os

        import rclpy
        self._saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
        os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('test_probe', context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list] = {}
        self.extra_nodes: list = []

    def create_node(self, name: str):
        """Another node in this probe's context (a stranger, say), spun with the probe's
        and destroyed by :meth:`close` before the context ends: left to the garbage
        collector after shutdown, a node's service readers can deadlock in Fast DDS's
        destructor, hanging the test process where no timeout reaches it."""
        import rclpy
        node = rclpy.create_node(name, context=self.context)
        self.executor.add_node(node)
        self.extra_nodes.append(node)
        return node

    def listen(self, msg_type, topic: str, qos=None):
        from fleet_common.qos import LOCKSTEP_QOS
        self.received[topic] = []
        self.node.create_subscription(msg_type, topic, self.received[topic].append, qos or LOCKSTEP_QOS)
        return self.received[topic]

    def publisher(self, msg_type, topic: str, qos=None):
        from fleet_common.qos import LOCKSTEP_QOS
        return self.node.create_publisher(msg_type, topic, qos or LOCKSTEP_QOS)

    def spin_until(self, predicate, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def close(self) -> None:
        import os

        import rclpy
        self.executor.shutdown()
        for node in self.extra_nodes:
            node.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def recorded_run(tmp_path_factory, name: str, duration: float) -> Path:
    """A `fleet run --record` of ``name`` on a domain of its own, all processes reaped."""
    import os

    from fleet_bringup.run.process_lifecycle import reserve_domain

    out = tmp_path_factory.mktemp(name)
    group = Processes()
    with reserve_domain() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg')
        try:
            code, output = fleet(['run', 'paper_formation', '--duration', str(duration), '--out', out, '--quiet', '--no-figures',
                                  '--record'], env, group)
        finally:
            group.reap()
    assert code == 0, output
    return out


def published_counts(log_dir: Path, line_kind: str = 'fleet-published') -> dict[str, int]:
    """What the nodes say they published (their ``fleet-published`` log line at shutdown;
    ``fleet-repeated``: how many of those were lockstep resends)."""
    counts: dict[str, int] = {}
    for log in Path(log_dir).glob('*.log'):
        for line in log.read_text().splitlines():
            if line.startswith(line_kind + ' '):
                counts.update(json.loads(line[len(line_kind) + 1:]))
    return counts


def bag_counts(bag: Path) -> dict[str, int]:
    import yaml
    meta = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}


def finalized_bag_messages(bag: Path) -> int:
    """Messages a bag's MCAP files hold by their summary sections (a file that was not
    finalized has none: it raises), checked against metadata.yaml's count."""
    import yaml
    from mcap.reader import make_reader
    total = 0
    for path in sorted(Path(bag).glob('*.mcap')):
        with open(path, 'rb') as stream:
            summary = make_reader(stream).get_summary()
        assert summary is not None and summary.statistics is not None, f'{path}: no summary (not finalized)'
        total += summary.statistics.message_count
    meta = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == total, (meta['message_count'], total)
    return total


def signal_and_time_the_stop(run: OutputReader, sig, pids: list[int], timeout: float = 30.0) -> tuple[float, str]:
    """Send ``sig`` to the process ``run`` reads; returns (seconds until every pid in
    ``pids`` was gone, the process's whole output)."""
    run.process.send_signal(sig)
    sent = time.monotonic()
    assert wait_until(lambda: not any(pid_alive(pid) for pid in pids), timeout), f'children alive {timeout} s after {sig}'
    children_gone = time.monotonic() - sent
    run.finish(timeout=timeout)
    return children_gone, run.output


def leader_alone(tmp_path: Path, waypoint: list[float] | None = None) -> Path:
    """The paper formation's leader alone on a 1.5 m climb (or to ``waypoint``), as a
    scenario file: with a process per node, what a 2-core host flies in realtime every
    time (the paper's first waypoint saturates the torques; docs/protocol.md, Realtime)."""
    import yaml

    from fleet_bringup.scenario import resolve_scenario_path
    spec = yaml.safe_load(resolve_scenario_path('paper_formation').read_text())
    spec.update(name='leader_alone', vehicles=spec['vehicles'][:1],
                mission={'waypoints': [{'time': 0.0, 'position': waypoint or [-1.0, 0.0, 1.5]}]})
    del spec['formation']
    path = Path(tmp_path) / 'leader_alone.yaml'
    path.write_text(yaml.safe_dump(spec))
    return path


def synthetic_odometry(stamp_ns: int) -> bytes:
    """A serialized Odometry stamped ``stamp_ns``, for a bag written by hand."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    from fleet_common.messages import stamp_msg
    message = Odometry()
    message.header.stamp = stamp_msg(stamp_ns)
    message.pose.pose.position.x = float(stamp_ns % 7)  # some content to compress
    return serialize_message(message)
