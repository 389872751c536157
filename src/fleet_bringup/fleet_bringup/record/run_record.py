"""A run's time series per vehicle, the common input of metrics, figures and reports.

The offline simulator fills it directly; the orchestrator fills it from the messages
it receives, and ``fleet report`` from a bag. Samples are on the lockstep tick grid.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsmc_controller.law import CONTROLLER_STATE_FIELDS


@dataclass
class VehicleRecord:
    name: str
    role: str
    time: np.ndarray  # (n,) s
    state: np.ndarray  # (n, 12) as measured (after the odometry round trip)
    command: np.ndarray  # (n, 4) saturated u
    reference: np.ndarray  # (n, 4) raw reference in force at each tick
    controller_state: np.ndarray  # (n, len(CONTROLLER_STATE_FIELDS))

    def diag(self, name: str) -> np.ndarray:
        return self.controller_state[:, CONTROLLER_STATE_FIELDS.index(name)]

    @classmethod
    def empty(cls, name: str, role: str, samples: int) -> 'VehicleRecord':
        return cls(name, role, np.full(samples, np.nan), np.full((samples, 12), np.nan),
                   np.full((samples, 4), np.nan), np.full((samples, 4), np.nan),
                   np.full((samples, len(CONTROLLER_STATE_FIELDS)), np.nan))


@dataclass
class RunRecord:
    scenario: str
    sample_time: float
    vehicles: dict[str, VehicleRecord]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def leader(self) -> VehicleRecord:
        return next(v for v in self.vehicles.values() if v.role == 'leader')

    @property
    def followers(self) -> list[VehicleRecord]:
        return [v for v in self.vehicles.values() if v.role == 'follower']

    def save(self, path: Path) -> None:
        arrays: dict[str, np.ndarray] = {}
        for name, vehicle in self.vehicles.items():
            for key in ('time', 'state', 'command', 'reference', 'controller_state'):
                arrays[f'{name}/{key}'] = getattr(vehicle, key)
        header = {'scenario': self.scenario, 'sample_time': self.sample_time, 'meta': self.meta,
                  'vehicles': [[v.name, v.role] for v in self.vehicles.values()]}
        np.savez_compressed(path, header=np.array(json.dumps(header)), **arrays)

    @classmethod
    def load(cls, path: Path) -> 'RunRecord':
        with np.load(path) as data:
            header = json.loads(str(data['header']))
            vehicles = {}
            for name, role in header['vehicles']:
                vehicles[name] = VehicleRecord(name, role, *(data[f'{name}/{key}'] for key in
                                                             ('time', 'state', 'command', 'reference',
                                                              'controller_state')))
        return cls(header['scenario'], header['sample_time'], vehicles, header.get('meta', {}))
