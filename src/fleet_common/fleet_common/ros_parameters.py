"""Node parameters with descriptors, and the live ones that change in flight.

Every parameter is declared with a ``ParameterDescriptor``: a description with its unit,
a range where one is validated, and ``read_only`` for what cannot change in flight (the
standard services then refuse a set as read-only). :class:`LiveParameters` takes the
others through the standard parameter services (``ros2 param set``, ``fleet param
set``): a bad value is refused with a reason naming the parameter, the value and the
allowed range, and nothing changes; a good one takes effect at the node's next planner
tick (``fleet_common.parameter_changes``), as do the node's scheduled changes. Each applied
change is logged and announced on /diagnostics (``<node>: parameter_change``, level OK).
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import yaml
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from .parameter_changes import PARAMETER_CHANGE_KIND, ChangeSchedule, log_line, schedule_from_text
from .timing import DEFAULT_PLANNER_PERIOD, DEFAULT_SAMPLE_TIME
from .validation import ConfigError


def declare(node: Node, name: str, default: Any, description: str, *, read_only: bool = True,
            value_range: tuple[float, float] | None = None) -> Any:
    """Declare ``name`` with its descriptor; returns its value (the override, if any)."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        low, high = value_range
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]
    return node.declare_parameter(name, default, descriptor).value


def declare_timing(node: Node, step: str = 'control sample time h [s]') -> tuple[float, float]:
    """``sample_time`` (described as ``step``) and ``planner_period``, as every node of the
    lockstep declares them: (h, T) in seconds."""
    sample_time = declare(node, 'sample_time', DEFAULT_SAMPLE_TIME, step, value_range=(0.0, 0.1))
    planner_period = declare(node, 'planner_period', DEFAULT_PLANNER_PERIOD, 'planner period T [s], a multiple of h',
                             value_range=(0.0, 10.0))
    return sample_time, planner_period


def declare_fleet(node: Node) -> tuple[list[str], str, dict]:
    """``vehicles``, ``leader`` and the leader's ``mission`` (parsed YAML, in the scenario's
    format), as the planner and the display declare them."""
    vehicles = list(declare(node, 'vehicles', ['uav0'], 'every vehicle of the fleet (namespaces)'))
    leader = declare(node, 'leader', vehicles[0], 'the vehicle that flies the mission')
    mission = yaml.safe_load(declare(node, 'mission', '{waypoints: [{time: 0, position: [0, 0, 1]}]}',
                                     "the leader's mission, YAML in the scenario's format (waypoints, sines)"))
    return vehicles, leader, mission


class LiveParameters:
    """The live parameters of ``node``: ``specs`` maps each name to (default, description,
    (low, high, allowed as text)); ``validate(name, value)`` raises ConfigError for a value
    the node would refuse; ``apply(name, value)`` makes it take effect and returns the old
    value. Declares them, and ``schedule`` (a ``parameter_changes`` parameter, read-only)."""

    def __init__(self, node: Node, specs: Mapping[str, tuple[Any, str, tuple[float, float, str]]],
                 validate: Callable[[str, float], None], apply: Callable[[str, float], float],
                 diagnostics=None) -> None:
        self.node, self.validate, self.apply, self.diagnostics = node, validate, apply, diagnostics
        self.values = {name: declare(node, name, float(default), f'{text}; live, allowed {limits[2]}',
                                     read_only=False, value_range=limits[:2])
                       for name, (default, text, limits) in specs.items()}
        text = declare(node, 'parameter_changes', '[]', 'scheduled changes of this node: YAML list of '
                       '{time [s], name, value}, each at the first planner tick at or after its time')
        self.schedule = ChangeSchedule(schedule_from_text(node.get_fully_qualified_name(), text))
        self.pending: dict[str, float] = {}
        self._now: float | None = None  # set while a scheduled change is being applied
        node.add_on_set_parameters_callback(self.on_set)

    def on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        live = [p for p in parameters if p.name in self.values]
        for parameter in live:
            try:
                self.validate(parameter.name, float(parameter.value))
            except (ConfigError, TypeError, ValueError) as error:
                return SetParametersResult(successful=False, reason=str(error))
        for parameter in live:
            if self._now is not None:
                self._apply(parameter.name, float(parameter.value), self._now)
            else:
                self.pending[parameter.name] = float(parameter.value)
        return SetParametersResult(successful=True)

    def apply_due(self, t: float) -> None:
        """At a planner tick at time ``t``: the scheduled changes that are due (through
        ``set_parameters``, so they are on /parameter_events too), then the live ones that
        arrived since the last tick."""
        for change in self.schedule.due(t):
            self._now = t
            try:
                result = self.node.set_parameters([Parameter(change.name, value=float(change.value))])[0]
            finally:
                self._now = None
            if not result.successful:
                self.node.get_logger().error(f'scheduled change refused: {result.reason}')
        pending, self.pending = self.pending, {}
        for name, value in pending.items():
            self._apply(name, value, t)

    def _apply(self, name: str, value: float, t: float) -> None:
        old = self.apply(name, value)
        self.values[name] = value
        node = self.node.get_fully_qualified_name()
        self.node.get_logger().info(log_line(t, node, name, old, value))
        if self.diagnostics is not None:  # in the bag, so `fleet report` finds the change too
            self.diagnostics.announce(PARAMETER_CHANGE_KIND, f'{name}: {old} -> {value} at t = {t} s',
                                      values={'time': repr(t), 'name': name, 'old': repr(old), 'new': repr(value)})
