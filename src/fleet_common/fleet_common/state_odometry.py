"""Conversions between the model state and the nav_msgs/Odometry fields (REP 103/105).

Odometry carries the pose in ``world`` and the twist in the child (body) frame, so
Euler-angle rates travel as body rates (p, q, r). The offline simulator passes every
state through the same round trip as the distributed run, which keeps both bit-equal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .jit import kernel

# the model's state as odometry carries it: x, y, z, phi, theta, psi and their rates
STATE_SIZE = 12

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


@kernel
def rotation_into(phi: float, theta: float, psi: float, out: np.ndarray) -> None:
    """R = Rz(psi) Ry(theta) Rx(phi), body to world (the rotation behind Eqs. 6-8)."""
    c_phi, s_phi = math.cos(phi), math.sin(phi)
    c_th, s_th = math.cos(theta), math.sin(theta)
    c_psi, s_psi = math.cos(psi), math.sin(psi)
    out[0, 0], out[0, 1], out[0, 2] = c_psi * c_th, c_psi * s_th * s_phi - s_psi * c_phi, c_psi * s_th * c_phi + s_psi * s_phi
    out[1, 0], out[1, 1], out[1, 2] = s_psi * c_th, s_psi * s_th * s_phi + c_psi * c_phi, s_psi * s_th * c_phi - c_psi * s_phi
    out[2, 0], out[2, 1], out[2, 2] = -s_th, c_th * s_phi, c_th * c_phi


@kernel
def quaternion_kernel(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the ZYX rotation."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


@kernel
def euler_kernel(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(phi, theta, psi) of a unit quaternion (x, y, z, w); yaw in (-pi, pi]."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


@kernel
def odometry_numbers(state: np.ndarray, out: np.ndarray) -> None:
    """``out`` (13,): position, quaternion (x, y, z, w), body-frame velocity and body rates
    (p, q, r) of a 12-state: the numbers an Odometry message carries."""
    phi, theta, psi = state[3], state[4], state[5]
    rotation = np.empty((3, 3))
    rotation_into(phi, theta, psi, rotation)
    out[0], out[1], out[2] = state[0], state[1], state[2]
    out[3], out[4], out[5], out[6] = quaternion_kernel(phi, theta, psi)
    for i in range(3):  # R^T v
        out[7 + i] = rotation[0, i] * state[6] + rotation[1, i] * state[7] + rotation[2, i] * state[8]
    phi_dot, theta_dot, psi_dot = state[9], state[10], state[11]
    out[10] = phi_dot - math.sin(theta) * psi_dot
    out[11] = math.cos(phi) * theta_dot + math.sin(phi) * math.cos(theta) * psi_dot
    out[12] = -math.sin(phi) * theta_dot + math.cos(phi) * math.cos(theta) * psi_dot


@kernel
def state_from_numbers(numbers: np.ndarray, out: np.ndarray) -> None:
    """The inverse of :func:`odometry_numbers` (no checks: see :func:`state_from_odometry`)."""
    phi, theta, psi = euler_kernel(numbers[3], numbers[4], numbers[5], numbers[6])
    rotation = np.empty((3, 3))
    rotation_into(phi, theta, psi, rotation)
    out[0], out[1], out[2] = numbers[0], numbers[1], numbers[2]
    out[3], out[4], out[5] = phi, theta, psi
    for i in range(3):  # R v_body
        out[6 + i] = rotation[i, 0] * numbers[7] + rotation[i, 1] * numbers[8] + rotation[i, 2] * numbers[9]
    p, q, r = numbers[10], numbers[11], numbers[12]
    lateral = q * math.sin(phi) + r * math.cos(phi)
    out[9] = p + lateral * math.tan(theta)
    out[10] = q * math.cos(phi) - r * math.sin(phi)
    out[11] = lateral / math.cos(theta)


@kernel
def measured_state_into(state: np.ndarray, numbers: np.ndarray, out: np.ndarray) -> None:
    """What a controller sees of ``state`` after the odometry round trip (no checks)."""
    odometry_numbers(state, numbers)
    state_from_numbers(numbers, out)


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) as a new (3, 3) array."""
    out = np.empty((3, 3))
    rotation_into(float(phi), float(theta), float(psi), out)
    return out


def quaternion_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the ZYX rotation."""
    return quaternion_kernel(float(phi), float(theta), float(psi))


def euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    """(phi, theta, psi) of a unit quaternion (x, y, z, w); yaw in (-pi, pi]."""
    x, y, z, w = q
    return euler_kernel(float(x), float(y), float(z), float(w))


ODOMETRY_FIELD_NAMES = ('pose.position.x', 'pose.position.y', 'pose.position.z', 'pose.orientation.x',
                        'pose.orientation.y', 'pose.orientation.z', 'pose.orientation.w',
                        'twist.linear.x', 'twist.linear.y', 'twist.linear.z',
                        'twist.angular.x', 'twist.angular.y', 'twist.angular.z')


def odometry_array(state: np.ndarray) -> np.ndarray:
    """The 13 odometry numbers of ``state`` in ``ODOMETRY_FIELD_NAMES`` order."""
    numbers = np.empty(13)
    odometry_numbers(np.ascontiguousarray(state, dtype=float), numbers)
    return numbers


def odometry_from_state(state: np.ndarray) -> OdometryFields:
    values = odometry_array(state).tolist()
    return OdometryFields(tuple(values[0:3]), tuple(values[3:7]), tuple(values[7:10]), tuple(values[10:13]))


def odometry_values(fields: OdometryFields) -> tuple[float, ...]:
    """The 13 numbers of ``fields`` in ``ODOMETRY_FIELD_NAMES`` order."""
    return (*fields.position, *fields.orientation, *fields.linear_velocity_body, *fields.angular_velocity_body)


def state_from_odometry(fields: OdometryFields) -> np.ndarray:
    """The 12-state of the model from odometry; raises :class:`InvalidMeasurement`."""
    return state_from_odometry_numbers(odometry_values(fields))


NORM_PROBLEM, SINGULARITY_PROBLEM = 13, 14  # checked_state_from_numbers' codes past the field indices


@kernel
def checked_state_from_numbers(numbers: np.ndarray, out: np.ndarray) -> int:
    """:func:`state_from_numbers` into ``out`` if the 13 numbers are a measurement (then
    -1); else what is wrong, ``out`` unset: the index of the first value not finite or
    beyond 1e6, ``NORM_PROBLEM`` (not a unit quaternion) or ``SINGULARITY_PROBLEM``."""
    for index in range(13):
        if not math.isfinite(numbers[index]) or abs(numbers[index]) > 1e6:
            return index
    norm = math.sqrt(numbers[3] * numbers[3] + numbers[4] * numbers[4] + numbers[5] * numbers[5]
                     + numbers[6] * numbers[6])
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return NORM_PROBLEM
    if abs(math.cos(euler_kernel(numbers[3], numbers[4], numbers[5], numbers[6])[1])) < 1e-6:
        return SINGULARITY_PROBLEM
    state_from_numbers(numbers, out)
    return -1


def state_from_odometry_numbers(numbers: Sequence[float]) -> np.ndarray:
    """:func:`state_from_odometry` of the 13 numbers in ``ODOMETRY_FIELD_NAMES`` order;
    raises :class:`InvalidMeasurement` naming the field and value."""
    numbers = np.ascontiguousarray(numbers, dtype=np.float64)
    if numbers.shape != (13,):
        raise InvalidMeasurement(f'expected the 13 odometry numbers, got shape {numbers.shape}')
    state = np.empty(STATE_SIZE)
    problem = checked_state_from_numbers(numbers, state)
    if problem < 0:
        return state
    if problem < NORM_PROBLEM:
        raise InvalidMeasurement(f'{ODOMETRY_FIELD_NAMES[problem]} = {float(numbers[problem])!r} is not a finite, '
                                 'physical value')
    orientation = numbers[3:7].tolist()
    if problem == NORM_PROBLEM:
        norm = math.sqrt(sum(v * v for v in orientation))
        raise InvalidMeasurement(f'pose.orientation has norm {norm:.6g}, expected a unit quaternion')
    theta = euler_from_quaternion(orientation)[1]
    raise InvalidMeasurement(f'pitch {theta!r} rad is at the Euler singularity')


def measured_state(state: np.ndarray) -> np.ndarray:
    """What a controller sees of ``state`` after the odometry round trip."""
    return state_from_odometry(odometry_from_state(state))
