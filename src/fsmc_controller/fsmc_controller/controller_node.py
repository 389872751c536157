"""Controller node: the FSMC + PD law for one quadrotor.

Subscribes ``odom`` and ``reference_pose``; publishes ``cmd_wrench`` and
``controller_state`` (fleet_msgs/ControllerState: the step's errors, surfaces, references,
raw inputs, flags, measured state and command; see README). Gains come from ``fsmc.*`` and ``pd.*`` parameters (a params
YAML), the rest of :class:`ControllerConfig` likewise; ``planner_period`` tells the
lockstep which ticks carry a new reference; ``wait_for_start`` holds every answer until
``/fleet/start`` and matched endpoints (:class:`fleet_common.start_gate.StartGate`);
``onboard``: no ``odom`` subscription, the vehicle's dynamics node in this process
calls :meth:`ControllerNode.onboard_step` with each odometry instead; in lockstep it also
sends the ticks' controller states between two planner ticks as one
``controller_state_batch`` (fleet_msgs/ControllerStateBatch), which the monitor reads.
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from fleet_common.diagnostics import DiagnosticsReporter
from fleet_common.graph_watch import watch_own_inputs
from fleet_common.lockstep import BurstMeter, ControllerLockstep, TickRows
from fleet_common.loop_timing import loop_timing
from fleet_common.messages import reference_from_pose_numbers
from fleet_common.node_main import run_node
from fleet_common.publishers import counted_publisher, handlerless_subscription
from fleet_common.qos import qos_for, reader_qos_for
from fleet_common.realtime_inputs import ReferenceGuard, ScheduledReferences, StampSpacing, realtime_stamp_verdict
from fleet_common.ros_parameters import LiveParameters, declare, declare_timing
from fleet_common.start_gate import StartGate
from fleet_common.state_odometry import InvalidMeasurement, odometry_array, state_from_odometry_numbers
from fleet_common.timing import DEFAULT_MAX_STAMP_AGE, SimClock
from fleet_common.wire import (
    Received,
    WireLayout,
    WrongFrame,
    controller_state_batch_layout,
    controller_state_layout,
    odometry_reader,
    odometry_state,
    pose_reader,
    wrench_layout,
)
from fleet_msgs.msg import ControllerState, ControllerStateBatch
from fsmc_dynamics.model import STATE_SIZE
from fsmc_dynamics.model_parameters import declare_model

from .config import LIVE_PARAMETERS, PARAMETER_DESCRIPTIONS, PARAMETER_RANGES
from .controller_parameters import declare_controller_config
from .fsmc import FsmcController
from .law import CONTROLLER_STATE_FIELDS, CONTROLLER_STATE_MESSAGE_FIELDS, SAFE_MODE_COLUMN


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        model = declare_model(self)
        sample_time, planner_period = declare_timing(self)
        self.mode = declare(self, 'mode', 'lockstep', "'lockstep' (on /clock ticks) or 'realtime' (wall clock)")
        self.max_stamp_age_ns = round(declare(
            self, 'max_stamp_age', DEFAULT_MAX_STAMP_AGE,
            'realtime: odometry stamped further than this from our clock is not trusted [s]') * 1e9)
        wait_for_start = declare(self, 'wait_for_start', False,
                                 'under fleet run: publish nothing before /fleet/start and every endpoint matched')
        self.onboard = declare(self, 'onboard', False, "stepped by this vehicle's dynamics node in this process "
                               '(on board), not on odom')
        self.onboard_dynamics = None  # that node (DynamicsNode.attach_controller)
        self._make_controller(model, sample_time)
        self.clock_model = SimClock.from_seconds(sample_time, planner_period)
        self.lockstep = ControllerLockstep(self.clock_model)
        self.repeats = BurstMeter(limit=20)  # the dynamics re-sends at 4 Hz; more is a flood
        self.last_stamp_ns: int | None = None
        self.last_accepted = -1e9  # monotonic time of the last odometry accepted (realtime)
        self.odometry_spacing = StampSpacing()
        # realtime: the intervals between its steps and the age of the odometry each used
        self.timing = loop_timing(self.get_fully_qualified_name(), sample_time) if self.mode == 'realtime' else None
        self._track_references()
        self.last_state: np.ndarray | None = None  # the last state measured (realtime)
        self.safe_command = model.safe_input
        namespace = self.get_namespace().strip('/')
        self.frame = f'{namespace}/base_link' if namespace else 'base_link'
        self.diagnostics = DiagnosticsReporter(self)
        self.live.diagnostics = self.diagnostics  # applied changes announced there too
        self.gate = StartGate(self, wait_for_start)
        self._make_publishers()
        self._subscribe_inputs()
        self.input_watch = watch_own_inputs(self, self.diagnostics)  # once its subscriptions exist
        self.get_logger().info(f'controller up: {self.mode}, h = {sample_time} s, alpha = {self.config.fsmc.alpha}')

    def _make_controller(self, model, sample_time: float) -> None:
        """The controller from its parameters; the gains live, each change taking effect at
        the next planner tick (or as scheduled)."""
        config = declare_controller_config(self, sample_time)
        self.config = config
        self.live = LiveParameters(
            self, {name: (config.parameter_value(name), PARAMETER_DESCRIPTIONS[name], PARAMETER_RANGES[name])
                   for name in LIVE_PARAMETERS},
            lambda name, value: self.config.with_parameter(name, value), self.apply_parameter)
        self.config = config = config.with_gains(**{name.split('.')[1]: value
                                                    for name, value in self.live.values.items()})
        self.controller = FsmcController(model, config)
        # load the compiled kernels now, not on the first odometry (it would arrive late)
        FsmcController(model, config).step(np.zeros(12), np.zeros(4))
        state_from_odometry_numbers(odometry_array(np.zeros(12)))

    def _track_references(self) -> None:
        self.latest_reference: np.ndarray | None = None
        # realtime: references checked for a second publisher (held against while one sends)
        self.reference_guard = ReferenceGuard(self.clock_model.planner_period_ticks * self.clock_model.sample_time_ns,
                                              self.max_stamp_age_ns)
        self.reference_topic = self.resolve_topic_name('reference_pose')
        self.scheduled = ScheduledReferences()  # realtime: accepted, each until its stamp's step
        self.held_reference: np.ndarray | None = None

    def _make_publishers(self) -> None:
        qos = qos_for(self.mode)
        # sent while someone reads them (on board, maybe no one: counted_publisher)
        self.cmd_pub = counted_publisher(self, WrenchStamped, 'cmd_wrench', qos, self.mode == 'lockstep', True)
        self.state_pub = counted_publisher(self, ControllerState, 'controller_state', qos, self.mode == 'lockstep',
                                           True)
        # both sent pre-serialized (see fleet_common.wire)
        self.cmd_wire = wrench_layout(self.frame)
        self.state_wire = controller_state_layout(self.frame)
        self.safe_row = np.array([np.nan] * (len(CONTROLLER_STATE_FIELDS) - 1) + [1.0])  # no valid step
        self.state_values = np.full(len(CONTROLLER_STATE_MESSAGE_FIELDS), np.nan)  # reused for every message
        # lockstep on board: the monitor reads the states in batches, one per planner
        # period (a reliable delivery per tick was a quarter of a vehicle's CPU)
        self.state_rows = self.batch_pub = None
        if self.onboard and self.mode == 'lockstep':
            self.state_rows = TickRows(len(CONTROLLER_STATE_MESSAGE_FIELDS), self.clock_model.planner_period_ticks)
            self.batch_pub = counted_publisher(self, ControllerStateBatch, 'controller_state_batch', qos, True)
            self.batch_wires: dict[tuple[int, int], WireLayout] = {}

    def _subscribe_inputs(self) -> None:
        """Odometry (unless stepped on board) and references, taken raw and read at the
        template's offsets (see fleet_common.wire): an Odometry built in Python cost a
        third of this node's CPU."""
        self.odom_reader = odometry_reader(self.frame)
        if not self.onboard:
            handlerless_subscription(self, Odometry, 'odom', self.on_odometry, reader_qos_for(self.mode), raw=True)
        self.reference_reader = pose_reader()
        handlerless_subscription(self, PoseStamped, 'reference_pose', self.on_reference, qos_for(self.mode), raw=True)

    def apply_parameter(self, name: str, value: float) -> float:
        """A live gain takes effect from the next step on; returns the old value."""
        old = self.config.parameter_value(name)
        self.config = self.config.with_parameter(name, value)
        self.controller.set_member_gains(0, self.config.fsmc, self.config.pd)
        return old

    def measure(self, odometry: Received) -> np.ndarray | None:
        try:
            return odometry_state(odometry, self.frame)
        except WrongFrame as error:
            self.diagnostics.report('bad_frame', str(error))
        except InvalidMeasurement as error:
            self.diagnostics.report('bad_odometry', f'rejected odometry: {error}')
        return None

    def on_reference(self, data: bytes) -> None:
        if self.gate.hold(self.on_reference, data):
            return
        received = self.reference_reader.read(data)
        reference = reference_from_pose_numbers(received.values)
        if received.message is not None and received.message.header.frame_id != 'world':
            kind, problem = 'bad_frame_reference', f'in frame {received.message.header.frame_id!r}, expected world'
        elif not np.all(np.isfinite(reference)) or np.any(np.abs(reference) > 1e6):
            kind, problem = 'bad_reference', f'with values {reference.tolist()}'
        else:
            kind = None
        if kind is not None:
            self.diagnostics.report(kind, f'rejected reference_pose {problem}; holding the last good reference')
            if self.latest_reference is None or self.mode == 'realtime':
                return  # realtime: the references accepted before stay in force, each at its stamp
            reference = self.latest_reference
        if self.mode == 'realtime':
            self.on_realtime_reference(received.stamp_ns, reference)
            return
        self.latest_reference = reference
        if self.lockstep.on_reference(received.stamp_ns, reference) == 'step':
            command = self.step(*self.lockstep.take())
            if self.onboard_dynamics is not None:
                self.onboard_dynamics.onboard_resume(command)

    def on_realtime_reference(self, stamp: int, reference: np.ndarray) -> None:
        """A reference that a second publisher's interleave shows as too frequent is not
        followed: the vehicle holds the position it had when that began (fleet_common.realtime_inputs.ReferenceGuard)."""
        guard, was_holding = self.reference_guard, self.reference_guard.holding
        verdict = guard.verdict(stamp, self.get_clock().now().nanoseconds)
        if verdict == 'hold':
            if not was_holding:
                self.scheduled.clear()
                self.held_reference = self.hold_point()
                held = 'nothing to hold yet' if self.held_reference is None else \
                    f'holding position {np.round(self.held_reference, 3).tolist()} (x, y, z, psi)'
                self.diagnostics.report(
                    'second_reference_source',
                    f'references on {self.reference_topic} come every {guard.spacing_ns * 1e-6:.1f} ms on average, '
                    f'the planner sends one every {guard.planner_period_ns * 1e-6:.1f} ms: a second publisher; {held}',
                    level=DiagnosticStatus.ERROR)
            if self.held_reference is not None:
                self.latest_reference = self.held_reference
        elif verdict == 'ok':
            if was_holding:
                self.diagnostics.announce('second_reference_source', 'references at the planner\'s rate again; '
                                          'following them', DiagnosticStatus.OK)
            self.scheduled.add(stamp, reference)
        else:
            self.diagnostics.report(f'{verdict}_reference', f'ignored reference_pose stamped {stamp} ns ({verdict}; '
                                    f'last accepted {guard.last_ns} ns)')

    def reference_at(self, stamp: int) -> np.ndarray | None:
        """Realtime: the reference in force at the step stamped ``stamp`` (None: none yet)."""
        due = self.scheduled.due(stamp)
        if due is not None:
            self.latest_reference = due
        return self.latest_reference

    def hold_point(self) -> np.ndarray | None:
        """(x, y, z, psi) where the vehicle last was, else its last reference."""
        if self.last_state is not None:
            return self.last_state[[0, 1, 2, 5]].copy()
        return None if self.latest_reference is None else self.latest_reference.copy()

    def on_odometry(self, data: bytes) -> None:
        if self.gate.hold(self.on_odometry, data):
            return
        odometry = self.odom_reader.read(data)
        stamp = odometry.stamp_ns
        if self.mode == 'realtime':
            self.on_realtime_odometry(odometry, stamp)
            return
        state = self.measure(odometry)
        verdict = self.lockstep.on_odometry(stamp, state)
        if verdict == 'step':
            self.step(*self.lockstep.take())
        elif verdict == 'repeat' and self.lockstep.last_answer is not None:
            if self.repeats.hit(time.monotonic()):
                self.diagnostics.report('flood', f'odometry stamped {stamp} ns repeated more than '
                                        f'{self.repeats.limit} times in {self.repeats.window:.0f} s; not answered')
            else:
                self.cmd_pub.publish(self.lockstep.last_answer)
        elif verdict == 'unexpected':
            self.diagnostics.report('unexpected_stamp', f'ignored odometry stamped {stamp} ns '
                                    f'(last answered tick {self.lockstep.last_tick})')

    def on_realtime_odometry(self, odometry: Received, stamp: int) -> None:
        now_ns = self.get_clock().now().nanoseconds
        verdict = realtime_stamp_verdict(stamp, self.last_stamp_ns, now_ns, self.max_stamp_age_ns)
        if verdict == 'ok':
            spacing = self.odometry_spacing.add(stamp)
            if spacing is not None and spacing < self.clock_model.sample_time_ns / 2:
                verdict = 'flood'  # the last 50 came at more than twice the control rate
        if verdict != 'ok':
            self.diagnostics.report(f'{verdict}_stamp', f'ignored odometry stamped {stamp} ns ({verdict}; '
                                    f'last accepted {self.last_stamp_ns} ns)')
            untrusted = time.monotonic() - self.last_accepted > self.max_stamp_age_ns * 1e-9
            if verdict in ('stale', 'future') and untrusted and self.latest_reference is not None:
                self.publish(stamp, self.safe_command, None, None)  # nothing trustworthy to control on
            return
        self.last_stamp_ns = stamp
        self.last_accepted = time.monotonic()
        if self.reference_at(stamp) is None:
            return
        self.realtime_answer(stamp, self.measure(odometry), now_ns)

    def realtime_answer(self, stamp: int, state: np.ndarray | None, now_ns: int) -> np.ndarray:
        """Realtime: the command for ``state`` measured at ``stamp`` (None: none usable,
        the safe command), published with the controller state; returns it."""
        self.live.apply_due(stamp * 1e-9)
        if state is None:
            self.publish(stamp, self.safe_command, None, None)
            return self.safe_command
        self.last_state = state
        self.timing.ran(time.monotonic())
        self.timing.used((now_ns - stamp) * 1e-9)
        u, row = self.controller.step_row(state, self.latest_reference)
        self.publish(stamp, u, row, state)
        return u

    def onboard_step(self, stamp: int, odometry: np.ndarray) -> np.ndarray | None:
        """On board: the command for the vehicle's ``odometry`` numbers at ``stamp`` (its
        dynamics node's tick or step), published as on odom. None: no command yet (realtime:
        no reference yet; lockstep: this planner tick's reference has not come, and
        :meth:`on_reference` hands the command to the dynamics node when it does)."""
        try:
            state = state_from_odometry_numbers(odometry)
        except InvalidMeasurement as error:
            self.diagnostics.report('bad_odometry', f'rejected odometry: {error}')
            state = None
        if self.mode == 'lockstep':
            if self.lockstep.on_odometry(stamp, state) != 'step':
                return None
            return self.step(*self.lockstep.take())
        if not self.gate.open or self.reference_at(stamp) is None:
            return None
        return self.realtime_answer(stamp, state, self.get_clock().now().nanoseconds)

    def step(self, tick: int, state: np.ndarray | None, reference: np.ndarray) -> np.ndarray:
        """Lockstep: answer ``tick``; returns the command."""
        stamp = self.clock_model.stamp_ns(tick)
        if self.clock_model.is_planner_tick(tick):
            self.live.apply_due(self.clock_model.time(tick))
        if state is None:  # bad measurement: answer with the documented safe command
            u, row = self.safe_command, None
        else:
            u, row = self.controller.step_row(state, reference)
            if row[SAFE_MODE_COLUMN]:
                self.diagnostics.report('safe_mode', 'controller output not finite; safe command sent')
        msg = self.publish(stamp, u, row, state)
        self.lockstep.answered(tick, msg)
        return u

    def publish(self, stamp: int, u: np.ndarray, row: np.ndarray | None, state: np.ndarray | None) -> bytes | None:
        """Send the command and the controller state: ``row`` in CONTROLLER_STATE_FIELDS
        order (None: no valid step), then the measured ``state`` (None: none usable) and
        ``u`` (CONTROLLER_STATE_MESSAGE_FIELDS). Returns the command as sent (on board, None
        when no one reads it: nothing repeats an answer there, and unread messages are
        not encoded)."""
        values, rows = self.state_values, len(CONTROLLER_STATE_FIELDS)
        values[:rows] = self.safe_row if row is None else row
        values[rows:rows + STATE_SIZE] = np.nan if state is None else state
        values[rows + STATE_SIZE:] = u
        # the state first: killed between the two, this tick is answered again (the
        # command was not sent), so no tick's state is lost with the process
        if self.state_pub.wanted():
            self.state_pub.publish(self.state_wire.encode(stamp, values))
        if self.state_rows is not None:
            self.send_state_batch(self.state_rows.add(self.clock_model.tick_of(stamp), values, time.time()))
        msg = None
        if not self.onboard or self.cmd_pub.wanted():  # a process per node: kept for repeats
            msg = self.cmd_wire.encode(stamp, u)
            self.cmd_pub.publish(msg)
        return msg

    def send_state_batch(self, rows: tuple[int, np.ndarray, np.ndarray] | None) -> None:
        """Publish ``rows`` (TickRows.take) as one controller_state_batch."""
        if rows is None:
            return
        first_tick, values, answered_at = rows
        layout = self.batch_wires.get(values.shape)  # pre-serialized, one layout per row count
        if layout is None:
            layout = self.batch_wires[values.shape] = controller_state_batch_layout(self.frame, *values.shape)
        self.batch_pub.publish(layout.encode(self.clock_model.stamp_ns(first_tick),
                                             np.concatenate((values.ravel(), answered_at))))

    def flush_state_batch(self) -> None:
        """Lockstep on board: send the states gathered so far (the dynamics node calls
        this when its ticks stop: at a planner tick's wait, or at the end)."""
        if self.state_rows is not None:
            self.send_state_batch(self.state_rows.take())


def main(args=None) -> None:
    run_node(ControllerNode, args)


if __name__ == '__main__':
    main()
