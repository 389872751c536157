"""Bounded perturbation profiles nu(t) of Eqs. 46, 68 and 69.

Each term is ``offset + amplitude * sin(2 pi t / period)`` switched on at ``start``;
terms add up per axis, so profiles compose (e.g. a constant plus two sines).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from fleet_common.jit import kernel
from fleet_common.validation import ConfigError, dataclass_from, require_finite, require_non_negative, require_positive

AXES = ('x', 'y', 'z', 'phi', 'theta', 'psi')
TERM_COLUMNS = ('axis', 'offset', 'amplitude', 'period', 'start')  # a row of a term table


@kernel
def perturbation_term_value(t: float, offset: float, amplitude: float, period: float, start: float) -> float:
    """nu(t) = offset + amplitude sin(2 pi t / period) for t >= start, else 0 (Eq. 46)."""
    if t < start:
        return 0.0
    return offset + amplitude * math.sin(2.0 * math.pi * t / period)


@kernel
def perturbation_kernel(terms: np.ndarray, t: float, out: np.ndarray) -> None:
    """``out`` (6,) = the sum of a term table's terms at ``t``; rows with axis < 0 are padding."""
    for i in range(6):
        out[i] = 0.0
    for row in range(terms.shape[0]):
        axis = int(terms[row, 0])
        if axis >= 0:
            out[axis] += perturbation_term_value(t, terms[row, 1], terms[row, 2], terms[row, 3], terms[row, 4])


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
        return perturbation_term_value(float(t), self.offset, self.amplitude, self.period, self.start)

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
        nu = np.empty(6)
        perturbation_kernel(self.table(), float(t), nu)
        return nu

    def table(self) -> np.ndarray:
        """The terms as rows of ``TERM_COLUMNS``, for the compiled kernels."""
        rows = [(AXES.index(axis), term.offset, term.amplitude, term.period, term.start)
                for axis, terms in self.terms.items() for term in terms]
        return np.array(rows, dtype=float).reshape(-1, len(TERM_COLUMNS))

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
        for axis, value in spec.items():
            if axis not in AXES:
                raise ConfigError(f'{where}.{axis}: unknown axis, expected one of {list(AXES)}')
            items = value if isinstance(value, list) else [value]
            built = []
            for i, item in enumerate(items):
                key = f'{where}.{axis}' + (f'[{i}]' if isinstance(value, list) else '')
                built.append(dataclass_from(PerturbationTerm, key, item))
            terms[axis] = tuple(built)
        return cls(terms)

    def to_dict(self) -> dict[str, list[dict[str, float]]]:
        return {axis: [term.__dict__.copy() for term in terms] for axis, terms in self.terms.items()}


def perturbation_tables(profiles: Sequence[Perturbation]) -> np.ndarray:
    """(B, T, 5) term tables of several profiles, padded with axis -1 rows."""
    tables = [profile.table() for profile in profiles]
    size = max([1] + [table.shape[0] for table in tables])
    out = np.zeros((len(tables), size, len(TERM_COLUMNS)))
    out[:, :, 0] = -1.0
    for i, table in enumerate(tables):
        out[i, :table.shape[0]] = table
    return out
