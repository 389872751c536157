"""The fractional sliding mode controller (z and attitude) and the PD position loop.

Equations of Section III-A, one function each; the :class:`FsmcController` strings them
together with its own sample time. Every function works on scalars or on numpy arrays
with a leading batch axis (vehicles of a fleet, or GA candidates).

Order of one step (sample time h, input held until the next sample):
1. reference filters give (x_d, x_d', x_d'') for x, y, z, psi;
2. errors e = measured - desired (Eqs. 14-15, 37, 41) and their D^alpha (one call);
3. sliding surfaces (Eqs. 16, 40); P_z and u1 (Eqs. 32-33);
4. theta_d, phi_d from the PD loop (Eqs. 38-39), through the attitude differentiator;
5. u2, u3, u4 (Eqs. 42-44); saturation (Section III-B limits).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from fsmc_dynamics.model import QuadrotorParams
from fsmc_dynamics.validation import ConfigError

from .filters import SecondOrderFilter
from .fractional import make_fractional_derivative, validate_alpha

AXES = ('z', 'phi', 'theta', 'psi')
MIN_COS_TILT = 0.2  # 1/(cos phi cos theta) in Eq. 32 is capped at 5 near a flip
MIN_VERTICAL_ACCELERATION = 0.5  # m/s^2, keeps P_z + g of Eqs. 38-39 away from 0


def smooth_sign(s: np.ndarray | float, eps: float) -> np.ndarray | float:
    """sgn(s) ~ s / (|s| + eps), the paper's boundary layer (Section III-B, eps = 0.005)."""
    return s / (np.abs(s) + eps)


def sliding_surface(e_dot, frac_e, e, lam, rho):
    """s = e' + lambda D^alpha e + rho e (Eq. 16 for z, Eq. 40 for phi, theta, psi)."""
    return e_dot + lam * frac_e + rho * e


def altitude_virtual_control(z_d_ddot, frac_e_dot, e_dot, s, lam, rho, k, eps):
    """P_z = z_d'' - lambda_z D^alpha e_z' - rho_z e_z' - k_z sgn(s_z) (Eq. 33)."""
    return z_d_ddot - lam * frac_e_dot - rho * e_dot - k * smooth_sign(s, eps)


def thrust_command(p_z, phi, theta, mass, gravity):
    """u1 = m / (cos phi cos theta) (P_z + g) (Eq. 32; Eq. 21 + Eq. 25).

    The tilt factor is floored at ``MIN_COS_TILT`` so a vehicle near a flip is not asked
    for unbounded thrust.
    """
    tilt = np.maximum(np.cos(phi) * np.cos(theta), MIN_COS_TILT)
    return mass / tilt * (p_z + gravity)


def attitude_torque(inertia, angle_d_ddot, frac_e_dot, e_dot, s, lam, rho, k, eps):
    """u = I (angle_d'' - lambda D^alpha e' - rho e' - k sgn(s)) (Eqs. 42, 43, 44)."""
    return inertia * (angle_d_ddot - lam * frac_e_dot - rho * e_dot - k * smooth_sign(s, eps))


def pd_acceleration(acc_d, e, e_dot, kp, kd):
    """a = x_d'' - K_d e_x' - K_p e_x, the PD numerator of Eq. 38 (and of Eq. 39 for y)."""
    return acc_d - kd * e_dot - kp * e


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


def diagnostics_vector(diag: Mapping[str, Any]) -> list[float]:
    """One member's diagnostics in ``CONTROLLER_STATE_FIELDS`` order (flags as 0/1)."""
    return ([float(diag[name]) for name in DIAGNOSTIC_FIELDS] + [float(v) for v in diag['saturated']]
            + [float(diag['safe_mode'])])


class FsmcController:
    """Sampled FSMC + PD controller for a batch of ``batch`` vehicles (or GA candidates).

    ``step(state, reference, t)``: ``state`` is the model's 12-state as measured,
    ``reference`` is (x_r, y_r, z_r, psi_r) before filtering. Returns the saturated
    command (u1, u2, u3, u4) and a diagnostics dict (``DIAGNOSTIC_FIELDS`` plus
    ``saturated`` per input and ``safe_mode``).

    Safe command: when the state or reference holds a NaN/Inf, or the law yields a
    non-finite value, that member gets hover thrust m g with zero torques, its filters
    are not updated, and ``safe_mode`` is True. A single-vehicle call may pass 1-D
    arrays and gets 1-D arrays back.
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
        self._eps = gains.eps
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
        self.reference_filter = SecondOrderFilter(np.tile(config.reference_bandwidth, batch),
                                                  config.reference_damping, h, batch * 4)
        self.attitude_filter = SecondOrderFilter(config.attitude_filter_bandwidth,
                                                 config.attitude_filter_damping, h, batch * 2)
        low, high = params.input_limits
        self._u_low, self._u_high = low, high
        self._safe = np.array([params.hover_thrust, 0.0, 0.0, 0.0])

    def step(self, state: np.ndarray, reference: np.ndarray, t: float = 0.0):
        single = np.ndim(state) == 1
        state = np.atleast_2d(np.asarray(state, dtype=float))
        reference = np.atleast_2d(np.asarray(reference, dtype=float))
        finite = np.isfinite(state).all(axis=1) & np.isfinite(reference).all(axis=1)
        fractional_before = None if finite.all() else copy.deepcopy(self.fractional)
        state = np.where(finite[:, None], state, 0.0)
        reference = np.where(finite[:, None], reference, 0.0)
        with np.errstate(all='ignore'):
            u_raw, diag, updates = self._law(state, reference)
        ok = finite & np.isfinite(u_raw).all(axis=1)
        if not ok.all():
            self._restore_fractional(fractional_before, ok)
        u_raw = np.where(ok[:, None], u_raw, self._safe)
        u = np.clip(u_raw, self._u_low, self._u_high)
        self._commit(updates, ok)
        diag['saturated'] = (u != u_raw)
        diag['safe_mode'] = ~ok
        if single:
            return u[0], {key: value[0] for key, value in diag.items()}
        return u, diag

    def _law(self, state: np.ndarray, reference: np.ndarray):
        params, batch = self.params, self.batch
        ref_filter, att_filter = self.reference_filter, self.attitude_filter
        flat_reference = reference.reshape(-1)
        if not ref_filter.initialised:
            # start the filtered reference where the vehicle is, at rest: a first
            # reference far away is then approached smoothly, not as a step
            ref_filter.reset_to(np.stack([state[:, 0], state[:, 1], state[:, 2], state[:, 5]], 1).reshape(-1))
            att_filter.reset_to(np.zeros(batch * 2))
        desired = ref_filter.value.reshape(batch, 4)
        desired_rate = ref_filter.rate.reshape(batch, 4)
        desired_acc = ref_filter.acceleration(flat_reference).reshape(batch, 4)
        attitude_d = att_filter.value.reshape(batch, 2)  # phi_d, theta_d
        attitude_d_rate = att_filter.rate.reshape(batch, 2)

        position, velocity = state[:, 0:3], state[:, 6:9]
        e_pos = position - desired[:, 0:3]  # Eqs. 14, 37
        e_vel = velocity - desired_rate[:, 0:3]
        e_psi = (state[:, 5] - desired[:, 3] + np.pi) % (2.0 * np.pi) - np.pi  # Eq. 41, wrapped
        # axis order z, phi, theta, psi
        e = np.stack([e_pos[:, 2], state[:, 3] - attitude_d[:, 0], state[:, 4] - attitude_d[:, 1], e_psi], 1)
        e_dot = np.stack([e_vel[:, 2], state[:, 9] - attitude_d_rate[:, 0],
                          state[:, 10] - attitude_d_rate[:, 1], state[:, 11] - desired_rate[:, 3]], 1)
        channels = np.stack([e, e_dot], axis=2).reshape(-1)
        frac = self.fractional.step(channels).reshape(batch, 4, 2)
        frac_e, frac_e_dot = frac[:, :, 0], frac[:, :, 1]
        s = sliding_surface(e_dot, frac_e, e, self._lambda, self._rho)  # Eqs. 16, 40

        lam, rho, k, eps = self._lambda, self._rho, self._k, self._eps
        p_z = altitude_virtual_control(desired_acc[:, 2], frac_e_dot[:, 0], e_dot[:, 0], s[:, 0],
                                       lam[:, 0], rho[:, 0], k[:, 0], eps)  # Eq. 33
        u1 = thrust_command(p_z, state[:, 3], state[:, 4], params.mass, params.gravity)  # Eq. 32

        vertical = np.maximum(p_z + params.gravity, MIN_VERTICAL_ACCELERATION)
        # PD loop in the heading frame; with psi = 0 these are exactly Eqs. 38-39
        c_psi, s_psi = np.cos(state[:, 5]), np.sin(state[:, 5])
        ax = pd_acceleration(desired_acc[:, 0], e_pos[:, 0], e_vel[:, 0], self._kp[:, 0], self._kd[:, 0])
        ay = pd_acceleration(desired_acc[:, 1], e_pos[:, 1], e_vel[:, 1], self._kp[:, 1], self._kd[:, 1])
        theta_d_raw = tilt_reference(c_psi * ax + s_psi * ay, vertical)  # Eq. 38
        phi_d_raw = -tilt_reference(-s_psi * ax + c_psi * ay, vertical)  # Eq. 39
        tilt = self.config.max_tilt
        attitude_raw = np.clip(np.stack([phi_d_raw, theta_d_raw], 1), -tilt, tilt).reshape(-1)
        attitude_acc = att_filter.acceleration(attitude_raw).reshape(batch, 2)

        inertia = np.asarray(params.inertia)
        angle_acc = np.stack([attitude_acc[:, 0], attitude_acc[:, 1], desired_acc[:, 3]], 1)
        torques = attitude_torque(inertia, angle_acc, frac_e_dot[:, 1:], e_dot[:, 1:], s[:, 1:],
                                  lam[:, 1:], rho[:, 1:], k[:, 1:], eps)  # Eqs. 42-44
        u_raw = np.concatenate([u1[:, None], torques], axis=1)
        diag = {
            'e_x': e_pos[:, 0], 'e_y': e_pos[:, 1], 'e_z': e_pos[:, 2],
            'e_phi': e[:, 1], 'e_theta': e[:, 2], 'e_psi': e[:, 3],
            's_z': s[:, 0], 's_phi': s[:, 1], 's_theta': s[:, 2], 's_psi': s[:, 3],
            'x_d': desired[:, 0], 'y_d': desired[:, 1], 'z_d': desired[:, 2], 'psi_d': desired[:, 3],
            'phi_d': attitude_d[:, 0], 'theta_d': attitude_d[:, 1],
            'u1_raw': u_raw[:, 0], 'u2_raw': u_raw[:, 1], 'u3_raw': u_raw[:, 2], 'u4_raw': u_raw[:, 3],
        }
        return u_raw, diag, (flat_reference, attitude_raw)

    def _restore_fractional(self, before, ok: np.ndarray) -> None:
        """Members in safe mode keep the fractional memory they had before this sample."""
        if before is None:
            return  # the inputs were finite; only the output overflowed: keep the update
        keep = np.repeat(ok, 8)
        if hasattr(self.fractional, 'state'):
            self.fractional.state = np.where(keep[:, None], self.fractional.state, before.state)
        else:
            self.fractional._history = np.where(keep[:, None], self.fractional._history, before._history)

    def _commit(self, updates, ok: np.ndarray) -> None:
        """Advance the filters with this sample's inputs, except for members in safe mode."""
        flat_reference, attitude_raw = updates
        ref_filter, att_filter = self.reference_filter, self.attitude_filter
        if ok.all():
            ref_filter.update(flat_reference)
            att_filter.update(attitude_raw)
            return
        keep4, keep2 = np.repeat(ok, 4), np.repeat(ok, 2)
        saved = (ref_filter.value.copy(), ref_filter.rate.copy(), att_filter.value.copy(), att_filter.rate.copy())
        ref_filter.update(np.where(keep4, flat_reference, 0.0))
        att_filter.update(np.where(keep2, np.nan_to_num(attitude_raw), 0.0))
        ref_filter.value = np.where(keep4, ref_filter.value, saved[0])
        ref_filter.rate = np.where(keep4, ref_filter.rate, saved[1])
        att_filter.value = np.where(keep2, att_filter.value, saved[2])
        att_filter.rate = np.where(keep2, att_filter.rate, saved[3])
