"""Parameter changes during a run: the schedule, when each takes effect, and their record.

A change names a node (``/uav1/controller``, ``/planner``), a parameter
(``fsmc.k_z``, ``formation.k_a``) and a value, and takes effect at a planner tick: a
scheduled change (``fleet run --set T:NODE:NAME=VALUE`` or a scenario's
``parameter_changes``) at the first planner tick at or after T, a live one (``ros2 param
set``, ``fleet param set``) at the next planner tick the node processes after it arrives.
So a run with the same scheduled changes is reproducible, and the offline simulator
applies the same schedule at the same ticks. Each applied change is logged by the node
as one ``fleet-parameter {json}`` line (time, node, name, old, new), which ``fleet run``
gathers into metrics.json's ``parameter_changes``.

Pure Python: the nodes, the orchestrator and the offline simulator share it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import yaml

from .validation import ConfigError, require_mapping

PARAMETER_LOG_PREFIX = 'fleet-parameter '
PARAMETER_CHANGE_KIND = 'parameter_change'  # the /diagnostics entry of an applied change: <node>: parameter_change


@dataclass(frozen=True)
class ParameterChange:
    """``name`` of ``node`` becomes ``value`` at the first planner tick at or after ``time``."""

    time: float
    node: str
    name: str
    value: Any

    def __post_init__(self) -> None:
        if not (isinstance(self.time, (int, float)) and math.isfinite(self.time) and self.time >= 0.0):
            raise ConfigError(f'parameter_changes.time: must be a finite time >= 0 s, got {self.time!r}')
        if not (isinstance(self.node, str) and self.node.startswith('/') and len(self.node) > 1):
            raise ConfigError(f"parameter_changes.node: expected a node's full name like /uav1/controller, "
                              f'got {self.node!r}')
        if not (isinstance(self.name, str) and self.name):
            raise ConfigError(f'parameter_changes.name: expected a parameter name, got {self.name!r}')
        if isinstance(self.value, bool) or not isinstance(self.value, (int, float)) \
                or not math.isfinite(self.value):
            raise ConfigError(f'parameter_changes.value: {self.node} {self.name}: expected a finite number, '
                              f'got {self.value!r}')
        object.__setattr__(self, 'value', float(self.value))


def parse_set_option(text: str) -> ParameterChange:
    """``T:NODE:NAME=VALUE`` (``fleet run --set``), e.g. ``10:/uav1/controller:fsmc.k_z=3``."""
    head, equals, value = text.partition('=')
    parts = head.split(':')
    if not equals or len(parts) != 3:
        raise ConfigError(f'--set: expected T:NODE:NAME=VALUE (e.g. 10:/uav1/controller:fsmc.k_z=3), got {text!r}')
    try:
        time, number = float(parts[0]), float(value)
    except ValueError:
        raise ConfigError(f'--set: time and value must be numbers, got {text!r}') from None
    return ParameterChange(time, parts[1], parts[2], number)


def changes_from_spec(spec: Any, where: str = 'parameter_changes') -> tuple[ParameterChange, ...]:
    """A scenario's ``parameter_changes`` list of {time, node, name, value}, in time order."""
    if spec is None:
        return ()
    if not isinstance(spec, list):
        raise ConfigError(f'{where}: expected a list of {{time, node, name, value}}, got {spec!r}')
    changes = []
    for i, item in enumerate(spec):
        require_mapping(f'{where}[{i}]', item, ('time', 'node', 'name', 'value'))
        missing = {'time', 'node', 'name', 'value'} - set(item)
        if missing:
            raise ConfigError(f'{where}[{i}]: missing {sorted(missing)}')
        changes.append(ParameterChange(item['time'], item['node'], item['name'], item['value']))
    return tuple(sorted(changes, key=lambda c: c.time))


def changes_for(node: str, changes: Iterable[ParameterChange]) -> list[ParameterChange]:
    return [c for c in changes if c.node == node]


def schedule_text(changes: Sequence[ParameterChange]) -> str:
    """A node's own schedule as its ``parameter_changes`` parameter (YAML)."""
    return yaml.safe_dump([{'time': c.time, 'name': c.name, 'value': c.value} for c in changes],
                          default_flow_style=True).strip()


def schedule_from_text(node: str, text: str) -> list[ParameterChange]:
    entries = yaml.safe_load(text) or []
    return list(changes_from_spec([{**entry, 'node': node} for entry in entries]))


class ChangeSchedule:
    """The changes of one node still to apply, handed out as their planner tick comes."""

    def __init__(self, changes: Iterable[ParameterChange]) -> None:
        self.waiting = sorted(changes, key=lambda c: c.time)

    def due(self, t: float) -> list[ParameterChange]:
        """The changes whose time is at or before ``t`` (taken out of the schedule)."""
        count = 0
        while count < len(self.waiting) and self.waiting[count].time <= t + 1e-9:
            count += 1
        due, self.waiting = self.waiting[:count], self.waiting[count:]
        return due


def log_line(t: float, node: str, name: str, old: Any, new: Any) -> str:
    """The node log's record of an applied change."""
    return PARAMETER_LOG_PREFIX + json.dumps({'time': t, 'node': node, 'name': name, 'old': old, 'new': new})


def logged_entries(text: str, prefix: str) -> list[dict[str, Any]]:
    """The JSON of every ``PREFIX {json}`` line of a node log, in order (a torn line is skipped)."""
    found = []
    for line in text.splitlines():
        index = line.find(prefix)
        if index >= 0:
            try:
                found.append(json.loads(line[index + len(prefix):]))
            except json.JSONDecodeError:
                continue
    return found


def changes_from_log(text: str) -> list[dict[str, Any]]:
    """Every applied change a node log holds (its ``fleet-parameter`` lines)."""
    return logged_entries(text, PARAMETER_LOG_PREFIX)


def change_from_status(name: str, values: dict[str, str]) -> dict[str, Any] | None:
    """The applied change a /diagnostics status announces (name ``<node>: parameter_change``,
    values time, name, old, new), None for any other status."""
    node, _, kind = name.rpartition(': ')
    if kind != PARAMETER_CHANGE_KIND:
        return None
    try:
        return {'time': float(values['time']), 'node': node, 'name': values['name'],
                'old': float(values['old']), 'new': float(values['new'])}
    except (KeyError, ValueError):
        return None


def record(change: ParameterChange, old: Any, t: float) -> dict[str, Any]:
    """The metrics.json entry of an applied change (as :func:`log_line` carries it)."""
    return {'time': t, 'node': change.node, 'name': change.name, 'old': old, 'new': change.value}
