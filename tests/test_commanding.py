"""A live fleet with no mission, commanded from ROS: a plain rclpy client (a take-off, the
action with its feedback, a preemption, refusals, /goal_pose) and the FleetCommander (a
landing to rest), then the run's commands replayed offline to the same trajectories."""
import math
import os
import signal
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor

from fleet_bringup.commander import CommandRefused, FleetCommander
from fleet_bringup.record.run_record import RunRecord
from fleet_bringup.scenario import load_scenario
from fleet_msgs.action import GoTo
from fleet_msgs.srv import Land, Takeoff
from helpers import BIN, OutputReader, assert_equals_offline, fleet, metrics
from run_files import run_pids, write_variant

HOVER = [-1.0, 0.0, 2.0]  # above where the leader stands: the take-off's goal
VOLUME = {'low': [-6.0, -6.0, 0.0], 'high': [6.0, 6.0, 5.0]}


class PlainClient:
    """The test's own rclpy node: an action client, a service client and a publisher,
    none of the project's helpers."""

    def __init__(self, domain: int) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # as every process of the suite
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('plain_client', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.go_to = ActionClient(self.node, GoTo, '/fleet/go_to')
        self.land = self.node.create_client(Land, '/fleet/land')
        self.takeoff = self.node.create_client(Takeoff, '/fleet/takeoff')
        self.goal_pose = self.node.create_publisher(PoseStamped, '/goal_pose', 10)
        self.odometry = None
        self.node.create_subscription(Odometry, '/uav0/odom_throttle', self._on_odometry, 10)
        self.diagnostics: list[str] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: self.diagnostics.extend(
            s.message for s in m.status), 50)

    def _on_odometry(self, msg) -> None:
        self.odometry = msg

    def spin_until(self, future, timeout: float = 120.0):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), 'no answer in time'
        return future.result()

    def send(self, x, y, z, feedback=None, speed=1.0):
        goal = GoTo.Goal(speed=speed)
        goal.position.x, goal.position.y, goal.position.z = x, y, z
        assert self.go_to.wait_for_server(timeout_sec=60.0)
        handle = self.spin_until(self.go_to.send_goal_async(
            goal, feedback_callback=(lambda m: feedback.append(m.feedback)) if feedback is not None else None))
        assert handle.accepted
        return handle

    def leader_position(self) -> np.ndarray:
        p = self.odometry.pose.pose.position
        return np.array([p.x, p.y, p.z])

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def take_off_with_a_plain_client(client: PlainClient) -> None:
    """On the ground (no mission) a go-to is refused; a take-off lifts the fleet."""
    refused = client.spin_until(client.send(1.0, 0.0, 2.0).get_result_async()).result
    assert not refused.reached and 'go_to: the fleet is on the ground; take off first' in refused.message, refused
    assert client.takeoff.wait_for_service(timeout_sec=60.0)
    answer = client.spin_until(client.takeoff.call_async(Takeoff.Request(height=HOVER[2], duration=2.0)))
    assert answer.accepted, answer.message
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and (client.odometry is None
                                           or np.linalg.norm(client.leader_position() - HOVER) > 0.05):
        client.executor.spin_once(timeout_sec=0.1)
    assert np.linalg.norm(client.leader_position() - HOVER) <= 0.05, client.leader_position()


def drive_with_a_plain_client(client: PlainClient) -> None:
    feedback = []
    result = client.spin_until(client.send(1.0, 0.0, 2.0, feedback).get_result_async()).result
    assert result.reached and result.distance <= 0.05, result
    distances = [f.distance_to_go for f in feedback]
    assert len(distances) > 10 and distances[0] > 1.9 and min(distances) < 0.1, distances  # it came closer
    assert all(np.isfinite(f.formation_error) for f in feedback)
    # a new goal preempts the one in flight
    first = client.send(4.0, 0.0, 2.0, speed=0.2)
    second = client.send(1.0, 1.0, 2.0)
    preempted = client.spin_until(first.get_result_async())
    assert not preempted.result.reached and 'preempted' in preempted.result.message
    assert client.spin_until(second.get_result_async()).result.reached
    # refused: outside the flight volume, named; the leader stays where it was
    refused = client.spin_until(client.send(1.0, 1.0, 9.0).get_result_async()).result
    assert not refused.reached and 'go_to.position.z: 9.0 is outside the flight volume [0.0, 5.0]' in refused.message
    # /goal_pose as RViz's 2D Goal Pose sends it: z = 0 keeps the current goal's height
    goal = PoseStamped()
    goal.header.frame_id = 'world'
    goal.pose.position.x, goal.pose.orientation.w = -1.0, 1.0
    client.goal_pose.publish(goal)
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and np.linalg.norm(client.leader_position() - [-1.0, 0.0, 2.0]) > 0.05:
        client.executor.spin_once(timeout_sec=0.1)
    assert np.linalg.norm(client.leader_position() - [-1.0, 0.0, 2.0]) <= 0.05, client.leader_position()
    # a wrong frame and a NaN are refused on /diagnostics, naming the field and the value
    # (one report per kind every 2 s: each is sent again until its report has come)
    wrong_frame, not_finite = PoseStamped(), PoseStamped()
    wrong_frame.header.frame_id, not_finite.header.frame_id = 'map', 'world'
    wrong_frame.pose.position.x, not_finite.pose.position.y = 3.0, math.nan
    expected = {"goal_pose.header.frame_id: expected 'world', got 'map'": wrong_frame,
                'go_to.position.y: expected a finite number': not_finite}
    deadline = time.monotonic() + 60.0
    while expected and time.monotonic() < deadline:
        client.goal_pose.publish(next(iter(expected.values())))
        stop = time.monotonic() + 0.5
        while time.monotonic() < stop:
            client.executor.spin_once(timeout_sec=0.05)
        expected = {text: msg for text, msg in expected.items() if not any(text in d for d in client.diagnostics)}
    assert not expected, client.diagnostics


def drive_with_the_commander(domain: int) -> None:
    with FleetCommander(domain, timeout=60.0) as commander:
        with pytest.raises(CommandRefused, match='takeoff: the fleet is flying'):
            commander.takeoff(2.0)
        for x, y in [(0.0, -1.0), (-1.0, -1.0)]:
            commander.go_to(x, y, 2.0, speed=1.0)
            assert commander.wait(120.0).reached
        assert commander.status()['leader'] == 'uav0' and commander.status()['goal']['done']
        with pytest.raises(CommandRefused, match=r'formation.k_a out of range.*value: -1.0'):
            commander.set_formation(k_a=-1.0)
        with pytest.raises(CommandRefused, match=r"formation.followers: .*\['uav9'\] are not followers"):
            commander.set_followers(['uav1', 'uav9'])
        commander.set_followers(['uav1', 'uav2'])  # uav3 lands (4 s from 2 m); the two fly a 2-gon
        with pytest.raises(CommandRefused, match='takeoff.vehicle: uav3 is landing'):
            commander.set_followers(['uav1', 'uav2', 'uav3'])
        commander.go_to(-1.0, 3.0, 2.0, speed=0.75)  # 5.3 s: uav3 is down before it arrives
        assert commander.wait(120.0).reached
        commander.set_followers(['uav1', 'uav2', 'uav3'])  # uav3 takes off into it again
        commander.land(duration=3.0)
        with pytest.raises(CommandRefused, match='land: the fleet is landing'):
            commander.land()
        commander.wait_landed(120.0)  # at rest on the ground


def test_a_fleet_commanded_live_flies_and_its_offline_replay_is_identical(tmp_path, ros_env, processes):
    scenario = write_variant(tmp_path, 'paper_formation', {'mission': None, 'flight_volume': VOLUME})
    out = tmp_path / 'run'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', str(scenario), '--duration', '3000', '--out',
                                        str(out), '--quiet', '--no-figures', '--processes', 'single',
                                        '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env))
    run.wait_until_flying()
    domain = int(ros_env['ROS_DOMAIN_ID'])
    client = PlainClient(domain)
    try:
        take_off_with_a_plain_client(client)
        drive_with_a_plain_client(client)
        drive_with_the_commander(domain)
    finally:
        client.close()
    # the command line: the status, and a go-to the landed fleet refuses, named
    code, said = fleet(['cmd', 'status', '--domain-id', str(domain)], ros_env, processes)
    assert code == 0 and '"leader": "uav0"' in said, said
    code, said = fleet(['cmd', 'go-to', '0', '0', '2', '--domain-id', str(domain)], ros_env, processes)
    assert code == 1 and 'go_to: the fleet is land' in said and 'take off' in said, said
    assert run.process.poll() is None, run.output  # a /goal_pose publisher is not an intruder
    run.process.send_signal(signal.SIGINT)
    code, output = run.finish()
    assert code == 130, output
    found = metrics(out)
    sources = [c['source'] for c in found['commands']]
    assert sources[0] == 'service' and {'action', 'goal_pose'} <= set(sources) and 'mission' not in sources, sources
    assert [c['request']['position'] for c in found['commands'] if c['source'] == 'goal_pose'] == [[-1.0, 0.0, 2.0]]
    by_parameter = [(c['request']['kind'], c['request']['vehicle']) for c in found['commands'] if c['source'] == 'parameter']
    assert by_parameter == [('land', 'uav3'), ('takeoff', 'uav3')], by_parameter
    assert all(c['time'] == pytest.approx(c['tick'] * 0.002) and c['tick'] % 10 == 0 for c in found['commands'])
    # the same commands at the same ticks, offline: the same trajectories
    code, replayed = fleet(['sim', scenario, '--duration', str(found['duration']), '--commands', out / 'metrics.json',
                            '--out', tmp_path / 'replay', '--quiet'], ros_env, processes)
    assert code == 0, replayed
    replay = load_scenario(scenario, duration=found['duration'], overrides={
        'commands': [{**c['request'], 'time': c['time'], 'source': c['source']} for c in found['commands']]})
    assert_equals_offline(out, replay, tolerance=0.0)
    assert metrics(tmp_path / 'replay')['commands'] == found['commands']


def test_a_restarted_planner_carries_on_with_the_live_commands_of_its_predecessor(tmp_path, ros_env, processes):
    """The planner killed in the middle of a commanded go-to, with --restart: its successor
    takes up the live take-off and go-to at their ticks and the leader arrives, its
    reference never jumping; the bag holds the commands as metrics.json does."""
    scenario = write_variant(tmp_path, 'paper_formation', {'mission': None, 'flight_volume': VOLUME})
    out = tmp_path / 'run'
    run = OutputReader(processes.start([str(BIN / 'fleet'), 'run', str(scenario), '--duration', '3000', '--out',
                                        str(out), '--quiet', '--no-figures', '--restart', '--display-rate', '0', '--record',
                                        '--processes', 'per-vehicle',
                                        '--domain-id', ros_env['ROS_DOMAIN_ID']], ros_env))
    run.wait_until_flying()
    goal = np.array([3.0, 0.0, 2.0])
    with FleetCommander(int(ros_env['ROS_DOMAIN_ID']), timeout=60.0) as commander:
        commander.takeoff(2.0, duration=1.0)
        commander.go_to(*goal, speed=0.4)  # 4 m: 10 s
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and commander.status()['position'][0] < -0.5:
            time.sleep(0.05)  # polls the leader's odometry
        first = run_pids(out)['/planner']
        os.kill(first, signal.SIGKILL)
        run.wait_for('restarting', 60.0)
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and np.linalg.norm(np.array(commander.status()['position']) - goal) > 0.05:
            time.sleep(0.05)
        assert np.linalg.norm(np.array(commander.status()['position']) - goal) <= 0.05, commander.status()
    assert run_pids(out)['/planner'] != first
    run.process.send_signal(signal.SIGINT)
    code, output = run.finish()
    assert code == 130, output
    found = metrics(out)
    assert found['run']['restarts'] == {'/planner': 1}
    assert [(c['source'], c['request']['kind']) for c in found['commands']] == [('service', 'takeoff'),
                                                                                  ('action', 'go_to')]
    reference = RunRecord.load(out / 'trajectory.npz').vehicles['uav0'].reference
    flown = reference[np.all(np.isfinite(reference), axis=1)]
    assert np.max(np.linalg.norm(np.diff(flown[:, :3], axis=0), axis=1)) < 0.05  # 0.4 m/s: 8 mm per planner tick
    code, said = fleet(['report', out / 'bag', '--out', tmp_path / 'report'], ros_env, processes)
    assert code == 0, said
    assert metrics(tmp_path / 'report')['commands'] == found['commands']
