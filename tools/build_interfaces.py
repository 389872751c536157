"""Builds the message packages (``src/fleet_msgs``; ``interfaces/tf2_msgs`` only where no
tf2_msgs is installed) into the venv, with the rosidl generators of the installable ROS
wheels and the machine's CMake and compiler. tf2_msgs lives outside ``src/`` so that a
colcon workspace over a ROS install never builds it: there it would hide the install's
full tf2_msgs.

Run by ``make setup`` with the venv's Python, after ``requirements-interfaces.txt`` is
installed. The ROS wheels' exported CMake files name the paths of the machine that built
them (``/opt/python/cp311-cp311/...``: its Python headers and numpy's); they are pointed
at this interpreter's before CMake configures, or no Python message package links.
Everything is installed into the venv prefix, whose ``lib`` the wheels put on the
library path of every process they start (docs/visualization.md).
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import numpy

REPO = Path(__file__).resolve().parent.parent
PACKAGES = {'fleet_msgs': REPO / 'src', 'tf2_msgs': REPO / 'interfaces'}  # each in its directory
# the wheel builder's Python headers and numpy headers, as the exported CMake files name them
BUILDER_PYTHON_INCLUDE = re.compile(r'/opt/python/cp3\d+-cp3\d+/include/python3\.\d+')
BUILDER_NUMPY_INCLUDE = re.compile(r'/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_core/include')


def local_include_dirs() -> tuple[str, str]:
    """This interpreter's Python headers and numpy's; an error naming what is missing."""
    python_include = sysconfig.get_paths()['include']
    if not Path(python_include, 'Python.h').exists():
        raise SystemExit(f'build_interfaces: Python.h not found in {python_include}: install the Python '
                         f'development headers (python3-dev) and run make setup again')
    return python_include, numpy.get_include()


def fix_exported_paths(prefix: Path, python_include: str, numpy_include: str) -> list[Path]:
    """Rewrite the wheel builder's include paths in ``prefix``'s exported CMake files to
    this machine's. Returns the files changed (none on a second run)."""
    changed = []
    for path in sorted((prefix / 'share').glob('*/cmake/*.cmake')):
        text = path.read_text()
        fixed = BUILDER_NUMPY_INCLUDE.sub(numpy_include, text)
        fixed = BUILDER_PYTHON_INCLUDE.sub(python_include, fixed)
        if fixed != text:
            path.write_text(fixed)
            changed.append(path)
    return changed


def build_package(source: Path, build_dir: Path, prefix: Path, jobs: int) -> None:
    """Configure, build and install one ament_cmake message package into ``prefix``."""
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), CMAKE_PREFIX_PATH=str(prefix))
    steps = (
        ['cmake', '-S', str(source), '-B', str(build_dir), f'-DCMAKE_INSTALL_PREFIX={prefix}',
         f'-DCMAKE_PREFIX_PATH={prefix}', f'-DPython3_EXECUTABLE={sys.executable}', '-DBUILD_TESTING=OFF',
         '-DCMAKE_BUILD_TYPE=Release'],
        ['cmake', '--build', str(build_dir), '--parallel', str(jobs)],
        ['cmake', '--install', str(build_dir)],
    )
    log = build_dir.parent / f'{source.name}.log'
    cache = build_dir / 'CMakeCache.txt'
    if cache.exists() and f'CMAKE_HOME_DIRECTORY:INTERNAL={source}\n' not in cache.read_text():
        shutil.rmtree(build_dir)  # configured from a source directory the package has left
    build_dir.mkdir(parents=True, exist_ok=True)
    with log.open('w') as out:
        for command in steps:
            out.write('$ ' + ' '.join(command) + '\n')
            out.flush()
            if subprocess.run(command, env=env, stdout=out, stderr=subprocess.STDOUT).returncode != 0:
                tail = log.read_text().splitlines()[-25:]
                raise SystemExit(f'build_interfaces: {source.name}: {command[0]} {command[1]} failed; '
                                 f'last lines of {log}:\n' + '\n'.join(tail))


def installed_elsewhere(package: str, prefix: Path) -> bool:
    """Whether ``package`` imports from outside ``prefix`` (a ROS install's own)."""
    found = subprocess.run([sys.executable, '-c', f'import {package}; print({package}.__file__)'],
                           capture_output=True, text=True)
    return found.returncode == 0 and not Path(found.stdout.strip()).resolve().is_relative_to(prefix)


def check_import() -> None:
    """Import the generated messages in a new process (the library path is set at start)."""
    probe = ('from fleet_msgs.msg import ControllerState; from tf2_msgs.msg import TFMessage; '
             'from rclpy.serialization import serialize_message; '
             'serialize_message(ControllerState()); serialize_message(TFMessage())')
    result = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f'build_interfaces: the generated messages do not import:\n{result.stderr}')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--prefix', type=Path, default=Path(sys.prefix), help='install prefix (default: the venv)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    prefix = args.prefix.resolve()
    started = time.monotonic()
    python_include, numpy_include = local_include_dirs()
    changed = fix_exported_paths(prefix, python_include, numpy_include)
    print(f'build_interfaces: {len(changed)} exported CMake files pointed at this machine\'s include paths')
    built = []
    for name, directory in PACKAGES.items():
        if name == 'tf2_msgs' and installed_elsewhere(name, prefix):
            print(f'build_interfaces: {name} is installed already; not built')
            continue
        build_package(directory / name, prefix / 'build' / 'interfaces' / name, prefix, args.jobs)
        built.append(name)
    check_import()
    print(f'build_interfaces: {", ".join(built)} built and installed into {prefix} '
          f'in {time.monotonic() - started:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
