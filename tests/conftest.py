"""Shared fixtures: an isolated ROS 2 domain per test and a reaper for started processes
(helpers.Processes). Tests that start processes or join a ROS graph are marked ``ros``
(``make check`` runs the others); of those, the ones that fly or step on the wall clock
(realtime), measure the host's timing or cross the two-host link are also marked ``serial``: `make test` runs them
alone, after the others have run two at a time."""
from __future__ import annotations

import os

from fleet_common.process_setup import prepare_process

prepare_process()  # as every fleet process does, before numpy loads
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # this process's own nodes too
import sys
from pathlib import Path

import pytest

from fleet_bringup.run.process_lifecycle import reserve_domain
from fleet_common.dds_profile import (
    FASTDDS_PROFILES_FILE_VARIABLE,
    FLEET_DDS_PROFILE_FILE,
    MONITOR_DDS_PROFILE_FILE,
    remove_half_made_port_segments,
)
from helpers import Processes, RosProbe, pid_alive, recorded_run

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.fixture
def ros_env():
    """Environment for child processes: loopback discovery on a domain of their own (and
    no half-made Fast DDS port segment a killed process left, on which they would hang)."""
    remove_half_made_port_segments()
    with reserve_domain() as domain:
        env = dict(os.environ)
        if env.get(FASTDDS_PROFILES_FILE_VARIABLE) in (str(FLEET_DDS_PROFILE_FILE), str(MONITOR_DDS_PROFILE_FILE)):
            del env[FASTDDS_PROFILES_FILE_VARIABLE]  # set by a node run in this process: each child chooses its own
        env['ROS_DOMAIN_ID'] = str(domain)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['MPLBACKEND'] = 'Agg'
        env['PYTHONUNBUFFERED'] = '1'
        yield env


@pytest.fixture
def rclpy_context():
    """An rclpy context of this test process on a domain of its own."""
    import rclpy
    remove_half_made_port_segments()
    with reserve_domain() as domain:
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        yield context
        rclpy.try_shutdown(context=context)


@pytest.fixture(scope='session')
def recorded(tmp_path_factory):
    """One recorded 2 s run of the paper formation, shared by the tests that read its bag."""
    return recorded_run(tmp_path_factory, 'recorded', 2.0)


@pytest.fixture
def probe(ros_env):
    """A node of the test process on the test's domain (helpers.RosProbe)."""
    probe = RosProbe(ros_env)
    yield probe
    probe.close()


@pytest.fixture
def processes():
    group = Processes()
    try:
        yield group
    finally:
        group.reap()
        survivors = [p.pid for p in group.started if pid_alive(p.pid)]
        assert not survivors, f'processes survived the test: {survivors}'
        assert not group.orphans, f'processes started by the test\'s processes survived them: {group.orphans}'


ROS_FIXTURES = {'ros_env', 'rclpy_context', 'processes', 'probe', 'spinning', 'context', 'recorded'}


def pytest_configure(config) -> None:
    config.addinivalue_line('markers', 'ros: starts processes or joins a ROS graph (not in `make check`)')
    config.addinivalue_line('markers', 'serial: on the wall clock or timing the host: run with no other test beside it')


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if ROS_FIXTURES & set(getattr(item, 'fixturenames', ())) or item.module.__name__ in ROS_MODULES:
            item.add_marker(pytest.mark.ros)
            if 'realtime' in item.nodeid or item.module.__name__ in SERIAL_MODULES:
                item.add_marker(pytest.mark.serial)


# modules whose tests reach a ROS graph or start processes without the fixtures above
ROS_MODULES = {'test_reaper', 'test_ros_wheels', 'test_dds_profile', 'test_idle_spin', 'test_bench'}
# modules whose tests time the host (heartbeat recovery, an idle spinner's CPU share), or
# fly over the lossy two-host link, where a side starved by a test beside it stays silent
# past the step timeout (timeouts.step) and is named lost
SERIAL_MODULES = {'test_dds_profile', 'test_idle_spin', 'test_two_hosts'}
