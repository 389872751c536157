import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from formation_planner.mission import LeaderMission


def test_steps_and_sines():
    mission = LeaderMission.from_dict({
        'waypoints': [{'time': 0, 'position': [0, 0, 0]}, {'time': 1, 'position': [0, 0, 1], 'yaw': 0.2}],
        'sines': [{'axis': 'x', 'amplitude': 1.0, 'omega': 0.5, 'start': 10}]})
    assert np.allclose(mission.reference(0.5), [0, 0, 0, 0])
    assert np.allclose(mission.reference(1.0), [0, 0, 1, 0.2])
    assert mission.reference(12.0)[0] == pytest.approx(math.sin(6.0))
    assert mission.step_times() == [1.0]


@pytest.mark.parametrize('spec, fragment', [
    ({'waypoints': []}, 'waypoints'),
    ({'waypoints': [{'time': 1, 'position': [0, 0, 0]}]}, r'waypoints\[0\].time'),
    ({'waypoints': [{'time': 0, 'position': [0, 0]}]}, r'waypoints\[0\].position'),
    ({'waypoints': [{'time': 0, 'position': [0, 0, 0]}, {'time': 0, 'position': [1, 0, 0]}]}, r'waypoints\[1\].time'),
    ({'waypoints': [{'time': 0, 'position': [0, 0, 0]}], 'sines': [{'axis': 'w'}]}, r'sines\[0\].axis'),
    ({'waypoint': []}, 'waypoint'),
])
def test_bad_missions_name_the_key(spec, fragment):
    with pytest.raises(ConfigError, match=fragment):
        LeaderMission.from_dict(spec)
