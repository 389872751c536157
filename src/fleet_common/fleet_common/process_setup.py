"""Set-up every fleet process calls first, before numpy, numba or rclpy start a thread.

* numpy's OpenBLAS keeps worker threads that busy-wait after each call; with one
  process per node (or per GA worker) on two cores they take the CPU the work needs, so
  ``OPENBLAS_NUM_THREADS`` defaults to 1 (read by OpenBLAS when numpy loads; children
  inherit it).
* ``fleet run --cpu-affinity vehicle`` pins a node process through ``FLEET_CPU_AFFINITY``
  (a CPU list); affinity is per thread on Linux and a new thread inherits its creator's,
  so it is applied before any thread starts.
"""
from __future__ import annotations

import os
from typing import MutableMapping

CPU_AFFINITY_VARIABLE = 'FLEET_CPU_AFFINITY'


def apply_cpu_affinity(environ: MutableMapping[str, str] | None = None) -> set[int] | None:
    """Pin this thread, and the threads it starts, to the CPUs ``FLEET_CPU_AFFINITY``
    lists (e.g. ``0`` or ``0,1``); None if it is not set."""
    text = (os.environ if environ is None else environ).get(CPU_AFFINITY_VARIABLE, '').strip()
    if not text:
        return None
    try:
        cpus = {int(item) for item in text.split(',')}
    except ValueError:
        raise ValueError(f'{CPU_AFFINITY_VARIABLE}: expected comma-separated CPU numbers, got {text!r}') from None
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as error:
        raise ValueError(f'{CPU_AFFINITY_VARIABLE}: cannot run on CPUs {sorted(cpus)}: {error}') from None
    return cpus


def prepare_process(environ: MutableMapping[str, str] | None = None) -> set[int] | None:
    """One OpenBLAS thread and the CPU affinity asked for; returns the CPUs pinned to."""
    environ = os.environ if environ is None else environ
    environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    return apply_cpu_affinity(environ)
