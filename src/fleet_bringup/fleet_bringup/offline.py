"""Offline simulator: the whole fleet in one process, no ROS, same pure code as the nodes.

Per tick k (t_k = k h), exactly what the lockstep nodes do:
1. every vehicle's state goes through the odometry round trip (what ``<ns>/odom`` carries);
2. on planner ticks the fleet planner turns the poses into references;
3. each controller steps on its measured state and held reference;
4. each vehicle integrates [t_k, t_k+1] with its command held (RK4).
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from fsmc_controller.fsmc import FsmcController
from fsmc_dynamics.frames import measured_state
from fsmc_dynamics.model import Quadrotor, initial_state
from formation_planner.fleet_planner import FleetPlanner

from .record import RunRecord, VehicleRecord, controller_state_vector
from .scenario import Scenario


def pose_of(state: np.ndarray) -> np.ndarray:
    """P = [x, y, z, psi] of Eq. 55 from a measured state."""
    return np.array([state[0], state[1], state[2], state[5]])


def build_planner(scenario: Scenario) -> FleetPlanner:
    return FleetPlanner(scenario.mission, scenario.leader.name, [f.name for f in scenario.followers],
                        scenario.formation, scenario.clock.planner_period_ticks * scenario.sample_time)


def build_vehicle(scenario: Scenario, name: str) -> Quadrotor:
    spec = scenario.vehicle(name)
    return Quadrotor(scenario.model, initial_state(spec.initial_position, spec.initial_yaw), spec.perturbation)


def build_fleet(scenario: Scenario) -> Quadrotor:
    """All vehicles as one batched :class:`Quadrotor` (row i is ``scenario.vehicles[i]``)."""
    specs = scenario.vehicles
    profiles = [spec.perturbation for spec in specs]
    states = np.stack([initial_state(spec.initial_position, spec.initial_yaw) for spec in specs])
    if all(profile.is_zero() for profile in profiles):
        zeros = np.zeros((len(specs), 6))
        return Quadrotor(scenario.model, states, lambda t: zeros)
    return Quadrotor(scenario.model, states, lambda t: np.stack([profile(t) for profile in profiles]))


def simulate(scenario: Scenario, progress: Callable[[int, int], None] | None = None) -> RunRecord:
    """Run the scenario; all vehicles share one batched controller and one batched model,
    which computes each vehicle exactly as its own node would (elementwise numpy)."""
    clock = scenario.clock
    h = clock.sample_time
    ticks = clock.ticks_for(scenario.duration)
    names = [v.name for v in scenario.vehicles]
    fleet = build_fleet(scenario)
    controller = FsmcController(scenario.model, scenario.controller, batch=len(names))
    planner = build_planner(scenario)
    records = {v.name: VehicleRecord.empty(v.name, v.role, ticks) for v in scenario.vehicles}
    references = np.zeros((len(names), 4))
    started = time.perf_counter()
    for k in range(ticks):
        t = clock.time(k)
        measured = np.stack([measured_state(state) for state in fleet.state])
        if clock.is_planner_tick(k):
            planned = planner.update(t, {name: pose_of(measured[i]) for i, name in enumerate(names)})
            references = np.stack([planned[name] for name in names])
        u, diag = controller.step(measured, references, t)
        for i, name in enumerate(names):
            record = records[name]
            record.time[k] = t
            record.state[k] = measured[i]
            record.command[k] = u[i]
            record.reference[k] = references[i]
            record.controller_state[k] = controller_state_vector({key: value[i] for key, value in diag.items()})
        fleet.advance(t, h, u)
        if progress is not None and k % 1000 == 0:
            progress(k, ticks)
    wall = time.perf_counter() - started
    return RunRecord(scenario.name, h, records,
                     meta={'mode': 'offline', 'wall_time_s': wall, 'duration': ticks * h,
                           'planner_period': clock.planner_period_ticks * h})
