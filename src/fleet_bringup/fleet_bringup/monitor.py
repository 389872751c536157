"""The orchestrator's own node: watches the fleet's topics and keeps the run's record.

It subscribes to every vehicle's odometry, command, controller state and reference,
keeps one compact row per tick (the input of :mod:`fleet_bringup.metrics`), and knows
how far each vehicle has got, which is how a stalled node is named.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fsmc_dynamics.frames import InvalidMeasurement, state_from_odometry
from fsmc_dynamics.messages import odometry_fields, pose_reference, stamp_ns_of, wrench_input
from fsmc_dynamics.ros_common import lean_subscription, qos_for
from fsmc_dynamics.timing import SimClock

from .record import CONTROLLER_STATE_FIELDS, RunRecord, VehicleRecord
from .scenario import Scenario


class FleetMonitor(Node):
    def __init__(self, scenario: Scenario, mode: str, context=None) -> None:
        super().__init__('fleet_monitor', context=context)
        self.scenario = scenario
        self.mode = mode
        self.clock_model: SimClock = scenario.clock
        self.ticks = scenario.clock.ticks_for(scenario.duration)
        self.lock = threading.Lock()
        self.records = {v.name: VehicleRecord.empty(v.name, v.role, self.ticks) for v in scenario.vehicles}
        self.answered_at = np.full((len(scenario.vehicles), self.ticks), np.nan)  # wall time per answer
        self._row = {v.name: i for i, v in enumerate(scenario.vehicles)}
        self.references: dict[str, dict[int, np.ndarray]] = {v.name: {} for v in scenario.vehicles}
        self.progress = {v.name: {'odom': -1, 'cmd_wrench': -1, 'controller_state': -1}
                         for v in scenario.vehicles}
        self.counts: dict[str, int] = {}
        self.last_progress_wall = time.monotonic()
        self.first_stamp_ns: int | None = None
        qos = qos_for(mode)
        for vehicle in scenario.vehicles:
            name = vehicle.name
            lean_subscription(self, Odometry, f'/{name}/odom', lambda m, v=name: self.on_odom(v, m), qos)
            lean_subscription(self, WrenchStamped, f'/{name}/cmd_wrench', lambda m, v=name: self.on_cmd(v, m), qos)
            lean_subscription(self, JointState, f'/{name}/controller_state',
                                     lambda m, v=name: self.on_state(v, m), qos)
            lean_subscription(self, PoseStamped, f'/{name}/reference_pose',
                                     lambda m, v=name: self.on_reference(v, m), qos)

    def _tick(self, vehicle: str, topic: str, stamp) -> int | None:
        self.counts[f'/{vehicle}/{topic}'] = self.counts.get(f'/{vehicle}/{topic}', 0) + 1
        stamp_ns = stamp_ns_of(stamp)
        if self.mode == 'lockstep':
            tick = self.clock_model.tick_of(stamp_ns)
        else:  # wall-clock stamps: bin them on the tick grid from the first one seen
            if self.first_stamp_ns is None:
                self.first_stamp_ns = stamp_ns
            tick = (stamp_ns - self.first_stamp_ns) // self.clock_model.sample_time_ns
        if tick is None or not 0 <= tick < self.ticks:
            return None
        progress = self.progress[vehicle]
        if tick > progress[topic]:
            progress[topic] = tick
            self.last_progress_wall = time.monotonic()
        return tick

    def on_odom(self, vehicle: str, msg: Odometry) -> None:
        tick = self._tick(vehicle, 'odom', msg.header.stamp)
        if tick is None:
            return
        try:
            state = state_from_odometry(odometry_fields(msg))
        except InvalidMeasurement:
            return
        record = self.records[vehicle]
        record.state[tick] = state
        record.time[tick] = self.clock_model.time(tick)

    def on_cmd(self, vehicle: str, msg: WrenchStamped) -> None:
        tick = self._tick(vehicle, 'cmd_wrench', msg.header.stamp)
        if tick is not None:
            self.records[vehicle].command[tick] = wrench_input(msg)

    def on_state(self, vehicle: str, msg: JointState) -> None:
        tick = self._tick(vehicle, 'controller_state', msg.header.stamp)
        if tick is not None and len(msg.position) == len(CONTROLLER_STATE_FIELDS):
            self.records[vehicle].controller_state[tick] = msg.position
            self.answered_at[self._row[vehicle], tick] = time.monotonic()

    def on_reference(self, vehicle: str, msg: PoseStamped) -> None:
        self.counts[f'/{vehicle}/reference_pose'] = self.counts.get(f'/{vehicle}/reference_pose', 0) + 1
        tick = self.clock_model.tick_of(stamp_ns_of(msg.header.stamp))
        if tick is not None:
            self.references[vehicle][tick] = pose_reference(msg)

    def completed_ticks(self) -> int:
        """Ticks for which every vehicle's controller has answered."""
        return 1 + min(p['controller_state'] for p in self.progress.values())

    def lagging(self) -> list[str]:
        """Node names behind the others: where a stalled lockstep is stuck."""
        done = self.completed_ticks()
        names = []
        for vehicle, progress in self.progress.items():
            if progress['odom'] < done:
                names.append(f'/{vehicle}/dynamics')
            elif progress['controller_state'] < done:
                names.append(f'/{vehicle}/controller')
        return names or ['/planner']

    # subscribers each topic needs before the lockstep may start (this monitor included)
    EXPECTED_SUBSCRIBERS = {'odom': 3, 'cmd_wrench': 2, 'controller_state': 1, 'reference_pose': 2}

    def graph_complete(self, extra_subscribers: int = 0) -> tuple[bool, list[str]]:
        """Every fleet topic has its publisher and all its subscribers (``extra`` for a
        recorder in this process)."""
        missing = []
        for vehicle in self.scenario.vehicles:
            for topic, expected in self.EXPECTED_SUBSCRIBERS.items():
                name = f'/{vehicle.name}/{topic}'
                if self.count_publishers(name) == 0:
                    missing.append(f'{name} (no publisher)')
                elif self.count_subscribers(name) < expected + extra_subscribers:
                    missing.append(f'{name} ({self.count_subscribers(name)} of {expected + extra_subscribers} '
                                   'subscribers)')
        return not missing, missing

    def build_record(self, wall_time: float) -> RunRecord:
        ticks = max(self.completed_ticks(), 0)
        vehicles = {}
        for name, record in self.records.items():
            reference = record.reference[:ticks].copy()
            known = sorted(self.references[name].items())
            current = np.full(4, np.nan)
            index = 0
            for k in range(ticks):
                while index < len(known) and known[index][0] <= k:
                    current = known[index][1]
                    index += 1
                reference[k] = current
            vehicles[name] = VehicleRecord(name, record.role, record.time[:ticks].copy(), record.state[:ticks].copy(),
                                           record.command[:ticks].copy(), reference,
                                           record.controller_state[:ticks].copy())
        h = self.clock_model.sample_time
        completed = np.max(self.answered_at[:, :ticks], axis=0)
        tick_ms = np.diff(completed[np.isfinite(completed)]) * 1e3
        latency = ({'tick_latency_ms_median': float(np.median(tick_ms)),
                    'tick_latency_ms_p99': float(np.percentile(tick_ms, 99))} if tick_ms.size else {})
        return RunRecord(self.scenario.name, h, vehicles,
                         meta={'mode': self.mode, 'wall_time_s': wall_time, 'duration': ticks * h, **latency,
                               'planner_period': self.clock_model.planner_period_ticks * h,
                               'message_counts': dict(sorted(self.counts.items()))})
