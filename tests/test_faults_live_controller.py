"""Live faults at a controller node alone: bad, stale and flooded odometry and references
get a safe answer or none, and the node lives on."""
import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry

from fault_inputs import (
    HOVER,
    MS,
    REFERENCE,
    SAFE,
    answer_at,
    flying_odometry,
    flying_state,
    offline_answers,
    reported_exactly,
    safe_mode_at,
    stamps,
)
from fleet_common.messages import pose_message
from fleet_common.qos import DIAGNOSTICS_QOS, REALTIME_QOS
from fleet_msgs.msg import ControllerState
from helpers import BIN


def live_controller(ros_env, processes, probe):
    """A live lockstep controller in /uav5 (a planner tick every tick) and the probe's ends."""
    commands = probe.listen(WrenchStamped, '/uav5/cmd_wrench')
    states = probe.listen(ControllerState, '/uav5/controller_state')
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav5',
                            '-p', 'planner_period:=0.001'], ros_env)
    odom = probe.publisher(Odometry, '/uav5/odom')
    reference = probe.publisher(PoseStamped, '/uav5/reference_pose')
    return node, commands, states, diagnostics, odom, reference


def bad_odometry(kind: str, stamp: int) -> Odometry:
    msg = flying_odometry(stamp, 1)
    if kind == 'nan':
        msg.pose.pose.position.x = math.nan
    elif kind == 'inf':
        msg.twist.twist.linear.z = math.inf
    elif kind == 'huge':
        msg.pose.pose.position.z = 1e308
    elif kind == 'zero_quaternion':
        msg.pose.pose.orientation.x = msg.pose.pose.orientation.w = 0.0
    elif kind == 'unnormalised_quaternion':
        msg.pose.pose.orientation.w *= 3.0
    elif kind == 'wrong_frame':
        msg.header.frame_id = 'map'
    return msg


@pytest.mark.parametrize('kind', ['nan', 'inf', 'huge', 'zero_quaternion', 'unnormalised_quaternion', 'wrong_frame'])
def test_controller_rejects_bad_odometry_and_answers_safely(kind, ros_env, processes, probe):
    node, commands, states, diagnostics, odom, reference = live_controller(ros_env, processes, probe)

    def send(tick, msg):
        def again():
            odom.publish(msg)
            reference.publish(pose_message(REFERENCE, tick * MS))
            return tick * MS in stamps(commands) and tick * MS in stamps(states)
        return again

    assert probe.spin_until(send(0, flying_odometry(0, 0)), 40), 'no answer to a good odometry'
    normal = answer_at(commands, 0)
    assert abs(normal[0] - HOVER) > 1.0 and abs(normal[1]) > 1e-3, normal  # far from the safe command
    assert safe_mode_at(states, 0) == 0.0
    assert probe.spin_until(send(1, bad_odometry(kind, MS)), 20), 'no answer to a bad odometry'
    assert answer_at(commands, MS) == pytest.approx(SAFE, abs=1e-12)
    assert safe_mode_at(states, MS) == 1.0
    name = '/uav5/controller: ' + ('bad_frame' if kind == 'wrong_frame' else 'bad_odometry')
    assert probe.spin_until(lambda: reported_exactly(diagnostics, name), 10), [
        s.name for d in diagnostics for s in d.status]
    # the next good odometry is controlled normally again: the law's answer, not the safe one
    assert probe.spin_until(send(2, flying_odometry(2 * MS, 2)), 20), 'no answer after a bad message'
    recovered = answer_at(commands, 2 * MS)
    assert abs(recovered[0] - HOVER) > 1.0 and abs(recovered[1]) > 1e-3, recovered
    assert safe_mode_at(states, 2 * MS) == 0.0
    assert node.poll() is None


def test_controller_stamps_floods_and_bad_references(ros_env, processes, probe):
    node, commands, states, diagnostics, odom, reference = live_controller(ros_env, processes, probe)

    def answered(tick: int, count: int = 1):
        return lambda: stamps(commands).count(tick * MS) >= count

    def step(tick: int) -> None:
        def again():
            reference.publish(pose_message(REFERENCE, tick * MS))
            odom.publish(flying_odometry(tick * MS, tick))
            return answered(tick)()
        assert probe.spin_until(again, 40), f'no answer to tick {tick}'

    step(0)
    step(1)
    assert probe.spin_until(lambda: 1 * MS in stamps(states), 10)
    # duplicate: answered again with the same command (how a lost message recovers), never stepped twice
    odom.publish(flying_odometry(1 * MS, 1))
    assert probe.spin_until(answered(1, 2), 10)
    assert commands[-1].wrench == commands[-2].wrench
    # out of order, far in the future, off the tick grid: ignored, reported, nothing answered
    diagnostics.clear()
    answers_at_zero = stamps(commands).count(0)
    for stamp in (0, 10 ** 9 * MS, 1 * MS + MS // 2):
        odom.publish(flying_odometry(stamp, 1))
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: unexpected_stamp'), 10)
    probe.spin_until(lambda: False, 0.5)
    assert stamps(commands).count(0) == answers_at_zero
    assert 10 ** 9 * MS not in stamps(commands) and 1 * MS + MS // 2 not in stamps(commands)
    # a flood of duplicates far faster than any lockstep rate: at most 20 answers in any 1 s
    before = stamps(commands).count(1 * MS)
    started = time.monotonic()
    for _ in range(400):
        odom.publish(flying_odometry(1 * MS, 1))
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: flood'), 10)
    probe.spin_until(lambda: False, 0.3)
    elapsed = time.monotonic() - started
    assert stamps(commands).count(1 * MS) - before <= 20 * math.ceil(elapsed), elapsed
    # one controller_state per tick: repeats re-send the command only
    assert stamps(states).count(1 * MS) == 1 and stamps(states).count(0) == 1
    # bad references: rejected and reported; tick 2 flies on the last good one
    for bad in ([math.nan, 0.0, 1.0, 0.0], [0.0, math.inf, 1.0, 0.0], [0.0, 0.0, 1e308, 0.0]):
        reference.publish(pose_message(bad, 2 * MS))
    zero_quaternion = pose_message([5.0, 5.0, 5.0, 0.0], 2 * MS)
    zero_quaternion.pose.orientation.w = 0.0
    reference.publish(zero_quaternion)
    wrong_frame = pose_message([5.0, 5.0, 5.0, 0.0], 2 * MS)
    wrong_frame.header.frame_id = 'map'
    reference.publish(wrong_frame)
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: bad_reference'), 10)
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: bad_frame_reference'), 10)
    odom.publish(flying_odometry(2 * MS, 2))
    assert probe.spin_until(answered(2), 10)
    held = offline_answers([(flying_state(k), REFERENCE) for k in range(3)])[2]
    moved = offline_answers([(flying_state(0), REFERENCE), (flying_state(1), REFERENCE),
                             (flying_state(2), [5.0, 5.0, 5.0, 0.0])])[2]
    assert not np.allclose(held, moved)  # the two are told apart by the answer
    assert answer_at(commands, 2 * MS) == pytest.approx(tuple(held), rel=1e-12, abs=1e-12)
    assert node.poll() is None


def test_controller_realtime_refuses_stale_future_out_of_order_and_floods(ros_env, processes, probe):
    commands = probe.listen(WrenchStamped, '/uav5/cmd_wrench', REALTIME_QOS)
    states = probe.listen(ControllerState, '/uav5/controller_state', REALTIME_QOS)
    diagnostics = probe.listen(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
    node = processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav5', '-p', 'mode:=realtime',
                            '-p', 'sample_time:=0.002'], ros_env)
    odom = probe.publisher(Odometry, '/uav5/odom', REALTIME_QOS)
    reference = probe.publisher(PoseStamped, '/uav5/reference_pose', REALTIME_QOS)
    now = lambda: probe.node.get_clock().now().nanoseconds  # noqa: E731
    sent: list[int] = []

    def fresh():
        reference.publish(pose_message(REFERENCE, now()))
        sent.append(now())
        odom.publish(flying_odometry(sent[-1], 0))
        return any(s in stamps(commands) for s in sent)
    assert probe.spin_until(fresh, 40)
    first_answered = next(s for s in sent if s in stamps(commands))
    normal = answer_at(commands, first_answered)
    assert abs(normal[0] - HOVER) > 1.0 and abs(normal[1]) > 1e-3, normal
    odom.publish(flying_odometry(first_answered - MS, 0))  # older than one accepted, yet fresh
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: out_of_order_stamp'), 10)
    odom.publish(flying_odometry(now() - 10 ** 9, 0))  # one stale message among fresh ones: ignored
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: stale_stamp'), 10)
    probe.spin_until(lambda: False, 2.2)  # nothing fresh for > max_stamp_age; past the 2 s report limit
    diagnostics.clear()
    for kind, stamp in (('stale', now() - 5 * 10 ** 9), ('future', now() + 5 * 10 ** 9)):
        odom.publish(flying_odometry(stamp, 0))
        assert probe.spin_until(lambda kind=kind: reported_exactly(diagnostics, f'/uav5/controller: {kind}_stamp'), 10), kind
        # no trustworthy measurement: the documented safe command, flagged
        assert probe.spin_until(lambda stamp=stamp: stamp in stamps(commands) and stamp in stamps(states), 10)
        assert answer_at(commands, stamp) == pytest.approx(SAFE, abs=1e-12)
        assert safe_mode_at(states, stamp) == 1.0
    # a flood: stamps 0.1 ms apart, 20 times the control rate, sent at the control rate
    # (a burst would overflow the best-effort reader's queue of 5, not test the check)
    base = now()
    for i in range(150):
        odom.publish(flying_odometry(base + i * MS // 10, 0))
        time.sleep(0.002)
    assert probe.spin_until(lambda: reported_exactly(diagnostics, '/uav5/controller: flood_stamp'), 10)
    assert node.poll() is None
