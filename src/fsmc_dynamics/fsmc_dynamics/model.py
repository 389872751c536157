"""Rigid-body quadrotor model of the paper, Eqs. 6-11, and a fixed-step RK4 integrator.

State vector (12), world frame ENU, z up (REP 103), Euler angles ZYX (yaw psi, pitch
theta, roll phi) as in the paper::

    [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot, psi_dot]

Input vector ``u = [u1, u2, u3, u4]``: total thrust [N] and the three torques [N m].
The paper models the angular dynamics directly in Euler-angle rates (Eqs. 9-11); we
keep that exactly so results compare with the paper.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fleet_common.jit import kernel
from fleet_common.state_odometry import STATE_SIZE
from fleet_common.validation import ConfigError, require_limits, require_non_negative, require_positive

from .mixer import inverse_mixer_matrix, mixer_matrix
from .perturbation import Perturbation, perturbation_kernel, perturbation_tables

X, Y, Z, PHI, THETA, PSI = range(6)
POSITION = slice(0, 3)
ANGLES = slice(3, 6)
VELOCITY = slice(6, 9)
ANGLE_RATES = slice(9, 12)
STATE_FIELDS = ('x', 'y', 'z', 'phi', 'theta', 'psi', 'x_dot', 'y_dot', 'z_dot', 'phi_dot', 'theta_dot', 'psi_dot')
INPUT_FIELDS = ('u1', 'u2', 'u3', 'u4')
INPUT_SATURATIONS = ('wrench', 'rotors')


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of one quadrotor (Section III-B), validated at construction.

    ``thrust_coefficient`` (k_F) and ``drag_coefficient`` (k_M) are not given by the
    paper; the defaults are plausible for a 1.4 kg, 0.25 m-arm frame with 10-inch
    propellers: hover needs 633 rad/s per rotor (about 6000 rpm) and k_M/k_F = 16 mm.
    The paper does not bound u4; we use +-1 N m, well above the 0.4 N m that the
    yaw switching gain (I_zz k_psi) can ask for, so it only acts on wild commands.

    ``input_saturation``: ``'wrench'`` (the paper's) clips each of u1..u4 to its limits;
    ``'rotors'`` then also holds the wrench inside what four rotors can produce: the
    mixer's squared rotor speeds are clipped to [0, ``max_rotor_speed``^2] and mixed
    back. The paper's torque limits are far outside that envelope: at hover this rotor
    set gives at most about 1.7 N m of roll or pitch torque and 0.22 N m of yaw torque.
    ``max_rotor_speed`` 0 means the speed at which four rotors give ``thrust_limits``'
    upper bound (937 rad/s here).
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
    input_saturation: str = 'wrench'
    max_rotor_speed: float = 0.0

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
        if self.input_saturation not in INPUT_SATURATIONS:
            raise ConfigError(f'input_saturation: expected one of {list(INPUT_SATURATIONS)}, '
                              f'got {self.input_saturation!r}')
        require_non_negative('max_rotor_speed', self.max_rotor_speed)

    @property
    def rotor_speed_limit(self) -> float:
        """[rad/s]: ``max_rotor_speed``, or the speed of four rotors giving the thrust limit."""
        if self.max_rotor_speed > 0.0:
            return self.max_rotor_speed
        return math.sqrt(self.thrust_limits[1] / (4.0 * self.thrust_coefficient))

    @property
    def input_limits(self) -> tuple[np.ndarray, np.ndarray]:
        limits = (self.thrust_limits, self.roll_torque_limits, self.pitch_torque_limits,
                  self.yaw_torque_limits)
        return np.array([lo for lo, _ in limits]), np.array([hi for _, hi in limits])

    @property
    def hover_thrust(self) -> float:
        return self.mass * self.gravity

    @property
    def safe_input(self) -> np.ndarray:
        """The documented safe command: hover thrust, no torque."""
        return np.array([self.hover_thrust, 0.0, 0.0, 0.0])


def model_constants(params: QuadrotorParams) -> np.ndarray:
    """[m, Ixx, Iyy, Izz, g]: what the compiled kernels need of the parameters."""
    return np.array([params.mass, *params.inertia, params.gravity])


@kernel
def derivative_kernel(state: np.ndarray, u: np.ndarray, nu: np.ndarray, constants: np.ndarray,
                      out: np.ndarray) -> None:
    """Eqs. 6-11 for one vehicle: ``out`` = d state / dt (see :func:`state_derivative`)."""
    mass, ixx, iyy, izz, gravity = constants[0], constants[1], constants[2], constants[3], constants[4]
    phi, theta, psi = state[3], state[4], state[5]
    phi_dot, theta_dot, psi_dot = state[9], state[10], state[11]
    thrust_per_mass = u[0] / mass
    c_phi, s_phi = math.cos(phi), math.sin(phi)
    c_theta, s_theta = math.cos(theta), math.sin(theta)
    c_psi, s_psi = math.cos(psi), math.sin(psi)
    for i in range(6):
        out[i] = state[6 + i]
    out[6] = (c_phi * s_theta * c_psi + s_phi * s_psi) * thrust_per_mass + nu[0]  # Eq. 6
    out[7] = (c_phi * s_theta * s_psi - s_phi * c_psi) * thrust_per_mass + nu[1]  # Eq. 7
    out[8] = -gravity + c_phi * c_theta * thrust_per_mass + nu[2]  # Eq. 8
    out[9] = theta_dot * psi_dot * (iyy - izz) / ixx + u[1] / ixx + nu[3]  # Eq. 9
    out[10] = phi_dot * psi_dot * (izz - ixx) / iyy + u[2] / iyy + nu[4]  # Eq. 10
    out[11] = phi_dot * theta_dot * (ixx - iyy) / izz + u[3] / izz + nu[5]  # Eq. 11


def state_derivative(params: QuadrotorParams, state: np.ndarray, u: np.ndarray,
                     nu: np.ndarray) -> np.ndarray:
    """Time derivative of the state, Eqs. 6-11, with perturbation accelerations ``nu``.

    ``nu = [nu_x, nu_y, nu_z, nu_phi, nu_theta, nu_psi]`` (m/s^2 and rad/s^2). Works on
    one state (12,) or a batch (B, 12) with inputs (B, 4) and perturbations (B, 6).
    """
    state, u, nu = (np.asarray(a, dtype=float) for a in (state, u, nu))
    rows = state.reshape(-1, STATE_SIZE)
    inputs = np.broadcast_to(u, rows.shape[:1] + (4,))
    nus = np.broadcast_to(nu, rows.shape[:1] + (6,))
    out = np.empty_like(rows)
    constants = model_constants(params)
    for i in range(rows.shape[0]):
        derivative_kernel(rows[i], np.ascontiguousarray(inputs[i]), np.ascontiguousarray(nus[i]), constants, out[i])
    return out.reshape(state.shape)


RK4_SCRATCH_ROWS = 6


@kernel
def rk4_kernel(state: np.ndarray, u: np.ndarray, terms: np.ndarray, t: float, h: float, substeps: int,
               constants: np.ndarray, scratch: np.ndarray) -> None:
    """Classical fourth-order Runge-Kutta from ``t`` to ``t + h`` in ``substeps`` steps, in
    place, holding ``u``; nu(t) from the perturbation ``terms`` (Eq. 46 per term).
    ``scratch`` is (RK4_SCRATCH_ROWS, 12) working memory."""
    n = state.shape[0]
    step = h / substeps
    k1, k2, k3, k4, stage = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    nu = scratch[5, :6]
    for i in range(substeps):
        t0 = t + i * step
        perturbation_kernel(terms, t0, nu)
        derivative_kernel(state, u, nu, constants, k1)
        perturbation_kernel(terms, t0 + 0.5 * step, nu)
        for j in range(n):
            stage[j] = state[j] + 0.5 * step * k1[j]
        derivative_kernel(stage, u, nu, constants, k2)
        for j in range(n):
            stage[j] = state[j] + 0.5 * step * k2[j]
        derivative_kernel(stage, u, nu, constants, k3)
        perturbation_kernel(terms, t0 + step, nu)
        for j in range(n):
            stage[j] = state[j] + step * k3[j]
        derivative_kernel(stage, u, nu, constants, k4)
        for j in range(n):
            state[j] = state[j] + (step / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


def envelope_table(params: QuadrotorParams) -> np.ndarray:
    """What :func:`saturate_input` needs: [rotors? (0/1), max squared rotor speed, the
    mixer matrix (16, row-major), its inverse (16)]."""
    return np.concatenate([[1.0 if params.input_saturation == 'rotors' else 0.0, params.rotor_speed_limit ** 2],
                           mixer_matrix(params).ravel(), inverse_mixer_matrix(params).ravel()])


@kernel
def saturate_input(command: np.ndarray, low: np.ndarray, high: np.ndarray, envelope: np.ndarray,
                   applied: np.ndarray) -> None:
    """``applied`` = ``command`` clipped to the wrench limits and, with the rotor
    envelope on (``envelope_table``), to the squared rotor speeds [0, w_max^2]."""
    for j in range(4):
        applied[j] = min(max(command[j], low[j]), high[j])
    if envelope[0] == 0.0:
        return
    squared = np.empty(4)
    for i in range(4):
        value = 0.0
        for j in range(4):
            value += envelope[18 + 4 * i + j] * applied[j]
        squared[i] = min(max(value, 0.0), envelope[1])
    for i in range(4):
        value = 0.0
        for j in range(4):
            value += envelope[2 + 4 * i + j] * squared[j]
        applied[i] = value


@kernel
def advance_kernel(states: np.ndarray, inputs: np.ndarray, low: np.ndarray, high: np.ndarray,
                   envelope: np.ndarray, terms: np.ndarray, t: float, h: float, substeps: int,
                   constants: np.ndarray, applied: np.ndarray) -> None:
    """Every row of ``states`` over [t, t + h] with its input saturated and held (ZOH)."""
    scratch = np.empty((RK4_SCRATCH_ROWS, states.shape[1]))
    for b in range(states.shape[0]):
        saturate_input(inputs[b], low, high, envelope, applied[b])
        rk4_kernel(states[b], applied[b], terms[b], t, h, substeps, constants, scratch)


@dataclass
class Quadrotor:
    """One simulated vehicle, or a batch (state (B, 12), one perturbation per row or one
    for all): state, held (saturated) input and perturbation profile.

    ``advance`` integrates with the input held constant (zero-order hold), which is what
    a sampled controller applies to the physical vehicle.
    """

    params: QuadrotorParams
    state: np.ndarray
    perturbation: Perturbation | Sequence[Perturbation] = field(default_factory=Perturbation)
    substeps: int = 1

    def __post_init__(self) -> None:
        self.state = np.array(self.state, dtype=float)
        if self.state.shape[-1:] != (STATE_SIZE,) or self.state.ndim > 2:
            raise ConfigError(f'state: expected {STATE_SIZE} values (or a batch of them), '
                              f'got shape {self.state.shape}')
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigError(f'substeps: must be an integer >= 1, got {self.substeps!r}')
        rows = 1 if self.state.ndim == 1 else self.state.shape[0]
        profiles = ([self.perturbation] * rows if isinstance(self.perturbation, Perturbation)
                    else list(self.perturbation))
        if len(profiles) != rows:
            raise ConfigError(f'perturbation: expected 1 or {rows} profiles, got {len(profiles)}')
        self.terms = perturbation_tables(profiles)
        self.applied_input = np.zeros(self.state.shape[:-1] + (4,))
        self._constants = model_constants(self.params)
        self._low, self._high = self.params.input_limits
        self._envelope = envelope_table(self.params)
        self.inverse_mixer = self._envelope[18:].reshape(4, 4)  # M^-1, for the rotor speeds

    def advance(self, t: float, h: float, u: np.ndarray) -> np.ndarray:
        """Integrate from ``t`` to ``t + h`` holding the saturated input ``u``."""
        states = self.state.reshape(-1, STATE_SIZE)
        inputs = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=float), states.shape[:1] + (4,)))
        applied = np.empty_like(inputs)
        advance_kernel(states, inputs, self._low, self._high, self._envelope, self.terms, float(t), float(h),
                       self.substeps, self._constants, applied)
        self.applied_input = applied.reshape(self.state.shape[:-1] + (4,))
        return self.state

    def kernel_arrays(self) -> 'ModelArrays':
        """The batch as the compiled loops take it; ``state`` moves on in place."""
        return ModelArrays(self.state.reshape(-1, STATE_SIZE), self.terms, self.substeps, self._constants,
                           self._low, self._high, self._envelope)


ModelArrays = namedtuple('ModelArrays', 'state terms substeps constants low high envelope')
ModelArrays.__doc__ = """A batch of vehicles for a compiled loop: state (B, 12), the perturbation
tables per row (``perturbation_tables``), RK4 substeps per sample, [m, Ixx, Iyy, Izz, g]
(``model_constants``), the input saturation low, high (4,) and the rotor envelope
(``envelope_table``)."""


def initial_state(position: tuple[float, float, float], yaw: float = 0.0) -> np.ndarray:
    """A vehicle at rest at ``position`` with heading ``yaw``."""
    state = np.zeros(STATE_SIZE)
    state[POSITION] = position
    state[PSI] = yaw
    return state
