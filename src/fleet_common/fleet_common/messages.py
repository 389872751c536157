"""Conversions between ROS 2 messages and the pure types (no rclpy needed, only messages).

Topic contract (README, "Topics"): ``<ns>/odom`` nav_msgs/Odometry, ``<ns>/cmd_wrench``
geometry_msgs/WrenchStamped, ``<ns>/reference_pose`` geometry_msgs/PoseStamped,
``<ns>/rotor_speeds`` sensor_msgs/JointState, ``<ns>/controller_state``
fleet_msgs/ControllerState (``src/fleet_msgs``), ``/tf`` tf2_msgs/TFMessage, ``/clock``.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TransformStamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage

from fleet_msgs.msg import ControllerState

from .state_odometry import OdometryFields, euler_from_quaternion, quaternion_from_euler
from .timing import NS_PER_S, split_stamp

WORLD_FRAME = 'world'
ROTOR_NAMES = ['rotor_1', 'rotor_2', 'rotor_3', 'rotor_4']


def stamp_msg(stamp_ns: int) -> Time:
    sec, nanosec = split_stamp(stamp_ns)
    return Time(sec=sec, nanosec=nanosec)


def stamp_ns_of(stamp: Time) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


def odometry_message(fields: OdometryFields, stamp_ns: int, child_frame: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child_frame
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = fields.position
    q.x, q.y, q.z, q.w = fields.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    v.x, v.y, v.z = fields.linear_velocity_body
    w.x, w.y, w.z = fields.angular_velocity_body
    return msg


def odometry_fields(msg: Odometry) -> OdometryFields:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    return OdometryFields((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), (v.x, v.y, v.z), (w.x, w.y, w.z))


def wrench_message(u: Sequence[float], stamp_ns: int, frame: str) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = frame
    msg.wrench.force.z = float(u[0])
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(u[1]), float(u[2]), float(u[3]))
    return msg


def wrench_input(msg: WrenchStamped) -> np.ndarray:
    """(u1, u2, u3, u4); force.x/y must be zero for this model (a quadrotor pushes along z)."""
    w = msg.wrench
    return np.array([w.force.z, w.torque.x, w.torque.y, w.torque.z])


def pose_numbers(reference: Sequence[float]) -> tuple[float, ...]:
    """Position (x, y, z) and orientation (x, y, z, w) of the pose a reference
    (x, y, z, yaw) stands for, in ``wire.POSE_FIELDS`` order."""
    return (float(reference[0]), float(reference[1]), float(reference[2]),
            *quaternion_from_euler(0.0, 0.0, float(reference[3])))


def pose_message(reference: Sequence[float], stamp_ns: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose_numbers(reference)
    return msg


def pose_message_numbers(msg: PoseStamped) -> tuple[float, ...]:
    """The numbers of :func:`pose_numbers` as a message carries them."""
    p, o = msg.pose.position, msg.pose.orientation
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def reference_from_pose_numbers(numbers: Sequence[float]) -> np.ndarray:
    """(x, y, z, yaw) of a reference pose's :func:`pose_numbers`; roll and pitch of the
    orientation are ignored, and yaw is NaN unless the quaternion is a unit one."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in numbers)
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
        return np.array([x, y, z, math.nan])
    return np.array([x, y, z, euler_from_quaternion((qx, qy, qz, qw))[2]])


def pose_reference(msg: PoseStamped) -> np.ndarray:
    """(x, y, z, yaw) of a reference pose message (:func:`reference_from_pose_numbers`)."""
    return reference_from_pose_numbers(pose_message_numbers(msg))


# the numbers of a ControllerState, in the message's order (fsmc_controller.law's
# CONTROLLER_STATE_MESSAGE_FIELDS names the same, tested)
CONTROLLER_STATE_VALUES = tuple(name for name in ControllerState.get_fields_and_field_types() if name != 'header')


def controller_state_message(values: Sequence[float], stamp_ns: int, frame: str) -> ControllerState:
    """A ``<ns>/controller_state`` of ``values`` in ``CONTROLLER_STATE_VALUES`` order."""
    if len(values) != len(CONTROLLER_STATE_VALUES):
        raise ValueError(f'ControllerState: expected {len(CONTROLLER_STATE_VALUES)} values, got {len(values)}')
    msg = ControllerState()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = frame
    for name, value in zip(CONTROLLER_STATE_VALUES, values):
        setattr(msg, name, float(value))
    return msg


def controller_state_values(msg) -> np.ndarray:
    """The numbers of a ControllerState (rclpy's or rosbags'), in ``CONTROLLER_STATE_VALUES`` order."""
    return np.array([getattr(msg, name) for name in CONTROLLER_STATE_VALUES], dtype=float)


def transforms_message(child_frames: Sequence[str], poses: Sequence[Sequence[float]], stamp_ns: int) -> TFMessage:
    """``/tf``: world -> each child frame at its pose (x, y, z, qx, qy, qz, qw), one stamp."""
    msg = TFMessage()
    for child, pose in zip(child_frames, poses, strict=True):
        transform = TransformStamped()
        transform.header.stamp = stamp_msg(stamp_ns)
        transform.header.frame_id = WORLD_FRAME
        transform.child_frame_id = child
        t, r = transform.transform.translation, transform.transform.rotation
        t.x, t.y, t.z, r.x, r.y, r.z, r.w = (float(v) for v in pose)
        msg.transforms.append(transform)
    return msg


def rotor_speeds_message(speeds: Sequence[float], stamp_ns: int, frame: str) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp_msg(stamp_ns)
    msg.header.frame_id = frame
    msg.name = ROTOR_NAMES
    msg.velocity = [float(v) for v in speeds]
    return msg
