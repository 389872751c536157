"""Bounded perturbation profiles nu(t) of Eqs. 46, 68 and 69.

Each term is ``offset + amplitude * sin(2 pi t / period)`` switched on at ``start``;
terms add up per axis, so profiles compose (e.g. a constant plus two sines).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .validation import ConfigError, require_finite, require_non_negative, require_positive

AXES = ('x', 'y', 'z', 'phi', 'theta', 'psi')


@dataclass(frozen=True)
class PerturbationTerm:
    """nu(t) = offset + amplitude sin(2 pi t / period) for t >= start, else 0 (Eq. 46)."""

    offset: float = 0.0
    amplitude: float = 0.0
    period: float = 1.0
    start: float = 0.0

    def __post_init__(self) -> None:
        require_finite('offset', self.offset)
        require_finite('amplitude', self.amplitude)
        require_positive('period', self.period)
        require_non_negative('start', self.start)

    def __call__(self, t: float) -> float:
        if t < self.start:
            return 0.0
        return self.offset + self.amplitude * math.sin(2.0 * math.pi * t / self.period)

    @property
    def bound(self) -> float:
        """|nu| <= bound (the kappa of Eq. 13)."""
        return abs(self.offset) + abs(self.amplitude)


@dataclass(frozen=True)
class Perturbation:
    """Per-axis sums of :class:`PerturbationTerm`; ``profile(t)`` gives the 6-vector nu."""

    terms: Mapping[str, tuple[PerturbationTerm, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for axis in self.terms:
            if axis not in AXES:
                raise ConfigError(f'perturbation: unknown axis {axis!r}, expected one of {AXES}')

    def __call__(self, t: float) -> np.ndarray:
        nu = np.zeros(6)
        for axis, terms in self.terms.items():
            nu[AXES.index(axis)] = sum(term(t) for term in terms)
        return nu

    def bounds(self) -> np.ndarray:
        return np.array([sum(term.bound for term in self.terms.get(axis, ())) for axis in AXES])

    def is_zero(self) -> bool:
        return not any(self.terms.values())

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any] | None, where: str = 'perturbation') -> 'Perturbation':
        """Build from ``{axis: term | [term, ...]}`` where a term is a mapping of the fields."""
        if not spec:
            return cls()
        if not isinstance(spec, Mapping):
            raise ConfigError(f'{where}: expected a mapping of axis -> term, got {spec!r}')
        terms: dict[str, tuple[PerturbationTerm, ...]] = {}
        allowed = {'offset', 'amplitude', 'period', 'start'}
        for axis, value in spec.items():
            if axis not in AXES:
                raise ConfigError(f'{where}.{axis}: unknown axis, expected one of {list(AXES)}')
            items = value if isinstance(value, list) else [value]
            built = []
            for i, item in enumerate(items):
                key = f'{where}.{axis}' + (f'[{i}]' if isinstance(value, list) else '')
                if not isinstance(item, Mapping):
                    raise ConfigError(f'{key}: expected a mapping, got {item!r}')
                unknown = set(item) - allowed
                if unknown:
                    raise ConfigError(f'{key}: unknown key(s) {sorted(unknown)}, allowed {sorted(allowed)}')
                try:
                    built.append(PerturbationTerm(**item))
                except ConfigError as error:
                    raise ConfigError(f'{key}.{error}') from None
            terms[axis] = tuple(built)
        return cls(terms)

    def to_dict(self) -> dict[str, list[dict[str, float]]]:
        return {axis: [term.__dict__.copy() for term in terms] for axis, terms in self.terms.items()}
