"""Conversions between the model state and the nav_msgs/Odometry fields (REP 103/105).

Odometry carries the pose in ``world`` and the twist in the child (body) frame, so
Euler-angle rates travel as body rates (p, q, r). The offline simulator passes every
state through the same round trip as the distributed run, which keeps both bit-equal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import STATE_SIZE

QUATERNION_NORM_TOLERANCE = 1e-3


class InvalidMeasurement(ValueError):
    """A message cannot be turned into a state; the message says which field and why."""


@dataclass(frozen=True)
class OdometryFields:
    """The numbers of an Odometry message: pose in world, twist in the body frame."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    linear_velocity_body: tuple[float, float, float]
    angular_velocity_body: tuple[float, float, float]


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body to world (the rotation behind Eqs. 6-8)."""
    c_phi, s_phi = math.cos(phi), math.sin(phi)
    c_th, s_th = math.cos(theta), math.sin(theta)
    c_psi, s_psi = math.cos(psi), math.sin(psi)
    return np.array([
        [c_psi * c_th, c_psi * s_th * s_phi - s_psi * c_phi, c_psi * s_th * c_phi + s_psi * s_phi],
        [s_psi * c_th, s_psi * s_th * s_phi + c_psi * c_phi, s_psi * s_th * c_phi - c_psi * s_phi],
        [-s_th, c_th * s_phi, c_th * c_phi],
    ])


def quaternion_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the ZYX rotation."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def euler_from_quaternion(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(phi, theta, psi) of a unit quaternion (x, y, z, w); yaw in (-pi, pi]."""
    x, y, z, w = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def body_rates_from_euler_rates(phi: float, theta: float, rates: np.ndarray) -> np.ndarray:
    phi_dot, theta_dot, psi_dot = rates
    return np.array([
        phi_dot - math.sin(theta) * psi_dot,
        math.cos(phi) * theta_dot + math.sin(phi) * math.cos(theta) * psi_dot,
        -math.sin(phi) * theta_dot + math.cos(phi) * math.cos(theta) * psi_dot,
    ])


def euler_rates_from_body_rates(phi: float, theta: float, body: np.ndarray) -> np.ndarray:
    p, q, r = body
    c_th = math.cos(theta)
    lateral = q * math.sin(phi) + r * math.cos(phi)
    return np.array([p + lateral * math.tan(theta), q * math.cos(phi) - r * math.sin(phi), lateral / c_th])


def odometry_from_state(state: np.ndarray) -> OdometryFields:
    phi, theta, psi = state[3], state[4], state[5]
    rotation = rotation_matrix(phi, theta, psi)
    return OdometryFields(
        position=tuple(float(v) for v in state[0:3]),
        orientation=quaternion_from_euler(phi, theta, psi),
        linear_velocity_body=tuple(float(v) for v in rotation.T @ state[6:9]),
        angular_velocity_body=tuple(float(v) for v in body_rates_from_euler_rates(phi, theta, state[9:12])),
    )


def state_from_odometry(fields: OdometryFields) -> np.ndarray:
    """The 12-state of the model from odometry; raises :class:`InvalidMeasurement`."""
    numbers = (*fields.position, *fields.orientation, *fields.linear_velocity_body,
               *fields.angular_velocity_body)
    names = ('pose.position.x', 'pose.position.y', 'pose.position.z', 'pose.orientation.x',
             'pose.orientation.y', 'pose.orientation.z', 'pose.orientation.w',
             'twist.linear.x', 'twist.linear.y', 'twist.linear.z',
             'twist.angular.x', 'twist.angular.y', 'twist.angular.z')
    for name, value in zip(names, numbers):
        if not math.isfinite(value) or abs(value) > 1e6:
            raise InvalidMeasurement(f'{name} = {value!r} is not a finite, physical value')
    norm = math.sqrt(sum(v * v for v in fields.orientation))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise InvalidMeasurement(f'pose.orientation has norm {norm:.6g}, expected a unit quaternion')
    phi, theta, psi = euler_from_quaternion(fields.orientation)
    if abs(math.cos(theta)) < 1e-6:
        raise InvalidMeasurement(f'pitch {theta!r} rad is at the Euler singularity')
    rotation = rotation_matrix(phi, theta, psi)
    state = np.empty(STATE_SIZE)
    state[0:3] = fields.position
    state[3:6] = (phi, theta, psi)
    state[6:9] = rotation @ np.asarray(fields.linear_velocity_body)
    state[9:12] = euler_rates_from_body_rates(phi, theta, np.asarray(fields.angular_velocity_body))
    return state


def measured_state(state: np.ndarray) -> np.ndarray:
    """What a controller sees of ``state`` after the odometry round trip."""
    return state_from_odometry(odometry_from_state(state))

