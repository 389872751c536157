"""The display node: its pre-serialized MarkerArray and /tf, and the markers, poses and
transforms a recorded lockstep run holds (frames, ids, and each body where that vehicle's
odometry says)."""
import math

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from fleet_bringup.record.bag_recorder import TYPESTORE
from fleet_common.messages import transforms_message
from fleet_common.wire import transforms_layout
from fleet_display.display_node import build_markers, markers_layout
from fleet_display.scene import DisplayParams, Scene, slot_numbers
from formation_planner.mission import LeaderMission

VEHICLES = ['uav0', 'uav1', 'uav2', 'uav3']
PERIOD_NS = 50_000_000  # the paper formation's display: 20 Hz


def test_the_pre_serialized_array_reads_back_as_the_one_built_in_python():
    mission = LeaderMission.from_dict({'waypoints': [{'time': 0, 'position': [0, 0, 1]}]})
    scene = Scene(VEHICLES, 'uav0', mission, 1.5, DisplayParams(trail=0.2), 20_000_000)
    frames = []
    for k in range(4):
        for i, vehicle in enumerate(VEHICLES):
            frames += scene.on_odometry(vehicle, k * 20_000_000, [i, 0.1 * k, 1, 0, 0, math.sin(0.1), math.cos(0.1)])
            frames += scene.on_reference(vehicle, k * 20_000_000, [i, 1, 1])
    frame = frames[-1]
    numbers = slot_numbers(frame, scene.slots)
    wire = deserialize_message(markers_layout(scene.slots, 'uav0').encode(frame.stamp_ns, numbers), MarkerArray)
    built = deserialize_message(serialize_message(build_markers(scene.slots, numbers, frame.stamp_ns, 'uav0')),
                                MarkerArray)  # colours are float32 on the wire
    assert wire == built
    first = deserialize_message(serialize_message(build_markers(scene.slots, numbers, frame.stamp_ns, 'uav0',
                                                                clear_first=True)), MarkerArray)
    assert first.markers[0].action == Marker.DELETEALL and first.markers[1:] == built.markers


def test_the_pre_serialized_transforms_read_back_as_the_ones_built_in_python():
    frames = [f'{v}/base_link' for v in VEHICLES]
    poses = [(1.0 + i, -2.0, 3.5, 0.0, 0.0, math.sin(0.2 * i), math.cos(0.2 * i)) for i in range(4)]
    data = transforms_layout(frames).encode(1_234_567_890, np.ravel(poses))
    assert deserialize_message(data, TFMessage) == transforms_message(frames, poses, 1_234_567_890)
    assert TYPESTORE.deserialize_cdr(data, 'tf2_msgs/msg/TFMessage').transforms[3].transform.translation.x == 4.0


def bag_messages(bag, topics):
    found = {}
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic in topics]
        for connection, _, raw in reader.messages(connections=connections):
            found.setdefault(connection.topic, []).append(TYPESTORE.deserialize_cdr(raw, connection.msgtype))
    return found


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def test_recorded_markers_show_each_vehicle_where_its_odometry_says(recorded):
    topics = {'/fleet/markers', '/tf', *(f'/{v}/{t}' for v in VEHICLES for t in ('odom_throttle', 'reference_pose', 'pose'))}
    found = bag_messages(recorded / 'bag', topics)
    odometry = {v: {stamp_ns(m.header): m.pose.pose for m in found[f'/{v}/odom_throttle']} for v in VEHICLES}
    references = {v: {stamp_ns(m.header): m.pose.position for m in found[f'/{v}/reference_pose']} for v in VEHICLES}
    arrays = found['/fleet/markers']
    # one frame per display period the run's planner ticks reach: the first tick of each
    periods = sorted({s // PERIOD_NS for s in odometry['uav0']})
    assert len(arrays) == len(periods) >= 40
    assert arrays[0].markers[0].action == Marker.DELETEALL
    expected_ids = {(ns, i) for ns in ('body', 'heading', 'label', 'trail', 'reference') for i in range(4)} | {
        ('formation_circle', 0), ('waypoint', 0)}
    frame_stamps = []
    for array in arrays:
        markers = [m for m in array.markers if m.action == Marker.ADD]
        assert {(m.ns, m.id) for m in markers} == expected_ids
        assert all(m.header.frame_id == 'world' for m in array.markers)
        stamps = {stamp_ns(m.header) for m in markers}
        assert len(stamps) == 1
        stamp = stamps.pop()
        frame_stamps.append(stamp)
        by_id = {(m.ns, m.id): m for m in markers}
        for index, vehicle in enumerate(VEHICLES):
            pose = odometry[vehicle][stamp]  # the vehicle's odometry of that very tick
            body = by_id[('body', index)].pose
            assert (body.position.x, body.position.y, body.position.z) == (
                pose.position.x, pose.position.y, pose.position.z)
            assert (body.orientation.x, body.orientation.y, body.orientation.z, body.orientation.w) == (
                pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w)
            assert by_id[('heading', index)].pose == body
            assert by_id[('label', index)].text == vehicle
            trail = by_id[('trail', index)].points[-1]
            assert (trail.x, trail.y, trail.z) == (pose.position.x, pose.position.y, pose.position.z)
            reference, point = by_id[('reference', index)].pose.position, references[vehicle][stamp]
            assert (reference.x, reference.y, reference.z) == (point.x, point.y, point.z)
        leader = by_id[('body', 0)].pose.position
        ring = np.array([(p.x - leader.x, p.y - leader.y, p.z - leader.z) for p in by_id[('formation_circle', 0)].points])
        assert np.allclose(np.hypot(ring[:, 0], ring[:, 1]), 1.5) and np.allclose(ring[:, 2], 0.0)
    # the first planner tick of each display period, in order
    assert frame_stamps == sorted(frame_stamps)
    assert [s // PERIOD_NS for s in frame_stamps] == periods
    assert all(s - 20_000_000 < (s // PERIOD_NS) * PERIOD_NS for s in frame_stamps)
    # each vehicle's pose topic: the body of every frame
    for vehicle in VEHICLES:
        poses = found[f'/{vehicle}/pose']
        assert [stamp_ns(p.header) for p in poses] == frame_stamps
        assert all(p.header.frame_id == 'world' for p in poses)
        assert all(p.pose == odometry[vehicle][stamp_ns(p.header)] for p in poses)
    # /tf: world -> every vehicle's base_link at the same pose, one message per frame
    transforms = found['/tf']
    assert [stamp_ns(t.transforms[0].header) for t in transforms] == frame_stamps
    for message in transforms:
        assert [(t.header.frame_id, t.child_frame_id) for t in message.transforms] == [
            ('world', f'{v}/base_link') for v in VEHICLES]
        for vehicle, transform in zip(VEHICLES, message.transforms):
            pose, moved = odometry[vehicle][stamp_ns(transform.header)], transform.transform
            assert (moved.translation.x, moved.translation.y, moved.translation.z) == (
                pose.position.x, pose.position.y, pose.position.z)
            assert (moved.rotation.x, moved.rotation.y, moved.rotation.z, moved.rotation.w) == (
                pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w)


def test_the_shipped_rviz_and_foxglove_configs_show_the_display_topics():
    """The configs name the topics the display publishes (they cannot be opened here: no
    rviz2, no Foxglove), with subscriptions the display's publishers match."""
    import json
    from importlib.resources import files

    import yaml

    from fleet_display.display_node import MARKERS_TOPIC, TF_TOPIC
    config = files('fleet_bringup') / 'config'
    rviz = yaml.safe_load((config / 'fleet.rviz').read_text())['Visualization Manager']
    assert rviz['Global Options']['Fixed Frame'] == 'world'
    displays = {d['Class'].split('/')[-1]: d for d in rviz['Displays']}
    assert displays['MarkerArray']['Topic']['Value'] == MARKERS_TOPIC
    assert displays['MarkerArray']['Topic']['Reliability Policy'] == 'Best Effort'  # matches either mode
    assert 'TF' in displays and TF_TOPIC == '/tf'  # RViz reads /tf itself
    poses = [d['Topic']['Value'] for d in rviz['Displays'] if d['Class'].endswith('/Pose')]
    assert poses == [f'/uav{i}/pose' for i in range(7)]
    layout = json.loads((config / 'foxglove_layout.json').read_text())
    topics = layout['configById']['3D!fleet']['topics']
    assert {MARKERS_TOPIC, *poses} <= set(topics)
