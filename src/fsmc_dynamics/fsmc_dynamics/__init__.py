"""Quadrotor model of the paper (Eqs. 6-11), rotor mixer, perturbations, lockstep timing.

Everything here except :mod:`fsmc_dynamics.dynamics_node` is pure Python + numpy and
imports without rclpy.
"""
import os

# numpy's OpenBLAS keeps worker threads that busy-wait after each call; with one
# process per node (or per GA worker) on two cores they take the CPU the work needs.
# Set before numpy loads; the other packages import this one first.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

# `fleet run --cpu-affinity vehicle` pins a node process through this variable; applied
# here, before numpy, numba or rclpy start a thread (affinity is per thread on Linux and a
# new thread inherits its creator's)
CPU_AFFINITY_VARIABLE = 'FLEET_CPU_AFFINITY'


def apply_cpu_affinity(environ=None) -> set | None:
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


apply_cpu_affinity()
