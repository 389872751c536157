"""Commanding the fleet: take off, go to, land, each applied at a planner tick.

A scenario's mission and a live request (a service, the ``/fleet/go_to`` action,
``/goal_pose``) become the same :class:`Command` and are applied by the same code,
:class:`CommandedFleet`, at a planner tick, so a run's commands, replayed at their
ticks, give the same trajectories. The mission's first waypoint is a take-off (a step to
its height) followed by a go-to; each later waypoint is a go-to with no duration (a
step, as the paper's leader moves). Not in the paper: its leader follows a fixed
sequence of waypoints.

Phases: ``ground`` (before the first take-off: every vehicle holds where it stands),
``flying`` (the leader follows its segment, the followers the formation), ``landing``
(every vehicle descends below where its reference was, out of the formation) and
``landed``. A follower can also land or take off alone. Pure Python: the planner node
and the offline simulator share it.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from fleet_common.parameter_changes import logged_entries
from fleet_common.validation import ConfigError, require_mapping, require_vector

from .mission import LeaderMission, mission_references

KINDS = ('takeoff', 'land', 'go_to')
SOURCES = ('mission', 'schedule', 'service', 'action', 'goal_pose', 'parameter')
PLAN_SOURCES = ('mission', 'schedule')  # the scenario's own commands
LIVE_SOURCES = ('service', 'action', 'goal_pose')  # a live one to the fleet ends them
LAND_SPEED = 0.5  # m/s: a land with no duration descends at this speed
# m/s: a live go-to with neither duration nor speed moves at this speed (two step goals
# in opposite directions 0.32 s apart flipped the leader); a waypoint stays a step
LIVE_GOAL_SPEED = 1.0
ARRIVED = 0.05  # m: the leader is at its goal within the formation's band
COMMAND_LOG_PREFIX = 'fleet-command '
PHASE_WORDS = {'ground': 'on the ground', 'flying': 'flying', 'landing': 'landing', 'landed': 'landed'}
COMMAND_KIND = 'command'  # the /diagnostics entry of an applied command: <node>: command, value entry (JSON)


@dataclass(frozen=True)
class FlightVolume:
    """The box every goal must lie in (a scenario's ``flight_volume``: low, high corners)."""

    low: tuple[float, float, float] = (-50.0, -50.0, 0.0)
    high: tuple[float, float, float] = (50.0, 50.0, 20.0)

    def __post_init__(self) -> None:
        if any(not lo < hi for lo, hi in zip(self.low, self.high)):
            raise ConfigError(f'flight_volume: low {list(self.low)} must be below high {list(self.high)} on each axis')

    def check(self, where: str, position: Sequence[float]) -> None:
        for axis, value, lo, hi in zip('xyz', position, self.low, self.high):
            if not lo <= value <= hi:
                raise ConfigError(f'{where}.{axis}: {value!r} is outside the flight volume [{lo}, {hi}]')

    @classmethod
    def from_dict(cls, spec: Any) -> 'FlightVolume':
        if spec is None:
            return cls()
        require_mapping('flight_volume', spec, ('low', 'high'))
        return cls(require_vector('flight_volume.low', spec.get('low', cls.low), 3),
                   require_vector('flight_volume.high', spec.get('high', cls.high), 3))


def _finite(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f'{where}: expected a finite number, got {value!r}')
    return float(value)


@dataclass(frozen=True)
class Command:
    """One request. ``time``: the planner time it takes effect at (a scheduled command:
    the first planner tick at or after it; a live one: the tick it was applied at)."""

    kind: str
    time: float = 0.0
    vehicle: str = ''
    height: float = 0.0
    position: tuple[float, float, float] | None = None
    yaw: float = 0.0
    duration: float = 0.0
    speed: float = 0.0
    source: str = 'schedule'

    def __post_init__(self) -> None:
        where = f'command {self.kind}'
        if self.kind not in KINDS:
            raise ConfigError(f'command.kind: expected one of {list(KINDS)}, got {self.kind!r}')
        if self.source not in SOURCES:
            raise ConfigError(f'{where}.source: expected one of {list(SOURCES)}, got {self.source!r}')
        for name in ('time', 'height', 'yaw', 'duration', 'speed'):
            object.__setattr__(self, name, _finite(f'{where}.{name}', getattr(self, name)))
        for name in ('time', 'duration', 'speed'):
            if getattr(self, name) < 0.0:
                raise ConfigError(f'{where}.{name}: must be >= 0, got {getattr(self, name)!r}')
        if self.kind == 'takeoff' and self.height <= 0.0 and self.source != 'mission':  # a mission may start low
            raise ConfigError(f'{where}.height: must be > 0 m, got {self.height!r}')
        if self.kind == 'go_to':
            if self.position is None:
                raise ConfigError(f'{where}.position: a go-to needs a position')
            object.__setattr__(self, 'position', tuple(_finite(f'{where}.position.{axis}', value)
                                                       for axis, value in zip('xyz', self.position)))
            if len(self.position) != 3:
                raise ConfigError(f'{where}.position: expected x, y, z, got {self.position!r}')

    def request(self) -> dict[str, Any]:
        """What was asked, as metrics.json's ``commands`` and the replay hold it."""
        return {k: v for k, v in asdict(self).items() if k not in ('time', 'source') and v not in (None, '')}

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any], where: str = 'commands') -> 'Command':
        require_mapping(where, spec, ('kind', 'time', 'vehicle', 'height', 'position', 'yaw', 'duration', 'speed',
                                      'source', 'tick'))
        values = {k: v for k, v in spec.items() if k != 'tick'}
        if values.get('position') is not None:
            values['position'] = tuple(values['position'])
        return cls(**values)


def commands_from_mission(mission: LeaderMission | None) -> list[Command]:
    """The scenario's waypoints as commands: a take-off to the first one's height, then a
    step to each waypoint at its time."""
    if mission is None:
        return []
    first = mission.waypoints[0]
    found = [Command('takeoff', 0.0, height=first.position[2], source='mission')]
    found += [Command('go_to', w.time, position=w.position, yaw=w.yaw, source='mission') for w in mission.waypoints]
    return found


def commands_from_spec(spec: Any, where: str = 'commands') -> list[Command]:
    """A scenario's ``commands`` (a run's recorded commands, to replay), in time order."""
    if spec is None:
        return []
    if not isinstance(spec, list):
        raise ConfigError(f'{where}: expected a list of commands, got {spec!r}')
    return sorted((Command.from_dict(item, f'{where}[{i}]') for i, item in enumerate(spec)), key=lambda c: c.time)


@dataclass
class Segment:
    """A reference moving from ``start`` to ``goal`` (x, y, z, yaw) over ``duration`` from ``t0``."""

    t0: float
    start: np.ndarray
    goal: np.ndarray
    duration: float = 0.0

    def at(self, t: float) -> np.ndarray:
        if self.done(t):
            return self.goal.copy()  # exactly the goal, as a waypoint's step gives
        fraction = max(0.0, (t - self.t0) / self.duration)
        return self.start + (self.goal - self.start) * fraction

    def done(self, t: float) -> bool:
        return self.duration <= 0.0 or t >= self.t0 + self.duration - 1e-9  # planner times are rounded


@dataclass
class CommandedFleet:
    """The leader's reference and each follower's phase, as the commands applied so far
    leave them. ``update`` is called once per planner tick."""

    leader: str
    followers: tuple[str, ...]
    volume: FlightVolume = field(default_factory=FlightVolume)
    sines: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    phase: str = 'ground'
    segment: Segment | None = None
    follower_phase: dict[str, str] = field(default_factory=dict)
    follower_segment: dict[str, Segment] = field(default_factory=dict)
    rejoining: set[str] = field(default_factory=set)
    applied: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.follower_phase = {f: 'ground' for f in self.followers}

    def leader_reference(self, t: float, hold: np.ndarray) -> np.ndarray:
        """The segment's value at ``t`` plus the mission's sines (the mission's own kernel)."""
        value = self.segment.at(t) if self.segment is not None else np.asarray(hold, dtype=float)
        out = np.empty((1, 4))
        mission_references(np.array([[0.0, *value]]), self.sines, np.array([float(t)]), out)
        return out[0]

    def commanded(self, t: float, references: Mapping[str, np.ndarray]) -> np.ndarray:
        """Where the leader's commands have it at ``t`` (sines aside): a new segment starts there.
        A restarted planner catching up on the mission has no reference in force yet; the
        mission's steps do not depend on where they start."""
        if self.segment is not None:
            return self.segment.at(t)
        return np.asarray(references.get(self.leader, np.zeros(4)), dtype=float)

    def flying(self, follower: str) -> bool:
        return self.follower_phase[follower] == 'flying'

    def apply(self, command: Command, t: float, tick: int, references: Mapping[str, np.ndarray]) -> None:
        """Apply ``command`` at planner time ``t``, from the ``references`` in force (the
        last published, by vehicle); ConfigError naming the field and the value if it is
        refused, and then nothing changes."""
        vehicle = command.vehicle or self.leader
        if vehicle != self.leader and vehicle not in self.followers:
            raise ConfigError(f'{command.kind}.vehicle: {command.vehicle!r} is not a vehicle of this fleet '
                              f'({[self.leader, *self.followers]})')
        if command.kind == 'go_to':
            self._go_to(command, t, references)
        elif vehicle == self.leader:
            self._fleet_takeoff(command, t, references) if command.kind == 'takeoff' else self._fleet_land(command, t,
                                                                                                           references)
        else:
            self._follower(command, vehicle, t, references)
        self.applied.append({'tick': tick, 'time': t, 'source': command.source, 'request': command.request()})

    def _go_to(self, command: Command, t: float, references: Mapping[str, np.ndarray]) -> None:
        if self.phase != 'flying':
            raise ConfigError(f'go_to: the fleet is {PHASE_WORDS[self.phase]}; take off first' if self.phase in ('ground', 'landed')
                              else f'go_to: the fleet is {PHASE_WORDS[self.phase]}; wait until it has landed, then take off')
        self.volume.check('go_to.position', command.position)
        start = self.commanded(t, references)
        goal = np.array([*command.position, command.yaw])
        duration, speed = command.duration, command.speed
        if duration == 0.0 and speed == 0.0 and command.source in LIVE_SOURCES:
            speed = LIVE_GOAL_SPEED
        if duration == 0.0 and speed > 0.0:
            duration = float(np.linalg.norm(goal[:3] - start[:3])) / speed
        self.segment = Segment(t, start, goal, duration)

    def _fleet_takeoff(self, command: Command, t: float, references: Mapping[str, np.ndarray]) -> None:
        if self.phase not in ('ground', 'landed'):
            raise ConfigError(f'takeoff: the fleet is {PHASE_WORDS[self.phase]}; it takes off from the ground only')
        start = self.commanded(t, references)
        goal = np.array([start[0], start[1], command.height, start[3]])
        self.volume.check('takeoff.height', goal[:3])
        self.segment = Segment(t, start, goal, command.duration)
        self.phase = 'flying'
        for follower in self.followers:  # each joins the formation from where it stands
            self.follower_phase[follower] = 'flying'
            self.rejoining.add(follower)

    def _fleet_land(self, command: Command, t: float, references: Mapping[str, np.ndarray]) -> None:
        if self.phase != 'flying':
            raise ConfigError(f'land: the fleet is {PHASE_WORDS[self.phase]}; it lands from flight only')
        self.segment = self._descent(t, self.commanded(t, references), command.duration)
        self.phase = 'landing'
        for follower in self.followers:
            if self.follower_phase[follower] == 'flying':
                self.follower_segment[follower] = self._descent(t, references[follower], command.duration)
                self.follower_phase[follower] = 'landing'

    def _follower(self, command: Command, follower: str, t: float, references: Mapping[str, np.ndarray]) -> None:
        phase = self.follower_phase[follower]
        if command.kind == 'land':
            if phase != 'flying':
                raise ConfigError(f'land.vehicle: {follower} is {PHASE_WORDS[phase]}; it lands from flight only')
            self.follower_segment[follower] = self._descent(t, references[follower], command.duration)
            self.follower_phase[follower] = 'landing'
        else:
            if self.phase != 'flying':
                raise ConfigError(f'takeoff.vehicle: {follower} joins a flying fleet only; the fleet is {PHASE_WORDS[self.phase]}')
            if phase not in ('ground', 'landed'):
                raise ConfigError(f'takeoff.vehicle: {follower} is {PHASE_WORDS[phase]}; it takes off from the ground only')
            self.follower_phase[follower] = 'flying'
            self.rejoining.add(follower)

    @staticmethod
    def _descent(t: float, reference: np.ndarray, duration: float) -> Segment:
        start = np.asarray(reference, dtype=float)
        goal = np.array([start[0], start[1], 0.0, start[3]])
        return Segment(t, start, goal, duration if duration > 0.0 else max(start[2], 0.0) / LAND_SPEED)

    def settle(self, t: float) -> None:
        """Descents that have reached the ground end their phase."""
        if self.phase == 'landing' and self.segment is not None and self.segment.done(t):
            self.phase = 'landed'
        for follower, segment in self.follower_segment.items():
            if self.follower_phase[follower] == 'landing' and segment.done(t):
                self.follower_phase[follower] = 'landed'

    def goal_distance(self, leader_pose: np.ndarray) -> float | None:
        """The measured leader's distance to its goal, None with no goal."""
        if self.segment is None:
            return None
        return float(np.linalg.norm(np.asarray(leader_pose, dtype=float)[:3] - self.segment.goal[:3]))


def log_line(entry: Mapping[str, Any]) -> str:
    """The planner log's record of an applied command."""
    return COMMAND_LOG_PREFIX + json.dumps(entry)


def commands_from_log(text: str) -> list[dict[str, Any]]:
    """Every applied command a planner log holds, in order."""
    return logged_entries(text, COMMAND_LOG_PREFIX)


def command_from_status(name: str, values: Mapping[str, str]) -> dict[str, Any] | None:
    """The applied command a /diagnostics status announces, None for any other status."""
    if name.rpartition(': ')[2] != COMMAND_KIND or 'entry' not in values:
        return None
    try:
        return json.loads(values['entry'])
    except json.JSONDecodeError:
        return None


def replayable(applied: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """A run's applied live commands as a scenario's ``commands`` (the mission's own
    are left out: the scenario makes them again)."""
    return [{**entry['request'], 'time': entry['time'], 'source': entry['source']}
            for entry in applied if entry['source'] != 'mission']
