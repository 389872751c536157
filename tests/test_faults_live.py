"""Fault injection against live dynamics and planner nodes, node by node (the controller:
test_faults_live_controller.py).

Each test starts the real node process on its own domain and plays the rest of the
fleet from a probe node: bad stamps (duplicated, out of order, far in the future or
past), floods, bad values and frames, loss of the leader or of a follower.
"""
import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from fault_inputs import HOVER, MS, SAFE, odometry, reported, reported_exactly, stamps
from fleet_common.messages import pose_reference, stamp_ns_of, wrench_message
from fleet_common.qos import DIAGNOSTICS_QOS, REALTIME_QOS
from fsmc_dynamics.mixer import rotor_speeds_from_wrench
from fsmc_dynamics.model import QuadrotorParams
from helpers import BIN


def hovering_dynamics(ros_env, processes, probe):
    """A live dynamics node at 5 m that has applied one hover command (it is at tick 1)."""
    odom = probe.listen(Odometry, '/uav6/odom')
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav6',
                            '-p', 'initial_position:=[0.0, 0.0, 5.0]'], ros_env)
    assert probe.spin_until(lambda: odom, 40)
    command = probe.publisher(WrenchStamped, '/uav6/cmd_wrench')

    def hover():  # resent until heard: the node's best-effort reader may match after the first
        command.publish(wrench_message([HOVER, 0, 0, 0], 0, 'uav6/base_link'))
        return 1 * MS in stamps(odom)

    assert probe.spin_until(hover, 20)
    return node, odom, diagnostics, command


@pytest.mark.parametrize('kind', ['nan', 'inf', 'huge', 'wrong_frame'])
def test_dynamics_rejects_bad_commands_and_holds_the_last_good_one(kind, ros_env, processes, probe):
    node, odom, diagnostics, command = hovering_dynamics(ros_env, processes, probe)
    # applied, the wrong-frame command (20 N, 0.5 N m) would lift and roll the vehicle
    value = {'nan': math.nan, 'inf': math.inf, 'huge': 1e308, 'wrong_frame': 0.5}[kind]
    bad = wrench_message([20.0, value, 0, 0], 1 * MS, 'map' if kind == 'wrong_frame' else 'uav6/base_link')
    command.publish(bad)
    assert probe.spin_until(lambda: 2 * MS in stamps(odom), 20)
    latest = odom[-1]
    assert latest.pose.pose.position.z == pytest.approx(5.0, abs=1e-9)  # hover held: nothing fell or rose
    assert latest.twist.twist.angular.x == pytest.approx(0.0, abs=1e-12)  # no torque applied
    name = '/uav6/dynamics: ' + ('bad_frame' if kind == 'wrong_frame' else 'bad_command')
    assert probe.spin_until(lambda: reported_exactly(diagnostics, name), 10)
    assert node.poll() is None


def test_dynamics_ignores_future_stamps_and_floods(ros_env, processes, probe):
    node, odom, diagnostics, command = hovering_dynamics(ros_env, processes, probe)
    command.publish(wrench_message([30.0, 0, 0, 0], 10 ** 6 * MS, 'uav6/base_link'))  # far future
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav6/dynamics: unexpected_stamp'), 10)
    # repeats of an answer already applied: 45 in a second are no flood, 300 are (limit 50/s)
    for _ in range(45):
        command.publish(wrench_message([0.0, 0, 0, 0], 0, 'uav6/base_link'))
    probe.spin_until(lambda: False, 0.3)
    assert not reported(diagnostics, 'flood')
    for _ in range(300):
        command.publish(wrench_message([0.0, 0, 0, 0], 0, 'uav6/base_link'))
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav6/dynamics: flood'), 10)
    assert max(stamps(odom)) == 1 * MS  # neither advanced the vehicle
    command.publish(wrench_message([HOVER, 0, 0, 0], 1 * MS, 'uav6/base_link'))
    assert probe.spin_until(lambda: 2 * MS in stamps(odom), 20)
    assert odom[-1].pose.pose.position.z == pytest.approx(5.0, abs=1e-9)
    assert node.poll() is None


def test_dynamics_realtime_ignores_stale_and_future_commands(ros_env, processes, probe):
    odom = probe.listen(Odometry, '/uav6/odom', REALTIME_QOS)
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav6', '-p', 'mode:=realtime',
                            '-p', 'sample_time:=0.002', '-p', 'initial_position:=[0.0, 0.0, 0.0]'], ros_env)
    assert probe.spin_until(lambda: odom, 40)
    command = probe.publisher(WrenchStamped, '/uav6/cmd_wrench', REALTIME_QOS)
    now = probe.node.get_clock().now().nanoseconds
    for kind, stamp in (('stale', now - 5 * 10 ** 9), ('future', now + 5 * 10 ** 9)):
        def refused(kind=kind, stamp=stamp) -> bool:  # sent until heard: the first may predate the match
            command.publish(wrench_message([30.0, 0, 0, 0], stamp, 'uav6/base_link'))  # full thrust, if applied
            return reported_exactly(diagnostics, f'/uav6/dynamics: {kind}_stamp')
        assert probe.spin_until(refused, 10), kind
    probe.spin_until(lambda: False, 0.5)
    assert odom[-1].pose.pose.position.z == 0.0  # never commanded: still on the ground
    assert node.poll() is None


def test_dynamics_realtime_command_timeout_applies_the_safe_input(ros_env, processes, probe):
    """A controller that falls silent must not leave its last torque applied: after
    ``command_timeout`` the rotors get hover thrust and no torque."""
    odom = probe.listen(Odometry, '/uav6/odom', REALTIME_QOS)
    rotors = probe.listen(JointState, '/uav6/rotor_speeds', REALTIME_QOS)
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav6', '-p', 'mode:=realtime',
                            '-p', 'sample_time:=0.002', '-p', 'command_timeout:=0.05',
                            '-p', 'initial_position:=[0.0, 0.0, 5.0]'], ros_env)
    assert probe.spin_until(lambda: odom, 40)
    command = probe.publisher(WrenchStamped, '/uav6/cmd_wrench', REALTIME_QOS)

    def torque_applied() -> bool:
        return bool(rotors) and max(rotors[-1].velocity) - min(rotors[-1].velocity) > 1.0

    deadline = time.monotonic() + 20
    while not torque_applied() and time.monotonic() < deadline:  # until both ends have matched
        command.publish(wrench_message([HOVER, 0.2, 0, 0], probe.node.get_clock().now().nanoseconds,
                                       'uav6/base_link'))
        probe.spin_until(torque_applied, 0.02)
    assert torque_applied()
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav6/dynamics: command_timeout'), 10)
    count = len(rotors)
    probe.spin_until(lambda: False, 0.5)
    speeds = rotors[-1].velocity
    hover_speeds, _ = rotor_speeds_from_wrench(QuadrotorParams(), np.array(SAFE))
    assert len(rotors) > count
    assert list(speeds) == pytest.approx(list(hover_speeds), rel=1e-9), speeds  # hover thrust, no torque
    assert min(hover_speeds) > 100.0  # and not motors off
    roll_rate = odom[-1].twist.twist.angular.x
    # 0.2 N m on Ixx = 0.02 kg m^2 is 10 rad/s^2: held for the 0.5 s waited, 5 rad/s
    assert 0.0 < roll_rate < 2.0, roll_rate
    # a fresh command is applied again at once
    rotors.clear()
    deadline = time.monotonic() + 10
    while not torque_applied() and time.monotonic() < deadline:
        command.publish(wrench_message([HOVER, 0.2, 0, 0], probe.node.get_clock().now().nanoseconds,
                                       'uav6/base_link'))
        probe.spin_until(torque_applied, 0.02)
    assert torque_applied()
    assert node.poll() is None


def planner_args(mode: str, vehicles: str = '[uav0, uav1]') -> list[str]:
    return [str(BIN / 'planner_node'), '--ros-args', '-p', f'vehicles:={vehicles}', '-p', 'leader:=uav0',
            '-p', 'sample_time:=0.001', '-p', 'planner_period:=0.01', '-p', f'mode:={mode}',
            '-p', 'stale_odometry:=0.3', '-p', 'formation.radius:=1.0', '-p', 'formation.plane:=horizontal']


def test_restarted_planner_plans_a_half_published_tick_from_the_recorded_states(ros_env, processes, probe):
    """Its predecessor died between the publishes of tick 20: the leader got its reference
    and moved on (its odometry of tick 20 will not come again), the follower waits. Given
    the leader's recorded state, one odometry from the follower completes the tick."""
    references = probe.listen(PoseStamped, '/uav1/reference_pose')
    leader_references = probe.listen(PoseStamped, '/uav0/reference_pose')
    state = [0.0, 0.0, 1.0] + [0.0] * 9
    node = processes.start(planner_args('lockstep') + ['-p', 'resume_tick:=20',
                                                       '-p', f"resume_states:='{{uav0: {state}}}'"], ros_env)
    follower = probe.publisher(Odometry, '/uav1/odom_throttle')

    def answered() -> bool:
        follower.publish(odometry('uav1', 20 * MS, (2.0, 0.0, 1.0)))
        return 20 * MS in stamps(references)
    assert probe.spin_until(answered, 40), 'tick 20 was not planned'
    assert probe.spin_until(lambda: 20 * MS in stamps(leader_references), 10)
    assert node.poll() is None


def test_restarted_planner_takes_a_vehicle_already_past_its_tick_as_proof_and_plans_on(ros_env, processes, probe):
    """Its predecessor sent tick 20's reference to the leader before dying, but the monitor
    had not seen the leader move on, so the restart resumes at 20 with no recorded state:
    the leader waits at 30, the follower at 20. The leader's odometry of 30 stands in for
    its 20, and both ticks are planned."""
    references = probe.listen(PoseStamped, '/uav1/reference_pose')
    node = processes.start(planner_args('lockstep') + ['-p', 'resume_tick:=20'], ros_env)
    odom = {v: probe.publisher(Odometry, f'/{v}/odom_throttle') for v in ('uav0', 'uav1')}

    def planned(tick: int, leader_tick: int) -> bool:  # re-sent while waiting, as a dynamics node does
        odom['uav0'].publish(odometry('uav0', leader_tick * MS, (0.0, 0.0, 1.0)))
        odom['uav1'].publish(odometry('uav1', tick * MS, (2.0, 0.0, 1.0)))
        return tick * MS in stamps(references)
    assert probe.spin_until(lambda: planned(20, 30), 40), 'tick 20 was not planned'
    assert probe.spin_until(lambda: planned(30, 30), 20), 'tick 30 was not planned'
    assert node.poll() is None


def test_planner_rejects_bad_odometry_and_holds_the_follower(ros_env, processes, probe):
    references = probe.listen(PoseStamped, '/uav1/reference_pose')
    leader_references = probe.listen(PoseStamped, '/uav0/reference_pose')
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start(planner_args('lockstep'), ros_env)
    odom = {v: probe.publisher(Odometry, f'/{v}/odom_throttle') for v in ('uav0', 'uav1')}

    def planner_tick(tick: int, follower: Odometry, leader: Odometry | None = None) -> PoseStamped:
        def again():
            odom['uav0'].publish(leader or odometry('uav0', tick * MS, (0.0, 0.0, 1.0)))
            odom['uav1'].publish(follower)
            return tick * MS in stamps(references)
        assert probe.spin_until(again, 40), f'no references for tick {tick}'
        return next(r for r in references if stamp_ns_of(r.header.stamp) == tick * MS)

    first = pose_reference(planner_tick(0, odometry('uav1', 0, (2.0, 0.0, 1.0))))
    second = pose_reference(planner_tick(10, odometry('uav1', 10 * MS, (1.5, 0.5, 1.0))))
    assert not (second == first).all()  # a good pose moves the follower's reference
    bad_values = odometry('uav1', 20 * MS, (0.5, 0.5, 1.0))
    bad_values.pose.pose.position.y = math.nan
    held = pose_reference(planner_tick(20, bad_values))
    assert (held == second).all()
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/planner: bad_odometry_uav1'), 10)
    wrong_frame = odometry('uav1', 30 * MS, (0.5, 0.5, 1.0))
    wrong_frame.header.frame_id = 'map'
    assert (pose_reference(planner_tick(30, wrong_frame)) == second).all()
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/planner: bad_frame_uav1'), 10)
    # a bad leader: every follower holds its last reference
    bad_leader = odometry('uav0', 40 * MS, (0.0, 0.0, 1.0))
    bad_leader.pose.pose.orientation.w = 3.0  # unnormalised quaternion
    assert (pose_reference(planner_tick(40, odometry('uav1', 40 * MS, (3.0, 3.0, 1.0)), bad_leader)) == second).all()
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/planner: bad_odometry_uav0'), 10)
    assert probe.spin_until(lambda: 40 * MS in stamps(leader_references), 10)  # the mission goes on
    # a stamp from a planner tick not reached yet
    odom['uav1'].publish(odometry('uav1', 10 ** 6 * MS))
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/planner: unexpected_stamp_uav1'), 10)
    # a flood of a planner tick's odometry: its references are re-sent at most ~40 times a second
    before = len(references)
    started = time.monotonic()

    def flood() -> bool:  # bursts of 20 until reported: the planner's reader is best effort and may drop some
        for _ in range(20):
            odom['uav1'].publish(odometry('uav1', 40 * MS, (3.0, 3.0, 1.0)))
        return reported_exactly(diagnostics, '/planner: flood_uav1')
    assert probe.spin_until(flood, 30)
    probe.spin_until(lambda: False, 0.3)
    elapsed = time.monotonic() - started
    assert len(references) - before <= 40 * math.ceil(elapsed), elapsed
    assert node.poll() is None


def test_planner_realtime_leader_and_follower_loss(ros_env, processes, probe):
    """Leader lost: followers hold their references. Follower lost: not counted after
    ``stale_odometry`` (reported), its reference held, the others planned on."""
    vehicles = ('uav0', 'uav1', 'uav2')
    references = {v: probe.listen(PoseStamped, f'/{v}/reference_pose', REALTIME_QOS) for v in vehicles}
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start(planner_args('realtime', '[uav0, uav1, uav2]'), ros_env)
    odom = {v: probe.publisher(Odometry, f'/{v}/odom_throttle', REALTIME_QOS) for v in vehicles}
    positions = {'uav0': (0.0, 0.0, 1.0), 'uav1': (1.5, 0.0, 1.0), 'uav2': (-1.5, 0.5, 1.0)}

    def fly(seconds: float, sending: tuple[str, ...], drift: float = 0.0, until=None) -> None:
        """Send ``sending``'s odometry for ``seconds``, or with ``until`` until it holds
        (up to ``seconds``)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            stamp = probe.node.get_clock().now().nanoseconds
            for v in sending:
                x, y, z = positions[v]
                positions[v] = (x + drift, y, z)
                odom[v].publish(odometry(v, stamp, positions[v]))
            probe.spin_until(lambda: False, 0.01)

    def latest(v: str):
        return pose_reference(references[v][-1])

    deadline = time.monotonic() + 40
    while not all(references[v] for v in vehicles) and time.monotonic() < deadline:
        fly(0.2, vehicles, drift=0.002)  # until the planner is up
    assert all(references[v] for v in vehicles)
    fly(1.0, vehicles, drift=0.002)
    fly(0.8, ('uav1', 'uav2'), drift=0.002)  # the leader goes silent
    # stale after 0.3 s; the report is waited for, not its transit under the suite's load
    fly(5.0, ('uav1', 'uav2'), drift=0.002, until=lambda: reported_exactly(diagnostics, '/planner: stale_uav0'))
    assert reported_exactly(diagnostics, '/planner: stale_uav0')
    held = {v: latest(v) for v in ('uav1', 'uav2')}
    since = {v: len(references[v]) for v in vehicles}
    fly(0.5, ('uav1', 'uav2'), drift=0.002)
    for v in ('uav1', 'uav2'):  # still planned and sent, at the held value
        sent = [pose_reference(r) for r in references[v][since[v]:]]
        assert sent and all((r == held[v]).all() for r in sent), (v, len(sent))
    fly(1.0, ('uav0', 'uav1'), drift=0.002)  # the leader is back; uav2 goes silent
    fly(5.0, ('uav0', 'uav1'), drift=0.002, until=lambda: reported_exactly(diagnostics, '/planner: stale_uav2'))
    assert reported_exactly(diagnostics, '/planner: stale_uav2')
    held_uav2 = latest('uav2')
    before_uav1 = latest('uav1')
    since = len(references['uav2'])
    fly(0.5, ('uav0', 'uav1'), drift=0.002)
    sent = [pose_reference(r) for r in references['uav2'][since:]]
    assert sent and all((r == held_uav2).all() for r in sent), len(sent)  # sent, held
    assert not (latest('uav1') == before_uav1).all()  # uav1 is still planned
    assert node.poll() is None
