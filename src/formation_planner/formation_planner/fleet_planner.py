"""One planner step for the whole fleet: the commands due, the leader's reference and the
followers' field.

Used unchanged by the planner node and by the offline simulator.
"""
from __future__ import annotations

import copy
from typing import Mapping, Sequence

import numpy as np

from fleet_common.validation import ConfigError

from .commands import LIVE_SOURCES, PHASE_WORDS, PLAN_SOURCES, Command, CommandedFleet, FlightVolume, commands_from_mission
from .mission import LeaderMission
from .potential_field import FormationParams, FormationPlanner, formation_with


class FleetPlanner:
    def __init__(self, mission: LeaderMission | None, leader: str, followers: Sequence[str],
                 formation: FormationParams | None, period: float, commands: Sequence[Command] = (),
                 volume: FlightVolume | None = None) -> None:
        self.leader = leader
        self.followers = tuple(followers)
        self.formation = (FormationPlanner(formation, len(self.followers), period)
                          if self.followers and formation is not None else None)
        self.formed = len(self.followers)  # the n of Eq. 47 the formation's d is for
        sines = mission.sine_table if mission is not None else np.zeros((0, 4))
        self.fleet = CommandedFleet(leader, self.followers, volume or FlightVolume(), sines)
        # the mission's, then the scheduled ones (a replay's), each at its time; live ones queue
        self.scheduled = sorted([*commands_from_mission(mission), *commands], key=lambda c: c.time)
        self.live: list[Command] = []
        self.refused: list[tuple[Command, str]] = []
        self.last: dict[str, np.ndarray] = {}
        self.time = 0.0  # the last update's planner time
        self.caught_up = 0  # applied commands a restarted planner's predecessor applied
        self.resumed_points = False
        self.held: dict[str, np.ndarray] = {}  # each vehicle's pose when first seen: where it stands
        self.plan_ended: tuple[float, str, int] | None = None  # (time, source, commands dropped)

    def resume(self, references: Mapping[str, np.ndarray], held: Mapping[str, np.ndarray] | None = None) -> None:
        """A restarted planner takes up from the references last published (by vehicle);
        ``held``: where each vehicle stood at t = 0, the start of the commands' history."""
        self.held.update({name: np.asarray(pose, dtype=float) for name, pose in (held or {}).items()})
        if self.formation is not None and all(name in references for name in self.followers):
            self.formation.resume(np.array([references[name] for name in self.followers]))
            self.resumed_points = True
        self.last = {name: np.asarray(value, dtype=float) for name, value in references.items()}

    def catch_up(self, t: float, tick: int) -> None:
        """A restarted planner at planner time ``t``: the scheduled commands up to it (the
        scenario's and those its predecessor took live), each at its own time as its
        predecessor applied them (counted in ``caught_up``, not logged again); resumed
        reference points stay where they were."""
        history = {**self.last, **({self.leader: self.held[self.leader]} if self.leader in self.held else {})}
        while self.scheduled and self.scheduled[0].time <= t + 1e-9:
            command = self.scheduled.pop(0)
            self.fleet.settle(command.time)
            self._apply(command, command.time, tick, history)
        self.caught_up = len(self.fleet.applied)
        if self.resumed_points:
            self.fleet.rejoining.clear()

    def set_formation_parameter(self, name: str, value: float) -> float:
        """``formation.NAME`` becomes ``value`` from the next update on (R and d keep Eq. 47);
        returns the old value. ConfigError (nothing changed) for a bad name or value."""
        if self.formation is None:
            raise ConfigError(f'formation.{name}: this fleet has no followers, so no formation')
        key = name.split('.', 1)[1] if name.startswith('formation.') else name
        params = self.formation.params
        self.formation.params = formation_with(params, self.formed, key, value)
        return float(getattr(params, key))

    def command(self, *commands: Command) -> None:
        """Live commands, applied at the next update (a planner tick). ConfigError naming
        the field and the value if the fleet, as the commands already waiting leave it,
        refuses one; then none is queued."""
        trial = copy.deepcopy(self.fleet)
        for waiting in [*self.live, *commands]:
            trial.apply(waiting, self.time, 0, self.last)
        self.live.extend(commands)

    def members(self) -> list[str]:
        """The follower set: the followers in the formation while the fleet flies; every
        follower otherwise (a take-off lifts them all)."""
        if self.fleet.phase != 'flying':
            return list(self.followers)
        return [name for name in self.followers if self.fleet.flying(name)]

    def set_members(self, names: Sequence[str]) -> None:
        """The follower set becomes ``names`` at the next update: each follower left out
        lands, each one added takes off into the formation. ConfigError naming the value
        (nothing queued) for a name that is no follower or while the fleet is not flying."""
        wanted = list(names)
        unknown = [name for name in wanted if name not in self.followers]
        if unknown or len(set(wanted)) != len(wanted):
            raise ConfigError(f'formation.followers: {wanted!r} must name each of {list(self.followers)} at most '
                              f'once' + (f'; {unknown!r} are not followers' if unknown else ''))
        if self.fleet.phase != 'flying' and set(wanted) != set(self.followers):
            raise ConfigError(f'formation.followers: the fleet is {PHASE_WORDS[self.fleet.phase]}; the follower set '
                              f'changes in flight only')
        height = float(self.fleet.commanded(self.time, self.last)[2])
        current = self.members()
        self.command(*[Command('land', vehicle=name, source='parameter') for name in current if name not in wanted],
                     *[Command('takeoff', vehicle=name, height=max(height, 0.1), source='parameter')
                       for name in wanted if name not in current])

    def formation_error(self, poses: Mapping[str, np.ndarray]) -> float:
        """The worst |r - R| and neighbour |r_ij - d| of the flying followers (0 with none)."""
        flying = [name for name in self.followers if self.fleet.flying(name)]
        if self.formation is None or not flying:
            return 0.0
        leader = np.asarray(poses[self.leader], dtype=float)[:3]
        params = self.formation.params
        worst = max(abs(float(np.linalg.norm(np.asarray(poses[n], dtype=float)[:3] - leader)) - params.radius)
                    for n in flying)
        for i, a in enumerate(flying):
            for b in flying[i + 1:]:
                r = float(np.linalg.norm(np.asarray(poses[a], dtype=float)[:3] - np.asarray(poses[b], dtype=float)[:3]))
                if r < params.spacing * 1.5:  # neighbours: the polygon's sides, not its diagonals
                    worst = max(worst, abs(r - params.spacing))
        return worst

    def _apply_due(self, t: float, tick: int) -> None:
        due = 0
        while due < len(self.scheduled) and self.scheduled[due].time <= t + 1e-9:
            due += 1
        commands, self.scheduled = self.scheduled[:due], self.scheduled[due:]
        commands += self.live
        self.live = []
        for command in commands:
            self._apply(command, t, tick, self.last)

    def _apply(self, command: Command, t: float, tick: int, references: Mapping[str, np.ndarray]) -> None:
        """Apply ``command``; a refusal at its tick (it was checked when it came) changes
        nothing. A live command to the fleet (service, action, /goal_pose) takes it over
        from the scenario: the mission's and the scenario's scheduled commands still to
        come are dropped (its next waypoint would undo the goal, and a step back against
        the motion a goal started can flip the leader)."""
        try:
            self.fleet.apply(command, t, tick, references)
        except ConfigError as error:
            self.refused.append((command, str(error)))
            return
        if command.source in LIVE_SOURCES and not command.vehicle:
            plan = [c for c in self.scheduled if c.source in PLAN_SOURCES]
            if plan:
                self.scheduled = [c for c in self.scheduled if c.source not in PLAN_SOURCES]
                self.plan_ended = (t, command.source, len(plan))

    def update(self, t: float, poses: Mapping[str, np.ndarray],
               valid: Mapping[str, bool] | None = None, tick: int = 0) -> dict[str, np.ndarray]:
        """References (x, y, z, psi) at planner time ``t`` from the poses (x, y, z, psi).

        A follower marked invalid (stale or bad odometry) keeps its last reference and is
        not counted as a neighbour. If the leader's pose is invalid every follower holds
        its last reference: the formation has nothing trustworthy to form around.
        """
        valid = dict(valid or {})
        for name in (self.leader, *self.followers):
            if name not in self.held and valid.get(name, True):
                self.held[name] = np.asarray(poses[name], dtype=float).copy()
                self.last.setdefault(name, self.held[name])
        self.time = t
        self._apply_due(t, tick)
        self.fleet.settle(t)
        references = {self.leader: self.fleet.leader_reference(t, self.held.get(self.leader, np.zeros(4)))}
        if self.formation is not None:
            references.update(self._follower_references(t, poses, valid))
        self.last = references
        return references

    def _follower_references(self, t: float, poses: Mapping[str, np.ndarray],
                             valid: Mapping[str, bool]) -> dict[str, np.ndarray]:
        fleet = self.fleet
        for name in fleet.rejoining:  # a follower taking off starts its point where it is
            self.formation.initialised[self.followers.index(name)] = False
        fleet.rejoining.clear()
        in_formation = [fleet.flying(name) for name in self.followers]
        flying = sum(in_formation)
        if flying and flying != self.formed:  # the polygon of the followers in it: R stays, d by Eq. 47
            self.formation.params = formation_with(self.formation.params, flying, 'radius', self.formation.params.radius)
            self.formed = flying
        references = {}
        if any(in_formation):
            if not valid.get(self.leader, True) and self.last:
                return {name: self.last[name] for name in self.followers}
            follower_poses = np.array([poses[name] for name in self.followers])
            mask = np.array([valid.get(name, True) and flying for name, flying in zip(self.followers, in_formation)])
            result = self.formation.update(follower_poses, np.asarray(poses[self.leader]), mask)
            references = {name: result[i] for i, name in enumerate(self.followers) if in_formation[i]}
        for name in self.followers:
            if name not in references:
                segment = fleet.follower_segment.get(name)
                references[name] = segment.at(t) if segment is not None else self.held.get(name, np.zeros(4))
        return references
