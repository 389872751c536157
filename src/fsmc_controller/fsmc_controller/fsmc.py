"""The fractional sliding mode controller (z and attitude) and the PD position loop.

Equations of Section III-A, one compiled function each (they take scalars or arrays);
:func:`controller_member_step` strings them together for one member of a batch
(vehicles of a fleet, or GA candidates) and :class:`FsmcController` holds the batch's
gains, filters and fractional memory with its own sample time.

Order of one step (sample time h, input held until the next sample):
1. reference filters give (x_d, x_d', x_d'') for x, y, z, psi;
2. errors e = measured - desired (Eqs. 14-15, 37, 41) and their D^alpha (one call);
3. sliding surfaces (Eqs. 16, 40); P_z and u1 (Eqs. 32-33);
4. theta_d, phi_d from the PD loop (Eqs. 38-39), through the attitude differentiator;
5. u2, u3, u4 (Eqs. 42-44); saturation (Section III-B limits).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from fsmc_dynamics.jit import kernel
from fsmc_dynamics.model import INPUT_FIELDS, STATE_FIELDS, QuadrotorParams, model_constants
from fsmc_dynamics.validation import ConfigError

from .filters import SecondOrderFilter, second_order_acceleration, second_order_update
from .fractional import (GRUNWALD_LETNIKOV, OUSTALOUP, gl_commit, gl_output, make_fractional_derivative,
                         oustaloup_commit, oustaloup_output, validate_alpha)

AXES = ('z', 'phi', 'theta', 'psi')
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


def _gain_array(name: str, value: Any, positive: bool = True) -> np.ndarray:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    bad = ~np.isfinite(array) | ((array <= 0.0) if positive else (array < 0.0))
    if np.any(bad):
        raise ConfigError(f'{name}: must be {"> 0" if positive else ">= 0"} and finite, '
                          f'got {array[bad][0]!r}')
    return array


@dataclass(frozen=True)
class FsmcGains:
    """lambda, rho, k per axis (z, phi, theta, psi), the common order alpha and eps.

    Defaults are the paper's Table 1 (alpha is swept there; 0.5 is our default). Each
    value may be a scalar or an array with one entry per batch member.
    """

    lambda_z: Any = 7.0
    lambda_phi: Any = 1.0
    lambda_theta: Any = 1.0
    lambda_psi: Any = 7.0
    rho_z: Any = 1.0
    rho_phi: Any = 1.0
    rho_theta: Any = 1.0
    rho_psi: Any = 1.0
    k_z: Any = 10.0
    k_phi: Any = 1.5
    k_theta: Any = 1.5
    k_psi: Any = 10.0
    alpha: Any = 0.5
    eps: float = 0.005

    def __post_init__(self) -> None:
        for item in fields(self):
            if item.name == 'alpha':
                validate_alpha(self.alpha)
            else:
                _gain_array(item.name, getattr(self, item.name))

    def per_axis(self, prefix: str) -> np.ndarray:
        """(…, 4) array of ``prefix`` gains for z, phi, theta, psi."""
        return np.stack(np.broadcast_arrays(*(np.asarray(getattr(self, f'{prefix}_{a}'), dtype=float)
                                              for a in AXES)), axis=-1)


@dataclass(frozen=True)
class PdGains:
    """x-y PD loop gains of Eqs. 38-39 (Table 1 defaults)."""

    kp_x: Any = 30.0
    kd_x: Any = 5.0
    kp_y: Any = 30.0
    kd_y: Any = 5.0

    def __post_init__(self) -> None:
        for item in fields(self):
            _gain_array(item.name, getattr(self, item.name), positive=False)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller needs besides the vehicle model.

    ``reference_bandwidth`` (rad/s) of the critically damped reference low-pass filters
    for (x, y, z, psi); ``attitude_filter_bandwidth`` of the theta_d / phi_d
    differentiator; ``max_tilt`` bounds theta_d and phi_d (rad).
    """

    sample_time: float = 0.001
    fsmc: FsmcGains = field(default_factory=FsmcGains)
    pd: PdGains = field(default_factory=PdGains)
    reference_bandwidth: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0)
    reference_damping: float = 1.0
    attitude_filter_bandwidth: float = 50.0
    attitude_filter_damping: float = 1.0
    max_tilt: float = 0.6
    fractional_method: str = 'oustaloup'
    oustaloup_order: int = 5
    oustaloup_band: tuple[float, float] = (1e-3, 1e3)
    gl_memory: int | None = 2000

    def __post_init__(self) -> None:
        if not (isinstance(self.sample_time, (int, float)) and 0.0 < self.sample_time <= 0.1):
            raise ConfigError(f'sample_time: must be in (0, 0.1] s, got {self.sample_time!r}')
        if len(tuple(self.reference_bandwidth)) != 4:
            raise ConfigError(f'reference_bandwidth: expected 4 values (x, y, z, psi), '
                              f'got {self.reference_bandwidth!r}')
        for i, value in enumerate(self.reference_bandwidth):
            _gain_array(f'reference_bandwidth[{i}]', value)
        for name in ('reference_damping', 'attitude_filter_bandwidth', 'attitude_filter_damping'):
            _gain_array(name, getattr(self, name))
        if not 0.0 < self.max_tilt < 1.5:
            raise ConfigError(f'max_tilt: must be in (0, 1.5) rad, got {self.max_tilt!r}')
        if self.fractional_method not in ('oustaloup', 'grunwald_letnikov'):
            raise ConfigError(f"fractional_method: expected 'oustaloup' or 'grunwald_letnikov', "
                              f'got {self.fractional_method!r}')

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any] | None, where: str = 'controller') -> 'ControllerConfig':
        """Build from a scenario/params mapping; unknown keys are refused by name."""
        spec = dict(spec or {})
        known = {item.name for item in fields(cls)}
        unknown = set(spec) - known
        if unknown:
            raise ConfigError(f'{where}: unknown key(s) {sorted(unknown)}, allowed {sorted(known)}')
        try:
            if 'fsmc' in spec:
                spec['fsmc'] = _sub(FsmcGains, spec['fsmc'], f'{where}.fsmc')
            if 'pd' in spec:
                spec['pd'] = _sub(PdGains, spec['pd'], f'{where}.pd')
            for key in ('reference_bandwidth', 'oustaloup_band'):
                if key in spec:
                    spec[key] = tuple(spec[key])
            return cls(**spec)
        except ConfigError as error:
            message = str(error)
            raise ConfigError(message if message.startswith(where) else f'{where}.{message}') from None
        except TypeError as error:
            raise ConfigError(f'{where}: {error}') from None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, (FsmcGains, PdGains)):
                value = {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
            elif isinstance(value, tuple):
                value = [float(v) for v in value]
            out[item.name] = value
        return out

    def with_gains(self, **overrides: Any) -> 'ControllerConfig':
        """Copy with FSMC/PD gains replaced by name (``lambda_z=...``, ``kp_x=...``)."""
        fsmc_names = {f.name for f in fields(FsmcGains)}
        fsmc = {k: v for k, v in overrides.items() if k in fsmc_names}
        pd = {k: v for k, v in overrides.items() if k not in fsmc_names}
        unknown = set(pd) - {f.name for f in fields(PdGains)}
        if unknown:
            raise ConfigError(f'gains: unknown gene(s) {sorted(unknown)}')
        return replace(self, fsmc=replace(self.fsmc, **fsmc), pd=replace(self.pd, **pd))


def _plain(value: Any) -> Any:
    array = np.asarray(value)
    return float(array) if array.ndim == 0 else array.tolist()


def _sub(kind, spec: Any, where: str):
    if not isinstance(spec, Mapping):
        raise ConfigError(f'{where}: expected a mapping, got {spec!r}')
    known = {item.name for item in fields(kind)}
    unknown = set(spec) - known
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {sorted(unknown)}, allowed {sorted(known)}')
    try:
        return kind(**spec)
    except ConfigError as error:
        raise ConfigError(f'{where}.{error}') from None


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
WORK_SIZE = 10  # law_inputs -> law_outputs: e_pos (3), e_vel (3), reference accelerations (4)
CONTROLLER_SCRATCH = 8 + WORK_SIZE + 8 + 4 + 2 + 4  # working memory of one member step


@kernel
def law_inputs(state, reference, ref_value, ref_rate, ref_bandwidth, ref_damping, att_value, att_rate,
               channels, work):
    """Steps 1-2 of a sample for one member: errors (Eqs. 14-15, 37, 41) into ``channels``
    (e, e' per axis z, phi, theta, psi, interleaved: the D^alpha inputs) and ``work``."""
    for i in range(3):
        work[i] = state[i] - ref_value[i]  # e_x, e_y, e_z (Eqs. 14, 37)
        work[3 + i] = state[6 + i] - ref_rate[i]
    for i in range(4):
        work[6 + i] = second_order_acceleration(ref_bandwidth[i], ref_damping[i], ref_value[i], ref_rate[i],
                                                reference[i])
    channels[0], channels[1] = work[2], work[5]
    channels[2], channels[3] = state[3] - att_value[0], state[9] - att_rate[0]
    channels[4], channels[5] = state[4] - att_value[1], state[10] - att_rate[1]
    channels[6] = (state[5] - ref_value[3] + math.pi) % (2.0 * math.pi) - math.pi  # Eq. 41, wrapped
    channels[7] = state[11] - ref_rate[3]


@kernel
def law_outputs(state, frac, channels, work, ref_value, att_value, att_rate, att_bandwidth, att_damping,
                lam, rho, k, kp, kd, eps, max_tilt, constants, u_raw, attitude_raw, diag, s):
    """Steps 3-5 for one member: surfaces, u1 (Eqs. 16, 32-33), theta_d / phi_d (Eqs.
    38-39), u2-u4 (Eqs. 40, 42-44); fills the raw command, the raw attitude reference and
    the first ``len(DIAGNOSTIC_FIELDS)`` diagnostics."""
    mass, gravity = constants[0], constants[4]  # s (4,) receives the sliding surfaces
    for a in range(4):
        s[a] = sliding_surface(channels[2 * a + 1], frac[2 * a], channels[2 * a], lam[a], rho[a])
    p_z = altitude_virtual_control(work[8], frac[1], channels[1], s[0], lam[0], rho[0], k[0], eps)
    u_raw[0] = thrust_command(p_z, state[3], state[4], mass, gravity)
    vertical = max(p_z + gravity, MIN_VERTICAL_ACCELERATION)
    # PD loop in the heading frame; with psi = 0 these are exactly Eqs. 38-39
    c_psi, s_psi = math.cos(state[5]), math.sin(state[5])
    ax = pd_acceleration(work[6], work[0], work[3], kp[0], kd[0])
    ay = pd_acceleration(work[7], work[1], work[4], kp[1], kd[1])
    theta_d_raw = tilt_reference(c_psi * ax + s_psi * ay, vertical)  # Eq. 38
    phi_d_raw = -tilt_reference(-s_psi * ax + c_psi * ay, vertical)  # Eq. 39
    attitude_raw[0] = min(max(phi_d_raw, -max_tilt), max_tilt)
    attitude_raw[1] = min(max(theta_d_raw, -max_tilt), max_tilt)
    for i in range(3):
        if i < 2:
            angle_acc = second_order_acceleration(att_bandwidth[i], att_damping[i], att_value[i], att_rate[i],
                                                  attitude_raw[i])
        else:
            angle_acc = work[9]
        a = i + 1
        u_raw[a] = attitude_torque(constants[1 + i], angle_acc, frac[2 * a + 1], channels[2 * a + 1], s[a],
                                   lam[a], rho[a], k[a], eps)  # Eqs. 42-44
    # DIAGNOSTIC_FIELDS order
    diag[0], diag[1], diag[2] = work[0], work[1], work[2]
    diag[3], diag[4], diag[5] = channels[2], channels[4], channels[6]
    for a in range(4):
        diag[6 + a] = s[a]
        diag[10 + a] = ref_value[a]
        diag[16 + a] = u_raw[a]
    diag[14], diag[15] = att_value[0], att_value[1]


@kernel
def controller_member_step(b, states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd, ref_bandwidth,
                           ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth, att_damping, lam, rho,
                           k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe, method, frac_a, frac_b,
                           frac_c, frac_d, frac_e, frac_f, commands, diag, scratch):
    """One sample of member ``b`` (see :class:`FsmcController`); the filters and the
    fractional memory move on only when the inputs and the raw command are finite.

    ``frac_a``-``frac_f`` hold the fractional operator's memory per (member, channel):
    Oustaloup (state, decay, input gain, residues, feedthrough, -) or Grunwald-Letnikov
    (history, weights, -, -, h^-alpha, sample count). ``scratch`` is working memory of
    ``CONTROLLER_SCRATCH`` values."""
    state, reference, out = states[b], references[b], diag[b]
    finite = True
    for i in range(state.shape[0]):
        finite = finite and math.isfinite(state[i])
    for i in range(4):
        finite = finite and math.isfinite(reference[i])
    if finite and not initialised[b]:
        # start the filtered reference where the vehicle is, at rest: a first reference
        # far away is then approached smoothly, not as a step
        ref_value[b, 0], ref_value[b, 1], ref_value[b, 2], ref_value[b, 3] = state[0], state[1], state[2], state[5]
        ref_rate[b, :] = 0.0
        att_value[b, :] = 0.0
        att_rate[b, :] = 0.0
        initialised[b] = True
    channels, work = scratch[0:8], scratch[8:8 + WORK_SIZE]
    frac, u_raw = scratch[8 + WORK_SIZE:16 + WORK_SIZE], scratch[16 + WORK_SIZE:20 + WORK_SIZE]
    attitude_raw, surfaces = scratch[20 + WORK_SIZE:22 + WORK_SIZE], scratch[22 + WORK_SIZE:26 + WORK_SIZE]
    ok = finite
    if finite:
        law_inputs(state, reference, ref_value[b], ref_rate[b], ref_bandwidth[b], ref_damping[b], att_value[b],
                   att_rate[b], channels, work)
        for c in range(8):
            if method == OUSTALOUP:
                frac[c] = oustaloup_output(frac_a[b, c], frac_d[b, c], frac_e[b, c], channels[c])
            else:
                frac[c] = gl_output(frac_a[b, c], frac_b[b, c], frac_f[b, c], frac_e[b, c], channels[c])
        law_outputs(state, frac, channels, work, ref_value[b], att_value[b], att_rate[b], att_bandwidth[b],
                    att_damping[b], lam[b], rho[b], k[b], kp[b], kd[b], eps, max_tilt, constants, u_raw,
                    attitude_raw, out, surfaces)
        for i in range(4):
            ok = ok and math.isfinite(u_raw[i])
    else:
        out[:] = math.nan
    if ok:
        for c in range(8):
            if method == OUSTALOUP:
                oustaloup_commit(frac_a[b, c], frac_b[b, c], frac_c[b, c], channels[c])
            else:
                frac_f[b, c] = gl_commit(frac_a[b, c], frac_f[b, c], channels[c])
        for i in range(4):
            ref_value[b, i], ref_rate[b, i] = second_order_update(ref_ad[b, i], ref_bd[b, i], ref_value[b, i],
                                                                  ref_rate[b, i], reference[i])
        for i in range(2):
            att_value[b, i], att_rate[b, i] = second_order_update(att_ad[b, i], att_bd[b, i], att_value[b, i],
                                                                  att_rate[b, i], attitude_raw[i])
    else:
        u_raw[:] = safe
    for i in range(4):
        commands[b, i] = min(max(u_raw[i], u_low[i]), u_high[i])
        out[SATURATED_START + i] = 1.0 if commands[b, i] != u_raw[i] else 0.0
    out[SAFE_MODE_COLUMN] = 0.0 if ok else 1.0


@kernel
def controller_step_kernel(states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd, ref_bandwidth,
                           ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth, att_damping, lam, rho,
                           k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe, method, frac_a, frac_b,
                           frac_c, frac_d, frac_e, frac_f, commands, diag):
    scratch = np.empty(CONTROLLER_SCRATCH)
    for b in range(states.shape[0]):
        controller_member_step(b, states, references, initialised, ref_value, ref_rate, ref_ad, ref_bd,
                               ref_bandwidth, ref_damping, att_value, att_rate, att_ad, att_bd, att_bandwidth,
                               att_damping, lam, rho, k, kp, kd, eps, max_tilt, constants, u_low, u_high, safe,
                               method, frac_a, frac_b, frac_c, frac_d, frac_e, frac_f, commands, diag, scratch)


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
        self._eps = float(gains.eps)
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
        self._constants = model_constants(params)
        self._u_low, self._u_high = params.input_limits
        self._safe = params.safe_input
        self.last_diagnostics = np.zeros((batch, len(CONTROLLER_STATE_FIELDS)))

    def kernel_arguments(self) -> tuple:
        """Everything :func:`controller_member_step` needs after (b, states, references);
        built again only when one of the state arrays was replaced (it costs as much as
        the control law)."""
        ref = self.reference_filter.kernel_arrays()
        att = self.attitude_filter.kernel_arrays()
        fractional = self.fractional.kernel_arrays()
        key = tuple(map(id, (*ref, *att, *fractional, self.initialised)))
        if key != self._kernel_key:
            self._kernel_key, self._kernel_args = key, self._build_kernel_arguments(ref, att)
        return self._kernel_args

    def _build_kernel_arguments(self, ref: tuple, att: tuple) -> tuple:
        batch = self.batch
        by_member = [(batch, 4), (batch, 4), (batch, 4, 2, 2), (batch, 4, 2), (batch, 4), (batch, 4)]
        ref = [array.reshape(shape) for array, shape in zip(ref, by_member)]
        att = [array.reshape((batch, 2) + shape[2:]) for array, shape in zip(att, by_member)]
        unused = np.zeros((batch, 8, 1))
        if self._method == GRUNWALD_LETNIKOV:
            history, weights, scale, count = self.fractional.kernel_arrays()
            fractional = (history.reshape(batch, 8, -1), weights.reshape(batch, 8, -1), unused, unused,
                          scale.reshape(batch, 8), count.reshape(batch, 8))
        else:
            state, decay, gain_in, residues, feedthrough = self.fractional.kernel_arrays()
            n = state.shape[1]
            fractional = (state.reshape(batch, 8, n), decay.reshape(batch, 8, n), gain_in.reshape(batch, 8, n),
                          residues.reshape(batch, 8, n), feedthrough.reshape(batch, 8),
                          np.zeros((batch, 8), dtype=np.int64))
        return (self.initialised, *ref, *att, self._lambda, self._rho, self._k, self._kp, self._kd, self._eps,
                float(self.config.max_tilt), self._constants, self._u_low, self._u_high, self._safe, self._method,
                *fractional)

    def reserve(self, samples: int) -> None:
        """Make room for ``samples`` more samples (full-memory Grunwald-Letnikov grows)."""
        if self._method == GRUNWALD_LETNIKOV:
            self.fractional.reserve(samples)

    def step(self, state: np.ndarray, reference: np.ndarray, t: float = 0.0):
        single = np.ndim(state) == 1
        states = np.ascontiguousarray(np.atleast_2d(np.asarray(state, dtype=float)))
        references = np.ascontiguousarray(np.atleast_2d(np.asarray(reference, dtype=float)))
        if states.shape != (self.batch, 12) or references.shape != (self.batch, 4):
            raise ValueError(f'step: expected state ({self.batch}, 12) and reference ({self.batch}, 4), '
                             f'got {states.shape} and {references.shape}')
        self.reserve(1)
        commands = np.empty((self.batch, 4))
        controller_step_kernel(states, references, *self.kernel_arguments(), commands, self.last_diagnostics)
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
        states = np.asarray(state, dtype=float).reshape(1, 12)
        references = np.asarray(reference, dtype=float).reshape(1, 4)
        self.reserve(1)
        commands = np.empty((1, 4))
        controller_step_kernel(states, references, *self.kernel_arguments(), commands, self.last_diagnostics)
        return commands[0], self.last_diagnostics[0]

    def law(self, state: np.ndarray, reference: np.ndarray, fractional) -> tuple[np.ndarray, np.ndarray]:
        """The raw command and raw attitude reference of a single member with D^alpha from
        ``fractional.step`` (the continuous reference plugs its ODE-owned filter in here);
        nothing of this controller moves on."""
        ref_value, ref_rate, _, _, ref_bandwidth, ref_damping = self.reference_filter.kernel_arrays()
        att_value, att_rate, _, _, att_bandwidth, att_damping = self.attitude_filter.kernel_arrays()
        state = np.ascontiguousarray(state, dtype=float)
        channels, work = np.empty(8), np.empty(WORK_SIZE)
        law_inputs(state, np.ascontiguousarray(reference, dtype=float), ref_value, ref_rate, ref_bandwidth,
                   ref_damping, att_value, att_rate, channels, work)
        frac = np.ascontiguousarray(fractional.step(channels), dtype=float)
        u_raw, attitude_raw, diag = np.empty(4), np.empty(2), np.empty(len(CONTROLLER_STATE_FIELDS))
        law_outputs(state, frac, channels, work, ref_value, att_value, att_rate, att_bandwidth, att_damping,
                    self._lambda[0], self._rho[0], self._k[0], self._kp[0], self._kd[0], self._eps,
                    float(self.config.max_tilt), self._constants, u_raw, attitude_raw, diag, np.empty(4))
        return u_raw, attitude_raw
