"""Process planning of `fleet run` (pure parts): layouts, CPU affinity, the --only peer wait."""
import os
import threading
import time

import pytest

from fleet_bringup.run import startup
from fleet_bringup.run.process_plan import RunOptions, group_nodes, plan_processes, vehicle_cpus
from fleet_bringup.scenario import load_scenario
from fleet_common.process_setup import apply_cpu_affinity
from fleet_common.validation import ConfigError

NODES = ['/uav0/dynamics', '/uav0/controller', '/uav1/dynamics', '/uav1/controller', '/uav2/dynamics',
         '/uav2/controller', '/planner']
VEHICLES = ['uav0', 'uav1', 'uav2']


def test_group_nodes_by_layout():
    assert group_nodes(NODES, 'per-node') == [[n] for n in NODES]
    assert group_nodes(NODES, 'per-vehicle') == [NODES[0:2], NODES[2:4], NODES[4:6], ['/planner']]
    assert group_nodes(NODES, 'single') == [NODES]


def test_a_vehicles_processes_share_one_cpu_and_vehicles_take_turns():
    cpus = vehicle_cpus(group_nodes(NODES, 'per-node'), VEHICLES, [2, 5])
    assert cpus == [2, 2, 5, 5, 2, 2, None]  # the planner stays free


def test_nothing_is_pinned_where_a_vehicle_is_one_process_or_there_is_one_cpu():
    assert vehicle_cpus(group_nodes(NODES, 'per-vehicle'), VEHICLES, [0, 1]) == [None] * 4
    assert vehicle_cpus(group_nodes(NODES, 'single'), VEHICLES, [0, 1]) == [None]
    assert vehicle_cpus(group_nodes(NODES, 'per-node'), VEHICLES, [0]) == [None] * len(NODES)
    # --only one node of a vehicle: its other process is not ours to place
    assert vehicle_cpus(group_nodes(['/uav1/controller', '/planner'], 'per-node'), VEHICLES, [0, 1]) == [None, None]


def test_plan_processes_pins_per_node_vehicles_unless_told_not_to(tmp_path):
    scenario = load_scenario('paper_formation', 1.0)
    allowed = sorted(os.sched_getaffinity(0))
    planned = plan_processes(scenario, 'lockstep', tmp_path / 'a', None)
    by_name = {p.name: p.cpus for p in planned}
    if len(allowed) >= 2:
        assert by_name['/uav0/dynamics'] == by_name['/uav0/controller'] == (allowed[0],)
        assert by_name['/uav1/dynamics'] == by_name['/uav1/controller'] == (allowed[1 % len(allowed)],)
    else:
        assert all(p.cpus is None for p in planned)
    assert by_name['/planner'] is None
    assert all(p.cpus is None for p in plan_processes(scenario, 'lockstep', tmp_path / 'b', None, affinity='none'))
    with pytest.raises(ConfigError, match="--cpu-affinity.*'busy'"):
        plan_processes(scenario, 'lockstep', tmp_path / 'c', None, affinity='busy')


def test_a_vehicle_in_one_process_flies_its_controller_on_board_and_realtime_does_by_default(tmp_path):
    scenario = load_scenario('paper_formation', 1.0)
    assert RunOptions(scenario, tmp_path, mode='realtime').layout == 'per-vehicle'
    assert RunOptions(scenario, tmp_path).layout == 'per-node'
    planned = plan_processes(scenario, 'realtime', tmp_path / 'a', None, 'per-vehicle')
    assert [p.name for p in planned][:2] == ['/uav0/dynamics,/uav0/controller', '/uav1/dynamics,/uav1/controller']
    params = (tmp_path / 'a' / 'params' / 'uav0_dynamics.yaml').read_text()
    assert 'onboard: true' in params and 'onboard: true' in (tmp_path / 'a' / 'params' / 'uav0_controller.yaml').read_text()
    plan_processes(scenario, 'realtime', tmp_path / 'b', None, 'per-node')
    assert 'onboard: false' in (tmp_path / 'b' / 'params' / 'uav0_dynamics.yaml').read_text()
    plan_processes(scenario, 'lockstep', tmp_path / 'c', None, 'single')
    assert 'onboard: true' in (tmp_path / 'c' / 'params' / 'uav0_controller.yaml').read_text()
    with pytest.raises(ConfigError, match='--only.*both or neither of uav1'):
        plan_processes(scenario, 'lockstep', tmp_path / 'd', ['uav1/dynamics', 'planner'], 'per-vehicle')
    assert len(plan_processes(scenario, 'realtime', tmp_path / 'e', ['uav1', 'planner'], 'per-vehicle')) == 2


def test_apply_cpu_affinity_refuses_a_bad_list():
    assert apply_cpu_affinity({}) is None
    with pytest.raises(ValueError, match="FLEET_CPU_AFFINITY.*'zero'"):
        apply_cpu_affinity({'FLEET_CPU_AFFINITY': 'zero'})
    with pytest.raises(ValueError, match='FLEET_CPU_AFFINITY.*4096'):
        apply_cpu_affinity({'FLEET_CPU_AFFINITY': '4096'})


class GraphWithPeer:
    """A monitor's view of the graph: the other orchestrator's monitor (one more subscriber
    on every observed topic) shows up after ``appears_after`` seconds, or never (None)."""

    def __init__(self, appears_after):
        self.appears_at = None if appears_after is None else time.monotonic() + appears_after
        self.asked = []
        self.intrusions = []  # what the graph watch found (none here)

    def observed_topics(self):
        return ['/uav0/odom', '/uav0/cmd_wrench']

    def graph_complete(self, extra):
        self.asked.append(dict(extra))
        seen = self.appears_at is not None and time.monotonic() >= self.appears_at
        return (True, []) if seen else (False, ['/uav0/odom (2 of 3 subscribers)'])


@pytest.mark.parametrize('appears_after', [0.2, None])
def test_only_waits_for_the_peer_monitor_then_gives_up(appears_after, monkeypatch, capsys):
    limit = 2.0 if appears_after is None else 60.0  # a busy host may take seconds to see the peer
    monkeypatch.setattr(startup, 'PEER_MONITOR_WAIT', limit)
    graph = GraphWithPeer(appears_after)
    started = time.monotonic()
    startup.wait_for_peer_monitor(graph, [], load_scenario('paper_formation', 1.0), [], {'/clock': 1}, [])
    waited = time.monotonic() - started
    assert graph.asked[0] == {'/clock': 1, '/uav0/odom': 1, '/uav0/cmd_wrench': 1}
    warning = capsys.readouterr().err
    if appears_after is None:  # the rest of the fleet runs without an orchestrator: go on
        assert waited >= 2.0 and "no other orchestrator's monitor seen after" in warning
        assert '/uav0/odom (2 of 3 subscribers)' in warning
    else:
        assert 0.2 <= waited < limit and warning == ''  # went on once seen, not at the limit


def test_a_foreign_publisher_found_during_start_up_fails_it_at_once_named():
    """The graph watch runs from before the nodes start: what it finds ends the start-up's
    wait at its next look, not at the start-up's timeout."""
    from fleet_bringup.run.process_lifecycle import RunFailed
    graph = GraphWithPeer(None)  # a graph that never completes
    threading.Timer(0.2, graph.intrusions.append, ['/stranger on /uav0/reference_pose']).start()
    started = time.monotonic()
    with pytest.raises(RunFailed, match=r"foreign publisher\(s\) on the fleet's input topics: /stranger on "
                                        r"/uav0/reference_pose \(admit an intended one with --allow-publisher NODE\)"):
        startup.wait_for_graph(graph, [], load_scenario('paper_formation', 1.0), [], {}, [])
    assert time.monotonic() - started < 30.0  # not its 60 s timeout


def test_the_fleet_flies_only_once_every_participant_in_the_graph_has_announced_itself(monkeypatch):
    """A participant that was in the graph first is learnt of at its next announcement:
    the start-up lasts at least that period and the naming margin after the monitor came,
    and what the graph watch finds meanwhile ends it at once."""
    from fleet_bringup.run.process_lifecycle import Interrupted, RunFailed
    monkeypatch.setattr(startup, 'NAMING_MARGIN', 0.1)
    graph = GraphWithPeer(None)
    graph.joined_graph = time.monotonic()
    startup.wait_for_announcements(graph, [], [], period=0.4)
    assert time.monotonic() - graph.joined_graph >= 0.5
    started = time.monotonic()
    graph.joined_graph = started - 100.0
    startup.wait_for_announcements(graph, [], [], period=60.0)  # the period has passed: at once
    assert time.monotonic() - started < 30.0  # not a wait of its own (60 s)
    graph.joined_graph = time.monotonic()
    threading.Timer(0.1, graph.intrusions.append, ['/stranger on /clock']).start()
    with pytest.raises(RunFailed, match='/stranger on /clock'):
        startup.wait_for_announcements(graph, [], [], period=60.0)
    assert time.monotonic() - graph.joined_graph < 30.0  # ended by the finding, not the 60 s period
    graph.intrusions.clear()
    with pytest.raises(Interrupted):
        startup.wait_for_announcements(graph, [], [2], period=60.0)


class MonitorsOfTwoOrchestrators:
    """Two monitors in the graph; the other orchestrator announces its observers matched
    after ``announces_after`` seconds, or never (None)."""

    def __init__(self, announces_after):
        self.ready = set()
        self.intrusions = []
        self.sent = []
        self.announces_at = None if announces_after is None else time.monotonic() + announces_after

    def get_name(self):
        return 'fleet_monitor'

    def get_node_names_and_namespaces(self):
        if self.announces_at is not None and time.monotonic() >= self.announces_at:
            self.ready.add(f'{startup.OBSERVERS_MATCHED}otherhost:42')
        return [('fleet_monitor', '/'), ('fleet_monitor', '/'), ('planner', '/')]

    def create_publisher(self, msg_type, topic, qos):
        monitor = self

        class Publisher:
            def publish(self, msg):
                monitor.sent.append((topic, msg.data))
                monitor.ready.add(msg.data)  # latched: heard by this monitor too
        return Publisher()


@pytest.mark.parametrize('announces_after', [0.2, None])
def test_only_announces_its_observers_and_waits_for_the_other_orchestrators(announces_after, monkeypatch, capsys):
    limit = 2.0 if announces_after is None else 60.0  # a busy host may take seconds to see the announcement
    monkeypatch.setattr(startup, 'PEER_MONITOR_WAIT', limit)
    monitor = MonitorsOfTwoOrchestrators(announces_after)
    started = time.monotonic()
    startup.wait_for_peer_observers(monitor, [], [])
    waited = time.monotonic() - started
    assert monitor.sent == [('/fleet/ready', f'{startup.OBSERVERS_MATCHED}{os.uname().nodename}:{os.getpid()}')]
    warning = capsys.readouterr().err
    if announces_after is None:
        assert waited >= 2.0 and '1 of 2 orchestrators announced their observers matched' in warning
    else:
        assert 0.2 <= waited < limit and warning == ''  # went on once seen, not at the limit
