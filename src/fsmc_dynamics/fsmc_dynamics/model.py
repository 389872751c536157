"""Rigid-body quadrotor model of the paper, Eqs. 6-11, and a fixed-step RK4 integrator.

State vector (12), world frame ENU, z up (REP 103), Euler angles ZYX (yaw psi, pitch
theta, roll phi) as in the paper::

    [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot, psi_dot]

Input vector ``u = [u1, u2, u3, u4]``: total thrust [N] and the three torques [N m].
The paper models the angular dynamics directly in Euler-angle rates (Eqs. 9-11); we
keep that exactly so results compare with the paper.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .validation import ConfigError, require_limits, require_positive

STATE_SIZE = 12
X, Y, Z, PHI, THETA, PSI = range(6)
POSITION = slice(0, 3)
ANGLES = slice(3, 6)
VELOCITY = slice(6, 9)
ANGLE_RATES = slice(9, 12)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of one quadrotor (Section III-B), validated at construction.

    ``thrust_coefficient`` (k_F) and ``drag_coefficient`` (k_M) are not given by the
    paper; the defaults are plausible for a 1.4 kg, 0.25 m-arm frame with 10-inch
    propellers: hover needs 633 rad/s per rotor (about 6000 rpm) and k_M/k_F = 16 mm.
    The paper does not bound u4; we use +-1 N m, well above the 0.4 N m that the
    yaw switching gain (I_zz k_psi) can ask for, so it only acts on wild commands.
    """

    mass: float = 1.4
    inertia: tuple[float, float, float] = (0.02, 0.02, 0.04)
    gravity: float = 9.81
    arm_length: float = 0.25
    thrust_coefficient: float = 8.55e-6
    drag_coefficient: float = 1.37e-7
    thrust_limits: tuple[float, float] = (0.0, 30.0)
    roll_torque_limits: tuple[float, float] = (-10.0, 10.0)
    pitch_torque_limits: tuple[float, float] = (-10.0, 10.0)
    yaw_torque_limits: tuple[float, float] = (-1.0, 1.0)

    def __post_init__(self) -> None:
        require_positive('mass', self.mass)
        if len(tuple(self.inertia)) != 3:
            raise ConfigError(f'inertia: expected 3 values (Ixx, Iyy, Izz), got {self.inertia!r}')
        for axis, value in zip(('Ixx', 'Iyy', 'Izz'), self.inertia):
            require_positive(f'inertia.{axis}', value)
        object.__setattr__(self, 'inertia', tuple(float(v) for v in self.inertia))
        require_positive('gravity', self.gravity)
        require_positive('arm_length', self.arm_length)
        require_positive('thrust_coefficient', self.thrust_coefficient)
        require_positive('drag_coefficient', self.drag_coefficient)
        for name in ('thrust_limits', 'roll_torque_limits', 'pitch_torque_limits',
                     'yaw_torque_limits'):
            object.__setattr__(self, name, require_limits(name, getattr(self, name)))
        if self.thrust_limits[0] < 0.0:
            raise ConfigError(f'thrust_limits: rotors cannot pull, lower limit must be >= 0, '
                              f'got {list(self.thrust_limits)!r}')

    @property
    def input_limits(self) -> tuple[np.ndarray, np.ndarray]:
        limits = (self.thrust_limits, self.roll_torque_limits, self.pitch_torque_limits,
                  self.yaw_torque_limits)
        return np.array([lo for lo, _ in limits]), np.array([hi for _, hi in limits])

    @property
    def hover_thrust(self) -> float:
        return self.mass * self.gravity


def saturate_input(params: QuadrotorParams, u: np.ndarray) -> np.ndarray:
    """Clip ``u`` to the actuator limits of Section III-B (u1 in [0, 30] N, ...)."""
    low, high = params.input_limits
    return np.clip(u, low, high)


def state_derivative(params: QuadrotorParams, state: np.ndarray, u: np.ndarray,
                     nu: np.ndarray) -> np.ndarray:
    """Time derivative of the state, Eqs. 6-11, with perturbation accelerations ``nu``.

    ``nu = [nu_x, nu_y, nu_z, nu_phi, nu_theta, nu_psi]`` (m/s^2 and rad/s^2). Works on
    one state (12,) or a batch (B, 12) with inputs (B, 4) and perturbations (B, 6).
    """
    phi, theta, psi = state[..., PHI], state[..., THETA], state[..., PSI]
    phi_dot, theta_dot, psi_dot = state[..., 9], state[..., 10], state[..., 11]
    ixx, iyy, izz = params.inertia
    thrust_per_mass = u[..., 0] / params.mass
    c_phi, s_phi = np.cos(phi), np.sin(phi)
    c_theta, s_theta = np.cos(theta), np.sin(theta)
    c_psi, s_psi = np.cos(psi), np.sin(psi)
    derivative = np.empty_like(state)
    derivative[..., 0:6] = state[..., 6:12]
    derivative[..., 6] = (c_phi * s_theta * c_psi + s_phi * s_psi) * thrust_per_mass + nu[..., 0]  # Eq. 6
    derivative[..., 7] = (c_phi * s_theta * s_psi - s_phi * c_psi) * thrust_per_mass + nu[..., 1]  # Eq. 7
    derivative[..., 8] = -params.gravity + c_phi * c_theta * thrust_per_mass + nu[..., 2]  # Eq. 8
    derivative[..., 9] = theta_dot * psi_dot * (iyy - izz) / ixx + u[..., 1] / ixx + nu[..., 3]  # Eq. 9
    derivative[..., 10] = phi_dot * psi_dot * (izz - ixx) / iyy + u[..., 2] / iyy + nu[..., 4]  # Eq. 10
    derivative[..., 11] = phi_dot * theta_dot * (ixx - iyy) / izz + u[..., 3] / izz + nu[..., 5]  # Eq. 11
    return derivative


def rk4_step(derivative: Callable[[float, np.ndarray], np.ndarray], t: float,
             state: np.ndarray, h: float) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step of size ``h``."""
    k1 = derivative(t, state)
    k2 = derivative(t + 0.5 * h, state + 0.5 * h * k1)
    k3 = derivative(t + 0.5 * h, state + 0.5 * h * k2)
    k4 = derivative(t + h, state + h * k3)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass
class Quadrotor:
    """One simulated vehicle (or a batch: state (B, 12), perturbation giving (B, 6)):
    state, held (saturated) input and perturbation profile.

    ``advance`` integrates with the input held constant (zero-order hold), which is what
    a sampled controller applies to the physical vehicle.
    """

    params: QuadrotorParams
    state: np.ndarray
    perturbation: Callable[[float], np.ndarray] = field(default=lambda t: np.zeros(6))
    substeps: int = 1

    def __post_init__(self) -> None:
        self.state = np.asarray(self.state, dtype=float).copy()
        if self.state.shape[-1:] != (STATE_SIZE,):
            raise ConfigError(f'state: expected {STATE_SIZE} values (or a batch of them), '
                              f'got shape {self.state.shape}')
        if self.substeps < 1:
            raise ConfigError(f'substeps: must be >= 1, got {self.substeps!r}')
        self.applied_input = np.zeros(self.state.shape[:-1] + (4,))

    def advance(self, t: float, h: float, u: np.ndarray) -> np.ndarray:
        """Integrate from ``t`` to ``t + h`` holding the saturated input ``u``."""
        self.applied_input = saturate_input(self.params, np.asarray(u, dtype=float))
        applied = self.applied_input

        def rhs(time: float, x: np.ndarray) -> np.ndarray:
            return state_derivative(self.params, x, applied, self.perturbation(time))

        step = h / self.substeps
        for i in range(self.substeps):
            self.state = rk4_step(rhs, t + i * step, self.state, step)
        return self.state


def initial_state(position: tuple[float, float, float], yaw: float = 0.0) -> np.ndarray:
    """A vehicle at rest at ``position`` with heading ``yaw``."""
    state = np.zeros(STATE_SIZE)
    state[POSITION] = position
    state[PSI] = yaw
    return state
