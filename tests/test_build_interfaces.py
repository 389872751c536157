"""tools/build_interfaces.py: the wheel builder's paths in exported CMake files, and the
message packages it generated (installed by make setup)."""
import importlib.util
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parent.parent / 'tools' / 'build_interfaces.py'


@pytest.fixture(scope='module')
def tool():
    spec = importlib.util.spec_from_file_location('build_interfaces', TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_wheel_builders_include_paths_are_pointed_at_this_machines(tool, tmp_path):
    cmake = tmp_path / 'share' / 'geometry_msgs' / 'cmake'
    cmake.mkdir(parents=True)
    export = cmake / 'export_geometry_msgs__rosidl_generator_pyExport.cmake'
    export.write_text('INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
                      '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"\n')
    untouched = cmake / 'other.cmake'
    untouched.write_text('set(x /usr/include)\n')
    assert tool.fix_exported_paths(tmp_path, '/here/python', '/here/numpy') == [export]
    assert export.read_text() == 'INTERFACE_INCLUDE_DIRECTORIES "/here/python;/here/numpy"\n'
    assert untouched.read_text() == 'set(x /usr/include)\n'
    assert tool.fix_exported_paths(tmp_path, '/here/python', '/here/numpy') == []  # a second run changes nothing


def test_no_exported_file_of_the_venv_names_the_wheel_builders_paths(tool):
    import sys
    leftovers = [p for p in Path(sys.prefix, 'share').glob('*/cmake/*.cmake') if '/opt/python/' in p.read_text()]
    assert not leftovers


def test_the_generated_messages_are_installed_with_their_definitions():
    from tf2_msgs.msg import TFMessage

    from fleet_common.message_types import message_definition
    from fleet_msgs.msg import ControllerState
    assert 'geometry_msgs/TransformStamped[] transforms' in message_definition('tf2_msgs', 'TFMessage').read_text()
    assert message_definition('fleet_msgs', 'ControllerState').read_text() == (
        Path(__file__).resolve().parent.parent / 'src/fleet_msgs/msg/ControllerState.msg').read_text()
    assert 'safe_mode' in ControllerState.get_fields_and_field_types() and TFMessage().transforms == []
