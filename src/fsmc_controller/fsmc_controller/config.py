"""Configuration of the controller: the FSMC gains per axis (Table 1 / Table 2), the PD
gains of the position loop and everything else the controller needs besides the vehicle
model, each validated at construction with an error naming the key and the value."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from fleet_common.timing import DEFAULT_SAMPLE_TIME
from fleet_common.validation import ConfigError, dataclass_from, require_mapping

from .fractional import (
    validate_alpha,
)

AXES = ('z', 'phi', 'theta', 'psi')


def _gain_array(name: str, value: Any, positive: bool = True) -> np.ndarray:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    bad = ~np.isfinite(array) | ((array <= 0.0) if positive else (array < 0.0))
    if np.any(bad):
        raise ConfigError(f'{name}: must be {"> 0" if positive else ">= 0"} and finite, '
                          f'got {float(array[bad][0])!r}')
    return array


@dataclass(frozen=True)
class FsmcGains:
    """lambda, rho, k per axis (z, phi, theta, psi), the common order alpha and eps.

    Defaults are the paper's Table 1 (alpha is swept there; 0.5 is our default). Each
    value may be a scalar or an array with one entry per batch member.
    """

    lambda_z: Any = 7.0
    lambda_phi: Any = 1.0
    lambda_theta: Any = 1.0
    lambda_psi: Any = 7.0
    rho_z: Any = 1.0
    rho_phi: Any = 1.0
    rho_theta: Any = 1.0
    rho_psi: Any = 1.0
    k_z: Any = 10.0
    k_phi: Any = 1.5
    k_theta: Any = 1.5
    k_psi: Any = 10.0
    alpha: Any = 0.5
    eps: float = 0.005

    def __post_init__(self) -> None:
        for item in fields(self):
            if item.name == 'alpha':
                validate_alpha(self.alpha)
            else:
                _gain_array(item.name, getattr(self, item.name))

    def per_axis(self, prefix: str) -> np.ndarray:
        """(…, 4) array of ``prefix`` gains for z, phi, theta, psi."""
        return np.stack(np.broadcast_arrays(*(np.asarray(getattr(self, f'{prefix}_{a}'), dtype=float)
                                              for a in AXES)), axis=-1)


@dataclass(frozen=True)
class PdGains:
    """x-y PD loop gains of Eqs. 38-39 (Table 1 defaults)."""

    kp_x: Any = 30.0
    kd_x: Any = 5.0
    kp_y: Any = 30.0
    kd_y: Any = 5.0

    def __post_init__(self) -> None:
        for item in fields(self):
            _gain_array(item.name, getattr(self, item.name), positive=False)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller needs besides the vehicle model.

    ``reference_bandwidth`` (rad/s) of the critically damped reference low-pass filters
    for (x, y, z, psi); ``attitude_filter_bandwidth`` of the theta_d / phi_d
    differentiator; ``max_tilt`` bounds theta_d and phi_d (rad).
    """

    sample_time: float = DEFAULT_SAMPLE_TIME
    fsmc: FsmcGains = field(default_factory=FsmcGains)
    pd: PdGains = field(default_factory=PdGains)
    reference_bandwidth: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0)
    reference_damping: float = 1.0
    attitude_filter_bandwidth: float = 50.0
    attitude_filter_damping: float = 1.0
    max_tilt: float = 0.6
    fractional_method: str = 'oustaloup'
    oustaloup_order: int = 5
    oustaloup_band: tuple[float, float] = (1e-3, 1e3)
    gl_memory: int | None = 2000

    def __post_init__(self) -> None:
        if not (isinstance(self.sample_time, (int, float)) and 0.0 < self.sample_time <= 0.1):
            raise ConfigError(f'sample_time: must be in (0, 0.1] s, got {self.sample_time!r}')
        if len(tuple(self.reference_bandwidth)) != 4:
            raise ConfigError(f'reference_bandwidth: expected 4 values (x, y, z, psi), '
                              f'got {self.reference_bandwidth!r}')
        for i, value in enumerate(self.reference_bandwidth):
            _gain_array(f'reference_bandwidth[{i}]', value)
        for name in ('reference_damping', 'attitude_filter_bandwidth', 'attitude_filter_damping'):
            _gain_array(name, getattr(self, name))
        if not 0.0 < self.max_tilt < 1.5:
            raise ConfigError(f'max_tilt: must be in (0, 1.5) rad, got {self.max_tilt!r}')
        if self.fractional_method not in ('oustaloup', 'grunwald_letnikov'):
            raise ConfigError(f"fractional_method: expected 'oustaloup' or 'grunwald_letnikov', "
                              f'got {self.fractional_method!r}')

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any] | None, where: str = 'controller') -> 'ControllerConfig':
        """Build from a scenario/params mapping; unknown keys are refused by name."""
        spec = dict(require_mapping(where, spec or {}, (item.name for item in fields(cls))))
        if 'fsmc' in spec:
            spec['fsmc'] = dataclass_from(FsmcGains, f'{where}.fsmc', spec['fsmc'])
        if 'pd' in spec:
            spec['pd'] = dataclass_from(PdGains, f'{where}.pd', spec['pd'])
        return dataclass_from(cls, where, spec)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, (FsmcGains, PdGains)):
                value = {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
            elif isinstance(value, tuple):
                value = [float(v) for v in value]
            out[item.name] = value
        return out

    def with_gains(self, **overrides: Any) -> 'ControllerConfig':
        """Copy with FSMC/PD gains replaced by name (``lambda_z=...``, ``kp_x=...``)."""
        fsmc_names = {f.name for f in fields(FsmcGains)}
        fsmc = {k: v for k, v in overrides.items() if k in fsmc_names}
        pd = {k: v for k, v in overrides.items() if k not in fsmc_names}
        unknown = set(pd) - {f.name for f in fields(PdGains)}
        if unknown:
            raise ConfigError(f'gains: unknown gene(s) {sorted(unknown)}')
        return replace(self, fsmc=replace(self.fsmc, **fsmc), pd=replace(self.pd, **pd))

    def parameter_value(self, name: str) -> float:
        """The current value of a live parameter (``fsmc.k_z``)."""
        section, key = name.split('.')
        return float(np.asarray(getattr(getattr(self, section), key)))

    def with_parameter(self, name: str, value: float) -> 'ControllerConfig':
        """Copy with one live parameter (``fsmc.k_z``, ``pd.kp_x``: ``LIVE_PARAMETERS``)
        changed; ConfigError naming it, the value and what is allowed if it is refused."""
        if name not in LIVE_PARAMETERS:
            raise ConfigError(f'{name}: not a parameter that can change in flight '
                              f'(those are {", ".join(LIVE_PARAMETERS)})')
        section, key = name.split('.')
        try:
            return self.with_gains(**{key: float(value)})
        except ConfigError as error:
            raise ConfigError(f'{name} = {value!r} refused: {error} (allowed: {PARAMETER_RANGES[name][2]})') from None


# what a controller's gains mean, their unit and range: (low, high, as text); the
# parameter descriptors and the refusals of a bad value both read them
PARAMETER_RANGES: dict[str, tuple[float, float, str]] = {
    **{f'fsmc.{p}_{a}': (0.0, math.inf, '> 0') for p in ('lambda', 'rho', 'k') for a in AXES},
    'fsmc.alpha': (0.0, 1.0, '0 < alpha < 1'), 'fsmc.eps': (0.0, math.inf, '> 0'),
    **{f'pd.{g}_{a}': (0.0, math.inf, '>= 0') for g in ('kp', 'kd') for a in ('x', 'y')},
}
PARAMETER_DESCRIPTIONS: dict[str, str] = {
    **{f'fsmc.lambda_{a}': f'FSMC gain lambda of the fractional term of s_{a} (Eqs. 16, 40) [1]' for a in AXES},
    **{f'fsmc.rho_{a}': f'FSMC gain rho of the error term of s_{a} (Eqs. 16, 40) [1]' for a in AXES},
    **{f'fsmc.k_{a}': f'FSMC switching gain k_{a} (Eqs. 32-33, 42-44) [1/s^2]' for a in AXES},
    'fsmc.alpha': 'fractional order alpha of D^alpha (Eq. 2) [1]; a change rebuilds the operator '
                  '(Grunwald-Letnikov keeps its history, Oustaloup restarts from zero)',
    'fsmc.eps': 'boundary layer eps of sgn(s) ~ s / (|s| + eps) [1]',
    **{f'pd.kp_{a}': f'PD loop proportional gain on {a} (Eqs. 38-39) [1/s^2]' for a in ('x', 'y')},
    **{f'pd.kd_{a}': f'PD loop derivative gain on {a} (Eqs. 38-39) [1/s]' for a in ('x', 'y')},
}
LIVE_PARAMETERS = tuple(PARAMETER_RANGES)


def _plain(value: Any) -> Any:
    array = np.asarray(value)
    return float(array) if array.ndim == 0 else array.tolist()
