"""Display node: the fleet for RViz and Foxglove, off the control loops.

Subscribes every vehicle's ``odom_throttle`` (the odometry of planner ticks) and
``reference_pose``, and ``/parameter_events`` (the planner's R and d as they change).
Publishes ``/fleet/markers`` (visualization_msgs/MarkerArray), ``<vehicle>/pose``
(geometry_msgs/PoseStamped), frame ``world``, and ``/tf`` (tf2_msgs/TFMessage: world ->
``<vehicle>/base_link`` of every vehicle), at ``display.rate`` Hz of simulated time:
in lockstep at the first planner tick of each display period, once every vehicle's
odometry and reference of that tick are in (so a bag holds the same frames every run,
each stamped with its tick); in realtime on a wall-clock timer, with the newest of each.
Markers, by namespace (id: the vehicle's index in ``vehicles``): ``body`` (a disc at the
vehicle's pose), ``heading`` (an arrow along the body x axis), ``label``, ``trail``,
``reference``; and id 0 of ``formation_circle`` (radius R around the leader) and
``waypoint`` (the leader's current waypoint). The first array starts with DELETEALL,
which clears a previous run's markers. Nothing here feeds back into the fleet: the node
is in no lockstep barrier and the observers do not wait for it.
Parameters: ``vehicles``, ``leader``, ``mission``, ``formation.radius`` (0: no formation),
``display.rate``, ``display.trail``, ``sample_time``, ``planner_period``, ``mode``,
``wait_for_start``.
"""
from __future__ import annotations

from fleet_common.process_setup import prepare_process

prepare_process()  # first: one OpenBLAS thread and the CPU affinity, before any thread starts

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterEvent
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_parameter_events
from std_msgs.msg import ColorRGBA
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from fleet_common.executor import BatchedSubscriptions
from fleet_common.messages import WORLD_FRAME, stamp_msg
from fleet_common.node_main import run_node
from fleet_common.publishers import counted_publisher, handlerless_subscription
from fleet_common.qos import TF_QOS, qos_for, with_depth
from fleet_common.ros_parameters import declare, declare_fleet, declare_timing
from fleet_common.start_gate import StartGate
from fleet_common.timing import SimClock
from fleet_common.wire import POSE_FIELDS, WireLayout, odometry_reader, pose_layout, pose_reader, transforms_layout
from fleet_display.scene import DisplayParams, MarkerSlot, Scene, SceneFrame, slot_numbers
from formation_planner.mission import LeaderMission
from formation_planner.potential_field import formation_radius

MARKERS_TOPIC = '/fleet/markers'
TF_TOPIC = '/tf'
READER_DEPTH = 100  # planner ticks a busy display may fall behind before it skips frames
BATCH_PERIOD = 0.05  # wall s between the reads of its subscriptions
LEADER_COLOR = ColorRGBA(r=0.85, g=0.2, b=0.15, a=1.0)
FOLLOWER_COLOR = ColorRGBA(r=0.15, g=0.45, b=0.85, a=1.0)
CIRCLE_COLOR = ColorRGBA(r=0.3, g=0.7, b=0.3, a=0.8)
BODY_DIAMETER = 0.5  # m: two arm lengths of the paper's frame
HEADING_LENGTH = 0.4  # m


SHAPES = {'body': (Marker.CYLINDER, (BODY_DIAMETER, BODY_DIAMETER, 0.06)),
          'arrow': (Marker.ARROW, (HEADING_LENGTH, 0.05, 0.05)), 'text': (Marker.TEXT_VIEW_FACING, (0.0, 0.0, 0.2)),
          'line': (Marker.LINE_STRIP, (0.03, 0.0, 0.0)), 'sphere': (Marker.SPHERE, (0.15, 0.15, 0.15)),
          'cube': (Marker.CUBE, (0.2, 0.2, 0.2))}


def slot_color(slot: MarkerSlot, leader: str) -> ColorRGBA:
    if slot.vehicle is None:
        return CIRCLE_COLOR if slot.namespace == 'formation_circle' else LEADER_COLOR
    color = LEADER_COLOR if slot.vehicle == leader else FOLLOWER_COLOR
    return ColorRGBA(r=color.r, g=color.g, b=color.b, a=0.5) if slot.namespace == 'reference' else color


def build_markers(slots: list[MarkerSlot], numbers, stamp_ns: int, leader: str,
                  clear_first: bool = False) -> MarkerArray:
    """The MarkerArray of ``slots`` with ``numbers`` (``scene.slot_numbers``); with
    ``clear_first`` it starts with DELETEALL (a display's first array)."""
    markers = []
    if clear_first:
        clear = Marker(action=Marker.DELETEALL)
        clear.header.frame_id = WORLD_FRAME
        clear.header.stamp = stamp_msg(stamp_ns)
        markers.append(clear)
    at = 0
    for slot in slots:
        kind, scale = SHAPES[slot.shape]
        marker = Marker(ns=slot.namespace, id=slot.index, type=kind, action=Marker.ADD,
                        color=slot_color(slot, leader), lifetime=Duration(), frame_locked=False)
        marker.header.frame_id = WORLD_FRAME
        marker.header.stamp = stamp_msg(stamp_ns)
        marker.scale.x, marker.scale.y, marker.scale.z = scale
        p, o = marker.pose.position, marker.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in numbers[at:at + 7])
        at += 7
        if slot.shape == 'text':
            marker.text = slot.vehicle
        points = np.asarray(numbers[at:at + 3 * slot.points], dtype=float).reshape(-1, 3)
        marker.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
        at += 3 * slot.points
        markers.append(marker)
    return MarkerArray(markers=markers)


def markers_layout(slots: list[MarkerSlot], leader: str) -> WireLayout:
    """The serialized MarkerArray of ``slots``, with every stamp and number rewritable."""
    count = sum(7 + 3 * slot.points for slot in slots)
    template = build_markers(slots, np.zeros(count), 0, leader)
    fields, stamps = [], []
    for i, slot in enumerate(slots):
        stamps.append(f'markers[{i}].header.stamp')
        fields += [f'markers[{i}].{name}' for name in POSE_FIELDS]
        fields += [f'markers[{i}].points[{j}].{a}' for j in range(slot.points) for a in 'xyz']
    return WireLayout(template, fields, stamps)


class DisplayNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('display', **kwargs)
        self.vehicles, self.leader, mission = declare_fleet(self)
        mission = LeaderMission.optional(mission)
        radius = declare(self, 'formation.radius', 0.0, 'R at the start, the circle drawn around the leader '
                         '[m]; 0: no formation. Follows the planner\'s formation.radius and spacing as they change',
                         value_range=(0.0, 1e3))
        self.params = DisplayParams(
            rate=declare(self, 'display.rate', DisplayParams.rate, 'frames per second of simulated time [Hz]',
                         value_range=(0.0, 1e3)),
            trail=declare(self, 'display.trail', DisplayParams.trail, "seconds of each vehicle's path drawn [s]",
                          value_range=(0.0, 1e3)))
        self.mode = declare(self, 'mode', 'lockstep', "'lockstep' (frames at planner ticks) or 'realtime'")
        sample_time, planner_period = declare_timing(self)
        wait_for_start = declare(self, 'wait_for_start', False,
                                 'under fleet run: publish nothing before /fleet/start and every endpoint matched')
        if self.mode not in ('lockstep', 'realtime'):
            raise ValueError(f"mode: expected 'lockstep' or 'realtime', got {self.mode!r}")
        if not self.params.enabled:
            raise ValueError('display.rate: must be > 0 for the display node to run, got 0')
        clock = SimClock.from_seconds(sample_time, planner_period)
        self.params.check_against(planner_period)
        self.followers = len(self.vehicles) - 1
        self.scene = Scene(self.vehicles, self.leader, mission, radius or None, self.params,
                           clock.planner_period_ticks * clock.sample_time_ns, lockstep=self.mode == 'lockstep')
        self.markers_wire = markers_layout(self.scene.slots, self.leader)
        self.gate = StartGate(self, wait_for_start)
        lockstep = self.mode == 'lockstep'
        qos = qos_for(self.mode)
        self.markers_pub = counted_publisher(self, MarkerArray, MARKERS_TOPIC, with_depth(qos, 20), False)
        self.pose_pubs = {v: counted_publisher(self, PoseStamped, f'/{v}/pose', with_depth(qos, 20), lockstep)
                          for v in self.vehicles}
        self.pose_wire = pose_layout()
        self.tf_pub = counted_publisher(self, TFMessage, TF_TOPIC, TF_QOS, False)
        self.tf_wire = transforms_layout([f'{v}/base_link' for v in self.vehicles])
        self.cleared = False
        self.odom_readers = {v: odometry_reader(f'{v}/base_link') for v in self.vehicles}
        self.reference_reader = pose_reader()
        reader_qos = with_depth(qos, READER_DEPTH)
        # taken in batches: a planner tick's messages arrive together, and one wake-up per
        # message was most of this node's CPU
        batch = BatchedSubscriptions(self, BATCH_PERIOD)
        for vehicle in self.vehicles:
            batch.add(handlerless_subscription(self, Odometry, f'/{vehicle}/odom_throttle',
                                               lambda data, v=vehicle: self.on_odometry(v, data), reader_qos, raw=True))
            batch.add(handlerless_subscription(self, PoseStamped, f'/{vehicle}/reference_pose',
                                               lambda data, v=vehicle: self.on_reference(v, data), reader_qos, raw=True))
        self.create_subscription(ParameterEvent, '/parameter_events', self.on_parameter_event,
                                 qos_profile_parameter_events)
        if not lockstep:
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(1.0 / self.params.rate, self.on_timer, clock=steady)
        self.get_logger().info(f'display up: {self.mode}, {self.params.rate:g} Hz, markers on {MARKERS_TOPIC}')

    def on_odometry(self, vehicle: str, data: bytes) -> None:
        if self.gate.hold(self.on_odometry, vehicle, data):
            return
        odometry = self.odom_readers[vehicle].read(data)
        self.show(self.scene.on_odometry(vehicle, odometry.stamp_ns, odometry.values))

    def on_reference(self, vehicle: str, data: bytes) -> None:
        if self.gate.hold(self.on_reference, vehicle, data):
            return
        reference = self.reference_reader.read(data)
        self.show(self.scene.on_reference(vehicle, reference.stamp_ns, reference.values))

    def on_parameter_event(self, event: ParameterEvent) -> None:
        if event.node != '/planner' or not self.followers:
            return
        for parameter in event.changed_parameters:
            value = parameter.value.double_value
            if parameter.name == 'formation.radius' and value > 0:
                self.scene.set_radius(value)
            elif parameter.name == 'formation.spacing' and value > 0 and self.followers >= 2:
                self.scene.set_radius(formation_radius(value, self.followers))

    def on_timer(self) -> None:
        frame = self.scene.latest_frame(self.get_clock().now().nanoseconds) if self.gate.open else None
        if frame is not None:
            self.show([frame])

    def show(self, frames: list[SceneFrame]) -> None:
        for frame in frames:
            numbers = slot_numbers(frame, self.scene.slots)
            if self.cleared:
                self.markers_pub.publish(self.markers_wire.encode(frame.stamp_ns, numbers))
            else:  # once: the array that clears what a previous run left on screen
                self.markers_pub.publish(build_markers(self.scene.slots, numbers, frame.stamp_ns, self.leader,
                                                       clear_first=True))
                self.cleared = True
            poses = [(*frame.bodies[v].position, *frame.bodies[v].orientation) for v in self.vehicles]
            for vehicle, pose in zip(self.vehicles, poses):
                self.pose_pubs[vehicle].publish(self.pose_wire.encode(frame.stamp_ns, pose))
            self.tf_pub.publish(self.tf_wire.encode(frame.stamp_ns, np.ravel(poses)))


def main(args=None) -> None:
    run_node(DisplayNode, args)


if __name__ == '__main__':
    main()
