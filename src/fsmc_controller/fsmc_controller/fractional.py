"""Fractional-order derivative operators D^alpha used by the sliding surfaces (Eqs. 16, 40).

Two streaming operators share one interface (``step(u) -> D^alpha u`` of the signal fed
so far, vectorised over channels, each channel with its own alpha):

* :class:`OustaloupDerivative`: Oustaloup's recursive approximation built as FOMCON's
  ``oustafod`` does, realised as a state-space cascade and discretised exactly (ZOH).
  Its continuous matrices (:func:`oustaloup_state_space`) also go inside ODEs.
* :class:`GrunwaldLetnikovDerivative`: the Grunwald-Letnikov sum of Eq. 2, first order
  in h, with optional short memory. Short memory truncates the tail of the sum, which is
  poor for signals that do not decay (a constant error never forgets its start).

With zero initial state both behave like the Riemann-Liouville derivative (Eq. 3):
D^alpha of a signal that jumps from 0 has a t^-alpha transient.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg import expm

from fleet_common.jit import kernel
from fleet_common.validation import ConfigError

OUSTALOUP, GRUNWALD_LETNIKOV = 0, 1  # method ids of the compiled controller step


def validate_alpha(alpha: float | np.ndarray, name: str = 'alpha') -> np.ndarray:
    """alpha as an array; every value must lie in the open interval (0, 1)."""
    values = np.atleast_1d(np.asarray(alpha, dtype=float))
    bad = ~np.isfinite(values) | (values <= 0.0) | (values >= 1.0)
    if np.any(bad):
        raise ConfigError(f'{name}: must be in (0, 1), got {float(values[bad][0])!r}')
    return values


@dataclass(frozen=True)
class OustaloupZpk:
    zeros: np.ndarray  # the zeros are at -zeros
    poles: np.ndarray  # the poles are at -poles
    gain: float


def oustaloup_zpk(alpha: float, order: int = 5, band: tuple[float, float] = (1e-3, 1e3)) -> OustaloupZpk:
    """Zeros, poles and gain of Oustaloup's approximation of s^alpha (FOMCON ``oustafod``).

    2N+1 pairs, omega_k = wb (wh/wb)^((k + N + (1 + alpha)/2) / (2N + 1)) for the poles and
    (1 - alpha) in place of (1 + alpha) for the zeros, k = -N..N, gain wh^alpha.
    """
    (a,) = validate_alpha(alpha)
    low, high = band
    if not 0.0 < low < high:
        raise ConfigError(f'band: expected 0 < low < high, got {band!r}')
    if order < 1:
        raise ConfigError(f'order: must be >= 1, got {order!r}')
    k = np.arange(-order, order + 1)
    span = high / low
    zeros = low * span ** ((k + order + (1.0 - a) / 2.0) / (2 * order + 1))
    poles = low * span ** ((k + order + (1.0 + a) / 2.0) / (2 * order + 1))
    return OustaloupZpk(zeros, poles, high ** a)


def oustaloup_state_space(alpha: float, order: int = 5,
                          band: tuple[float, float] = (1e-3, 1e3)) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the Oustaloup filter as a cascade of (s + z_i)/(s + p_i) sections.

    A cascade keeps the matrices well scaled; the transfer function coefficients of the
    same filter span about nine decades.
    """
    zpk = oustaloup_zpk(alpha, order, band)
    n = zpk.poles.size
    residue = zpk.zeros - zpk.poles
    a_matrix = np.diag(-zpk.poles)
    for i in range(n):
        a_matrix[i, :i] = residue[:i]
    b_vector = np.full(n, zpk.gain)
    c_vector = residue.copy()
    return a_matrix, b_vector, c_vector, np.array(zpk.gain)


def oustaloup_modal(alpha: float, order: int = 5,
                    band: tuple[float, float] = (1e-3, 1e3)) -> tuple[np.ndarray, np.ndarray, float]:
    """Poles p_i, residues r_i and feedthrough D of G(s) = D + sum_i r_i / (s + p_i).

    The same filter as :func:`oustaloup_state_space` in modal (diagonal) form: with
    distinct real poles its exact ZOH is one exponential per pole, O(n) per sample
    instead of O(n^2). r_i = K prod_j (z_j - p_i) / prod_(j != i) (p_j - p_i), D = K.
    """
    zpk = oustaloup_zpk(alpha, order, band)
    poles, zeros = zpk.poles, zpk.zeros
    residues = np.array([zpk.gain * np.prod(zeros - pole) / np.prod(np.delete(poles, i) - pole)
                         for i, pole in enumerate(poles)])
    return poles, residues, zpk.gain


def zoh_discretize(a_matrix: np.ndarray, b_vector: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: x_{k+1} = Ad x_k + Bd u_k."""
    n = a_matrix.shape[0]
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = a_matrix
    augmented[:n, n] = b_vector
    phi = expm(augmented * h)
    return phi[:n, :n], phi[:n, n]


class FractionalOperator(Protocol):
    """Streaming D^alpha over ``channels`` signals sampled every ``sample_time``."""

    channels: int

    def step(self, u: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...


def _per_channel(alpha: float | np.ndarray, channels: int) -> np.ndarray:
    alphas = validate_alpha(alpha)
    if alphas.size == 1:
        return np.full(channels, alphas[0])
    if alphas.size != channels:
        raise ConfigError(f'alpha: expected 1 or {channels} values, got {alphas.size}')
    return alphas


class OustaloupDerivative:
    """D^alpha by the ZOH-discretised Oustaloup filter; one state vector per channel.

    Realised in modal form (:func:`oustaloup_modal`): x_i(k+1) = e^(-p_i h) x_i(k) +
    (1 - e^(-p_i h)) / p_i u(k), y(k) = D u(k) + sum_i r_i x_i(k). This is the exact ZOH
    of the filter (it equals the cascade realisation's to about 1e-13, tested) and costs
    O(n) per sample, which matters for GA batches of thousands of channels.
    """

    def __init__(self, alpha: float | np.ndarray, sample_time: float, channels: int = 1,
                 order: int = 5, band: tuple[float, float] = (1e-3, 1e3)) -> None:
        if not sample_time > 0.0:
            raise ConfigError(f'sample_time: must be > 0, got {sample_time!r}')
        self.channels = channels
        self.sample_time = sample_time
        self.alpha = _per_channel(alpha, channels)
        n = 2 * order + 1
        self.order, self.band = order, band
        self._decay = np.empty((channels, n))
        self._gain_in = np.empty((channels, n))
        self._residues = np.empty((channels, n))
        self._d = np.empty(channels)
        for value in np.unique(self.alpha):
            self._set_coefficients(self.alpha == value, value)
        self.state = np.zeros((channels, n))

    def _set_coefficients(self, rows, alpha: float) -> None:
        poles, residues, feedthrough = oustaloup_modal(alpha, self.order, self.band)
        decay = np.exp(-poles * self.sample_time)
        self._decay[rows], self._gain_in[rows] = decay, (1.0 - decay) / poles
        self._residues[rows], self._d[rows] = residues, feedthrough

    def set_alpha(self, rows, alpha: float) -> None:
        """Channels ``rows`` take order ``alpha``: new coefficients (in place, so the
        controller kernel's views stay valid) and their states cleared (they belong to
        the old poles)."""
        validate_alpha(alpha)
        self.alpha[rows] = alpha
        self._set_coefficients(rows, alpha)
        self.state[rows] = 0.0

    def reset(self) -> None:
        self.state[:] = 0.0

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.ascontiguousarray(u, dtype=float)
        output = np.empty(self.channels)
        for c in range(self.channels):
            output[c] = oustaloup_output(self.state[c], self._residues[c], self._d[c], u[c])
            oustaloup_commit(self.state[c], self._decay[c], self._gain_in[c], u[c])
        return output

    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """(state, decay, input gain, residues, feedthrough), the controller kernel's view."""
        return self.state, self._decay, self._gain_in, self._residues, self._d


@kernel
def oustaloup_output(state: np.ndarray, residues: np.ndarray, feedthrough: float, u: float) -> float:
    """y(k) = D u(k) + sum_i r_i x_i(k), before the state moves on."""
    y = feedthrough * u
    for i in range(state.shape[0]):
        y += residues[i] * state[i]
    return y


@kernel
def oustaloup_commit(state: np.ndarray, decay: np.ndarray, gain_in: np.ndarray, u: float) -> None:
    """x_i(k+1) = e^(-p_i h) x_i(k) + (1 - e^(-p_i h)) / p_i u(k) (exact ZOH, in place)."""
    for i in range(state.shape[0]):
        state[i] = decay[i] * state[i] + gain_in[i] * u


def grunwald_letnikov_weights(alpha: float | np.ndarray, count: int) -> np.ndarray:
    """w_0 = 1, w_j = w_{j-1} (1 - (alpha + 1) / j): (-1)^j binom(alpha, j) of Eq. 2."""
    alphas = np.atleast_1d(np.asarray(alpha, dtype=float))
    weights = np.ones((alphas.size, count))
    for j in range(1, count):
        weights[:, j] = weights[:, j - 1] * (1.0 - (alphas + 1.0) / j)
    return weights


class GrunwaldLetnikovDerivative:
    """D^alpha f(t_k) ~ h^-alpha sum_{j=0}^{k} w_j f(t_{k-j}) (Eq. 2); O(h).

    ``memory`` (samples) limits the sum to the most recent samples (short-memory
    principle); None keeps the full history, whose cost grows linearly with time.
    """

    def __init__(self, alpha: float | np.ndarray, sample_time: float, channels: int = 1,
                 memory: int | None = None) -> None:
        if not sample_time > 0.0:
            raise ConfigError(f'sample_time: must be > 0, got {sample_time!r}')
        if memory is not None and memory < 1:
            raise ConfigError(f'memory: must be >= 1 sample or None, got {memory!r}')
        self.channels = channels
        self.sample_time = sample_time
        self.alpha = _per_channel(alpha, channels)
        self.memory = memory
        self._scale = sample_time ** -self.alpha
        self._capacity = memory if memory is not None else 1024
        self._weights = grunwald_letnikov_weights(self.alpha, self._capacity)
        self._history = np.zeros((channels, self._capacity))  # newest first
        self.count = np.zeros(channels, dtype=np.int64)  # samples held per channel

    def reset(self) -> None:
        self._history[:] = 0.0
        self.count[:] = 0

    def set_alpha(self, rows, alpha: float) -> None:
        """Channels ``rows`` take order ``alpha``: new weights and scale in place; the
        history (past inputs) stays, so the new operator sees the whole past."""
        validate_alpha(alpha)
        self.alpha[rows] = alpha
        self._scale[rows] = self.sample_time ** -alpha
        self._weights[rows] = grunwald_letnikov_weights(np.array([alpha]), self._capacity)[0]

    def reserve(self, samples: int) -> None:
        """Full memory: make room for ``samples`` more samples (a no-op with short memory)."""
        needed = int(self.count.max()) + samples
        if self.memory is not None or needed <= self._capacity:
            return
        while self._capacity < needed:
            self._capacity *= 2
        self._weights = grunwald_letnikov_weights(self.alpha, self._capacity)
        history = np.zeros((self.channels, self._capacity))
        history[:, :self._history.shape[1]] = self._history
        self._history = history

    def step(self, u: np.ndarray) -> np.ndarray:
        self.reserve(1)
        u = np.ascontiguousarray(u, dtype=float)
        output = np.empty(self.channels)
        for c in range(self.channels):
            output[c] = gl_output(self._history[c], self._weights[c], self.count[c], self._scale[c], u[c])
            self.count[c] = gl_commit(self._history[c], self.count[c], u[c])
        return output

    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """(history, weights, scale h^-alpha, count), the controller kernel's view."""
        return self._history, self._weights, self._scale, self.count


@kernel
def gl_output(history: np.ndarray, weights: np.ndarray, count: int, scale: float, u: float) -> float:
    """h^-alpha (w_0 u(k) + sum_{j>=1} w_j u(k-j)) over the samples held (Eq. 2)."""
    n = min(count + 1, history.shape[0])
    y = weights[0] * u
    for j in range(1, n):
        y += weights[j] * history[j - 1]
    return scale * y


@kernel
def gl_commit(history: np.ndarray, count: int, u: float) -> int:
    """Push u(k) in front of the history (newest first); returns the new sample count."""
    for j in range(history.shape[0] - 1, 0, -1):
        history[j] = history[j - 1]
    history[0] = u
    return min(count + 1, history.shape[0])


def make_fractional_derivative(method: str, alpha: float | np.ndarray, sample_time: float,
                               channels: int = 1, **options) -> FractionalOperator:
    """Factory by name: ``'oustaloup'`` (default in the controller) or ``'grunwald_letnikov'``."""
    if method == 'oustaloup':
        return OustaloupDerivative(alpha, sample_time, channels, **options)
    if method == 'grunwald_letnikov':
        return GrunwaldLetnikovDerivative(alpha, sample_time, channels, **options)
    raise ConfigError(f"fractional_method: expected 'oustaloup' or 'grunwald_letnikov', got {method!r}")


class ContinuousOustaloup:
    """The Oustaloup filter with its state owned by an ODE solver.

    ``state`` is set by the solver before each right-hand-side evaluation; ``step(u)``
    returns C x + D u and remembers u so ``derivative()`` can give A x + B u.
    """

    def __init__(self, alpha: float | np.ndarray, channels: int, order: int = 5,
                 band: tuple[float, float] = (1e-3, 1e3)) -> None:
        self.channels = channels
        self.alpha = _per_channel(alpha, channels)
        n = 2 * order + 1
        self._a = np.empty((channels, n, n))
        self._b = np.empty((channels, n))
        self._c = np.empty((channels, n))
        self._d = np.empty(channels)
        for value in np.unique(self.alpha):
            rows = self.alpha == value
            self._a[rows], self._b[rows], self._c[rows], self._d[rows] = oustaloup_state_space(value, order, band)
        self.state = np.zeros((channels, n))
        self.last_input = np.zeros(channels)

    def reset(self) -> None:
        self.state[:] = 0.0

    def step(self, u: np.ndarray) -> np.ndarray:
        self.last_input = np.asarray(u, dtype=float)
        return np.einsum('cn,cn->c', self._c, self.state) + self._d * self.last_input

    def derivative(self) -> np.ndarray:
        return np.einsum('cij,cj->ci', self._a, self.state) + self._b * self.last_input[:, None]
