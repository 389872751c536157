"""Small helpers that turn bad numbers into errors naming the field and the value."""
from __future__ import annotations

import math
from dataclasses import fields
from typing import Any, Iterable, Mapping, TypeVar

T = TypeVar('T')


class ConfigError(ValueError):
    """A parameter or scenario value is invalid; the message names the key and the value."""


def require_finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name}: expected a number, got {value!r}')
    if not math.isfinite(value):
        raise ConfigError(f'{name}: must be finite, got {value!r}')
    return float(value)


def require_positive(name: str, value: float) -> float:
    value = require_finite(name, value)
    if value <= 0.0:
        raise ConfigError(f'{name}: must be > 0, got {value!r}')
    return value


def require_non_negative(name: str, value: float) -> float:
    value = require_finite(name, value)
    if value < 0.0:
        raise ConfigError(f'{name}: must be >= 0, got {value!r}')
    return value


def require_in_open_interval(name: str, value: float, low: float, high: float) -> float:
    value = require_finite(name, value)
    if not low < value < high:
        raise ConfigError(f'{name}: must be in ({low}, {high}), got {value!r}')
    return value


def require_limits(name: str, limits: Iterable[float]) -> tuple[float, float]:
    values = tuple(limits)
    if len(values) != 2:
        raise ConfigError(f'{name}: expected [low, high], got {values!r}')
    low = require_finite(f'{name}[0]', values[0])
    high = require_finite(f'{name}[1]', values[1])
    if not low < high:
        raise ConfigError(f'{name}: lower limit must be below upper limit, got {list(values)!r}')
    return low, high


def require_vector(name: str, value: Iterable[float], length: int) -> tuple[float, ...]:
    try:
        values = tuple(value)
    except TypeError:
        raise ConfigError(f'{name}: expected a list of {length} numbers, got {value!r}') from None
    if len(values) != length:
        raise ConfigError(f'{name}: expected {length} numbers, got {list(values)!r}')
    return tuple(require_finite(f'{name}[{i}]', v) for i, v in enumerate(values))


def require_mapping(where: str, value: Any, allowed: Iterable[str]) -> Mapping[str, Any]:
    """``value`` as a mapping whose keys all are in ``allowed``; otherwise an error that
    names the place, the unknown keys and the allowed ones."""
    if not isinstance(value, Mapping):
        raise ConfigError(f'{where}: expected a mapping, got {value!r}')
    allowed = set(allowed)
    unknown = set(value) - allowed
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {sorted(unknown)}, allowed {sorted(allowed)}')
    return value


def dataclass_from(kind: type[T], where: str, spec: Mapping[str, Any] | None) -> T:
    """An instance of the dataclass ``kind`` from a scenario or params mapping: unknown
    keys refused by name, lists passed as tuples, and a validation error of the
    dataclass prefixed with ``where`` (``vehicle_model.mass: ...``)."""
    values = {key: tuple(value) if isinstance(value, list) else value
              for key, value in require_mapping(where, spec or {}, (item.name for item in fields(kind))).items()}
    try:
        return kind(**values)
    except ConfigError as error:
        message = str(error)
        raise ConfigError(message if message.startswith(f'{where}.') else f'{where}.{message}') from None
    except TypeError as error:  # a value of the wrong kind for the dataclass
        raise ConfigError(f'{where}: {error}') from None
