"""Keep the fleet's CPUs awake during a lockstep run (``fleet run --cpu-idle spin``, opt-in).

A lockstep tick is a chain of wake-ups (odometry wakes the controller, the command wakes
the dynamics node), and between them a CPU often has nothing to run for a few
microseconds. On a virtual machine whose guest halts an idle CPU at once (here:
Firecracker, ``haltpoll.guest_halt_poll_ns=0``) every such gap is a halt: a VM exit, the
host runs something else, and the next wake-up costs an interrupt and finds the caches
cold. Measured here (docs/performance.md): the per-node fleet spends about a third more
CPU per tick that way.

The cure used by latency-sensitive programs is to poll instead of sleeping. This module
runs one busy loop per CPU, pinned to it and at ``SCHED_IDLE``, in its own session whose
autogroup is set to nice 19 (``SCHED_IDLE`` ranks a task only among its own autogroup's,
and each node process has a session of its own): the kernel runs it when nothing else on
that CPU can run, and gives way to any other busy process (tested). It is not the
default: runs that depend on wake-ups from other processes (``--record``, the composed
layouts) were slower with it. Our reading: a task woken from another autogroup may wait
for the rest of the spinner's time slice, since the kernel preempts a SCHED_IDLE task at
once only for a task of its own group. Its cost is power and a CPU that shows as busy for
the length of the run; how much it gains depends on how busy the host is
(docs/performance.md). Holding ``/dev/cpu_dma_latency`` at 0 (the kernel's own idle
polling) was measured too, and gained less here.

A spinner ends on SIGTERM, when its parent is gone (``PR_SET_PDEATHSIG`` and a check of
its parent's PID, so a killed orchestrator leaves none behind), or after ``lifetime``.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

from fleet_common.process_setup import end_with_parent

CHOICES = ('spin', 'sleep')
# an opt-in: it gained in lockstep per-node runs here, and lost with --record (0.21-0.22x
# vs 0.36-0.49x) and in the composed layouts (docs/performance.md)
DEFAULT = 'sleep'


def spin(cpu: int, parent: int, lifetime: float) -> None:
    """Busy-loop on ``cpu`` at SCHED_IDLE until ``parent`` is gone or ``lifetime`` passed."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    # with autogroups (one per session) SCHED_IDLE ranks the loop only inside its own
    # group, which would share the CPU equally with every node's: make the group the lowest too
    with contextlib.suppress(OSError):
        Path('/proc/self/autogroup').write_text('19')
    with contextlib.suppress(OSError, AttributeError):
        end_with_parent(parent)
    deadline = time.monotonic() + lifetime
    while os.getppid() == parent and time.monotonic() < deadline:
        for _ in range(20000):  # a few milliseconds between the checks
            pass


def start_spinners(cpus: list[int], lifetime: float = 24 * 3600.0) -> list[subprocess.Popen]:
    """One spinner process per CPU; the caller stops them with :func:`stop_spinners`."""
    return [subprocess.Popen([sys.executable, '-m', 'fleet_bringup.run.idle_spin', str(cpu),
                              '--parent', str(os.getpid()), '--lifetime', str(lifetime)],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True)
            for cpu in cpus]


def stop_spinners(spinners: list[subprocess.Popen], grace: float = 2.0) -> None:
    """SIGTERM each by PID, then SIGKILL what is left; every one is reaped."""
    for process in spinners:
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                process.terminate()
    for process in spinners:
        try:
            process.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog='python -m fleet_bringup.run.idle_spin', description=__doc__.split('\n')[0])
    parser.add_argument('cpu', type=int, help='the CPU to keep awake')
    parser.add_argument('--parent', type=int, default=os.getppid(), help='end when this PID is no longer the parent')
    parser.add_argument('--lifetime', type=float, default=24 * 3600.0, help='end after this many seconds at most')
    args = parser.parse_args(argv)
    if args.cpu not in os.sched_getaffinity(0):
        parser.error(f'cpu: {args.cpu} is not one this process may run on ({sorted(os.sched_getaffinity(0))})')
    if args.lifetime <= 0:
        parser.error(f'--lifetime: must be > 0, got {args.lifetime}')
    spin(args.cpu, args.parent, args.lifetime)


if __name__ == '__main__':
    main()
