"""Per-node ROS parameters derived from a scenario (pure; written as params YAML files)."""
from __future__ import annotations

from dataclasses import fields
from typing import Any, Iterable

import yaml

from fleet_bringup.scenario import Scenario
from fleet_common.parameter_changes import changes_for, schedule_text
from fsmc_dynamics.model import QuadrotorParams

INTEGER_KEYS = {'oustaloup_order', 'gl_memory'}


def model_parameters(model: QuadrotorParams) -> dict[str, Any]:
    out = {}
    for item in fields(model):
        value = getattr(model, item.name)
        out[f'model.{item.name}'] = ([float(v) for v in value] if isinstance(value, tuple)
                                     else value if isinstance(value, str) else float(value))
    return out


def controller_parameters(scenario: Scenario) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in scenario.controller.to_dict().items():
        if key == 'sample_time':
            continue
        if isinstance(value, dict):
            out.update({f'{key}.{sub}': float(v) for sub, v in value.items()})
        elif value is None:
            out[key] = 0
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and key not in INTEGER_KEYS:
            out[key] = float(value)
        else:
            out[key] = value
    return out


def node_parameters(scenario: Scenario, mode: str, onboard: bool = False,
                    allowed_publishers: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    """{fully qualified node name: parameters} for every node of the fleet; ``onboard``:
    each vehicle's dynamics steps its controller in their one process; ``allowed_publishers``:
    outside nodes the nodes' own graph watches admit (``--allow-publisher``)."""
    common = {'sample_time': scenario.sample_time, 'mode': mode, 'use_sim_time': mode == 'lockstep'}
    watched = {**common, 'allowed_publishers': ','.join(allowed_publishers)}
    planner_period = scenario.clock.planner_period_ticks * scenario.sample_time
    nodes: dict[str, dict[str, Any]] = {}
    for vehicle in scenario.vehicles:
        nodes[f'/{vehicle.name}/dynamics'] = {
            **watched, **model_parameters(scenario.model), 'duration': scenario.duration,
            'initial_position': [float(v) for v in vehicle.initial_position],
            'initial_yaw': float(vehicle.initial_yaw),
            'perturbation': yaml.safe_dump(vehicle.perturbation.to_dict(), default_flow_style=True).strip(),
            'command_timeout': scenario.timeouts.command, 'planner_period': planner_period, 'wait_for_start': True,
            'onboard': onboard,
        }
        controller = f'/{vehicle.name}/controller'
        nodes[controller] = {
            **watched, **model_parameters(scenario.model), **controller_parameters(scenario),
            'planner_period': planner_period, 'wait_for_start': True, 'onboard': onboard,
            'parameter_changes': schedule_text(changes_for(controller, scenario.parameter_changes)),
        }
    mission = scenario.source.get('mission') or {}  # {}: none, the fleet waits for a take-off
    planner = {**watched, 'planner_period': planner_period, 'duration': scenario.duration,
               'vehicles': [v.name for v in scenario.vehicles], 'leader': scenario.leader.name,
               'mission': yaml.safe_dump(mission, default_flow_style=True).strip(),
               'step_timeout': scenario.timeouts.step, 'stale_odometry': scenario.timeouts.stale_odometry,
               'wait_for_observers': True, 'wait_for_start': True,
               'parameter_changes': schedule_text(changes_for('/planner', scenario.parameter_changes)),
               'commands': yaml.safe_dump(list(scenario.source.get('commands') or []), default_flow_style=True).strip(),
               'flight_volume': yaml.safe_dump(dict(scenario.source.get('flight_volume') or {}),
                                               default_flow_style=True).strip()}
    if scenario.formation is not None:
        values = {item.name: getattr(scenario.formation, item.name) for item in fields(scenario.formation)}
        planner.update({f'formation.{name}': value if isinstance(value, (str, bool)) else float(value)
                        for name, value in values.items()})
    nodes['/planner'] = planner
    if scenario.display.enabled:
        nodes['/display'] = {
            **common, 'planner_period': planner_period,
            'vehicles': planner['vehicles'], 'leader': planner['leader'], 'mission': planner['mission'],
            'formation.radius': float(scenario.formation.radius) if scenario.formation is not None else 0.0,
            'display.rate': float(scenario.display.rate), 'display.trail': float(scenario.display.trail),
            'wait_for_start': True}
    return nodes


def params_file_text(node: str, parameters: dict[str, Any]) -> str:
    """ROS 2 params YAML: nested keys, the way ``--params-file`` expects them."""
    nested: dict[str, Any] = {}
    for key, value in parameters.items():
        target = nested
        parts = key.split('.')
        for part in parts[:-1]:
            target = target.setdefault(part, {})
        target[parts[-1]] = value
    return yaml.safe_dump({node: {'ros__parameters': nested}}, sort_keys=True)
