"""Fault injection against live node processes: bad messages and termination signals."""
import json
import math
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry

from conftest import pid_alive
from fsmc_dynamics.frames import odometry_from_state
from fsmc_dynamics.messages import odometry_message, pose_message, stamp_ns_of, wrench_message
from fsmc_dynamics.model import QuadrotorParams, initial_state
from fsmc_dynamics.ros_common import DIAGNOSTICS_QOS
from helpers import BIN, RosProbe

HOVER = QuadrotorParams().hover_thrust


@pytest.fixture
def probe(ros_env):
    probe = RosProbe(ros_env)
    yield probe
    probe.close()


def bad_odometry(kind: str, stamp: int) -> Odometry:
    msg = odometry_message(odometry_from_state(initial_state((0.0, 0.0, 1.0))), stamp, 'uav5/base_link')
    if kind == 'nan':
        msg.pose.pose.position.x = math.nan
    elif kind == 'inf':
        msg.twist.twist.linear.z = math.inf
    elif kind == 'huge':
        msg.pose.pose.position.z = 1e308
    elif kind == 'zero_quaternion':
        msg.pose.pose.orientation.w = 0.0
    elif kind == 'wrong_frame':
        msg.header.frame_id = 'map'
    return msg


@pytest.mark.parametrize('kind', ['nan', 'inf', 'huge', 'zero_quaternion', 'wrong_frame'])
def test_controller_rejects_bad_odometry_and_answers_safely(kind, ros_env, processes, probe):
    commands = probe.listen(WrenchStamped, '/uav5/cmd_wrench')
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav5',
                            '-p', 'planner_period:=0.001'], ros_env)
    odom = probe.publisher(Odometry, '/uav5/odom')
    reference = probe.publisher(PoseStamped, '/uav5/reference_pose')

    def send(tick, msg):
        def again():
            odom.publish(msg)
            reference.publish(pose_message([0.0, 0.0, 1.0, 0.0], tick * 1_000_000))
            return any(stamp_ns_of(c.header.stamp) == tick * 1_000_000 for c in commands)
        return again

    assert probe.spin_until(send(0, bad_odometry(kind, 0)), 40), 'no answer to a bad odometry'
    answer = commands[-1].wrench
    assert (answer.force.z, answer.torque.x, answer.torque.y, answer.torque.z) == (pytest.approx(HOVER), 0, 0, 0)
    assert probe.spin_until(lambda: any('uav5' in s.name for d in diagnostics for s in d.status), 10)
    good = odometry_message(odometry_from_state(initial_state((0.0, 0.0, 1.0))), 1_000_000, 'uav5/base_link')
    assert probe.spin_until(send(1, good), 20), 'the controller stopped answering after a bad message'
    assert node.poll() is None
    assert math.isfinite(commands[-1].wrench.force.z)


def test_dynamics_holds_last_good_command_on_nan(ros_env, processes, probe):
    odom = probe.listen(Odometry, '/uav6/odom')
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav6',
                            '-p', 'initial_position:=[0.0, 0.0, 5.0]'], ros_env)
    assert probe.spin_until(lambda: odom, 40)
    command = probe.publisher(WrenchStamped, '/uav6/cmd_wrench')
    command.publish(wrench_message([HOVER, 0, 0, 0], 0, 'uav6/base_link'))
    assert probe.spin_until(lambda: any(stamp_ns_of(m.header.stamp) == 1_000_000 for m in odom), 20)
    command.publish(wrench_message([math.nan, 0, 0, 0], 1_000_000, 'uav6/base_link'))
    assert probe.spin_until(lambda: any(stamp_ns_of(m.header.stamp) == 2_000_000 for m in odom), 20)
    latest = odom[-1]
    assert latest.pose.pose.position.z == pytest.approx(5.0, abs=1e-9)  # hover held: nothing fell
    assert probe.spin_until(lambda: any('bad_command' in s.name for d in diagnostics for s in d.status), 10)
    assert node.poll() is None


def test_sigterm_stops_the_run_with_143(tmp_path, ros_env, processes):
    out = tmp_path / 'run'
    process = processes.start([str(BIN / 'fleet'), 'run', 'paper_formation', '--duration', '60', '--out', str(out),
                               '--quiet'], ros_env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / 'pids.json').exists():
        time.sleep(0.2)
    time.sleep(5.0)
    process.send_signal(signal.SIGTERM)
    stopped = time.monotonic()
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 143, output
    assert time.monotonic() - stopped < 8.0
    assert not [p for p in json.loads((out / 'pids.json').read_text()).values() if pid_alive(p)]
    assert json.loads((out / 'metrics.json').read_text())['run']['failure'] == 'interrupted by SIGTERM'
