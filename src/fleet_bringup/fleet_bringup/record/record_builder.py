"""Builds a :class:`RunRecord` from fleet messages, live (the monitor) or from a bag.

Pure: it reads messages by attribute, so rclpy messages and rosbags-deserialized
messages both work, or takes their stamps and numbers (``add_*``, the live monitor reads
them from the serialized bytes); the run's report and ``fleet report BAG`` share this one
path.
"""
from __future__ import annotations

import time

import numpy as np

from fleet_bringup.record.run_record import RunRecord, VehicleRecord
from fleet_bringup.scenario import Scenario
from fleet_common.lockstep import PER_TICK_TOPICS
from fleet_common.messages import controller_state_values, odometry_fields, pose_reference, stamp_ns_of, wrench_input
from fleet_common.state_odometry import InvalidMeasurement, odometry_values, state_from_odometry_numbers
from fleet_common.timing import SimClock
from fsmc_controller.law import CONTROLLER_STATE_FIELDS, CONTROLLER_STATE_MESSAGE_FIELDS
from fsmc_dynamics.model import STATE_SIZE


class RecordBuilder:
    def __init__(self, scenario: Scenario, mode: str = 'lockstep', ticks: int | None = None,
                 held_topics: tuple[str, ...] = PER_TICK_TOPICS, pairs_onboard: bool = False) -> None:
        """``held_topics``: the per-tick topics :meth:`answered_ticks` waits for (those
        read reliably; the monitor reads everything it records from controller_state).
        ``pairs_onboard``: each vehicle's two nodes share a process and its odometry is
        not read (lockstep on board), so a vehicle behind is named by both nodes."""
        self.pairs_onboard = pairs_onboard
        self.scenario = scenario
        self.held_topics = held_topics
        self.mode = mode
        self.clock_model: SimClock = scenario.clock
        self.ticks = scenario.clock.ticks_for(scenario.duration) if ticks is None else ticks
        self.records = {v.name: VehicleRecord.empty(v.name, v.role, self.ticks) for v in scenario.vehicles}
        self.references: dict[str, dict[int, np.ndarray]] = {v.name: {} for v in scenario.vehicles}
        self.latest_reference: dict[str, np.ndarray] = {}  # newest (x, y, z, psi) received, per vehicle
        self.progress = {v.name: dict.fromkeys(PER_TICK_TOPICS, -1) for v in scenario.vehicles}
        self.counts: dict[str, int] = {}
        self.answered_at = np.full((len(scenario.vehicles), self.ticks), np.nan)
        self.taken_from_logs = np.zeros((len(scenario.vehicles), self.ticks), dtype=bool)  # see add_state
        self._row = {v.name: i for i, v in enumerate(scenario.vehicles)}
        self.first_stamp_ns: int | None = None
        self.last_progress_wall = time.monotonic()
        # when the newest message of each source was sent (monotonic s of this process): a
        # vehicle's odometry or controller state, the planner's references; how lost contact is seen
        self.heard_at: dict[str, float] = {}

    def heard(self, source: str, stamp_ns: int) -> None:
        """Note a message of ``source``. Realtime stamps are the sender's wall clock (the
        hosts' clocks agree, docs/multi-host.md): the message was sent its age ago, which
        counts a backlog this process reads late as old. Lockstep stamps are simulation
        time: the arrival counts."""
        now = time.monotonic()
        if self.mode == 'realtime':
            now -= min(max(time.time() - stamp_ns * 1e-9, 0.0), 60.0)
        self.heard_at[source] = max(now, self.heard_at.get(source, now))

    def _tick(self, vehicle: str, topic: str, stamp_ns: int, received: bool = True) -> int | None:
        if received:  # else read from a publication log after the run: not a message of this process
            self.counts[f'/{vehicle}/{topic}'] = self.counts.get(f'/{vehicle}/{topic}', 0) + 1
            self.heard(vehicle, stamp_ns)
        if self.mode == 'lockstep':
            tick = self.clock_model.tick_of(stamp_ns)
        elif self.first_stamp_ns is None:
            return None  # realtime: before the mission starts (the vehicles rest)
        else:  # wall-clock stamps, binned on the tick grid from the mission's start
            tick = (stamp_ns - self.first_stamp_ns) // self.clock_model.sample_time_ns
        if tick is None or not 0 <= tick < self.ticks:
            return None
        progress = self.progress[vehicle]
        if tick > progress[topic]:
            progress[topic] = tick
            self.last_progress_wall = time.monotonic()
        return tick

    def on_odom(self, vehicle: str, msg) -> None:
        self.add_odometry(vehicle, stamp_ns_of(msg.header.stamp), odometry_values(odometry_fields(msg)))

    def add_odometry(self, vehicle: str, stamp_ns: int, numbers) -> None:
        """Odometry as its 13 numbers (``state_odometry.ODOMETRY_FIELD_NAMES`` order)."""
        tick = self._tick(vehicle, 'odom', stamp_ns)
        if tick is None:
            return
        try:
            state = state_from_odometry_numbers(numbers)
        except InvalidMeasurement:
            return
        record = self.records[vehicle]
        record.state[tick] = state
        record.time[tick] = self.clock_model.time(tick)

    def on_cmd(self, vehicle: str, msg) -> None:
        self.add_command(vehicle, stamp_ns_of(msg.header.stamp), wrench_input(msg))

    def add_command(self, vehicle: str, stamp_ns: int, u) -> None:
        tick = self._tick(vehicle, 'cmd_wrench', stamp_ns)
        if tick is not None:
            self.records[vehicle].command[tick] = u

    def on_state(self, vehicle: str, msg) -> bool:
        """A ControllerState, or a JointState of its values in ``position`` (older bags)."""
        values = msg.position if hasattr(msg, 'position') else controller_state_values(msg)
        return self.add_state(vehicle, stamp_ns_of(msg.header.stamp), values)

    def add_state(self, vehicle: str, stamp_ns: int, values, sent_at: float | None = None,
                  logged: bool = False) -> bool:
        """A controller_state message's values (``CONTROLLER_STATE_MESSAGE_FIELDS``: the
        row, the measured state and the command; or the row alone, as in older bags); True
        if it was recorded. ``sent_at``: when the controller published it (wall seconds;
        default: now), for the tick latencies. ``logged``: read from the controller's
        publication log after the run, recorded only for a tick no message filled (it
        counts in ``taken_from_logs``, not in the message counts nor the tick latencies)."""
        tick = self._tick(vehicle, 'controller_state', stamp_ns, received=not logged)
        if tick is None or len(values) not in (len(CONTROLLER_STATE_FIELDS), len(CONTROLLER_STATE_MESSAGE_FIELDS)):
            return False
        record, columns = self.records[vehicle], len(CONTROLLER_STATE_FIELDS)
        if logged:
            row = self._row[vehicle]
            if np.isfinite(self.answered_at[row, tick]) or self.taken_from_logs[row, tick]:
                return False
            self.taken_from_logs[row, tick] = True
        record.controller_state[tick] = values[:columns]
        if len(values) > columns:
            state, command = np.asarray(values[columns:columns + STATE_SIZE]), values[columns + STATE_SIZE:]
            if np.all(np.isfinite(state)):  # else no usable measurement (as a rejected odometry)
                record.state[tick] = state
                record.time[tick] = self.clock_model.time(tick)
            record.command[tick] = command
        if not logged:
            self.answered_at[self._row[vehicle], tick] = time.time() if sent_at is None else sent_at
        return True

    def on_reference(self, vehicle: str, msg) -> None:
        self.counts[f'/{vehicle}/reference_pose'] = self.counts.get(f'/{vehicle}/reference_pose', 0) + 1
        stamp_ns = stamp_ns_of(msg.header.stamp)
        self.heard('planner', stamp_ns)
        if self.mode == 'lockstep':
            tick = self.clock_model.tick_of(stamp_ns)
        else:
            if self.first_stamp_ns is None:
                # realtime: the first reference starts the mission and the record's t = 0,
                # on the grid of h the on-board vehicles stamp on
                self.first_stamp_ns = stamp_ns - stamp_ns % self.clock_model.sample_time_ns
            tick = max(0, (stamp_ns - self.first_stamp_ns) // self.clock_model.sample_time_ns)
        if tick is not None:
            reference = pose_reference(msg)
            self.references[vehicle][tick] = reference
            self.latest_reference[vehicle] = reference

    def on_message(self, topic: str, msg) -> None:
        """Dispatch by topic name ``/<vehicle>/<kind>``; other topics are ignored."""
        parts = topic.strip('/').split('/')
        if len(parts) != 2 or parts[0] not in self.records:
            return
        handler = {'odom': self.on_odom, 'cmd_wrench': self.on_cmd, 'controller_state': self.on_state,
                   'reference_pose': self.on_reference}.get(parts[1])
        if handler is not None:
            handler(parts[0], msg)

    def last_odometry(self, vehicle: str) -> tuple[int, np.ndarray] | None:
        """(tick, measured state) of the newest odometry seen from ``vehicle``, if any: on
        ``odom`` or, as its controller measured it, in controller_state."""
        tick = max(self.progress[vehicle]['odom'], self.progress[vehicle]['controller_state'])
        if tick < 0:
            return None
        state = self.records[vehicle].state[tick]
        return (tick, state.copy()) if np.all(np.isfinite(state)) else None

    def planner_resume(self) -> tuple[int, dict[str, np.ndarray]] | None:
        """Where a restarted planner takes up (None: at the start), read once the fleet
        has stopped at the dead planner's last tick: the first planner tick some vehicle
        needs a reference for. Only a vehicle's own progress proves it got a reference: a
        controller state of tick t, that of the planner tick at or before t; odometry of
        tick n, that of the planner tick before n. A reference this record holds does not: the
        planner may have died before that vehicle's copy arrived. If others are past that
        tick already (the planner died between its publishes of that tick), also every
        vehicle's recorded state at that tick: those ahead will not send that odometry
        again."""
        if not any(self.references.values()):
            return None
        period = self.clock_model.planner_period_ticks
        needed = []
        for name in self.references:
            odom, state = self.progress[name]['odom'], self.progress[name]['controller_state']
            after_odom = -(-odom // period) * period if odom >= 0 else 0  # the planner tick at or after it
            after_state = (state // period + 1) * period if state >= 0 else 0  # the one after it
            needed.append(max(after_odom, after_state))
        resume = min(needed)
        if max(needed) <= resume or resume >= self.ticks:
            return resume, {}
        states = {name: record.state[resume].copy() for name, record in self.records.items()
                  if np.all(np.isfinite(record.state[resume]))}
        return resume, states

    def wait_until_quiet(self, quiet: float, timeout: float) -> bool:
        """Wait until no vehicle has made progress for ``quiet`` wall seconds (the fleet
        stopped and this record holds what was in flight); False after ``timeout``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() - self.last_progress_wall < quiet:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def start_poses(self) -> dict[str, np.ndarray]:
        """Each vehicle's (x, y, z, psi) at tick 0, where its commands' history starts."""
        found = {}
        for vehicle, record in self.records.items():
            state = record.state[0]
            if np.all(np.isfinite(state)):
                found[vehicle] = np.array([state[0], state[1], state[2], state[5]])
        return found

    def references_before(self, tick: int) -> dict[str, np.ndarray]:
        """Each vehicle's newest reference from a planner tick before ``tick``: where a
        restarted planner's reference points take up, so a follower's reference does not
        jump back to where the vehicle is."""
        found = {}
        for vehicle, references in self.references.items():
            earlier = [k for k in references if k < tick]
            if earlier:
                found[vehicle] = np.asarray(references[max(earlier)], dtype=float).copy()
        return found

    def completed_ticks(self) -> int:
        """Ticks for which every vehicle's controller has answered."""
        return 1 + min(p['controller_state'] for p in self.progress.values())

    def answered_ticks(self) -> int:
        """Ticks for which every vehicle's ``held_topics`` are in (see
        ``lockstep.PER_TICK_TOPICS``). A node that crashed before its last message went
        out does not hold this back for long: its successor's messages move it on."""
        return 1 + min(min(p[topic] for topic in self.held_topics) for p in self.progress.values())

    def lagging(self) -> list[str]:
        """Node names behind the others: where a stalled lockstep is stuck."""
        done = self.completed_ticks()
        if self.pairs_onboard:  # behind the others' controllers (all level: the planner's tick)
            newest = max(p['controller_state'] for p in self.progress.values())
            return [f'/{vehicle}/dynamics,/{vehicle}/controller' for vehicle, p in self.progress.items()
                    if p['controller_state'] < newest] or ['/planner']
        # at a planner tick a controller waits for its reference, which the planner sends
        # once every vehicle's odometry of that tick is in: it is stuck only with the reference
        planner_tick = done % self.clock_model.planner_period_ticks == 0
        names = []
        for vehicle, progress in self.progress.items():
            if progress['odom'] < done:
                names.append(f'/{vehicle}/dynamics')
            elif progress['controller_state'] < done and (not planner_tick or done in self.references[vehicle]):
                names.append(f'/{vehicle}/controller')
        return names or ['/planner']

    def build_record(self, wall_time: float | None) -> RunRecord:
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
        completed = np.max(self.answered_at[:, :ticks], axis=0) if ticks else np.array([])
        tick_ms = np.diff(completed[np.isfinite(completed)]) * 1e3
        latency = ({'tick_latency_ms_median': float(np.median(tick_ms)),
                    'tick_latency_ms_p99': float(np.percentile(tick_ms, 99))} if tick_ms.size > 1 else {})
        return RunRecord(self.scenario.name, h, vehicles,
                         meta={'mode': self.mode, 'wall_time_s': wall_time, 'duration': ticks * h, **latency,
                               'planner_period': self.clock_model.planner_period_ticks * h,
                               'message_counts': dict(sorted(self.counts.items())),
                               'states_from_logs': {f'/{name}/controller_state': int(self.taken_from_logs[row].sum())
                                                    for name, row in self._row.items()
                                                    if self.taken_from_logs[row].any()}})
