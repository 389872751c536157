"""Second-order linear filters, discretised exactly (ZOH), vectorised over channels.

x'' = wn^2 (r - x) - 2 zeta wn x'. Used twice by the controller:

* reference filters: the paper low-pass filters its step and sine references; the
  filter also yields the reference velocity and acceleration the control law needs;
* attitude-reference differentiator: theta_d and phi_d come out of the PD loop every
  sample (Eqs. 38-39) and Eqs. 42-43 need their first and second derivatives. Finite
  differences of a sampled signal amplify the sliding-mode chatter by 1/h^2 and made the
  loop diverge once the perturbation started; a 50 rad/s filter gives smooth, consistent
  (value, rate, acceleration) triples instead.
"""
from __future__ import annotations

import numpy as np

from fleet_common.jit import kernel
from fleet_common.validation import ConfigError, require_positive

from .fractional import zoh_discretize


def second_order_matrices(bandwidth: float, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A, B) of the filter with state (x, x')."""
    require_positive('bandwidth', bandwidth)
    require_positive('damping', damping)
    a_matrix = np.array([[0.0, 1.0], [-bandwidth ** 2, -2.0 * damping * bandwidth]])
    return a_matrix, np.array([0.0, bandwidth ** 2])


class SecondOrderFilter:
    """``output(r) -> (x, x', x'')`` at the current sample, then ``update(r)`` holds r."""

    def __init__(self, bandwidth: np.ndarray | float, damping: np.ndarray | float,
                 sample_time: float, channels: int) -> None:
        if not sample_time > 0.0:
            raise ConfigError(f'sample_time: must be > 0, got {sample_time!r}')
        bandwidths = np.broadcast_to(np.asarray(bandwidth, dtype=float), (channels,))
        dampings = np.broadcast_to(np.asarray(damping, dtype=float), (channels,))
        self.bandwidth = bandwidths.copy()
        self.damping = dampings.copy()
        self._ad = np.empty((channels, 2, 2))
        self._bd = np.empty((channels, 2))
        for i, (wn, zeta) in enumerate(zip(bandwidths, dampings)):
            a_matrix, b_vector = second_order_matrices(float(wn), float(zeta))
            self._ad[i], self._bd[i] = zoh_discretize(a_matrix, b_vector, sample_time)
        self.value = np.zeros(channels)
        self.rate = np.zeros(channels)

    def acceleration(self, r: np.ndarray) -> np.ndarray:
        r = np.broadcast_to(np.asarray(r, dtype=float), self.value.shape)
        return np.array([second_order_acceleration(wn, zeta, x, x_dot, ri) for wn, zeta, x, x_dot, ri in
                         zip(self.bandwidth, self.damping, self.value, self.rate, r)])

    def update(self, r: np.ndarray) -> None:
        r = np.broadcast_to(np.asarray(r, dtype=float), self.value.shape)
        value, rate = self.value.copy(), self.rate.copy()
        for i in range(value.size):
            value[i], rate[i] = second_order_update(self._ad[i], self._bd[i], self.value[i], self.rate[i], r[i])
        self.value, self.rate = value, rate

    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """(value, rate, Ad, Bd, bandwidth, damping), the controller kernel's view."""
        return self.value, self.rate, self._ad, self._bd, self.bandwidth, self.damping


@kernel
def second_order_acceleration(bandwidth: float, damping: float, value: float, rate: float, r: float) -> float:
    """x'' = wn^2 (r - x) - 2 zeta wn x' at the current sample."""
    return bandwidth ** 2 * (r - value) - 2.0 * damping * bandwidth * rate


@kernel
def second_order_update(ad: np.ndarray, bd: np.ndarray, value: float, rate: float, r: float) -> tuple[float, float]:
    """(x, x') one sample later with r held (exact ZOH)."""
    return (ad[0, 0] * value + ad[0, 1] * rate + bd[0] * r,
            ad[1, 0] * value + ad[1, 1] * rate + bd[1] * r)
