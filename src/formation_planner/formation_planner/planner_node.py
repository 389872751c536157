"""Planner node: the leader's mission and the followers' potential field (Eqs. 47-67).

Subscribes ``<vehicle>/odom_throttle`` (the odometry of planner ticks only; realtime: the
newest) for every vehicle; publishes ``<vehicle>/reference_pose``
and, in lockstep, ``/clock`` (it owns the fleet-wide barrier, see
:mod:`fleet_common.lockstep`). Parameters: ``vehicles``, ``leader``, ``mission`` (YAML
text in the scenario's format), ``formation.*``, ``sample_time``, ``planner_period``,
``duration``, ``mode``, ``step_timeout``, ``stale_odometry`` and ``max_stamp_age`` (wall
seconds), ``resume_tick`` and ``resume_states`` (lockstep restart), ``wait_for_observers`` and
``wait_for_start`` (under ``fleet run``). Bad odometry (non-finite, unnormalised quaternion, wrong frame, stamp off the
protocol) is rejected and reported on /diagnostics; the vehicle is then not counted
and, if it is a follower, holds its last reference (all followers do if it is the leader).
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import math
import time
from dataclasses import MISSING, fields

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from fleet_common.diagnostics import DiagnosticsReporter
from fleet_common.graph_watch import watch_own_inputs
from fleet_common.lockstep import BurstMeter, ObserverAcks, PlannerBarrier, observer_lag_ticks
from fleet_common.loop_timing import loop_timing
from fleet_common.messages import pose_numbers, stamp_msg, stamp_ns_of
from fleet_common.node_main import run_node
from fleet_common.publishers import counted_publisher, handlerless_subscription
from fleet_common.qos import ACK_QOS, ACK_TOPIC, CLOCK_QOS, LOCKSTEP_QOS, qos_for, reader_qos_for, with_depth
from fleet_common.realtime_inputs import CommonInstant, ReferenceSchedule, realtime_stamp_verdict
from fleet_common.ros_parameters import LiveParameters, declare, declare_fleet, declare_timing
from fleet_common.start_gate import StartGate
from fleet_common.state_odometry import InvalidMeasurement, odometry_array, state_from_odometry_numbers
from fleet_common.timing import (
    DEFAULT_MAX_STAMP_AGE,
    DEFAULT_STALE_ODOMETRY,
    DEFAULT_STEP_TIMEOUT,
    SimClock,
)
from fleet_common.validation import ConfigError
from fleet_common.wire import Received, WrongFrame, odometry_reader, odometry_state, pose_layout
from fleet_msgs.msg import ObserverAck

from .command_interfaces import CommandInterfaces
from .commands import FlightVolume, commands_from_spec
from .fleet_planner import FleetPlanner
from .mission import LeaderMission, mission_references
from .potential_field import FORMATION_DESCRIPTIONS, LIVE_FORMATION_RANGES, FormationParams, formation_with

# the paper's R; spacing 0 means "from R by Eq. 47"; the rest are FormationParams' own
FORMATION_DEFAULTS = {'radius': 1.5, 'spacing': 0.0,
                      **{item.name: item.default for item in fields(FormationParams) if item.default is not MISSING}}


class PlannerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('planner', **kwargs)
        self.vehicles, self.leader, mission = declare_fleet(self)
        mission = LeaderMission.optional(mission)
        sample_time, planner_period = declare_timing(self)
        duration = declare(self, 'duration', 0.0, 'lockstep: stop after this much sim time [s], 0 = never')
        self.mode = declare(self, 'mode', 'lockstep', "'lockstep' (owns /clock) or 'realtime' (wall clock)")
        self._declare_input_limits()
        # lockstep under `fleet run`: do not run ahead of the observers (monitor, recorder)
        wait_for_observers = declare(self, 'wait_for_observers', False,
                                     'lockstep under fleet run: wait for the monitor and recorder')
        wait_for_start = declare(self, 'wait_for_start', False,
                                 'under fleet run: publish nothing before /fleet/start and every endpoint matched')
        followers = self._make_planner(mission, sample_time, planner_period)
        self._resume_where_asked(duration)
        self.diagnostics = DiagnosticsReporter(self)
        self.live.diagnostics = self.diagnostics  # applied changes announced there too
        self.commands = CommandInterfaces(self, self.planner, self.diagnostics)
        self.gate = StartGate(self, wait_for_start)
        self._make_publishers()
        self._subscribe_odometry()
        self.acks = ObserverAcks()
        self.plan_pending = False
        self.wait_for_observers = wait_for_observers and self.mode == 'lockstep'
        self.observer_lag = observer_lag_ticks(self.clock_model.planner_period_ticks, LOCKSTEP_QOS.depth)
        if self.wait_for_observers:
            self.create_subscription(ObserverAck, ACK_TOPIC, self.on_ack, ACK_QOS)
        self._start_loop(planner_period)
        self.input_watch = watch_own_inputs(self, self.diagnostics)  # once its subscriptions exist
        self.get_logger().info(f'planner up: {self.mode}, leader {self.leader}, followers {followers}')

    def _declare_input_limits(self) -> None:
        self.step_timeout = declare(self, 'step_timeout', DEFAULT_STEP_TIMEOUT,
                                    'lockstep: a tick waiting longer than this is reported stalled [s]')
        self.stale_odometry = declare(self, 'stale_odometry', DEFAULT_STALE_ODOMETRY,
                                      'realtime: odometry older than this does not count [s]')
        self.max_stamp_age_ns = round(declare(
            self, 'max_stamp_age', DEFAULT_MAX_STAMP_AGE,
            'realtime: odometry stamped further than this from our clock is not trusted [s]') * 1e9)
        self.last_stamp_ns: dict[str, int] = {}
        self.repeats = BurstMeter(limit=40)  # each dynamics node re-sends at most at 4 Hz

    def _make_planner(self, mission: LeaderMission | None, sample_time: float, planner_period: float) -> list[str]:
        """The formation's parameters (the live ones through ``self.live``) and the
        planner; returns the followers."""
        values = {k: declare(self, f'formation.{k}', v, FORMATION_DESCRIPTIONS[k])
                  for k, v in FORMATION_DEFAULTS.items() if k not in LIVE_FORMATION_RANGES}
        self.live = LiveParameters(
            self, {f'formation.{k}': (FORMATION_DEFAULTS[k], FORMATION_DESCRIPTIONS[k], limits)
                   for k, limits in LIVE_FORMATION_RANGES.items()},
            self.check_formation_parameter, self.planner_parameter)
        values.update({name.split('.', 1)[1]: value for name, value in self.live.values.items()})
        if self.leader not in self.vehicles:
            raise ValueError(f'leader: {self.leader!r} is not in vehicles {self.vehicles}')
        followers = [v for v in self.vehicles if v != self.leader]
        formation = None
        if followers:
            spacing = values.pop('spacing') or None
            formation = FormationParams.from_counts(len(followers), spacing=spacing, **values)
        self.clock_model = SimClock.from_seconds(sample_time, planner_period)
        scheduled = commands_from_spec(yaml.safe_load(declare(
            self, 'commands', '[]', 'commands scheduled on top of the mission (a run replayed), YAML list')))
        scheduled += commands_from_spec(yaml.safe_load(declare(
            self, 'resume_commands', '[]', 'a restarted planner: the live commands its predecessor applied, YAML list')),
            'resume_commands')
        volume = FlightVolume.from_dict(yaml.safe_load(declare(
            self, 'flight_volume', '{}', 'the box every goal must lie in, YAML {low: [x, y, z], high: [x, y, z]}'))
            or None)
        self.planner = FleetPlanner(mission, self.leader, followers, formation, planner_period, scheduled, volume)
        # load the compiled kernels now, not on the first odometry
        mission_references(np.zeros((1, 5)), np.zeros((0, 4)), np.zeros(1), np.empty((1, 4)))
        state_from_odometry_numbers(odometry_array(np.zeros(12)))
        return followers

    def _resume_where_asked(self, duration: float) -> None:
        """The barrier, at tick 0 or, for a restarted planner, at the planner tick the fleet
        is waiting at; its reference points take up from the references last published."""
        ticks = self.clock_model.ticks_for(duration) if duration else 2 ** 62
        resume_tick = declare(self, 'resume_tick', 0, 'a restarted planner: the planner tick to resume at')
        if resume_tick % self.clock_model.planner_period_ticks:
            raise ValueError(f'resume_tick: must be a planner tick, got {resume_tick!r}')
        self.barrier = PlannerBarrier(self.clock_model, tuple(self.vehicles), ticks, tick=resume_tick,
                                      resumed_at=resume_tick if resume_tick else -1)
        # the fleet's recorded states at resume_tick, when the planner died between its
        # publishes of that tick: the vehicles that got theirs have moved on
        resume_states = yaml.safe_load(declare(self, 'resume_states', '{}', "a restarted planner: the fleet's "
                                               'recorded states at resume_tick, YAML {vehicle: [12 values]}')) or {}
        for vehicle, state in resume_states.items():
            if vehicle not in self.vehicles or len(state) != 12 or not all(math.isfinite(v) for v in state):
                raise ValueError(f'resume_states: expected 12 finite values for a vehicle of {self.vehicles}, '
                                 f'got {vehicle!r}: {state!r}')
            stamp = self.clock_model.stamp_ns(resume_tick)
            self.barrier.on_odometry(vehicle, stamp, Received(stamp, odometry_array(np.array(state, dtype=float)),
                                                              None))
        resume_references = yaml.safe_load(declare(
            self, 'resume_references', '{}', 'a restarted planner: the references last published, YAML '
            '{vehicle: [x, y, z, psi]}; its reference points take up from them')) or {}
        resume_held = yaml.safe_load(declare(
            self, 'resume_held', '{}', 'a restarted planner: where each vehicle stood at t = 0, YAML '
            '{vehicle: [x, y, z, psi]}; the live commands of resume_commands start from there')) or {}
        if resume_references or resume_held:
            self.planner.resume({v: np.array(r, dtype=float) for v, r in resume_references.items()}, resume_held)
        if resume_tick:
            self.planner.catch_up(self.clock_model.time(resume_tick), resume_tick)

    def _make_publishers(self) -> None:
        qos = qos_for(self.mode)
        self.reference_pubs = {v: counted_publisher(self, PoseStamped, f'/{v}/reference_pose', qos, self.mode == 'lockstep')
                               for v in self.vehicles}
        self.clock_pub = counted_publisher(self, ClockMsg, '/clock', CLOCK_QOS, self.mode == 'lockstep')
        # sent pre-serialized (see fleet_common.wire): building and converting a
        # PoseStamped per vehicle was most of a planner tick, on the fleet's barrier
        self.reference_wire = pose_layout()

    def _subscribe_odometry(self) -> None:
        """Only planner ticks' odometry, on its own topic (every odometry woke the planner
        for the one in M it uses; in realtime, 2000 a second cost it more CPU than a
        vehicle), taken raw and read at the template's offsets (see fleet_common.wire). In
        lockstep only the newest is kept: a vehicle blocked at a planner tick sent that one last."""
        self.latest = CommonInstant()  # realtime: each vehicle's last planner-tick odometry
        self.odom_readers = {v: odometry_reader(f'{v}/base_link') for v in self.vehicles}
        lockstep = self.mode == 'lockstep'
        odom_qos = with_depth(reader_qos_for(self.mode), 1) if lockstep else reader_qos_for(self.mode)
        for vehicle in self.vehicles:
            handlerless_subscription(self, Odometry, f'/{vehicle}/odom_throttle',
                                     lambda data, v=vehicle: self.on_odometry(v, data), odom_qos, raw=True)

    def _start_loop(self, planner_period: float) -> None:
        """Lockstep: a watchdog over a tick that waits too long. Realtime: the planner's
        own timer, each plan stamped with when it takes effect, a period or more after it is sent."""
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._waiting_since = time.monotonic()
        self._started: int | None = None  # realtime: the mission's t = 0, the first plan's stamp [ns]
        period_ns = self.clock_model.planner_period_ticks * self.clock_model.sample_time_ns
        self.schedule = ReferenceSchedule(period_ns, lead_ns=period_ns)
        if self.mode == 'lockstep':
            self.create_timer(0.5, self.watchdog, clock=steady)
        else:
            # its timer's intervals and the age (since arrival) of the oldest odometry it plans on
            self.timing = loop_timing(self.get_fully_qualified_name(), planner_period)
            self.create_timer(planner_period, self.realtime_step, clock=steady)

    def pose_of(self, vehicle: str, odometry: Received) -> np.ndarray | None:
        try:
            state = odometry_state(odometry, f'{vehicle}/base_link')
        except WrongFrame as error:
            self.diagnostics.report(f'bad_frame_{vehicle}', f'{vehicle}: rejected {error}')
            return None
        except InvalidMeasurement as error:
            self.diagnostics.report(f'bad_odometry_{vehicle}', f'{vehicle}: rejected odometry: {error}')
            return None
        return np.array([state[0], state[1], state[2], state[5]])

    def on_odometry(self, vehicle: str, data: bytes) -> None:
        if self.gate.hold(self.on_odometry, vehicle, data):
            return
        odometry = self.odom_readers[vehicle].read(data)
        stamp = odometry.stamp_ns
        if self.mode == 'realtime':
            verdict = realtime_stamp_verdict(stamp, self.last_stamp_ns.get(vehicle), self.get_clock().now().nanoseconds,
                                             self.max_stamp_age_ns)
            if verdict != 'ok':
                self.diagnostics.report(f'{verdict}_stamp_{vehicle}', f'{vehicle}: ignored odometry stamped {stamp} '
                                        f'ns ({verdict})')
                return
            self.last_stamp_ns[vehicle] = stamp
            self.latest.add(vehicle, stamp, time.monotonic(), self.pose_of(vehicle, odometry))
            return
        verdict = self.barrier.on_odometry(vehicle, stamp, odometry)
        if verdict == 'unexpected':
            self.diagnostics.report(f'unexpected_stamp_{vehicle}', f'{vehicle}: ignored odometry stamped {stamp} ns '
                                    f'(collecting t = {self.clock_model.time(self.barrier.tick):.3f} s)')
            return
        if verdict == 'ready':
            if self.observers_caught_up():
                self.plan_tick()
            else:
                self.plan_pending = True
        elif verdict == 'repeat':  # a resent odometry: the references it missed, again
            if self.repeats.hit(time.monotonic()):
                self.diagnostics.report(f'flood_{vehicle}', f'{vehicle}: odometry stamped {stamp} ns repeated more '
                                        f'than {self.repeats.limit} times in {self.repeats.window:.0f} s; not answered')
            else:
                self.publish(stamp, self.barrier.done[self.clock_model.tick_of(stamp)], clock=False)

    def observers_caught_up(self) -> bool:
        """Observers must hold every message up to ``observer_lag`` ticks back
        (:func:`~fleet_common.lockstep.observer_lag_ticks`): nothing is lost, and a
        monitor that falls behind for a moment does not stop the fleet."""
        if not self.wait_for_observers:
            return True
        previous = self.barrier.tick - self.observer_lag
        return previous < 0 or self.acks.held_ns >= self.clock_model.stamp_ns(previous)

    def on_ack(self, msg: ObserverAck) -> None:
        self.acks.update(msg.observer, stamp_ns_of(msg.held))
        if self.plan_pending and self.observers_caught_up():
            self.plan_pending = False
            self.plan_tick()

    def check_formation_parameter(self, name: str, value: float) -> None:
        if self.planner.formation is None:
            raise ConfigError(f'{name}: this fleet has no followers, so no formation')
        formation_with(self.planner.formation.params, self.planner.formed, name.split('.', 1)[1], value)

    def planner_parameter(self, name: str, value: float) -> float:
        return self.planner.set_formation_parameter(name, value)

    def plan_tick(self) -> None:
        tick = self.barrier.tick
        self.live.apply_due(self.clock_model.time(tick))
        poses, valid = {}, {}
        for vehicle, odometry in self.barrier.poses.items():
            pose = self.pose_of(vehicle, odometry)
            valid[vehicle] = pose is not None
            poses[vehicle] = pose if pose is not None else np.zeros(4)
        references = self.planner.update(self.clock_model.time(tick), poses, valid, tick=tick)
        self.commands.after_plan(poses[self.leader], poses)
        self.publish(self.clock_model.stamp_ns(tick), references, clock=True)
        self.barrier.published(references)
        self._waiting_since = time.monotonic()

    def publish(self, stamp: int, references: dict[str, np.ndarray], clock: bool) -> None:
        """The tick's ``/clock`` first, then its references: a planner killed between them
        has sent no reference of the tick, so its successor plans that tick again (its
        second ``/clock`` of the tick is a repeat, recorded once); in the other order the
        fleet would move on and the tick's ``/clock`` would never be sent."""
        if clock:
            self.clock_pub.publish(ClockMsg(clock=stamp_msg(stamp)))
        for vehicle, reference in references.items():
            self.reference_pubs[vehicle].publish(self.reference_wire.encode(stamp, pose_numbers(reference)))

    def watchdog(self) -> None:
        if self.barrier.finished or not self.gate.open:
            return
        waited = time.monotonic() - self._waiting_since
        if waited > 0.5 and self.barrier.done:
            # a controller that (re)started after the last references went out has none:
            # re-send them (stamp-keyed, so a repeat is harmless)
            tick, references = next(iter(self.barrier.done.items()))
            self.publish(self.clock_model.stamp_ns(tick), references, clock=False)
        if waited > self.step_timeout:
            missing = self.barrier.missing()
            self.diagnostics.report('lockstep_stalled', f'lockstep stalled at t = '
                                    f'{self.clock_model.time(self.barrier.tick):.3f} s for {waited:.1f} s: no '
                                    f'odometry from {missing}', level=DiagnosticStatus.ERROR,
                                    values={'missing': ','.join(missing)})

    def realtime_step(self) -> None:
        if not self.gate.open:
            return
        now = time.monotonic()
        fresh = set()
        for vehicle in self.vehicles:
            newest = self.latest.newest(vehicle)
            if newest is None:
                continue
            if newest[2] is not None and now - newest[1] <= self.stale_odometry:
                fresh.add(vehicle)
            elif newest[2] is not None:
                self.diagnostics.report(f'stale_{vehicle}', f'{vehicle}: no fresh odometry for '
                                        f'{now - newest[1]:.2f} s; not counted')
        if not self.planner.last and fresh != set(self.vehicles):
            return  # the first plan waits for every vehicle (each reference point starts where it is)
        taken = self.latest.take(self.vehicles, fresh)
        valid = {v: v in fresh and taken[v][2] is not None for v in self.vehicles}
        poses = {v: taken[v][2] if valid[v] else np.zeros(4) for v in self.vehicles}
        stamp = self.schedule.stamp_ns(self.get_clock().now().nanoseconds)
        if self._started is None:
            self._started = stamp
        t = (stamp - self._started) * 1e-9  # the mission's time when these references take effect
        self.live.apply_due(t)
        self.timing.ran(now)
        ages = [now - taken[v][1] for v in self.vehicles if valid[v]]
        if ages:
            self.timing.used(max(ages))
        references = self.planner.update(t, poses, valid, tick=round(t / self.clock_model.sample_time))
        self.commands.after_plan(poses[self.leader], poses)
        self.publish(stamp, references, clock=False)


def main(args=None) -> None:
    run_node(PlannerNode, args)


if __name__ == '__main__':
    main()
