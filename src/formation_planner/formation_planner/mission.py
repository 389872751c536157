"""The leader's mission: timed waypoints (the paper's step sequence) plus optional sines.

reference(t) = the last waypoint whose time is <= t, plus every sine term that has
started: amplitude sin(omega t) on its axis (Eq. 45 uses A = 1 m, omega = 0.086 pi).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from fleet_common.jit import kernel
from fleet_common.validation import ConfigError, require_finite, require_mapping, require_non_negative, require_vector

AXES = ('x', 'y', 'z', 'psi')


@dataclass(frozen=True)
class Waypoint:
    time: float
    position: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class SineTerm:
    axis: str
    amplitude: float
    omega: float
    start: float = 0.0


@kernel
def mission_references(waypoints: np.ndarray, sines: np.ndarray, times: np.ndarray, out: np.ndarray) -> None:
    """``out[i]`` = the last waypoint (rows: time, x, y, z, yaw) with time <= times[i], plus
    each started sine (rows: axis, amplitude, omega, start) amplitude sin(omega t)."""
    for i in range(times.shape[0]):
        t = times[i]
        index = 0
        while index + 1 < waypoints.shape[0] and waypoints[index + 1, 0] <= t:
            index += 1
        for j in range(4):
            out[i, j] = waypoints[index, 1 + j]
        for row in range(sines.shape[0]):
            if t >= sines[row, 3]:
                out[i, int(sines[row, 0])] += sines[row, 1] * math.sin(sines[row, 2] * t)


class LeaderMission:
    def __init__(self, waypoints: Sequence[Waypoint], sines: Sequence[SineTerm] = ()) -> None:
        if not waypoints:
            raise ConfigError('mission.waypoints: at least one waypoint is required')
        times = [w.time for w in waypoints]
        if times[0] != 0.0:
            raise ConfigError(f'mission.waypoints[0].time: the first waypoint must be at t = 0, got {times[0]!r}')
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise ConfigError(f'mission.waypoints[{i}].time: times must increase, got {times[i]!r} '
                                  f'after {times[i - 1]!r}')
        self.waypoints = tuple(waypoints)
        self.sines = tuple(sines)
        self._waypoint_table = np.array([[w.time, *w.position, w.yaw] for w in self.waypoints], dtype=float)
        self._sine_table = np.array([[AXES.index(s.axis), s.amplitude, s.omega, s.start] for s in self.sines],
                                    dtype=float).reshape(-1, 4)

    def reference(self, t: float) -> np.ndarray:
        """(x_r, y_r, z_r, psi_r) at time t."""
        return self.references(np.array([float(t)]))[0]

    def references(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 4) references, one per time."""
        out = np.empty((len(times), 4))
        mission_references(self._waypoint_table, self._sine_table, np.ascontiguousarray(times, dtype=float), out)
        return out

    def waypoint_at(self, t: float) -> Waypoint:
        """The waypoint in force at time t: the last one whose time is <= t."""
        current = self.waypoints[0]
        for waypoint in self.waypoints[1:]:
            if waypoint.time > t:
                break
            current = waypoint
        return current

    @property
    def sine_table(self) -> np.ndarray:
        """The sines as :func:`mission_references` reads them (rows: axis, amplitude, omega, start)."""
        return self._sine_table

    def step_times(self) -> list[float]:
        return [w.time for w in self.waypoints[1:]]

    @classmethod
    def optional(cls, spec: Mapping[str, Any] | None, where: str = 'mission') -> 'LeaderMission | None':
        """The mission of ``spec``, or None for none (absent or empty): the fleet then
        waits on the ground for a take-off."""
        return None if not spec else cls.from_dict(spec, where)

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any], where: str = 'mission') -> 'LeaderMission':
        require_mapping(where, spec, ('waypoints', 'sines'))
        waypoints = []
        raw_waypoints = spec.get('waypoints')
        if not isinstance(raw_waypoints, list) or not raw_waypoints:
            raise ConfigError(f'{where}.waypoints: expected a non-empty list, got {raw_waypoints!r}')
        for i, item in enumerate(raw_waypoints):
            key = f'{where}.waypoints[{i}]'
            require_mapping(key, item, ('time', 'position', 'yaw'))
            if 'time' not in item or 'position' not in item:
                raise ConfigError(f'{key}: needs time and position')
            waypoints.append(Waypoint(require_non_negative(f'{key}.time', item['time']),
                                      require_vector(f'{key}.position', item['position'], 3),
                                      require_finite(f'{key}.yaw', item.get('yaw', 0.0))))
        sines = []
        for i, item in enumerate(spec.get('sines') or []):
            key = f'{where}.sines[{i}]'
            require_mapping(key, item, ('axis', 'amplitude', 'omega', 'start'))
            if item.get('axis') not in AXES:
                raise ConfigError(f'{key}.axis: expected one of {list(AXES)}, got {item.get("axis")!r}')
            sines.append(SineTerm(item['axis'], require_finite(f'{key}.amplitude', item.get('amplitude', 0.0)),
                                  require_finite(f'{key}.omega', item.get('omega', 0.0)),
                                  require_non_negative(f'{key}.start', item.get('start', 0.0))))
        return cls(waypoints, sines)
