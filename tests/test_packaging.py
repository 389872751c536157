"""The project as ROS tools see it: colcon lists its packages (and never tf2_msgs), the
ament index finds every package from a Python started from the venv, the executables are
where `ros2 run` looks, and each package.xml declares the ROS packages its code imports."""
import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PYTHON_PACKAGES = ('fleet_common', 'fsmc_dynamics', 'fsmc_controller', 'formation_planner', 'fleet_display',
                   'fleet_bringup')
COLCON = Path(sys.prefix) / 'colcon' / 'bin' / 'colcon'  # make setup's own colcon venv


def test_colcon_lists_the_projects_packages_and_fleet_msgs_only():
    listed = subprocess.run([str(COLCON), 'list', '--names-only', '--base-paths', str(REPO / 'src')],
                            capture_output=True, text=True, check=True, cwd=REPO).stdout.split()
    assert sorted(listed) == sorted([*PYTHON_PACKAGES, 'fleet_msgs'])  # tf2_msgs lives in interfaces/


def test_the_ament_index_finds_every_package_from_a_python_of_the_venv():
    probe = ('from ament_index_python.packages import get_package_share_directory as share\n'
             'for p in ' + repr([*PYTHON_PACKAGES, 'fleet_msgs', 'tf2_msgs']) + ': print(p, share(p))')
    env = {k: v for k, v in os.environ.items() if k != 'AMENT_PREFIX_PATH'}  # the venv sets it itself
    found = dict(line.split() for line in subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True,
                                                         text=True, check=True).stdout.splitlines())
    assert all(Path(path).is_dir() for path in found.values()) and len(found) == 8
    assert (Path(found['fleet_bringup']) / 'scenarios' / 'paper_formation.yaml').is_file()
    assert (Path(found['fleet_bringup']) / 'config' / 'foxglove_layout.json').is_file()


@pytest.mark.parametrize('package, executable', [
    ('fsmc_dynamics', 'dynamics_node'), ('fsmc_controller', 'controller_node'), ('formation_planner', 'planner_node'),
    ('fleet_display', 'display_node'), ('fleet_bringup', 'fleet'), ('fleet_bringup', 'fleet_container')])
def test_each_executable_is_where_ros2_run_looks(package, executable):
    path = Path(sys.prefix) / 'lib' / package / executable
    assert path.is_file() and os.access(path, os.X_OK), path


def imported_top_levels(package: str) -> set[str]:
    found = set()
    for path in (REPO / 'src' / package / package).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found


def ros_packages() -> set[str]:
    """Every package of the venv's ament index (the ROS wheels', the project's)."""
    index = Path(sys.prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
    return {path.name for path in index.iterdir()}


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_package_xml_declares_every_ros_package_its_code_imports(package):
    declared = {element.text for element in ElementTree.parse(REPO / 'src' / package / 'package.xml').getroot()
                if element.tag.endswith('depend')}
    imported = (imported_top_levels(package) & ros_packages()) - {package}
    assert imported <= declared, f'{package}/package.xml does not declare {sorted(imported - declared)}'
