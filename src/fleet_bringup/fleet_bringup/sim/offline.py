"""Offline simulator: the whole fleet in one process, no ROS, same compiled code as the nodes.

Per tick k (t_k = k h), exactly what the lockstep nodes do:
1. every vehicle's state goes through the odometry round trip (what ``<ns>/odom`` carries);
2. on planner ticks the fleet planner turns the poses into references;
3. each controller steps on its measured state and held reference;
4. each vehicle integrates [t_k, t_k+1] with its command held (RK4).

Steps 1, 3 and 4 run in :func:`simulate_ticks`, a compiled loop over the ticks between two
planner ticks that calls the very kernels the dynamics and controller nodes call per
message; step 2 is the planner's Python, once per planner period.
"""
from __future__ import annotations

import time
from collections import namedtuple
from typing import Callable

import numpy as np

from fleet_bringup.analysis.metrics import left_the_envelope
from fleet_bringup.record.run_record import RunRecord, VehicleRecord
from fleet_bringup.scenario import Scenario
from fleet_common.jit import kernel
from fleet_common.parameter_changes import ChangeSchedule
from fleet_common.parameter_changes import record as change_record
from fleet_common.state_odometry import measured_state_into
from fleet_common.timing import SimClock
from formation_planner.fleet_planner import FleetPlanner
from fsmc_controller.batch_kernel import controller_member_step, make_step_scratch
from fsmc_controller.fsmc import FsmcController
from fsmc_controller.law import CONTROLLER_STATE_FIELDS
from fsmc_dynamics.model import RK4_SCRATCH_ROWS, Quadrotor, initial_state, rk4_kernel, saturate_input

PROGRESS_TICKS = 1000  # progress is reported (and a leader-only run is split) every 1000 ticks


def pose_of(state: np.ndarray) -> np.ndarray:
    """P = [x, y, z, psi] of Eq. 55 from a measured state."""
    return np.array([state[0], state[1], state[2], state[5]])


def build_planner(scenario: Scenario) -> FleetPlanner:
    return FleetPlanner(scenario.mission, scenario.leader.name, [f.name for f in scenario.followers],
                        scenario.formation, scenario.clock.planner_period_ticks * scenario.sample_time,
                        scenario.commands, scenario.flight_volume)


def leader_references(scenario: Scenario, planner: FleetPlanner, state: np.ndarray, ticks: int) -> np.ndarray:
    """A leader-only fleet's references for ``ticks`` ticks (ticks, 4), one plan per
    planner tick from the scenario's commands: they depend on time alone, given ``state``,
    where the leader stands."""
    clock, measured = scenario.clock, np.empty(12)
    measured_state_into(state, np.empty(13), measured)
    start = {scenario.leader.name: pose_of(measured)}
    references = np.empty((ticks, 4))
    for first in range(0, ticks, clock.planner_period_ticks):
        references[first:first + clock.planner_period_ticks] = planner.update(clock.time(first), start,
                                                                               tick=first)[scenario.leader.name]
    return references


def build_fleet(scenario: Scenario) -> Quadrotor:
    """All vehicles as one batched :class:`Quadrotor` (row i is ``scenario.vehicles[i]``)."""
    specs = scenario.vehicles
    states = np.stack([initial_state(spec.initial_position, spec.initial_yaw) for spec in specs])
    return Quadrotor(scenario.model, states, [spec.perturbation for spec in specs])


def tick_times(clock: SimClock, ticks: int) -> np.ndarray:
    """t_k = k h for k < ticks, bit-equal to ``clock.time(k)`` (exact integer ns over 1e9)."""
    return (np.arange(ticks, dtype=np.int64) * clock.sample_time_ns) / 1e9


RecordArrays = namedtuple('RecordArrays', 'state command controller')
RecordArrays.__doc__ = """Per member and tick (B, ticks, ...): the measured state (12), the command
(4) and the ``CONTROLLER_STATE_FIELDS`` row; empty (B, 0, ...) arrays record nothing."""


@kernel
def simulate_ticks(times, first, stop, h, fleet, references, measure, park, starts, diverged, iae, records,
                   controller):
    """Ticks [first, stop) of a batch of closed loops: the vehicles ``fleet`` (a
    ``ModelArrays``) flown by ``controller`` (a ``ControllerArrays``); member b at tick k
    flies ``references[b % len(references), k]`` (one row serves a batch of GA candidates).

    ``measure``: controllers see the odometry round trip of the state (as in the
    distributed run). ``iae`` accumulates h (|e_x| + |e_y| + |e_z|) (Eq. 12). With
    ``park`` a member that has left the track for good (``metrics.left_the_envelope``)
    is flagged in ``diverged`` and parked at its start state (``starts``). ``records``
    (``RecordArrays``) are written when they have room for the ticks.
    """
    states = fleet.state
    batch = states.shape[0]
    measured, numbers = np.empty((batch, 12)), np.empty(13)
    commands, diag = np.empty((batch, 4)), np.empty((batch, records.controller.shape[2]))
    applied, held = np.empty(4), np.empty((batch, 4))
    rk4_scratch, scratch = np.empty((RK4_SCRATCH_ROWS, 12)), make_step_scratch()
    record = records.state.shape[1] >= stop
    for tick in range(first, stop):
        t = times[tick]
        for b in range(batch):
            held[b] = references[b % references.shape[0], tick]
            if measure:
                measured_state_into(states[b], numbers, measured[b])
            else:
                measured[b, :] = states[b]
            controller_member_step(b, measured, held, controller, commands, diag, scratch)
            iae[b] += h * (abs(diag[b, 0]) + abs(diag[b, 1]) + abs(diag[b, 2]))
            if record:
                records.state[b, tick] = measured[b]
                records.command[b, tick] = commands[b]
                records.controller[b, tick] = diag[b]
            saturate_input(commands[b], fleet.low, fleet.high, fleet.envelope, applied)
            rk4_kernel(states[b], applied, fleet.terms[b], t, h, fleet.substeps, fleet.constants, rk4_scratch)
            if park and left_the_envelope(states[b], diag[b]):
                diverged[b] = True
                states[b, :] = starts[b]


def run_ticks(fleet: Quadrotor, controller: FsmcController, times: np.ndarray, h: float, first: int, stop: int,
              references: np.ndarray, iae: np.ndarray, records: tuple[np.ndarray, ...] | None = None,
              measure: bool = True, park: bool = False, starts: np.ndarray | None = None,
              diverged: np.ndarray | None = None) -> None:
    """:func:`simulate_ticks` on a fleet and its batched controller (their arrays move on);
    ``references`` is (B or 1, ticks, 4); ``records`` (state, command, controller) arrays."""
    batch = fleet.state.shape[0]
    if records is None:
        records = (np.empty((batch, 0, 12)), np.empty((batch, 0, 4)),
                   np.empty((batch, 0, len(CONTROLLER_STATE_FIELDS))))
    controller.reserve(stop - first)
    simulate_ticks(times, first, stop, h, fleet.kernel_arrays(), references, measure, park,
                   fleet.state.copy() if starts is None else starts,
                   np.zeros(batch, dtype=bool) if diverged is None else diverged, iae, RecordArrays(*records),
                   controller.kernel_arguments())


def simulate(scenario: Scenario, progress: Callable[[int, int], None] | None = None) -> RunRecord:
    """Run the scenario; all vehicles share one batched controller and one batched model,
    which computes each vehicle exactly as its own node would."""
    clock = scenario.clock
    ticks = clock.ticks_for(scenario.duration)
    names = [v.name for v in scenario.vehicles]
    batch = len(names)
    fleet = build_fleet(scenario)
    controller = FsmcController(scenario.model, scenario.controller, batch=batch)
    planner = build_planner(scenario)
    times = tick_times(clock, ticks)
    states = np.full((batch, ticks, 12), np.nan)
    commands = np.full((batch, ticks, 4), np.nan)
    controller_states = np.full((batch, ticks, len(CONTROLLER_STATE_FIELDS)), np.nan)
    references = np.full((batch, ticks, 4), np.nan)
    iae = np.zeros(batch)
    period = clock.planner_period_ticks
    changes = ParameterSchedule(scenario, planner, controller)
    started = time.perf_counter()
    if not scenario.followers:
        # the leader's references depend on time only: plan them all, then fly in long
        # stretches, split where a parameter changes
        references[0] = leader_references(scenario, planner, fleet.state[0], ticks)
        bounds = sorted({*range(0, ticks, PROGRESS_TICKS), *changes.ticks(clock, ticks), ticks})
        for first, stop in zip(bounds[:-1], bounds[1:]):
            changes.apply(clock.time(first))
            run_ticks(fleet, controller, times, clock.sample_time, first, stop, references, iae,
                      (states, commands, controller_states))
            if progress is not None and (stop % PROGRESS_TICKS == 0 or stop == ticks):
                progress(stop, ticks)
    else:
        measured, numbers = np.empty(12), np.empty(13)
        for first in range(0, ticks, period):
            stop = min(first + period, ticks)
            changes.apply(clock.time(first))
            poses = {}
            for i, name in enumerate(names):
                measured_state_into(fleet.state[i], numbers, measured)
                poses[name] = pose_of(measured)
            planned = planner.update(clock.time(first), poses, tick=first)
            references[:, first:stop] = np.stack([planned[name] for name in names])[:, None, :]
            run_ticks(fleet, controller, times, clock.sample_time, first, stop, references, iae,
                      (states, commands, controller_states))
            if progress is not None and (first // PROGRESS_TICKS) != (stop // PROGRESS_TICKS):
                progress(stop, ticks)
    wall = time.perf_counter() - started
    records = {v.name: VehicleRecord(v.name, v.role, times[:ticks].copy(), states[i], commands[i], references[i],
                                     controller_states[i]) for i, v in enumerate(scenario.vehicles)}
    return RunRecord(scenario.name, clock.sample_time, records,
                     meta={'mode': 'offline', 'wall_time_s': wall, 'duration': ticks * clock.sample_time,
                           'planner_period': period * clock.sample_time, 'parameter_changes': changes.applied,
                           'commands': planner.fleet.applied})


class ParameterSchedule:
    """The scenario's parameter changes, applied as the nodes apply them: each at the
    first planner tick at or after its time, before that tick's planning and control
    (``fleet_common.parameter_changes``)."""

    def __init__(self, scenario: Scenario, planner: FleetPlanner, controller: FsmcController) -> None:
        self.schedule = ChangeSchedule(scenario.parameter_changes)
        self.planner, self.controller = planner, controller
        self.members = {f'/{v.name}/controller': i for i, v in enumerate(scenario.vehicles)}
        self.configs = {node: scenario.controller for node in self.members}
        self.applied: list[dict] = []

    def ticks(self, clock: SimClock, ticks: int) -> list[int]:
        """The ticks at which a change takes effect (planner ticks)."""
        period = clock.planner_period_ticks
        found = set()
        for change in self.schedule.waiting:
            k = -(-clock.ticks_for(change.time) // period) * period  # up to a planner tick
            if clock.time(k) < change.time - 1e-9:
                k += period
            if k < ticks:
                found.add(k)
        return sorted(found)

    def apply(self, t: float) -> None:
        for change in self.schedule.due(t):
            if change.node == '/planner':
                old = self.planner.set_formation_parameter(change.name, change.value)
            else:
                config = self.configs[change.node]
                old = config.parameter_value(change.name)
                self.configs[change.node] = config = config.with_parameter(change.name, change.value)
                self.controller.set_member_gains(self.members[change.node], config.fsmc, config.pd)
            self.applied.append(change_record(change, old, t))
