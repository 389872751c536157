"""Registers the project's Python packages in the venv as a ROS install does (run by
``make setup`` after ``pip install -e``), so ROS tools find them:

- the ament index: ``share/ament_index/resource_index/packages/<package>`` and
  ``share/<package>/package.xml``; ``fleet_bringup``'s share also holds its scenarios,
  params and configs (links to the sources, as the editable install);
- each console script under ``lib/<package>/``, where ``ros2 run`` looks;
- ``AMENT_PREFIX_PATH``: a ``.pth`` file puts the venv on it in every Python started from
  the venv (and the processes those start), unless it is there already.
"""
from __future__ import annotations

import importlib.metadata
import os
import sys
import sysconfig
from pathlib import Path

PACKAGES = ('fleet_common', 'fsmc_dynamics', 'fsmc_controller', 'formation_planner', 'fleet_display', 'fleet_bringup')
SHARED = {'fleet_bringup': ('scenarios', 'params', 'config')}  # data directories of a package, in its share
PTH_NAME = 'fleet_ament_prefix.pth'
PTH_LINE = ("import os, sys; p = os.environ.get('AMENT_PREFIX_PATH', ''); "
            "sys.prefix in p.split(os.pathsep) or os.environ.__setitem__('AMENT_PREFIX_PATH', "
            "os.pathsep.join([sys.prefix] + [q for q in p.split(os.pathsep) if q]))\n")


def link(target: Path, link_path: Path) -> None:
    link_path.parent.mkdir(parents=True, exist_ok=True)
    if link_path.is_symlink() or link_path.exists():
        link_path.unlink()
    link_path.symlink_to(target)


def register(package: str, source: Path, prefix: Path) -> list[str]:
    """The index entry, share and ``lib/<package>`` executables of one package; returns
    the executables."""
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
    index.parent.mkdir(parents=True, exist_ok=True)
    index.write_text('')
    share = prefix / 'share' / package
    share.mkdir(parents=True, exist_ok=True)
    (share / 'package.xml').write_text((source / package / 'package.xml').read_text())
    for directory in SHARED.get(package, ()):
        link(source / package / package / directory, share / directory)
    scripts = [e.name for e in importlib.metadata.distribution(package).entry_points if e.group == 'console_scripts']
    for name in scripts:
        link(prefix / 'bin' / name, prefix / 'lib' / package / name)
    return scripts


def main() -> int:
    source = Path(__file__).resolve().parent.parent / 'src'
    prefix = Path(sys.prefix)
    executables = {package: register(package, source, prefix) for package in PACKAGES}
    Path(sysconfig.get_paths()['purelib'], PTH_NAME).write_text(PTH_LINE)
    print('register_packages: ' + ', '.join(f'{p} ({len(e)} executables)' for p, e in executables.items())
          + f' in the ament index of {prefix}')
    return 0


if __name__ == '__main__':
    os.umask(0o022)
    sys.exit(main())
