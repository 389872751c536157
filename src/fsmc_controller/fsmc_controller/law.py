"""The control law of Section III-A, one compiled function per equation (scalars or
arrays), and the two kernels that string them together for one sample of one member:
:func:`law_inputs` (reference filters' outputs, errors: Eqs. 14-15, 37, 41) and
:func:`law_outputs` (surfaces, u1, theta_d / phi_d, u2-u4: Eqs. 16, 32-33, 38-44). Both
work on the named groups of arrays of :mod:`fsmc_controller.batch_kernel`.
"""
from __future__ import annotations

import math

import numpy as np

from fleet_common.jit import kernel
from fsmc_dynamics.model import INPUT_FIELDS, STATE_FIELDS

from .filters import second_order_acceleration

MIN_COS_TILT = 0.2  # 1/(cos phi cos theta) in Eq. 32 is capped at 5 near a flip
MIN_VERTICAL_ACCELERATION = 0.5  # m/s^2, keeps P_z + g of Eqs. 38-39 away from 0


@kernel
def smooth_sign(s: np.ndarray | float, eps: float) -> np.ndarray | float:
    """sgn(s) ~ s / (|s| + eps), the paper's boundary layer (Section III-B, eps = 0.005)."""
    return s / (np.abs(s) + eps)


@kernel
def sliding_surface(e_dot, frac_e, e, lam, rho):
    """s = e' + lambda D^alpha e + rho e (Eq. 16 for z, Eq. 40 for phi, theta, psi)."""
    return e_dot + lam * frac_e + rho * e


@kernel
def altitude_virtual_control(z_d_ddot, frac_e_dot, e_dot, s, lam, rho, k, eps):
    """P_z = z_d'' - lambda_z D^alpha e_z' - rho_z e_z' - k_z sgn(s_z) (Eq. 33)."""
    return z_d_ddot - lam * frac_e_dot - rho * e_dot - k * smooth_sign(s, eps)


@kernel
def thrust_command(p_z, phi, theta, mass, gravity):
    """u1 = m / (cos phi cos theta) (P_z + g) (Eq. 32; Eq. 21 + Eq. 25).

    The tilt factor is floored at ``MIN_COS_TILT`` so a vehicle near a flip is not asked
    for unbounded thrust.
    """
    tilt = np.maximum(np.cos(phi) * np.cos(theta), MIN_COS_TILT)
    return mass / tilt * (p_z + gravity)


@kernel
def attitude_torque(inertia, angle_d_ddot, frac_e_dot, e_dot, s, lam, rho, k, eps):
    """u = I (angle_d'' - lambda D^alpha e' - rho e' - k sgn(s)) (Eqs. 42, 43, 44)."""
    return inertia * (angle_d_ddot - lam * frac_e_dot - rho * e_dot - k * smooth_sign(s, eps))


@kernel
def pd_acceleration(acc_d, e, e_dot, kp, kd):
    """a = x_d'' - K_d e_x' - K_p e_x, the PD numerator of Eq. 38 (and of Eq. 39 for y)."""
    return acc_d - kd * e_dot - kp * e


@kernel
def tilt_reference(acceleration, vertical_acceleration):
    """atan(a / (P_z + g)): theta_d of Eq. 38 from a_x, and -phi_d of Eq. 39 from a_y."""
    return np.arctan(acceleration / vertical_acceleration)


DIAGNOSTIC_FIELDS = (
    'e_x', 'e_y', 'e_z', 'e_phi', 'e_theta', 'e_psi',
    's_z', 's_phi', 's_theta', 's_psi',
    'x_d', 'y_d', 'z_d', 'psi_d', 'phi_d', 'theta_d',
    'u1_raw', 'u2_raw', 'u3_raw', 'u4_raw',
)
DIAGNOSTIC_FLAGS = ('saturated_u1', 'saturated_u2', 'saturated_u3', 'saturated_u4', 'safe_mode')
CONTROLLER_STATE_FIELDS = DIAGNOSTIC_FIELDS + DIAGNOSTIC_FLAGS
# <ns>/controller_state also carries the state the step measured and the command it sent,
# so that observers need no other topic of the tick (README: topics)
CONTROLLER_STATE_MESSAGE_FIELDS = CONTROLLER_STATE_FIELDS + STATE_FIELDS + INPUT_FIELDS


SATURATED_START = len(DIAGNOSTIC_FIELDS)  # columns of the four saturation flags
SAFE_MODE_COLUMN = len(CONTROLLER_STATE_FIELDS) - 1


@kernel
def law_inputs(b, state, reference, arrays, scratch):
    """Steps 1-2 of a sample for member ``b`` of ``arrays`` (a ``ControllerArrays``):
    the errors (Eqs. 14-15, 37, 41) into ``scratch.e_pos`` and ``scratch.e_vel``, the
    reference accelerations into ``scratch.ref_acc`` (x, y, z, psi) and the D^alpha
    inputs into ``scratch.channels`` (e, e' per axis z, phi, theta, psi, interleaved)."""
    ref, att = arrays.reference, arrays.attitude
    ref_value, ref_rate = ref.value[b], ref.rate[b]
    e_pos, e_vel, ref_acc, channels = scratch.e_pos, scratch.e_vel, scratch.ref_acc, scratch.channels
    for i in range(3):
        e_pos[i] = state[i] - ref_value[i]  # e_x, e_y, e_z (Eqs. 14, 37)
        e_vel[i] = state[6 + i] - ref_rate[i]
    for i in range(4):
        ref_acc[i] = second_order_acceleration(ref.bandwidth[b, i], ref.damping[b, i], ref_value[i], ref_rate[i],
                                               reference[i])
    att_value, att_rate = att.value[b], att.rate[b]
    channels[0], channels[1] = e_pos[2], e_vel[2]
    channels[2], channels[3] = state[3] - att_value[0], state[9] - att_rate[0]
    channels[4], channels[5] = state[4] - att_value[1], state[10] - att_rate[1]
    channels[6] = (state[5] - ref_value[3] + math.pi) % (2.0 * math.pi) - math.pi  # Eq. 41, wrapped
    channels[7] = state[11] - ref_rate[3]


@kernel
def law_outputs(b, state, arrays, scratch, diag):
    """Steps 3-5 for member ``b``, from ``scratch`` as :func:`law_inputs` and the
    fractional operator (``scratch.frac``: D^alpha of each channel) left it: surfaces
    into ``scratch.surfaces``, u1 (Eqs. 16, 32-33), theta_d / phi_d (Eqs. 38-39) into
    ``scratch.attitude_raw``, u2-u4 (Eqs. 40, 42-44) into ``scratch.u_raw``, and the
    first ``len(DIAGNOSTIC_FIELDS)`` values of ``diag``."""
    gains, constants, att = arrays.gains, arrays.limits.constants, arrays.attitude
    lam, rho, k, kp, kd, eps = gains.lam[b], gains.rho[b], gains.k[b], gains.kp[b], gains.kd[b], gains.eps[b]
    frac, channels, s, u_raw = scratch.frac, scratch.channels, scratch.surfaces, scratch.u_raw
    e_pos, e_vel, ref_acc, attitude_raw = scratch.e_pos, scratch.e_vel, scratch.ref_acc, scratch.attitude_raw
    mass, gravity = constants[0], constants[4]
    for a in range(4):
        s[a] = sliding_surface(channels[2 * a + 1], frac[2 * a], channels[2 * a], lam[a], rho[a])
    p_z = altitude_virtual_control(ref_acc[2], frac[1], channels[1], s[0], lam[0], rho[0], k[0], eps)
    u_raw[0] = thrust_command(p_z, state[3], state[4], mass, gravity)
    vertical = max(p_z + gravity, MIN_VERTICAL_ACCELERATION)
    # PD loop in the heading frame; with psi = 0 these are exactly Eqs. 38-39
    c_psi, s_psi = math.cos(state[5]), math.sin(state[5])
    ax = pd_acceleration(ref_acc[0], e_pos[0], e_vel[0], kp[0], kd[0])
    ay = pd_acceleration(ref_acc[1], e_pos[1], e_vel[1], kp[1], kd[1])
    theta_d_raw = tilt_reference(c_psi * ax + s_psi * ay, vertical)  # Eq. 38
    phi_d_raw = -tilt_reference(-s_psi * ax + c_psi * ay, vertical)  # Eq. 39
    attitude_raw[0] = min(max(phi_d_raw, -gains.max_tilt), gains.max_tilt)
    attitude_raw[1] = min(max(theta_d_raw, -gains.max_tilt), gains.max_tilt)
    for i in range(3):
        if i < 2:
            angle_acc = second_order_acceleration(att.bandwidth[b, i], att.damping[b, i], att.value[b, i],
                                                  att.rate[b, i], attitude_raw[i])
        else:
            angle_acc = ref_acc[3]
        a = i + 1
        u_raw[a] = attitude_torque(constants[1 + i], angle_acc, frac[2 * a + 1], channels[2 * a + 1], s[a],
                                   lam[a], rho[a], k[a], eps)  # Eqs. 42-44
    # DIAGNOSTIC_FIELDS order
    diag[0], diag[1], diag[2] = e_pos[0], e_pos[1], e_pos[2]
    diag[3], diag[4], diag[5] = channels[2], channels[4], channels[6]
    ref_value = arrays.reference.value[b]
    for a in range(4):
        diag[6 + a] = s[a]
        diag[10 + a] = ref_value[a]
        diag[16 + a] = u_raw[a]
    diag[14], diag[15] = att.value[b, 0], att.value[b, 1]
