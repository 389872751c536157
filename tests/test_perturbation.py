import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from fsmc_dynamics.perturbation import Perturbation, PerturbationTerm


def test_term_is_zero_before_start_and_eq_46_after():
    term = PerturbationTerm(offset=0.1, amplitude=0.01, period=1.8, start=23.0)
    assert term(22.999) == 0.0
    t = 24.2
    assert term(t) == pytest.approx(0.1 + 0.01 * math.sin(2 * math.pi * t / 1.8))
    assert term.bound == pytest.approx(0.11)


def test_terms_compose_per_axis():
    profile = Perturbation.from_dict({'x': [{'offset': 1.0}, {'amplitude': 0.5, 'period': 2.0}],
                                      'psi': {'offset': -0.2, 'start': 1.0}})
    nu = profile(0.5)
    assert nu[0] == pytest.approx(1.0 + 0.5 * math.sin(math.pi * 0.5))
    assert nu[5] == 0.0
    assert profile(2.0)[5] == pytest.approx(-0.2)
    assert np.allclose(profile.bounds(), [1.5, 0, 0, 0, 0, 0.2])


@pytest.mark.parametrize('spec, fragment', [
    ({'roll': {'offset': 1}}, 'roll'),
    ({'x': {'offset': 1, 'phase': 2}}, 'phase'),
    ({'x': {'period': 0}}, 'perturbation.x.period'),
    ({'x': {'offset': float('inf')}}, 'perturbation.x.offset'),
])
def test_bad_profiles_are_refused_by_name(spec, fragment):
    with pytest.raises(ConfigError, match=fragment):
        Perturbation.from_dict(spec)
