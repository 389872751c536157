"""Shared fixtures: an isolated ROS 2 domain per test and a reaper for started processes."""
from __future__ import annotations

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # before numpy loads (see fsmc_dynamics)
import signal
import subprocess
import sys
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


class Processes:
    """Starts processes in their own process group and reaps them all, by PID."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen] = []

    def start(self, args, env, **kwargs) -> subprocess.Popen:
        kwargs.setdefault('stdout', subprocess.PIPE)
        kwargs.setdefault('stderr', subprocess.STDOUT)
        process = subprocess.Popen(args, env=env, start_new_session=True, text=True, **kwargs)
        self.started.append(process)
        return process

    def reap(self) -> None:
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
