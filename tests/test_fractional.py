import math

import numpy as np
import pytest
from scipy.special import gamma

from fleet_common.validation import ConfigError
from fsmc_controller.fractional import (
    GrunwaldLetnikovDerivative,
    OustaloupDerivative,
    grunwald_letnikov_weights,
    make_fractional_derivative,
    oustaloup_state_space,
    oustaloup_zpk,
)


def frequency_response(alpha, order=5, band=(1e-3, 1e3), w=np.logspace(-2, 2, 401)):
    a, b, c, d = oustaloup_state_space(alpha, order, band)
    n = a.shape[0]
    response = np.array([c @ np.linalg.solve(1j * wi * np.eye(n) - a, b) + d for wi in w])
    ratio = response / (1j * w) ** alpha
    return np.abs(20 * np.log10(np.abs(ratio))), np.abs(np.degrees(np.angle(ratio)))


def test_zpk_follows_fomcon_formula():
    zpk = oustaloup_zpk(0.5, order=5, band=(1e-3, 1e3))
    assert zpk.poles.size == zpk.zeros.size == 11
    assert zpk.gain == pytest.approx(1e3 ** 0.5)
    k = -5
    assert zpk.poles[0] == pytest.approx(1e-3 * 1e6 ** ((k + 5 + 0.75) / 11))
    assert zpk.zeros[0] == pytest.approx(1e-3 * 1e6 ** ((k + 5 + 0.25) / 11))


@pytest.mark.parametrize('alpha', [0.3, 0.5, 0.8])
def test_oustaloup_magnitude_within_005_db(alpha):
    magnitude, _ = frequency_response(alpha)
    assert magnitude.max() < 0.05


@pytest.mark.parametrize('alpha', [0.3, 0.5])
def test_oustaloup_phase_within_3_degrees_fomcon_defaults(alpha):
    _, phase = frequency_response(alpha)
    assert phase.max() < 3.0


def test_oustaloup_phase_at_alpha_08_needs_a_wider_band():
    # FOMCON defaults (N = 5, [1e-3, 1e3]) miss 3 degrees near 100 rad/s at alpha = 0.8;
    # one more decade each side meets the bound. Both facts are reported in the README.
    _, phase_default = frequency_response(0.8)
    assert 4.0 < phase_default.max() < 5.0
    magnitude, phase_wide = frequency_response(0.8, band=(1e-4, 1e4))
    assert phase_wide.max() < 3.0 and magnitude.max() < 0.05


@pytest.mark.parametrize('alpha', [0.3, 0.5, 0.8])
def test_oustaloup_step_response_approaches_power_law(alpha):
    h = 1e-3
    operator = OustaloupDerivative(alpha, h)
    times = {0.1: None, 1.0: None, 10.0: None}
    for k in range(int(10.0 / h) + 1):
        y = operator.step(np.ones(1))[0]
        t = k * h
        for mark in times:
            if abs(t - mark) < h / 2:
                times[mark] = y
    for t, y in times.items():
        expected = t ** -alpha / gamma(1 - alpha)
        assert y == pytest.approx(expected, rel=0.05), (t, y, expected)


@pytest.mark.parametrize('k', [1, 2])
def test_grunwald_letnikov_converges_at_first_order_on_power(k):
    alpha = 0.5
    exact = gamma(k + 1) / gamma(k + 1 - alpha)  # at t = 1

    def estimate(h):
        operator = GrunwaldLetnikovDerivative(alpha, h)
        steps = int(round(1.0 / h))
        for i in range(steps + 1):
            y = operator.step(np.array([(i * h) ** k]))[0]
        return y

    errors = [abs(estimate(h) - exact) for h in (0.01, 0.005, 0.0025)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(0.85 < order < 1.15 for order in orders), orders


def test_grunwald_letnikov_weights_recursion():
    w = grunwald_letnikov_weights(0.5, 4)[0]
    assert np.allclose(w, [1.0, -0.5, -0.125, -0.0625])


def test_short_memory_limits_the_sum():
    full = GrunwaldLetnikovDerivative(0.5, 0.01)
    short = GrunwaldLetnikovDerivative(0.5, 0.01, memory=10)
    for _ in range(50):
        y_full, y_short = full.step(np.ones(1)), short.step(np.ones(1))
    # D^0.5 of a constant decays like t^-0.5; forgetting the start leaves a larger value
    assert y_short[0] > y_full[0]


def test_channels_with_their_own_alpha_match_separate_operators():
    signal = np.sin(np.linspace(0, 3, 200))
    combined = OustaloupDerivative(np.array([0.2, 0.7]), 0.01, channels=2)
    single = [OustaloupDerivative(0.2, 0.01), OustaloupDerivative(0.7, 0.01)]
    for value in signal:
        both = combined.step(np.array([value, value]))
        apart = [op.step(np.array([value]))[0] for op in single]
        assert np.allclose(both, apart, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('alpha', [0.0, 1.0, -0.2, 1.5, float('nan')])
def test_alpha_outside_open_unit_interval_is_refused(alpha):
    with pytest.raises(ConfigError, match='alpha'):
        OustaloupDerivative(alpha, 0.001)
    with pytest.raises(ConfigError, match='alpha'):
        GrunwaldLetnikovDerivative(alpha, 0.001)


def test_factory_refuses_unknown_method():
    with pytest.raises(ConfigError, match='fractional_method'):
        make_fractional_derivative('tustin', 0.5, 0.001)


@pytest.mark.parametrize('alpha', [0.0124, 0.5, 0.8])
def test_modal_realisation_equals_cascade_zoh(alpha):
    from fsmc_controller.fractional import zoh_discretize
    h = 0.001
    a, b, c, d = oustaloup_state_space(alpha)
    ad, bd = zoh_discretize(a, b, h)
    operator = OustaloupDerivative(alpha, h)
    x = np.zeros(a.shape[0])
    u = np.cumsum(np.random.default_rng(0).normal(size=5000)) * 0.01
    for value in u:
        expected = c @ x + d * value
        x = ad @ x + bd * value
        assert operator.step(np.array([value]))[0] == pytest.approx(expected, rel=1e-9, abs=1e-11)
