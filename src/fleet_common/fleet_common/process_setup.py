"""Set-up every fleet process calls first, before numpy, numba or rclpy start a thread.

* numpy's OpenBLAS keeps worker threads that busy-wait after each call; with one
  process per node (or per GA worker) on two cores they take the CPU the work needs, so
  ``OPENBLAS_NUM_THREADS`` defaults to 1 (read by OpenBLAS when numpy loads; children
  inherit it).
* ``fleet run --cpu-affinity vehicle`` pins a node process through ``FLEET_CPU_AFFINITY``
  (a CPU list); affinity is per thread on Linux and a new thread inherits its creator's,
  so it is applied before any thread starts.
* A node started by ``fleet run`` (``FLEET_PARENT_PID`` set) asks the kernel for SIGTERM
  when its orchestrator dies, by SIGKILL too, so it shuts down as on Ctrl-C instead of
  flying on as an orphan.
* A crash in native code (SIGSEGV, SIGABRT) prints every thread's Python stack to stderr
  (``faulthandler``), which the run keeps in the node's log.
* A process started from another Python environment with the ROS wheels inherits that
  one's ``LD_LIBRARY_PATH`` and its bootstrap's done marker, so this interpreter's ROS
  libraries (and the fleet's message packages) would not load: it starts itself again
  with its own first (:func:`own_ros_library_path`).
"""
from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import os
import signal
import sys
from pathlib import Path
from typing import MutableMapping

CPU_AFFINITY_VARIABLE = 'FLEET_CPU_AFFINITY'
PARENT_PID_VARIABLE = 'FLEET_PARENT_PID'
PR_SET_PDEATHSIG = 1  # linux/prctl.h
BOOTSTRAP_DONE_VARIABLE = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'  # set by the ROS wheels' start-up hook
# set by `fleet run` for its node processes: once a node has shut down cleanly, the
# interpreter's own teardown (about 0.6 s of CPU per process here) only delays the run's end
FAST_EXIT_VARIABLE = 'FLEET_FAST_EXIT'


def end_without_teardown(code: int = 0) -> None:
    """Run the exit handlers (a publication log's close), flush, and end the process
    without the interpreter's teardown of its modules."""
    import atexit
    import sys
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(ValueError, OSError):  # closed (a reader that went away)
            stream.flush()
    os._exit(code)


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


def end_with_parent(parent: int) -> None:
    """SIGTERM to this process when its parent dies (Linux ``PR_SET_PDEATHSIG``), and at
    once if ``parent`` is no longer its parent (it died before the request was in place)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), 'prctl(PR_SET_PDEATHSIG) failed')
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)


def stop_with_parent(environ: MutableMapping[str, str] | None = None) -> bool:
    """:func:`end_with_parent` for the process ``FLEET_PARENT_PID`` names; False if the
    variable is unset."""
    text = (os.environ if environ is None else environ).get(PARENT_PID_VARIABLE, '').strip()
    if not text:
        return False
    try:
        parent = int(text)
    except ValueError:
        raise ValueError(f'{PARENT_PID_VARIABLE}: expected a process id, got {text!r}') from None
    end_with_parent(parent)
    return True


def own_ros_library_path(environ: MutableMapping[str, str], prefix: str = sys.prefix) -> str | None:
    """The ``LD_LIBRARY_PATH`` this interpreter's ROS wheels need (``prefix/lib`` and its
    ``ros_*.libs`` first, the rest kept after them), or None if the path has them or the
    wheels' start-up hook has not run (it then sets them itself)."""
    parts = [part for part in environ.get('LD_LIBRARY_PATH', '').split(os.pathsep) if part]
    lib = os.path.join(prefix, 'lib')
    if not environ.get(BOOTSTRAP_DONE_VARIABLE) or lib in parts:
        return None
    site = Path(lib) / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    ours = [lib] + sorted(str(d.resolve()) for d in site.glob('ros_*.libs') if d.is_dir())
    return os.pathsep.join(ours + [part for part in parts if part not in ours])


def prepare_process(environ: MutableMapping[str, str] | None = None) -> set[int] | None:
    """This interpreter's ROS libraries, one OpenBLAS thread, an end with the
    orchestrator, Python stacks on a native crash, and the CPU affinity asked for; returns
    the CPUs pinned to."""
    if environ is None:
        library_path = own_ros_library_path(os.environ)
        if library_path is not None:  # before anything is loaded: the same command, our libraries
            os.execve(sys.executable, sys.orig_argv, {**os.environ, 'LD_LIBRARY_PATH': library_path})
    environ = os.environ if environ is None else environ
    faulthandler.enable()
    environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    stop_with_parent(environ)
    return apply_cpu_affinity(environ)
