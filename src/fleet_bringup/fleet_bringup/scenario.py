"""Scenario files: loading and complete validation before anything starts.

A scenario name resolves to ``fleet_bringup/scenarios/<name>.yaml``; a path also works.
Every error names the key, the value and what is allowed (:class:`ConfigError`).
"""
from __future__ import annotations

import copy
import dataclasses
import re
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from fleet_common.parameter_changes import ParameterChange, changes_from_spec
from fleet_common.timing import DEFAULT_COMMAND_TIMEOUT, DEFAULT_SAMPLE_TIME, DEFAULT_STALE_ODOMETRY, DEFAULT_STEP_TIMEOUT, SimClock
from fleet_common.validation import ConfigError, dataclass_from, require_finite, require_mapping, require_positive, require_vector
from fleet_display.scene import DisplayParams
from formation_planner.commands import Command, FlightVolume, commands_from_mission, commands_from_spec
from formation_planner.mission import LeaderMission
from formation_planner.potential_field import FormationParams, formation_with
from fsmc_controller.config import ControllerConfig
from fsmc_dynamics.model import QuadrotorParams
from fsmc_dynamics.perturbation import Perturbation

SCENARIO_DIR = Path(__file__).parent / 'scenarios'
NAME_PATTERN = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')
TOP_LEVEL_KEYS = {'name', 'description', 'duration', 'sample_time', 'planner_period',
                  'vehicle_model', 'controller', 'vehicles', 'mission', 'formation', 'timeouts',
                  'sweep_defaults', 'parameter_changes', 'display', 'commands', 'flight_volume'}
VEHICLE_KEYS = {'name', 'role', 'initial_position', 'initial_yaw', 'perturbation'}
FORMATION_KEYS = {item.name for item in fields(FormationParams)}


@dataclass(frozen=True)
class VehicleSpec:
    name: str
    role: str
    initial_position: tuple[float, float, float]
    initial_yaw: float
    perturbation: Perturbation


@dataclass(frozen=True)
class Timeouts:
    """Wall-clock limits [s]: ``step`` for one lockstep exchange before a node is named as
    unresponsive, ``startup`` for the graph to come up, ``stale_odometry`` after which
    the planner stops counting a silent vehicle (realtime mode), ``command`` after which a
    dynamics node with no fresh command applies the safe input (realtime mode)."""

    step: float = DEFAULT_STEP_TIMEOUT
    startup: float = 60.0
    stale_odometry: float = DEFAULT_STALE_ODOMETRY
    command: float = DEFAULT_COMMAND_TIMEOUT


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float
    clock: SimClock
    model: QuadrotorParams
    controller: ControllerConfig
    vehicles: tuple[VehicleSpec, ...]
    mission: LeaderMission | None  # None: the fleet waits on the ground for a take-off
    formation: FormationParams | None
    timeouts: Timeouts
    source: Mapping[str, Any]
    parameter_changes: tuple[ParameterChange, ...] = ()
    display: DisplayParams = DisplayParams()  # the display node's (rate 0: none)
    commands: tuple[Command, ...] = ()  # scheduled on top of the mission's (a run's, replayed)
    flight_volume: FlightVolume = FlightVolume()

    @property
    def sample_time(self) -> float:
        return self.clock.sample_time

    @property
    def leader(self) -> VehicleSpec:
        return next(v for v in self.vehicles if v.role == 'leader')

    @property
    def followers(self) -> tuple[VehicleSpec, ...]:
        return tuple(v for v in self.vehicles if v.role == 'follower')

    def step_times(self) -> list[float]:
        """When the leader's goal steps after t = 0: its go-tos, the mission's and the
        scheduled ones (the holds of metrics.json lie between)."""
        goals = [*commands_from_mission(self.mission), *self.commands]
        return sorted({c.time for c in goals if c.kind == 'go_to' and c.time > 0.0})

    def vehicle(self, name: str) -> VehicleSpec:
        for vehicle in self.vehicles:
            if vehicle.name == name:
                return vehicle
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(dict(self.source))

    def with_parameter_changes(self, changes: Sequence[ParameterChange]) -> 'Scenario':
        """This scenario with ``changes`` scheduled too (``fleet run --set``), each checked
        as the scenario's own are."""
        merged = tuple(sorted((*self.parameter_changes, *changes), key=lambda c: c.time))
        check_parameter_changes(merged, self.vehicles, self.controller, self.formation)
        return dataclasses.replace(self, parameter_changes=merged)


def check_parameter_changes(changes: Sequence[ParameterChange], vehicles: Sequence[VehicleSpec],
                            controller: ControllerConfig, formation: FormationParams | None) -> None:
    """Each change names a node of the fleet that has that live parameter, and its value
    is one that node accepts (applied in order, as the node will)."""
    configs = {f'/{v.name}/controller': controller for v in vehicles}
    followers = sum(1 for v in vehicles if v.role == 'follower')
    for change in changes:
        where = f'parameter_changes: {change.node} {change.name} at t = {change.time} s'
        if change.node in configs:
            try:
                configs[change.node] = configs[change.node].with_parameter(change.name, change.value)
            except ConfigError as error:
                raise ConfigError(f'{where}: {error}') from None
        elif change.node == '/planner' and formation is not None:
            if not change.name.startswith('formation.'):
                raise ConfigError(f'{where}: the planner changes only formation.* in flight')
            try:
                formation = formation_with(formation, followers, change.name.split('.', 1)[1], change.value)
            except ConfigError as error:
                raise ConfigError(f'{where}: {error}') from None
        else:
            known = sorted(configs) + (['/planner'] if formation is not None else [])
            raise ConfigError(f'{where}: no such node with live parameters (known: {", ".join(known)})')


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') or path.exists():
        if not path.exists():
            raise ConfigError(f'scenario: file {str(path)!r} does not exist')
        return path
    shipped = SCENARIO_DIR / f'{name_or_path}.yaml'
    if not shipped.exists():
        names = sorted(p.stem for p in SCENARIO_DIR.glob('*.yaml'))
        raise ConfigError(f'scenario: unknown scenario {str(name_or_path)!r}; shipped: {names}')
    return shipped


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob('*.yaml'))


def load_scenario(name_or_path: str | Path, duration: float | None = None,
                  params_file: str | Path | None = None,
                  overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario; ``params_file`` (e.g. a tuned ``best_params.yaml``)
    replaces controller gains, ``overrides`` replaces top-level or dotted keys."""
    path = resolve_scenario_path(name_or_path)
    try:
        spec = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f'scenario {str(path)!r}: not valid YAML: {error}') from None
    if not isinstance(spec, dict):
        raise ConfigError(f'scenario {str(path)!r}: expected a mapping at the top level')
    spec.setdefault('name', path.stem)
    if params_file is not None:
        spec = apply_params_file(spec, params_file)
    for key, value in (overrides or {}).items():
        set_dotted(spec, key, value)
    if duration is not None:
        spec['duration'] = duration
    return parse_scenario(spec)


def apply_params_file(spec: dict[str, Any], params_file: str | Path) -> dict[str, Any]:
    """Merge a params YAML ``{controller: {fsmc: {...}, pd: {...}}, formation: {...}}`` into
    the scenario (either mapping may be left out)."""
    try:
        params = yaml.safe_load(Path(params_file).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ConfigError(f'params: cannot read {str(params_file)!r}: {error}') from None
    if not isinstance(params, dict) or set(params) - {'controller', 'formation', 'meta'}:
        raise ConfigError(f'params: {str(params_file)!r} must hold a "controller" and/or "formation" mapping')
    spec = copy.deepcopy(spec)
    if params.get('formation'):
        if not isinstance(spec.get('formation'), dict):
            raise ConfigError(f'params: {str(params_file)!r} sets formation gains, but the scenario has no formation')
        spec['formation'].update(params['formation'])
    controller = spec.setdefault('controller', {})
    for section, values in (params.get('controller') or {}).items():
        if isinstance(values, dict):
            controller.setdefault(section, {}).update(values)
        else:
            controller[section] = values
    return spec


def set_dotted(spec: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split('.')
    node = spec
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def parse_vehicles(raw_vehicles: Any) -> list[VehicleSpec]:
    """The fleet: ROS names, each once, one leader."""
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        raise ConfigError(f'vehicles: expected a non-empty list, got {raw_vehicles!r}')
    vehicles = []
    for i, item in enumerate(raw_vehicles):
        where = f'vehicles[{i}]'
        require_mapping(where, item, VEHICLE_KEYS)
        vehicle_name = item.get('name')
        if not isinstance(vehicle_name, str) or not NAME_PATTERN.match(vehicle_name):
            raise ConfigError(f'{where}.name: expected a ROS name ([A-Za-z][A-Za-z0-9_]*), got {vehicle_name!r}')
        role = item.get('role', 'follower')
        if role not in ('leader', 'follower'):
            raise ConfigError(f"{where}.role: expected 'leader' or 'follower', got {role!r}")
        vehicles.append(VehicleSpec(
            name=vehicle_name, role=role,
            initial_position=require_vector(f'{where}.initial_position', item.get('initial_position', (0, 0, 0)), 3),
            initial_yaw=require_finite(f'{where}.initial_yaw', item.get('initial_yaw', 0.0)),
            perturbation=Perturbation.from_dict(item.get('perturbation'), f'{where}.perturbation'),
        ))
    names = [v.name for v in vehicles]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ConfigError(f'vehicles: duplicate vehicle name(s) {duplicates}')
    leaders = [v.name for v in vehicles if v.role == 'leader']
    if len(leaders) != 1:
        raise ConfigError(f'vehicles: exactly one vehicle must have role leader, found {leaders}')
    return vehicles


def parse_formation(spec: Mapping[str, Any], vehicles: list[VehicleSpec]) -> FormationParams | None:
    """The formation the followers fly (none without followers, though its keys are checked)."""
    followers = [v for v in vehicles if v.role == 'follower']
    formation = None
    if followers:
        formation_spec = dict(require_mapping('formation', spec.get('formation'), FORMATION_KEYS))
        try:
            formation = FormationParams.from_counts(len(followers), **formation_spec)
        except ConfigError as error:
            message = str(error)
            raise ConfigError(message if message.startswith('formation') else f'formation.{message}') from None
        except TypeError as error:
            raise ConfigError(f'formation: {error}') from None
    elif spec.get('formation') is not None:
        require_mapping('formation', spec.get('formation'), FORMATION_KEYS)
    return formation


def parse_scenario(spec: Mapping[str, Any]) -> Scenario:
    require_mapping('scenario', spec, TOP_LEVEL_KEYS)
    name = spec.get('name', 'scenario')
    if not isinstance(name, str) or not name:
        raise ConfigError(f'name: expected a non-empty string, got {name!r}')
    duration = require_positive('duration', spec.get('duration', 0.0))
    sample_time = require_positive('sample_time', spec.get('sample_time', DEFAULT_SAMPLE_TIME))
    planner_period = require_positive('planner_period', spec.get('planner_period', sample_time))
    clock = SimClock.from_seconds(sample_time, planner_period)
    model = dataclass_from(QuadrotorParams, 'vehicle_model', spec.get('vehicle_model'))
    controller_spec = dict(spec.get('controller') or {})
    controller_spec['sample_time'] = sample_time
    controller = ControllerConfig.from_dict(controller_spec)
    timeouts = dataclass_from(Timeouts, 'timeouts', spec.get('timeouts'))
    for item in fields(Timeouts):
        require_positive(f'timeouts.{item.name}', getattr(timeouts, item.name))

    vehicles = parse_vehicles(spec.get('vehicles'))

    mission = LeaderMission.optional(spec.get('mission'))  # None: the fleet waits for a take-off

    formation = parse_formation(spec, vehicles)

    display = dataclass_from(DisplayParams, 'display', spec.get('display'))
    display.check_against(planner_period)
    parameter_changes = changes_from_spec(spec.get('parameter_changes'))
    check_parameter_changes(parameter_changes, vehicles, controller, formation)
    commands = tuple(commands_from_spec(spec.get('commands')))
    names = {v.name for v in vehicles}
    for i, command in enumerate(commands):
        if command.vehicle and command.vehicle not in names:
            raise ConfigError(f'commands[{i}].vehicle: {command.vehicle!r} is not one of {sorted(names)}')
    flight_volume = FlightVolume.from_dict(spec.get('flight_volume'))
    for i, waypoint in enumerate(mission.waypoints if mission is not None else ()):
        flight_volume.check(f'mission.waypoints[{i}].position', waypoint.position)
    return Scenario(name=name, description=str(spec.get('description', '')), duration=duration,
                    clock=clock, model=model, controller=controller, vehicles=tuple(vehicles),
                    mission=mission, formation=formation, timeouts=timeouts, source=spec,
                    parameter_changes=parameter_changes, display=display, commands=commands,
                    flight_volume=flight_volume)
