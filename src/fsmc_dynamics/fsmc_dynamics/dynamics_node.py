"""Dynamics node: integrates one quadrotor (Eqs. 6-11) and publishes its odometry.

Subscribes ``cmd_wrench``; publishes ``odom``, ``odom_throttle`` (the odometry of planner
ticks only, every ``planner_period``: what the planner reads in lockstep) and
``rotor_speeds`` in its namespace.
Parameters: ``model.*``, ``initial_position``, ``initial_yaw``, ``perturbation`` (YAML
text in the scenario's format), ``sample_time``, ``planner_period``, ``duration`` (0 = unbounded),
``mode`` (lockstep | realtime), ``resend_period`` (wall s, lockstep recovery),
``wait_for_start`` (hold the first odometry until ``/fleet/start`` and matched endpoints),
``resume_tick`` and ``resume_state`` (lockstep: a restarted node carries on from the
last odometry the fleet saw, 12 model states), ``max_stamp_age`` (realtime, s),
``command_timeout`` (realtime, wall s: with no fresh command for that long the vehicle gets
the safe input, hover thrust and no torque, instead of its last command), ``onboard``
(the vehicle's controller in this process, stepped by this node: see
:meth:`DynamicsNode.attach_controller`).
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import math
import time

import numpy as np
import yaml
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fleet_common.diagnostics import DiagnosticsReporter
from fleet_common.graph_watch import watch_own_inputs
from fleet_common.lockstep import BurstMeter, DynamicsLockstep
from fleet_common.loop_timing import loop_timing
from fleet_common.node_main import run_node
from fleet_common.publishers import counted_publisher, handlerless_subscription
from fleet_common.qos import qos_for, reader_qos_for
from fleet_common.realtime_inputs import realtime_stamp_verdict
from fleet_common.ros_parameters import declare, declare_timing
from fleet_common.start_gate import StartGate
from fleet_common.state_odometry import odometry_array
from fleet_common.timing import DEFAULT_COMMAND_TIMEOUT, DEFAULT_MAX_STAMP_AGE, SimClock, WallClockSteps
from fleet_common.wire import Received, odometry_layout, rotor_speeds_layout, wrench_reader

from .mixer import rotor_speeds_from_wrench
from .model import Quadrotor, initial_state
from .model_parameters import declare_model
from .perturbation import Perturbation

MAX_ABS_INPUT = 1e4  # anything beyond is not a command but a corrupted message


class DynamicsNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('dynamics', **kwargs)
        model = declare_model(self)
        position = declare(self, 'initial_position', [0.0, 0.0, 0.0], 'start position (x, y, z) [m]')
        yaw = declare(self, 'initial_yaw', 0.0, 'start heading psi [rad]')
        perturbation = Perturbation.from_dict(yaml.safe_load(declare(
            self, 'perturbation', '{}', "perturbation per axis (Eqs. 46, 68-69), YAML in the scenario's format")))
        sample_time, planner_period = declare_timing(self, 'integration step h [s]')
        duration = declare(self, 'duration', 0.0, 'lockstep: stop after this much sim time [s], 0 = never')
        self.mode = declare(self, 'mode', 'lockstep', "'lockstep' (on /clock ticks) or 'realtime' (wall clock)")
        self._declare_command_limits()
        resend_period = declare(self, 'resend_period', 0.25, 'lockstep: odometry re-sent this often while '
                                'waiting for a command [s]')
        substeps = declare(self, 'substeps', 1, 'RK4 steps per sample [1]')
        wait_for_start = declare(self, 'wait_for_start', False,
                                 'under fleet run: the first odometry waits until every subscriber is matched')
        self.onboard = declare(self, 'onboard', False, "step this vehicle's controller in this process with the "
                               'physics (a flight controller on board), not over odom and cmd_wrench')
        if self.mode not in ('lockstep', 'realtime'):
            raise ValueError(f"mode: expected 'lockstep' or 'realtime', got {self.mode!r}")
        self.clock_model = SimClock.from_seconds(sample_time, planner_period)
        resume_tick = self._make_vehicle(model, initial_state(tuple(position), yaw), perturbation, substeps,
                                         sample_time)
        self.lockstep = DynamicsLockstep(self.clock_model, self.clock_model.ticks_for(duration) if duration else 0,
                                         tick=resume_tick)
        self.command = np.zeros(4)  # motors off until the first command
        self.last_command_ns: int | None = None
        self.last_command_wall = 0.0  # time.monotonic() of the last good realtime command
        self.safe_input = model.safe_input
        self.repeats = BurstMeter(limit=50)  # controllers repeat at most once per resend
        namespace = self.get_namespace().strip('/')
        self.child_frame = f'{namespace}/base_link' if namespace else 'base_link'
        self.diagnostics = DiagnosticsReporter(self)
        self._make_publishers()
        self.cmd_reader = wrench_reader(self.child_frame)  # taken raw: see wire.py
        self.onboard_controller = None  # the ControllerNode this one steps (attach_controller)
        self.steps = WallClockSteps(self.clock_model.sample_time_ns)
        if not self.onboard:
            handlerless_subscription(self, WrenchStamped, 'cmd_wrench', self.on_command, reader_qos_for(self.mode),
                                     raw=True)
        self.commanded = False  # realtime: the vehicle rests on its start pose until commanded
        self.gate = StartGate(self, wait_for_start, on_open=self.on_gate_open)
        self._start_loop(sample_time, resend_period)
        self.input_watch = watch_own_inputs(self, self.diagnostics)  # once its subscriptions exist
        self.get_logger().info(f'dynamics up: {self.mode}, h = {sample_time} s, start {list(position)}')

    def _declare_command_limits(self) -> None:
        self.max_stamp_age_ns = round(declare(
            self, 'max_stamp_age', DEFAULT_MAX_STAMP_AGE,
            'realtime: commands stamped further than this from our clock are not applied [s]') * 1e9)
        # holding a saturated torque through a controller stall flips the vehicle
        self.command_timeout = declare(self, 'command_timeout', DEFAULT_COMMAND_TIMEOUT,
                                       'realtime: a command held longer than this is replaced by the safe input '
                                       '[wall s]')

    def _make_vehicle(self, model, start: np.ndarray, perturbation: Perturbation, substeps: int,
                      sample_time: float) -> int:
        """The vehicle at its start, or (a restarted node) at the state it had at the tick
        it resumes at; returns that tick."""
        resume_tick = declare(self, 'resume_tick', 0, 'a restarted dynamics node: the tick to resume at')
        resume_state = list(declare(self, 'resume_state', [0.0], 'a restarted dynamics node: its state at '
                                    'resume_tick (12 values)'))
        if resume_tick:
            if len(resume_state) != 12 or not all(math.isfinite(v) for v in resume_state):
                raise ValueError(f'resume_state: expected 12 finite values, got {resume_state!r}')
            start = np.array(resume_state, dtype=float)
        self.vehicle = Quadrotor(model, start, perturbation, substeps)
        # load the compiled kernels now, not on the first command (it would be answered late)
        Quadrotor(model, self.vehicle.state, perturbation, substeps).advance(0.0, sample_time, np.zeros(4))
        odometry_array(self.vehicle.state)
        return resume_tick

    def _make_publishers(self) -> None:
        qos = qos_for(self.mode)
        # sent while someone reads it (on board, maybe no one: counted_publisher)
        self.odom_pub = counted_publisher(self, Odometry, 'odom', qos, self.mode == 'lockstep', True)
        self.odom_wire = odometry_layout(self.child_frame)  # sent pre-serialized: see wire.py
        self.rotor_wire = rotor_speeds_layout(self.child_frame)
        # the planner reads one odometry in M: on its own topic the other M-1 are neither
        # delivered to it nor wake it
        self.throttle_pub = counted_publisher(self, Odometry, 'odom_throttle', qos, self.mode == 'lockstep')
        self.published_states = 0  # realtime: odom_throttle carries every M-th
        self.last_odometry = odometry_array(self.vehicle.state)  # the numbers last published
        self.rotor_pub = counted_publisher(self, JointState, 'rotor_speeds', qos, self.mode == 'lockstep', True)

    def _start_loop(self, sample_time: float, resend_period: float) -> None:
        """Lockstep: the first odometry (once the gate is open) and the resend timer.
        Realtime: the integration timer, its intervals and the age of each command it
        applies (stamped with the odometry it answers: the whole loop's delay) measured."""
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.mode == 'lockstep':
            self._progress_seen = -1
            self.create_timer(resend_period, self.resend_if_stalled, clock=steady)
            if self.gate.open:
                self.publish_state()
        else:
            self.timing = loop_timing(self.get_fully_qualified_name(), sample_time)
            self.create_timer(sample_time, self.onboard_step if self.onboard else self.realtime_step, clock=steady)

    def stamp_ns(self) -> int:
        if self.mode == 'lockstep':
            return self.clock_model.stamp_ns(self.lockstep.tick)
        return self.get_clock().now().nanoseconds

    def attach_controller(self, controller) -> None:
        """On board: ``controller`` (the ControllerNode of this vehicle, in this process,
        its ``onboard`` set) gets each odometry from this node by a call, not over DDS, and
        answers with the command. Lockstep: a tick's command comes back at once, or, on a
        planner tick, when the controller gets the tick's reference (:meth:`onboard_resume`);
        the ticks between planner ticks run in one go. Realtime: this node's timer takes
        each fixed step of the wall-clock grid in order (fleet_common.timing.WallClockSteps),
        so a process the host runs late catches up whole closed-loop steps instead of
        flying under a held command. Both nodes still publish odom, cmd_wrench and
        controller_state, the same messages as in every layout, to whoever subscribes;
        in lockstep the monitor reads the controller's states in batches
        (``controller_state_batch``)."""
        self.onboard_controller = controller
        controller.onboard_dynamics = self
        if self.mode == 'lockstep' and self.gate.open:
            self.onboard_continue()

    def onboard_continue(self) -> None:
        """Lockstep, on board: answer ticks until one waits for its reference; then the
        controller sends the states of the ticks run (one batch for the monitor)."""
        controller = self.onboard_controller
        if controller is None:
            return
        while not self.lockstep.finished:
            command = controller.onboard_step(self.stamp_ns(), self.last_odometry)
            if command is None:
                break
            self.advance_tick(command)
        controller.flush_state_batch()

    def onboard_resume(self, command: np.ndarray) -> None:
        """Lockstep, on board: the controller answered the waiting tick."""
        self.advance_tick(command)
        self.onboard_continue()

    def advance_tick(self, command: np.ndarray) -> None:
        """Lockstep: integrate the current tick under ``command`` and publish the next."""
        self.command = command
        self.vehicle.advance(self.clock_model.time(self.lockstep.tick), self.clock_model.sample_time, command)
        self.lockstep.advanced()
        if not self.lockstep.finished:
            self.publish_state()

    def publish_state(self, step_stamp: int | None = None) -> None:
        """Odometry (and the rotor speeds) now, or at the on-board step ``step_stamp``."""
        stamp = self.stamp_ns() if step_stamp is None else step_stamp
        self.last_odometry = odometry_array(self.vehicle.state)
        if self.mode == 'lockstep':
            planner_tick = self.clock_model.is_planner_tick(self.lockstep.tick)
        elif step_stamp is not None:  # on the wall grid every vehicle shares
            planner_tick = self.clock_model.is_planner_tick(step_stamp // self.clock_model.sample_time_ns)
        else:
            planner_tick = self.published_states % self.clock_model.planner_period_ticks == 0
            self.published_states += 1
        sent = self.odom_pub.wanted()  # on board often no one's: then only planner ticks' are encoded
        if sent or planner_tick:
            odometry = self.odom_wire.encode(stamp, self.last_odometry)
            # the planner's copy first: a process stopped between the two has then not shown
            # the monitor an odometry the planner lacks (the monitor would name the planner)
            if planner_tick:
                self.throttle_pub.publish(odometry)
            if sent:
                self.odom_pub.publish(odometry)
        if self.rotor_pub.wanted():  # unread and unrecorded, it cost a fifth of a tick
            speeds, _ = rotor_speeds_from_wrench(self.vehicle.params, self.vehicle.applied_input,
                                                 self.vehicle.inverse_mixer)
            self.rotor_pub.publish(self.rotor_wire.encode(stamp, speeds))

    def valid_command(self, command: Received) -> np.ndarray | None:
        u, msg = command.values, command.message
        if not all(math.isfinite(v) and abs(v) < MAX_ABS_INPUT for v in u):
            self.diagnostics.report('bad_command', f'rejected cmd_wrench with non-physical values {u.tolist()}; '
                                    'holding the last good command')
            return None
        if msg is not None and msg.header.frame_id not in (self.child_frame, ''):
            self.diagnostics.report('bad_frame', f'rejected cmd_wrench in frame {msg.header.frame_id!r}, '
                                    f'expected {self.child_frame!r}; holding the last good command')
            return None
        return u

    def on_command(self, data: bytes) -> None:
        if self.gate.hold(self.on_command, data):
            return
        command = self.cmd_reader.read(data)
        stamp = command.stamp_ns
        if self.mode == 'realtime':
            verdict = realtime_stamp_verdict(stamp, self.last_command_ns, self.get_clock().now().nanoseconds,
                                             self.max_stamp_age_ns)
            if verdict != 'ok':
                self.diagnostics.report(f'{verdict}_stamp', f'ignored cmd_wrench stamped {stamp} ns ({verdict}); '
                                        'holding the last good command')
                return
            u = self.valid_command(command)
            if u is not None:
                self.last_command_ns = stamp
                self.last_command_wall = time.monotonic()
                self.command = u
                self.commanded = True
            return
        verdict = self.lockstep.on_command(stamp)
        if verdict == 'unexpected':
            self.diagnostics.report('unexpected_stamp', f'ignored cmd_wrench stamped {stamp} ns '
                                    f'while at tick {self.lockstep.tick}')
            return
        if verdict == 'old':
            if self.repeats.hit(time.monotonic()):
                self.diagnostics.report('flood', f'more than {self.repeats.limit} repeated cmd_wrench in '
                                        f'{self.repeats.window:.0f} s; ignored')
            return  # a repeat of an answer already applied
        u = self.valid_command(command)
        self.advance_tick(self.command if u is None else u)

    def on_gate_open(self) -> None:
        if self.mode == 'lockstep':
            self.publish_state()
            if self.onboard_controller is not None:
                self.onboard_continue()

    def resend_if_stalled(self) -> None:
        if self.lockstep.finished or not self.gate.open:
            return
        if self.lockstep.tick == self._progress_seen:
            self.publish_state()
        self._progress_seen = self.lockstep.tick

    def realtime_step(self) -> None:
        if not self.gate.open:
            return
        self.timing.ran(time.monotonic())
        if self.commanded:
            command = self.command
            silent = time.monotonic() - self.last_command_wall
            now_ns = self.get_clock().now().nanoseconds
            if silent > self.command_timeout:
                command = self.safe_input
                self.diagnostics.report('command_timeout', f'no fresh cmd_wrench for {silent:.3f} s '
                                        f'(command_timeout {self.command_timeout} s); applying the safe input '
                                        '(hover thrust, no torque)')
            else:
                self.timing.used((now_ns - self.last_command_ns) * 1e-9)
            h = self.clock_model.sample_time
            self.vehicle.advance(now_ns * 1e-9, h, command)
        self.publish_state()


    def onboard_step(self) -> None:
        if not self.gate.open:
            return
        if self.onboard_controller is None:
            self.diagnostics.report('no_onboard_controller', 'onboard is set but no controller of this vehicle '
                                    'runs in this process (start both in one fleet_container); resting')
            return
        now_ns = self.get_clock().now().nanoseconds
        self.timing.ran(time.monotonic())
        h = self.clock_model.sample_time
        for _ in range(self.steps.due(now_ns)):
            stamp = self.steps.stamp_ns()
            self.timing.used((now_ns - stamp) * 1e-9)  # how late the step is taken
            self.publish_state(stamp)
            command = self.onboard_controller.onboard_step(stamp, self.last_odometry)
            if command is not None:  # None: no reference yet, the vehicle rests on its start pose
                self.vehicle.advance(self.steps.taken * h, h, command)
            self.steps.took()


def main(args=None) -> None:
    run_node(DynamicsNode, args)


if __name__ == '__main__':
    main()
