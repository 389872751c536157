"""Rotor mixer of the paper (Section II-A): u = M [w1^2, w2^2, w3^2, w4^2]^T.

F_i = k_F w_i^2, M_i = k_M w_i^2; rotors 1 and 3 lie on the body x axis, 2 and 4 on y.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the model builds its rotor envelope from this mixer
    from .model import QuadrotorParams


def mixer_matrix(params: QuadrotorParams) -> np.ndarray:
    """The 4x4 matrix of the paper mapping squared rotor speeds to (u1, u2, u3, u4)."""
    kf, km, arm = params.thrust_coefficient, params.drag_coefficient, params.arm_length
    return np.array([
        [kf, kf, kf, kf],
        [0.0, arm * kf, 0.0, -arm * kf],
        [-arm * kf, 0.0, arm * kf, 0.0],
        [km, -km, km, -km],
    ])


def inverse_mixer_matrix(params: QuadrotorParams) -> np.ndarray:
    """M^-1: the squared rotor speeds that realise (u1, u2, u3, u4)."""
    return np.linalg.inv(mixer_matrix(params))


def wrench_from_rotor_speeds(params: QuadrotorParams, rotor_speeds: np.ndarray) -> np.ndarray:
    """(u1, u2, u3, u4) produced by rotor speeds [rad/s] (the forward mixer)."""
    speeds = np.asarray(rotor_speeds, dtype=float)
    return mixer_matrix(params) @ (speeds * speeds)


def rotor_speeds_from_wrench(params: QuadrotorParams, u: np.ndarray,
                             inverse: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """Rotor speeds [rad/s] that realise ``u``, and whether any had to be clipped.

    A command outside what four pushing rotors can produce asks for a negative squared
    speed; that rotor is set to zero speed (it cannot reverse) and the flag is True, so
    the realised wrench then differs from the command. Speeds are non-negative.
    ``inverse``: :func:`inverse_mixer_matrix` of ``params`` where the caller holds it (a
    vehicle's, ``Quadrotor.inverse_mixer``: inverting M on every tick cost 40 us).
    """
    inverse = inverse_mixer_matrix(params) if inverse is None else inverse
    squared = inverse @ np.asarray(u, dtype=float)
    clipped = bool(squared.min() < 0.0)
    return np.sqrt(np.maximum(squared, 0.0)), clipped
