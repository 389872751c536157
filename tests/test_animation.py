"""The animation's pure parts (fleet_bringup.analysis.animation): R through the run, frame choice."""
import math

import numpy as np
import pytest

from fleet_bringup.analysis.animation import frame_indices, radius_schedule, value_at
from formation_planner.potential_field import formation_radius


def test_radius_follows_the_planners_changes_of_r_and_d():
    changes = [{'time': 2.0, 'node': '/planner', 'name': 'formation.radius', 'old': 1.5, 'new': 2.0},
               {'time': 3.0, 'node': '/uav1/controller', 'name': 'fsmc.k_z', 'old': 1.0, 'new': 2.0},
               {'time': 4.0, 'node': '/planner', 'name': 'formation.spacing', 'old': 3.46, 'new': math.sqrt(3)}]
    schedule = radius_schedule(1.5, 3, changes)
    assert schedule == [(0.0, 1.5), (2.0, 2.0), (4.0, pytest.approx(formation_radius(math.sqrt(3), 3)))]
    assert formation_radius(math.sqrt(3), 3) == pytest.approx(1.0)  # Eq. 47: d = 2 R sin(pi / 3)
    assert [value_at(schedule, t) for t in (0.0, 1.99, 2.0, 3.5, 9.0)] == [1.5, 1.5, 2.0, 2.0, pytest.approx(1.0)]


def test_frames_every_speed_over_fps_seconds_and_the_last_sample():
    times = np.arange(0, 1001) * 0.002  # 2 s
    indices = frame_indices(times, fps=10, speed=5)  # one frame per 0.5 s
    assert times[indices].tolist() == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    times[-3:] = np.nan  # a record cut short: the last finite sample closes it
    assert times[frame_indices(times, 10, 5)][-1] == pytest.approx(1.994)
