"""Each node runs on its own with standard --ros-args, the way `ros2 run` starts it."""
import math
import os

import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from fleet_common.messages import odometry_message, pose_message, stamp_ns_of, wrench_message
from fleet_common.qos import CLOCK_QOS, REALTIME_QOS, with_depth
from fleet_common.state_odometry import odometry_from_state
from fleet_msgs.msg import ControllerState
from fsmc_controller.law import CONTROLLER_STATE_MESSAGE_FIELDS
from fsmc_dynamics.model import INPUT_FIELDS, STATE_FIELDS, QuadrotorParams, initial_state
from helpers import BIN

MS = 1_000_000


def test_dynamics_node_alone(ros_env, processes, probe):
    odom = probe.listen(Odometry, '/uav7/odom')
    speeds = probe.listen(JointState, '/uav7/rotor_speeds')
    processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav7',
                     '-p', 'initial_position:=[1.0, 2.0, 3.0]', '-p', 'use_sim_time:=true'], ros_env)
    assert probe.spin_until(lambda: odom, 40), 'no odometry from the dynamics node'
    first = odom[0]
    assert (first.pose.pose.position.x, first.pose.pose.position.y, first.pose.pose.position.z) == (1.0, 2.0, 3.0)
    assert first.header.frame_id == 'world' and first.child_frame_id == 'uav7/base_link'
    assert stamp_ns_of(first.header.stamp) == 0
    command = probe.publisher(WrenchStamped, '/uav7/cmd_wrench')
    # rotor_speeds goes out on a step once the node's writer has matched our reader, which
    # discovery may report a little after the odometry's: answer ticks until it comes
    for tick in range(50):
        def answered(tick=tick) -> bool:  # repeated until it lands (a repeat is ignored)
            command.publish(wrench_message([QuadrotorParams().hover_thrust, 0, 0, 0], tick * MS, 'uav7/base_link'))
            return any(stamp_ns_of(m.header.stamp) == (tick + 1) * MS for m in odom)
        assert probe.spin_until(answered, 20), f'tick {tick} not answered'
        if probe.spin_until(lambda: speeds, 0.1):
            break
    assert speeds and len(speeds[-1].velocity) == 4


def test_dynamics_node_sends_planner_ticks_odometry_on_odom_throttle(ros_env, processes, probe):
    """Lockstep, planner every 3 ticks: odom_throttle carries exactly the odometry of ticks
    0, 3, 6, ..., the same message as on odom."""
    odom = probe.listen(Odometry, '/uav7/odom')
    throttled = probe.listen(Odometry, '/uav7/odom_throttle')
    processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav7', '-p', 'sample_time:=0.001',
                     '-p', 'planner_period:=0.003', '-p', 'initial_position:=[0.0, 0.0, 1.0]'], ros_env)
    command = probe.publisher(WrenchStamped, '/uav7/cmd_wrench')
    assert probe.spin_until(lambda: odom, 40), 'no odometry from the dynamics node'
    for tick in range(8):  # answer every tick with a climb, so the states differ
        def answered(tick=tick) -> bool:  # repeated until it lands (a repeat is ignored)
            command.publish(wrench_message([QuadrotorParams().hover_thrust + 2.0, 0, 0, 0], tick * MS,
                                           'uav7/base_link'))
            return any(stamp_ns_of(m.header.stamp) == (tick + 1) * MS for m in odom)
        assert probe.spin_until(answered, 20), f'tick {tick} not answered'
    assert probe.spin_until(lambda: len(throttled) >= 3, 10)
    by_stamp = {stamp_ns_of(m.header.stamp): m for m in odom}
    assert sorted({stamp_ns_of(m.header.stamp) for m in throttled}) == [0, 3 * MS, 6 * MS]
    for message in throttled:
        assert message == by_stamp[stamp_ns_of(message.header.stamp)]
    assert throttled[-1].pose.pose.position.z > throttled[0].pose.pose.position.z


def test_node_process_runs_every_thread_on_the_cpus_it_is_given(ros_env, processes, probe):
    """FLEET_CPU_AFFINITY (set by `fleet run --cpu-affinity vehicle`) pins the whole process:
    applied before rclpy starts, so Fast DDS's threads inherit it."""
    cpu = max(os.sched_getaffinity(0))
    odom = probe.listen(Odometry, '/uav7/odom')
    node = processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav7'],
                           {**ros_env, 'FLEET_CPU_AFFINITY': str(cpu)})
    assert probe.spin_until(lambda: odom, 40), 'no odometry from the dynamics node'
    threads = os.listdir(f'/proc/{node.pid}/task')
    assert len(threads) > 5  # rclpy's and Fast DDS's
    for tid in threads:
        assert os.sched_getaffinity(int(tid)) == {cpu}, tid


def test_dynamics_node_throttles_odometry_in_realtime_too(ros_env, processes, probe):
    """Realtime: every third odometry also goes out on odom_throttle."""
    # best effort as the node's writers, but deep: a probe that falls behind while the
    # suite loads both cores must not drop the odometry it compares against
    deep = with_depth(REALTIME_QOS, 1000)
    odom = probe.listen(Odometry, '/uav7/odom', deep)
    throttled = probe.listen(Odometry, '/uav7/odom_throttle', deep)
    processes.start([str(BIN / 'dynamics_node'), '--ros-args', '-r', '__ns:=/uav7', '-p', 'sample_time:=0.01',
                     '-p', 'planner_period:=0.03', '-p', 'mode:=realtime'], ros_env)
    # the probe's two readers match the node one after the other: compare from the first
    # odometry on (best effort: the probe may still miss a few)
    def throttled_since_first_odometry():
        first = min((stamp_ns_of(m.header.stamp) for m in odom), default=None)
        return [] if first is None else [s for s in (stamp_ns_of(m.header.stamp) for m in throttled) if s >= first]

    assert probe.spin_until(lambda: len(throttled_since_first_odometry()) >= 10, 40), 'too little throttled odometry'
    stamps = throttled_since_first_odometry()
    # the probe takes the two topics' samples in an order of its own: the odometry may not
    # have been taken as far as the last throttled one yet (each is sent on both at once)
    probe.spin_until(lambda: any(stamp_ns_of(m.header.stamp) >= stamps[-1] for m in odom), 10)
    sent = {stamp_ns_of(m.header.stamp) for m in odom}
    in_both = [stamp for stamp in stamps if stamp in sent]
    assert len(in_both) >= 0.8 * len(stamps), (len(in_both), len(stamps))
    spacing = sorted(b - a for a, b in zip(in_both, in_both[1:]))
    assert spacing[len(spacing) // 2] == pytest.approx(30 * MS, rel=0.3)


def test_controller_node_alone(ros_env, processes, probe):
    commands = probe.listen(WrenchStamped, '/uav8/cmd_wrench')
    states = probe.listen(ControllerState, '/uav8/controller_state')
    processes.start([str(BIN / 'controller_node'), '--ros-args', '-r', '__ns:=/uav8',
                     '-p', 'planner_period:=0.001', '-p', 'fsmc.alpha:=0.3'], ros_env)
    odom = probe.publisher(Odometry, '/uav8/odom')
    reference = probe.publisher(PoseStamped, '/uav8/reference_pose')

    def send():
        odom.publish(odometry_message(odometry_from_state(initial_state((0.0, 0.0, 1.0))), 0, 'uav8/base_link'))
        reference.publish(pose_message([0.0, 0.0, 1.0, 0.0], 0))
        return bool(commands)

    assert probe.spin_until(send, 40), 'no command from the controller node'
    assert commands[0].wrench.force.z == pytest.approx(QuadrotorParams().hover_thrust, rel=1e-6)
    assert probe.spin_until(lambda: states, 10)
    assert states[0].header.frame_id == 'uav8/base_link' and states[0].safe_mode == 0.0
    values = {name: getattr(states[0], name) for name in CONTROLLER_STATE_MESSAGE_FIELDS}
    # the whole tick in one message: the state it measured and the command it sent
    assert [values[f] for f in STATE_FIELDS] == pytest.approx(initial_state((0.0, 0.0, 1.0)).tolist(), abs=1e-12)
    wrench = commands[0].wrench
    assert [values[f] for f in INPUT_FIELDS] == [wrench.force.z, wrench.torque.x, wrench.torque.y, wrench.torque.z]


def test_planner_node_alone(ros_env, processes, probe):
    references = probe.listen(PoseStamped, '/uav0/reference_pose')
    clock = probe.listen(Clock, '/clock', CLOCK_QOS)
    processes.start([str(BIN / 'planner_node'), '--ros-args', '-p', "vehicles:=['uav0']", '-p', 'leader:=uav0',
                     '-p', 'planner_period:=0.001', '-p',
                     'mission:="{waypoints: [{time: 0, position: [1, 2, 3], yaw: 0.5}]}"'], ros_env)
    odom = probe.publisher(Odometry, '/uav0/odom_throttle')  # lockstep: planner ticks' odometry only

    def answered(tick: int) -> bool:  # repeated until the planner's reference for it is here
        odom.publish(odometry_message(odometry_from_state(initial_state((0.0, 0.0, 0.0))), tick * MS,
                                      'uav0/base_link'))
        return any(stamp_ns_of(r.header.stamp) == tick * MS for r in references)

    assert probe.spin_until(lambda: answered(0), 40), 'no reference from the planner node'
    pose = references[0].pose
    assert (pose.position.x, pose.position.y, pose.position.z) == (1.0, 2.0, 3.0)
    assert 2 * math.atan2(pose.orientation.z, pose.orientation.w) == pytest.approx(0.5)
    # /clock goes out once per planner tick, not re-sent: one sent before the probe's
    # reader matched is lost to it, so the planner is stepped on until one arrives
    tick = 0
    while not clock and tick < 100:
        tick += 1
        assert probe.spin_until(lambda t=tick: answered(t), 20), f'no reference for tick {tick}'
    stamps = [stamp_ns_of(message.clock) for message in clock]
    assert stamps and stamps == sorted(set(stamps)) and set(stamps) <= {t * MS for t in range(tick + 1)}, stamps
