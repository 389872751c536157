"""One planner step for the whole fleet: the leader's mission and the followers' field.

Used unchanged by the planner node and by the offline simulator.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from fleet_common.validation import ConfigError

from .mission import LeaderMission
from .potential_field import FormationParams, FormationPlanner, formation_with


class FleetPlanner:
    def __init__(self, mission: LeaderMission, leader: str, followers: Sequence[str],
                 formation: FormationParams | None, period: float) -> None:
        self.mission = mission
        self.leader = leader
        self.followers = tuple(followers)
        self.formation = (FormationPlanner(formation, len(self.followers), period)
                          if self.followers and formation is not None else None)
        self.last = {}

    def resume(self, references: Mapping[str, np.ndarray]) -> None:
        """A restarted planner takes up from the references last published (by vehicle)."""
        if self.formation is not None and all(name in references for name in self.followers):
            self.formation.resume(np.array([references[name] for name in self.followers]))

    def set_formation_parameter(self, name: str, value: float) -> float:
        """``formation.NAME`` becomes ``value`` from the next update on (R and d keep Eq. 47);
        returns the old value. ConfigError (nothing changed) for a bad name or value."""
        if self.formation is None:
            raise ConfigError(f'formation.{name}: this fleet has no followers, so no formation')
        key = name.split('.', 1)[1] if name.startswith('formation.') else name
        params = self.formation.params
        self.formation.params = formation_with(params, len(self.followers), key, value)
        return float(getattr(params, key))

    def update(self, t: float, poses: Mapping[str, np.ndarray],
               valid: Mapping[str, bool] | None = None) -> dict[str, np.ndarray]:
        """References (x, y, z, psi) at planner time ``t`` from the poses (x, y, z, psi).

        A follower marked invalid (stale or bad odometry) keeps its last reference and is
        not counted as a neighbour. If the leader's pose is invalid every follower holds
        its last reference: the formation has nothing trustworthy to form around.
        """
        valid = dict(valid or {})
        references = {self.leader: self.mission.reference(t)}
        if self.formation is not None:
            leader_ok = valid.get(self.leader, True)
            if not leader_ok and self.last:
                references.update({name: self.last[name] for name in self.followers})
            else:
                follower_poses = np.array([poses[name] for name in self.followers])
                mask = np.array([valid.get(name, True) for name in self.followers])
                result = self.formation.update(follower_poses, np.asarray(poses[self.leader]), mask)
                references.update({name: result[i] for i, name in enumerate(self.followers)})
        self.last = references
        return references
