"""Supervision of a run (pure parts): the peers another orchestrator runs, when they
count as lost and how they are named; a node process ending with its orchestrator."""

import pytest

from fleet_bringup.run.process_plan import NodeProcess
from fleet_bringup.run.supervision import drain, lost_contact, remote_peers, silent_peers
from fleet_bringup.scenario import load_scenario
from fleet_common.process_setup import PARENT_PID_VARIABLE, stop_with_parent
from helpers import child_ends_with_killed_parent, pid_alive


def nodes(*names):
    return [NodeProcess(name, [], None) for name in names]


def test_remote_peers_are_the_planner_and_vehicles_with_no_node_here():
    scenario = load_scenario('paper_formation')
    assert remote_peers(scenario, nodes('/planner', '/uav0/dynamics', '/uav0/controller', '/uav1/dynamics',
                                        '/uav1/controller')) == ['uav2', 'uav3']
    assert remote_peers(scenario, nodes('/uav2/dynamics,/uav2/controller', '/uav3/controller')) == \
        ['planner', 'uav0', 'uav1']
    # one node of a vehicle here is enough: its other node is still heard from
    everything = nodes('/planner', *(f'/uav{i}/{kind}' for i in range(4) for kind in ('dynamics', 'controller')))
    assert remote_peers(scenario, everything) == []


def test_a_peer_is_silent_after_the_limit_counted_from_the_start_if_never_heard():
    heard = {'uav2': 100.0, 'planner': 104.0}
    assert silent_peers(heard, ['uav2', 'planner', 'uav3'], now=105.5, since=101.0, limit=5.0) == ['uav2']
    assert silent_peers(heard, ['uav2', 'planner', 'uav3'], now=106.5, since=101.0, limit=5.0) == ['uav2', 'uav3']
    assert silent_peers(heard, ['planner'], now=109.0, since=101.0, limit=5.0) == []


def test_lost_contact_names_the_peers_whose_nodes_left_the_graph_or_all_of_them():
    graph = {'/planner', '/uav0/dynamics', '/uav0/controller', '/uav3/dynamics', '/fleet_monitor'}
    failure = str(lost_contact(['uav2', 'uav3'], graph, t=12.345, silent_for=5.04))
    assert failure == ('lost contact with uav2 at t = 12.35 s: nothing heard for 5.0 s, their nodes left the ROS '
                       'graph (they run under another fleet run)')
    failure = str(lost_contact(['uav2', 'uav3'], graph | {'/uav2/controller'}, t=3.0, silent_for=5.0))
    assert failure.startswith('lost contact with uav2, uav3 at t = 3.00 s')
    assert 'still in the graph but silent' in failure


CHILD = ('import sys\nfrom fleet_common.process_setup import prepare_process\nprepare_process()\n'
         'print("ready", flush=True)\nimport time\ntime.sleep(60)\n')
PARENT = ('import os, subprocess, sys, time\n'
          f'env = dict(os.environ, {PARENT_PID_VARIABLE}=str(os.getpid()))\n'
          'child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=env, stdout=subprocess.PIPE, text=True)\n'
          'child.stdout.readline()\nprint(child.pid, flush=True)\ntime.sleep(60)\n')


@pytest.mark.ros  # starts processes
def test_a_node_process_ends_when_its_orchestrator_is_killed():
    assert child_ends_with_killed_parent(['-c', PARENT, CHILD], ready=pid_alive), 'the node outlived its orchestrator'


def test_parent_pid_variable_is_checked():
    assert stop_with_parent({}) is False
    with pytest.raises(ValueError, match=f'{PARENT_PID_VARIABLE}: expected a process id, got \'abc\''):
        stop_with_parent({PARENT_PID_VARIABLE: 'abc'})


RELEASE_HANGS = '''
import time
from types import SimpleNamespace
from fleet_bringup.run import orchestrator
orchestrator.ROS_RELEASE_LIMIT = 1.0
hanging = SimpleNamespace(destroy_node=lambda: time.sleep(60))  # as Fast DDS waiting on a half-made segment
run = SimpleNamespace(monitor=hanging, recorder=None, context=None)
orchestrator.FleetRun.release_ros(run)
print('released')
'''


def test_a_ros_shutdown_that_hangs_ends_the_run_after_its_limit(processes, ros_env):
    """Once the report and bag are written, a teardown that never returns ends the process
    (exit 1, every thread's stack printed) instead of leaving `fleet run` running."""
    import subprocess
    import sys
    import time
    started = time.monotonic()
    process = processes.start([sys.executable, '-c', RELEASE_HANGS], ros_env, stderr=subprocess.PIPE)
    out, err = process.communicate(timeout=30)
    assert process.returncode == 1 and time.monotonic() - started < 20
    assert 'released' not in out and 'Timeout' in err and 'release_ros' in err


class Counting:
    """A monitor whose message count grows at every look (messages keep landing)."""

    def __init__(self) -> None:
        self.looks = 0

    @property
    def counts(self) -> dict[str, int]:
        self.looks += 1
        return {'/uav0/odom': self.looks}


def test_the_drain_waits_for_quiet_up_to_its_limit_and_ends_early_on_a_signal():
    import time
    from types import SimpleNamespace
    still = SimpleNamespace(counts={'/uav0/odom': 7})  # nothing lands any more
    began = time.monotonic()
    drain(still, None, quiet=0.2, limit=5.0)
    assert 0.2 <= time.monotonic() - began < 5.0  # quiet for 0.2 s: done
    began = time.monotonic()
    drain(Counting(), None, quiet=0.2, limit=1.0)
    assert time.monotonic() - began >= 1.0  # never quiet: the limit ends it
    began = time.monotonic()
    drain(Counting(), None, quiet=0.2, limit=60.0, interrupted=[2])
    assert time.monotonic() - began < 30.0  # a signal: it ends at once, not after its 60 s
