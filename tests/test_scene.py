"""The display's scene (fleet_display.scene): display ticks, geometry, frames, marker numbers."""
import math

import numpy as np
import pytest

from fleet_common.validation import ConfigError
from fleet_display.scene import (
    CIRCLE_POINTS,
    LABEL_HEIGHT,
    PENDING_FRAMES,
    DisplayParams,
    Scene,
    circle_points,
    is_display_tick,
    marker_slots,
    padded_trail,
    slot_numbers,
)
from formation_planner.mission import LeaderMission

MS = 1_000_000
MISSION = LeaderMission.from_dict({'waypoints': [{'time': 0, 'position': [0, 0, 1]},
                                                 {'time': 0.1, 'position': [2, 1, 1.5]}]})
VEHICLES = ['uav0', 'uav1', 'uav2']


def test_display_params_are_validated_by_name():
    assert DisplayParams().rate == 20.0 and DisplayParams().period_ns == 50 * MS
    assert DisplayParams(rate=20, trail=2).trail_points == 41  # 2 s at 20 Hz, both ends
    with pytest.raises(ConfigError, match=r'display.rate.*-1'):
        DisplayParams(rate=-1)
    with pytest.raises(ConfigError, match=r'display.trail.*nan'):
        DisplayParams(trail=float('nan'))
    with pytest.raises(ConfigError, match=r'display.rate: at most 1 / planner_period = 50 Hz.*100'):
        DisplayParams(rate=100).check_against(0.02)
    DisplayParams(rate=50).check_against(0.02)
    assert not DisplayParams(rate=0).enabled


def test_display_ticks_are_the_first_planner_tick_of_each_period():
    # 20 ms planner ticks, 50 ms display periods: 0, 60, 100, 160, 200, ...
    ticks = [t for t in range(0, 260 * MS, 20 * MS) if is_display_tick(t, 50 * MS, 20 * MS)]
    assert ticks == [0, 60 * MS, 100 * MS, 160 * MS, 200 * MS]
    # a display period equal to the planner's: every tick
    assert all(is_display_tick(t, 20 * MS, 20 * MS) for t in range(0, 200 * MS, 20 * MS))


def test_circle_points_are_at_the_radius_and_closed():
    points = circle_points((1.0, -2.0, 3.0), 1.5)
    assert points.shape == (CIRCLE_POINTS + 1, 3)
    assert np.allclose(np.hypot(points[:, 0] - 1.0, points[:, 1] + 2.0), 1.5)
    assert np.allclose(points[:, 2], 3.0) and np.allclose(points[0], points[-1])
    assert np.allclose(points[CIRCLE_POINTS // 4], (1.0, -0.5, 3.0))  # a quarter turn: +y


def test_padded_trail_keeps_the_newest_and_repeats_the_oldest():
    assert padded_trail([(1, 1, 1)], 3).tolist() == [[1, 1, 1]] * 3
    assert padded_trail([(1, 0, 0), (2, 0, 0), (3, 0, 0), (4, 0, 0)], 3)[:, 0].tolist() == [2, 3, 4]
    assert padded_trail([(1, 0, 0), (2, 0, 0)], 3)[:, 0].tolist() == [1, 1, 2]


def feed(scene, stamp, shift=0.0, references=True):
    frames = []
    for i, vehicle in enumerate(VEHICLES):
        frames += scene.on_odometry(vehicle, stamp, [i + shift, 0, 1, 0, 0, 0, 1])
        if references:
            frames += scene.on_reference(vehicle, stamp, [i, 0.5, 1])
    return frames


def test_a_lockstep_frame_waits_for_every_vehicle_odometry_and_reference_of_its_tick():
    scene = Scene(VEHICLES, 'uav0', MISSION, 1.5, DisplayParams(rate=20, trail=0.1), 20 * MS)
    assert scene.on_odometry('uav0', 0, [0, 0, 1, 0, 0, 0, 1]) == []
    frames = feed(scene, 0, references=False)
    assert frames == []  # the references of t = 0 are not in yet
    frames = [f for i, v in enumerate(VEHICLES) for f in scene.on_reference(v, 0, [i, 0.5, 1])]
    assert [f.stamp_ns for f in frames] == [0]
    assert feed(scene, 20 * MS) == [] and feed(scene, 40 * MS) == []  # no display tick
    (frame,) = feed(scene, 60 * MS, shift=0.25)
    assert frame.stamp_ns == 60 * MS
    assert frame.bodies['uav2'].position == (2.25, 0.0, 1.0)
    assert frame.references['uav1'] == (1.0, 0.5, 1.0)
    assert np.allclose(np.hypot(frame.circle[:, 0] - 0.25, frame.circle[:, 1]), 1.5)  # around the leader
    assert frame.waypoint == (0.0, 0.0, 1.0)  # the second waypoint is due at 0.1 s
    assert frame.trails['uav2'].tolist() == [[2, 0, 1], [2, 0, 1], [2.25, 0, 1]]  # 0.1 s at 20 Hz: 3 points
    (frame,) = feed(scene, 100 * MS)
    assert frame.waypoint == (2.0, 1.0, 1.5)


def test_a_non_finite_pose_is_not_drawn():
    scene = Scene(VEHICLES, 'uav0', MISSION, 1.5, DisplayParams(), 20 * MS)
    feed(scene, 0)
    for i, vehicle in enumerate(VEHICLES):  # every vehicle's reference of the display tick 60 ms, odometry but uav1's
        scene.on_reference(vehicle, 60 * MS, [i, 0.5, 1])
        if vehicle != 'uav1':
            scene.on_odometry(vehicle, 60 * MS, [i, 0, 1, 0, 0, 0, 1])
    # the last datum of the tick: a finite pose would complete its frame, a NaN one does not
    assert scene.on_odometry('uav1', 60 * MS, [math.nan, 0, 1, 0, 0, 0, 1]) == []
    assert scene.latest_poses['uav1'].position == (1.0, 0.0, 1.0)
    (frame,) = scene.on_odometry('uav1', 60 * MS, [1.5, 0, 1, 0, 0, 0, 1])
    assert frame.stamp_ns == 60 * MS and frame.bodies['uav1'].position == (1.5, 0.0, 1.0)


def test_a_non_finite_reference_is_not_drawn():
    scene = Scene(VEHICLES, 'uav0', MISSION, 1.5, DisplayParams(), 20 * MS)
    feed(scene, 0)
    for i, vehicle in enumerate(VEHICLES):
        scene.on_odometry(vehicle, 60 * MS, [i, 0, 1, 0, 0, 0, 1])
        if vehicle != 'uav2':
            scene.on_reference(vehicle, 60 * MS, [i, 0.5, 1])
    assert scene.on_reference('uav2', 60 * MS, [2, math.inf, 1]) == []
    assert scene.latest_references['uav2'] == (2.0, 0.5, 1.0)
    (frame,) = scene.on_reference('uav2', 60 * MS, [2, 0.75, 1])
    assert frame.references['uav2'] == (2.0, 0.75, 1.0)


def test_a_vehicle_whose_data_stops_is_waited_for_at_most_pending_frames_display_ticks():
    scene = Scene(VEHICLES, 'uav0', MISSION, 1.5, DisplayParams(rate=50), 20 * MS)  # every planner tick displayed
    feed(scene, 0)
    ticks = [k * 20 * MS for k in range(1, PENDING_FRAMES + 6)]
    for stamp in ticks:  # uav2 silent: no frame completes
        for i, vehicle in enumerate(VEHICLES[:2]):
            assert scene.on_odometry(vehicle, stamp, [i, 0, 1, 0, 0, 0, 1]) == []
            assert scene.on_reference(vehicle, stamp, [i, 0.5, 1]) == []
        assert len(scene.pending) <= PENDING_FRAMES
    assert sorted(scene.pending) == ticks[-PENDING_FRAMES:]  # the oldest given up
    assert scene.on_odometry('uav2', ticks[0], [2, 0, 1, 0, 0, 0, 1]) == []  # a given-up tick stays given up
    assert scene.on_reference('uav2', ticks[0], [2, 0.5, 1]) == []
    scene.on_odometry('uav2', ticks[-1], [2, 0, 1, 0, 0, 0, 1])
    (frame,) = scene.on_reference('uav2', ticks[-1], [2, 0.5, 1])  # a kept one still completes
    assert frame.stamp_ns == ticks[-1] and not scene.pending  # and the older ones are past


def test_the_realtime_frame_takes_the_newest_of_each_and_the_pose_for_a_missing_reference():
    scene = Scene(VEHICLES, 'uav0', MISSION, None, DisplayParams(), 20 * MS, lockstep=False)
    for i, vehicle in enumerate(VEHICLES[:2]):
        assert scene.on_odometry(vehicle, 0, [i, 0, 1, 0, 0, 0, 1]) == []  # no frames at ticks
    assert scene.latest_frame(10 * MS) is None  # uav2 has sent nothing
    scene.on_odometry('uav2', 9 * MS, [5, 0, 2, 0, 0, 0, 1])
    scene.on_reference('uav1', 3 * MS, [1, 1, 1])
    frame = scene.latest_frame(10 * MS)
    assert frame.stamp_ns == 10 * MS and frame.circle is None
    assert frame.references == {'uav0': (0.0, 0.0, 1.0), 'uav1': (1.0, 1.0, 1.0), 'uav2': (5.0, 0.0, 2.0)}


def test_slot_numbers_follow_the_slots():
    scene = Scene(VEHICLES, 'uav0', MISSION, 1.5, DisplayParams(rate=20, trail=0.1), 20 * MS)
    (frame,) = feed(scene, 0)
    slots = marker_slots(VEHICLES, True, 3)
    assert slots == scene.slots
    assert [s.namespace for s in slots[:5]] == ['body', 'heading', 'label', 'trail', 'reference']
    assert (slots[-2].namespace, slots[-1].namespace) == ('formation_circle', 'waypoint')
    numbers = slot_numbers(frame, slots)
    assert numbers.size == sum(7 + 3 * s.points for s in slots)
    at = {}
    position = 0
    for slot in slots:
        at[(slot.namespace, slot.index)] = numbers[position:position + 7 + 3 * slot.points]
        position += 7 + 3 * slot.points
    assert at[('body', 1)].tolist() == [1, 0, 1, 0, 0, 0, 1]
    assert at[('label', 2)][:3].tolist() == [2, 0, 1 + LABEL_HEIGHT]
    assert at[('reference', 2)][:3].tolist() == [2, 0.5, 1]
    assert at[('trail', 0)][7:].tolist() == [0, 0, 1] * 3
    assert np.allclose(at[('formation_circle', 0)][7:].reshape(-1, 3), circle_points((0, 0, 1), 1.5))
    assert at[('waypoint', 0)][:7].tolist() == [0, 0, 1, 0, 0, 0, 1]
    assert len(marker_slots(VEHICLES, False, 3)) == len(slots) - 1  # no formation: no circle
