"""The sampled FSMC + PD controller (:class:`FsmcController`) of a batch of vehicles or
GA candidates: its gains, filters and fractional memory, stepped by the compiled
:func:`fsmc_controller.batch_kernel.controller_member_step`.

Order of one step (sample time h, input held until the next sample):
1. reference filters give (x_d, x_d', x_d'') for x, y, z, psi;
2. errors e = measured - desired (Eqs. 14-15, 37, 41) and their D^alpha (one call);
3. sliding surfaces (Eqs. 16, 40); P_z and u1 (Eqs. 32-33);
4. theta_d, phi_d from the PD loop (Eqs. 38-39), through the attitude differentiator;
5. u2, u3, u4 (Eqs. 42-44); saturation (Section III-B limits).

The equations are in :mod:`fsmc_controller.law`, the configuration in
:mod:`fsmc_controller.config`.
"""
from __future__ import annotations

import numba
import numpy as np

from fsmc_dynamics.model import QuadrotorParams, model_constants

from .batch_kernel import (
    ControllerArrays,
    FilterArrays,
    FractionalArrays,
    GainArrays,
    LimitArrays,
    controller_step_kernel,
    make_step_scratch,
)
from .config import ControllerConfig, FsmcGains, PdGains
from .filters import SecondOrderFilter
from .fractional import (
    GRUNWALD_LETNIKOV,
    OUSTALOUP,
    make_fractional_derivative,
)
from .law import CONTROLLER_STATE_FIELDS, DIAGNOSTIC_FIELDS, SAFE_MODE_COLUMN, SATURATED_START, law_inputs, law_outputs


def diagnostics_dict(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The diagnostics of ``CONTROLLER_STATE_FIELDS`` rows by name (flags as booleans)."""
    diag = {name: rows[:, i] for i, name in enumerate(DIAGNOSTIC_FIELDS)}
    diag['saturated'] = rows[:, SATURATED_START:SATURATED_START + 4] != 0.0
    diag['safe_mode'] = rows[:, SAFE_MODE_COLUMN] != 0.0
    return diag


class FsmcController:
    """Sampled FSMC + PD controller for a batch of ``batch`` vehicles (or GA candidates).

    ``step(state, reference, t)``: ``state`` is the model's 12-state as measured,
    ``reference`` is (x_r, y_r, z_r, psi_r) before filtering. Returns the saturated
    command (u1, u2, u3, u4) and a diagnostics dict (``DIAGNOSTIC_FIELDS`` plus
    ``saturated`` per input and ``safe_mode``); ``last_diagnostics`` holds the same as
    rows in ``CONTROLLER_STATE_FIELDS`` order.

    Safe command: when the state or reference holds a NaN/Inf, or the law yields a
    non-finite value, that member gets hover thrust m g with zero torques, its filters
    and fractional memory are not updated, and ``safe_mode`` is True (its diagnostics
    are NaN when the inputs were not finite). A single-vehicle call may pass 1-D arrays
    and gets 1-D arrays back.
    """

    def __init__(self, params: QuadrotorParams, config: ControllerConfig, batch: int = 1) -> None:
        self.params = params
        self.config = config
        self.batch = batch
        h = config.sample_time
        gains = config.fsmc
        self._lambda = np.broadcast_to(gains.per_axis('lambda'), (batch, 4)).copy()
        self._rho = np.broadcast_to(gains.per_axis('rho'), (batch, 4)).copy()
        self._k = np.broadcast_to(gains.per_axis('k'), (batch, 4)).copy()
        self._eps = np.full(batch, float(gains.eps))
        pd = config.pd
        self._kp = np.stack(np.broadcast_arrays(np.asarray(pd.kp_x, float), np.asarray(pd.kp_y, float)), -1)
        self._kd = np.stack(np.broadcast_arrays(np.asarray(pd.kd_x, float), np.asarray(pd.kd_y, float)), -1)
        self._kp = np.broadcast_to(self._kp, (batch, 2)).copy()
        self._kd = np.broadcast_to(self._kd, (batch, 2)).copy()
        alpha = np.broadcast_to(np.atleast_1d(np.asarray(gains.alpha, float)), (batch,))
        # channels per member: D^alpha e and D^alpha e' for z, phi, theta, psi
        options = ({'order': config.oustaloup_order, 'band': tuple(config.oustaloup_band)}
                   if config.fractional_method == 'oustaloup' else {'memory': config.gl_memory})
        self.fractional = make_fractional_derivative(config.fractional_method, np.repeat(alpha, 8), h,
                                                     channels=batch * 8, **options)
        self._method = OUSTALOUP if config.fractional_method == 'oustaloup' else GRUNWALD_LETNIKOV
        self.reference_filter = SecondOrderFilter(np.tile(config.reference_bandwidth, batch),
                                                  config.reference_damping, h, batch * 4)
        self.attitude_filter = SecondOrderFilter(config.attitude_filter_bandwidth,
                                                 config.attitude_filter_damping, h, batch * 2)
        self.initialised = np.zeros(batch, dtype=bool)
        self._kernel_key: tuple = ()
        self._kernel_args: tuple = ()
        self._compiled_step = None  # controller_step_kernel for these argument types
        self._constants = model_constants(params)
        self._u_low, self._u_high = params.input_limits
        self._safe = params.safe_input
        self.last_diagnostics = np.zeros((batch, len(CONTROLLER_STATE_FIELDS)))

    def kernel_arguments(self) -> ControllerArrays:
        """The ``ControllerArrays`` the compiled step works on (views of this controller's
        arrays, which move on in place); built again only when one of the state arrays was
        replaced (it costs as much as the control law)."""
        ref = self.reference_filter.kernel_arrays()
        att = self.attitude_filter.kernel_arrays()
        fractional = self.fractional.kernel_arrays()
        key = tuple(map(id, (*ref, *att, *fractional, self.initialised)))
        if key != self._kernel_key:
            self._kernel_key, self._kernel_args = key, self._build_kernel_arguments(ref, att)
            self._compiled_step = None
        return self._kernel_args

    def _run_step_kernel(self, states: np.ndarray, references: np.ndarray, commands: np.ndarray) -> None:
        """``controller_step_kernel`` on this controller's arrays. The compiled function is
        looked up once per argument types and called directly: numba's dispatcher types a
        nested namedtuple in Python on every call, which costs as much as the step itself
        (a controller node's step 11 us -> 21 us; ``make bench`` and tests/test_fsmc.py
        guard it). ``states``, ``references`` and ``commands`` are C-contiguous float64 (B, n)."""
        arrays = self.kernel_arguments()
        if self._compiled_step is None:
            types = tuple(numba.typeof(a) for a in (states, references, arrays, commands, self.last_diagnostics))
            self._compiled_step = controller_step_kernel.compile(types)
        self._compiled_step(states, references, arrays, commands, self.last_diagnostics)

    def _build_kernel_arguments(self, ref: tuple, att: tuple) -> ControllerArrays:
        batch = self.batch
        by_member = [(batch, 4), (batch, 4), (batch, 4, 2, 2), (batch, 4, 2), (batch, 4), (batch, 4)]
        reference = FilterArrays(*(array.reshape(shape) for array, shape in zip(ref, by_member)))
        attitude = FilterArrays(*(array.reshape((batch, 2) + shape[2:]) for array, shape in zip(att, by_member)))
        unused, unused_scalars = np.zeros((batch, 8, 1)), np.zeros((batch, 8))
        if self._method == GRUNWALD_LETNIKOV:
            history, weights, scale, count = self.fractional.kernel_arrays()
            fractional = FractionalArrays(self._method, unused, unused, unused, unused, unused_scalars,
                                          history.reshape(batch, 8, -1), weights.reshape(batch, 8, -1),
                                          scale.reshape(batch, 8), count.reshape(batch, 8))
        else:
            state, decay, gain_in, residues, feedthrough = self.fractional.kernel_arrays()
            n = state.shape[1]
            fractional = FractionalArrays(self._method, state.reshape(batch, 8, n), decay.reshape(batch, 8, n),
                                          gain_in.reshape(batch, 8, n), residues.reshape(batch, 8, n),
                                          feedthrough.reshape(batch, 8), unused, unused, unused_scalars,
                                          np.zeros((batch, 8), dtype=np.int64))
        gains = GainArrays(self._lambda, self._rho, self._k, self._kp, self._kd, self._eps,
                           float(self.config.max_tilt))
        limits = LimitArrays(self._constants, self._u_low, self._u_high, self._safe)
        return ControllerArrays(self.initialised, reference, attitude, gains, limits, fractional)

    def set_member_gains(self, member: int, fsmc: FsmcGains, pd: PdGains) -> None:
        """Member ``member`` flies ``fsmc`` and ``pd`` (scalar gains) from its next step on.

        lambda, rho, k, eps and the PD gains take effect at once; the filters keep their
        state. A new alpha rebuilds that member's fractional operator for the new order:
        Grunwald-Letnikov keeps its history (past inputs, valid for any order) and applies
        the new weights to it; the Oustaloup filter's states belong to the old poles, so
        they restart from zero, as at start-up (D^alpha of the current error then starts
        with the t^-alpha transient of a step)."""
        self._lambda[member] = fsmc.per_axis('lambda')
        self._rho[member] = fsmc.per_axis('rho')
        self._k[member] = fsmc.per_axis('k')
        self._eps[member] = float(fsmc.eps)
        self._kp[member] = (float(pd.kp_x), float(pd.kp_y))
        self._kd[member] = (float(pd.kd_x), float(pd.kd_y))
        rows = slice(8 * member, 8 * member + 8)  # its 8 channels: D^alpha e and e' of 4 axes
        if np.any(self.fractional.alpha[rows] != float(fsmc.alpha)):
            self.fractional.set_alpha(rows, float(fsmc.alpha))

    def reserve(self, samples: int) -> None:
        """Make room for ``samples`` more samples (full-memory Grunwald-Letnikov grows)."""
        if self._method == GRUNWALD_LETNIKOV:
            self.fractional.reserve(samples)

    def step(self, state: np.ndarray, reference: np.ndarray, t: float = 0.0):
        single = np.ndim(state) == 1
        states = np.atleast_2d(np.array(state, dtype=float))  # fresh, C-contiguous, writable
        references = np.atleast_2d(np.array(reference, dtype=float))
        if states.shape != (self.batch, 12) or references.shape != (self.batch, 4):
            raise ValueError(f'step: expected state ({self.batch}, 12) and reference ({self.batch}, 4), '
                             f'got {states.shape} and {references.shape}')
        self.reserve(1)
        commands = np.empty((self.batch, 4))
        self._run_step_kernel(states, references, commands)
        diag = diagnostics_dict(self.last_diagnostics)
        if single:
            return commands[0], {key: value[0] for key, value in diag.items()}
        return commands, diag

    def step_row(self, state: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One vehicle's step without the diagnostics dict (the controller node's path):
        the command (4,) and its ``CONTROLLER_STATE_FIELDS`` row (a view of
        ``last_diagnostics``). Same numbers as :meth:`step` (test)."""
        if self.batch != 1:
            raise ValueError(f'step_row: a controller of one vehicle, this one has {self.batch}')
        states = np.array(state, dtype=float).reshape(1, 12)  # fresh, C-contiguous, writable
        references = np.array(reference, dtype=float).reshape(1, 4)
        self.reserve(1)
        commands = np.empty((1, 4))
        self._run_step_kernel(states, references, commands)
        return commands[0], self.last_diagnostics[0]

    def law(self, state: np.ndarray, reference: np.ndarray, fractional) -> tuple[np.ndarray, np.ndarray]:
        """The raw command and raw attitude reference of member 0 with D^alpha from
        ``fractional.step`` (the continuous reference plugs its ODE-owned filter in here);
        nothing of this controller moves on."""
        arrays, scratch = self.kernel_arguments(), make_step_scratch()
        state = np.ascontiguousarray(state, dtype=float)
        law_inputs(0, state, np.ascontiguousarray(reference, dtype=float), arrays, scratch)
        scratch.frac[:] = fractional.step(scratch.channels.copy())
        law_outputs(0, state, arrays, scratch, np.empty(len(CONTROLLER_STATE_FIELDS)))
        return scratch.u_raw.copy(), scratch.attitude_raw.copy()
