"""The ``--cpu-idle spin`` helpers: pinned, idle-priority, and never left behind."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet_bringup.run import idle_spin
from helpers import child_ends_with_killed_parent, pid_alive, wait_until

CPU = sorted(os.sched_getaffinity(0))[-1]


def spinner_ready(pid: int) -> bool:
    try:
        return os.sched_getscheduler(pid) == os.SCHED_IDLE and os.sched_getaffinity(pid) == {CPU}
    except OSError:
        return False


def test_spinner_is_pinned_idle_priority_and_stops_on_sigterm():
    spinners = idle_spin.start_spinners([CPU])
    try:
        pid = spinners[0].pid
        assert wait_until(lambda: spinner_ready(pid), 10), 'spinner never became SCHED_IDLE on its CPU'
        # its own session's autogroup at the lowest weight, or it would get a fair share
        assert wait_until(lambda: 'nice 19' in Path(f'/proc/{pid}/autogroup').read_text(), 10)
    finally:
        idle_spin.stop_spinners(spinners)
    assert spinners[0].returncode == -signal.SIGTERM
    assert not pid_alive(spinners[0].pid)


def cpu_share_of_busy_loop(seconds: float) -> float:
    """CPU time / wall time of a busy loop pinned to CPU (a child, reaped)."""
    code = (f'import os, time; os.sched_setaffinity(0, {{{CPU}}}); end = time.monotonic() + {seconds}\n'
            'while time.monotonic() < end: pass\n'
            't = os.times(); print(t.user + t.system)')
    started = time.monotonic()
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                            start_new_session=True)  # its own autogroup, as every node process has
    wall = time.monotonic() - started
    return float(result.stdout) / wall


def test_spinner_gives_its_cpu_to_any_other_process():
    """A busy process on the spinner's CPU keeps nearly all of it (a spinner at normal
    priority, or in an autogroup of normal weight, would take about half)."""
    alone = cpu_share_of_busy_loop(1.5)
    spinners = idle_spin.start_spinners([CPU])
    try:
        assert wait_until(lambda: spinner_ready(spinners[0].pid), 10)
        time.sleep(0.2)  # autogroup set too
        shared = cpu_share_of_busy_loop(1.5)
    finally:
        idle_spin.stop_spinners(spinners)
    assert shared > 0.85 * alone, (shared, alone)


def test_spinner_ends_when_its_parent_is_killed():
    parent = ['-c', 'import sys, time\n'
              'from fleet_bringup.run.idle_spin import start_spinners\n'
              f'print(start_spinners([{CPU}])[0].pid, flush=True)\n'
              'time.sleep(600)']
    assert child_ends_with_killed_parent(parent, ready=spinner_ready), 'spinner outlived its parent'


def test_spinner_ends_after_its_lifetime():
    process = subprocess.Popen([sys.executable, '-m', 'fleet_bringup.run.idle_spin', str(CPU), '--lifetime', '0.5'])
    try:
        assert process.wait(timeout=30) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.mark.parametrize('args, message', [(['4096'], 'cpu: 4096'), ([str(CPU), '--lifetime', '0'], '--lifetime')])
def test_bad_arguments_are_named(args, message):
    result = subprocess.run([sys.executable, '-m', 'fleet_bringup.run.idle_spin', *args], capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == 2
    assert message in result.stderr
