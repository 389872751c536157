"""Shared fixtures: an isolated ROS 2 domain per test and a reaper for started processes."""
from __future__ import annotations

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # before numpy loads (see fsmc_dynamics)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # this process's own nodes too
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from domain_coordinator import domain_id

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.fixture
def ros_env():
    """Environment for child processes: loopback discovery on a domain of their own."""
    with domain_id() as domain:
        env = dict(os.environ)
        env['ROS_DOMAIN_ID'] = str(domain)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['MPLBACKEND'] = 'Agg'
        env['PYTHONUNBUFFERED'] = '1'
        yield env


@pytest.fixture
def rclpy_context():
    """An rclpy context of this test process on a domain of its own."""
    import rclpy
    with domain_id() as domain:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        yield context
        rclpy.try_shutdown(context=context)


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


@pytest.fixture
def processes():
    group = Processes()
    try:
        yield group
    finally:
        group.reap()
        survivors = [p.pid for p in group.started if pid_alive(p.pid)]
        assert not survivors, f'processes survived the test: {survivors}'
        assert not group.orphans, f'processes started by the test\'s processes survived them: {group.orphans}'
