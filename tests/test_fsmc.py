import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fleet_common.state_odometry import measured_state
from fleet_common.validation import ConfigError
from fsmc_controller.config import ControllerConfig, FsmcGains, PdGains
from fsmc_controller.filters import SecondOrderFilter
from fsmc_controller.fsmc import FsmcController
from fsmc_controller.law import (
    altitude_virtual_control,
    attitude_torque,
    pd_acceleration,
    sliding_surface,
    smooth_sign,
    thrust_command,
    tilt_reference,
)
from fsmc_dynamics.model import Quadrotor, QuadrotorParams, initial_state
from fsmc_dynamics.perturbation import Perturbation

PARAMS = QuadrotorParams()


def test_smooth_sign_is_the_papers_boundary_layer():
    assert smooth_sign(0.005, 0.005) == pytest.approx(0.5)
    assert smooth_sign(-1.0, 0.005) == pytest.approx(-1.0 / 1.005)
    assert smooth_sign(0.0, 0.005) == 0.0


def test_sliding_surface_eq_16():
    assert sliding_surface(0.2, 0.3, -0.1, 7.0, 1.0) == pytest.approx(0.2 + 7 * 0.3 - 0.1)


def test_altitude_law_eqs_32_33_by_hand():
    p_z = altitude_virtual_control(z_d_ddot=0.5, frac_e_dot=0.1, e_dot=-0.2, s=0.01, lam=7.0, rho=1.0,
                                   k=10.0, eps=0.005)
    expected = 0.5 - 7 * 0.1 - 1.0 * (-0.2) - 10 * (0.01 / 0.015)
    assert p_z == pytest.approx(expected)
    u1 = thrust_command(p_z, 0.1, -0.2, 1.4, 9.81)
    assert u1 == pytest.approx(1.4 / (math.cos(0.1) * math.cos(-0.2)) * (expected + 9.81))


def test_attitude_torque_eq_42_by_hand():
    u2 = attitude_torque(0.02, 1.0, 0.3, -0.1, 0.02, 1.0, 1.0, 1.5, 0.005)
    assert u2 == pytest.approx(0.02 * (1.0 - 0.3 + 0.1 - 1.5 * 0.02 / 0.025))


def test_pd_attitude_reference_eqs_38_39_by_hand():
    a = pd_acceleration(acc_d=0.1, e=0.2, e_dot=-0.1, kp=30.0, kd=5.0)
    assert a == pytest.approx(0.1 + 0.5 - 6.0)
    assert tilt_reference(a, 9.81) == pytest.approx(math.atan(a / 9.81))


def test_second_order_filter_reaches_step_with_consistent_derivatives():
    h = 0.001
    flt = SecondOrderFilter(3.0, 1.0, h, 1)
    values, rates = [], []
    for _ in range(5000):
        values.append(flt.value[0])
        rates.append(flt.rate[0])
        flt.update(np.ones(1))
    t = np.arange(5000) * h
    # critically damped step response: 1 - (1 + wn t) e^{-wn t}
    assert np.allclose(values, 1 - (1 + 3 * t) * np.exp(-3 * t), atol=1e-12)
    assert np.allclose(np.gradient(values, h)[1:-1], np.array(rates)[1:-1], atol=1e-4)


def fly(controller, vehicle, reference, seconds, h, record=None):
    for k in range(int(round(seconds / h))):
        u, diag = controller.step(measured_state(vehicle.state), reference(k * h), k * h)
        if record is not None:
            record.append((k * h, diag, u))
        vehicle.advance(k * h, h, u)


def test_closed_loop_z_step_converges():
    h = 0.001
    controller = FsmcController(PARAMS, ControllerConfig(sample_time=h))
    vehicle = Quadrotor(PARAMS, initial_state((0.0, 0.0, 0.0)))
    fly(controller, vehicle, lambda t: np.array([0.0, 0.0, 1.0 if t >= 0.5 else 0.0, 0.0]), 6.0, h)
    assert vehicle.state[2] == pytest.approx(1.0, abs=1e-3)
    assert abs(vehicle.state[8]) < 1e-3


def test_reaching_condition_holds_outside_boundary_layer_with_bounded_disturbance():
    # s_z s_z' <= -eta |s_z| (Eq. 22) with |nu_z| <= kappa = 0.5 and k_z = 10
    h = 0.0002
    config = ControllerConfig(sample_time=h, fsmc=FsmcGains(alpha=0.5))
    controller = FsmcController(PARAMS, config)
    start = initial_state((0.0, 0.0, 0.0))
    controller.step(start, np.zeros(4))  # its filters start at rest here
    start[8] = 2.0  # then a kick: e_z = 0, e_z' = 2 m/s, so s_z starts at 2
    disturbance = Perturbation.from_dict({'z': {'offset': -0.3, 'amplitude': 0.2, 'period': 0.5}})
    vehicle = Quadrotor(PARAMS, start, disturbance)
    record = []
    fly(controller, vehicle, lambda t: np.zeros(4), 1.0, h, record)
    s = np.array([d['s_z'] for _, d, _ in record])
    saturated = np.array([d['saturated'][0] for _, d, _ in record])
    s_dot = np.diff(s) / h
    # The sudden e_z' makes D^alpha e_z' spike (t^-alpha), so u1 first saturates at 0 N:
    # Eq. 22 is a claim about the unsaturated law, checked wherever u1 is not clipped.
    assert not saturated[int(0.15 / h):].any()
    active = (np.abs(s[:-1]) > 10 * config.fsmc.eps) & ~saturated[:-1]
    eta = 8.0  # k_z (1 - eps/|s|) - kappa >= 10 * 10/11 - 0.5
    assert active.sum() > 1000
    assert np.all(s[:-1][active] * s_dot[active] <= -eta * np.abs(s[:-1][active]))
    assert np.all(np.abs(s[-len(s) // 4:]) < 2 * config.fsmc.eps)  # reached and stays


@pytest.mark.parametrize('bad', [float('nan'), float('inf')])
def test_non_finite_state_gives_safe_command_and_flag(bad):
    h = 0.001
    controller = FsmcController(PARAMS, ControllerConfig(sample_time=h))
    state = initial_state((0, 0, 1))
    ref = np.array([0.0, 0.0, 1.0, 0.0])
    controller.step(state, ref)
    before = controller.fractional.state.copy()
    broken = state.copy()
    broken[4] = bad
    u, diag = controller.step(broken, ref)
    assert diag['safe_mode']
    assert np.array_equal(u, [PARAMS.hover_thrust, 0.0, 0.0, 0.0])
    assert np.array_equal(controller.fractional.state, before)
    u, diag = controller.step(state, np.array([0.0, float('nan'), 1.0, 0.0]))
    assert diag['safe_mode'] and np.all(np.isfinite(u))
    u, diag = controller.step(state, ref)
    assert not diag['safe_mode'] and np.all(np.isfinite(u))


def test_output_is_saturated_and_flagged():
    controller = FsmcController(PARAMS, ControllerConfig(sample_time=0.001))
    state = initial_state((0, 0, 0))
    state[8] = -50.0  # falling fast: asks for far more than 30 N
    u, diag = controller.step(state, np.zeros(4))
    assert u[0] == 30.0 and diag['saturated'][0]


def test_batch_members_match_single_controllers():
    h = 0.001
    gains = FsmcGains(alpha=np.array([0.3, 0.7]), lambda_z=np.array([7.0, 3.0]))
    batch = FsmcController(PARAMS, ControllerConfig(sample_time=h, fsmc=gains), batch=2)
    singles = [FsmcController(PARAMS, ControllerConfig(sample_time=h, fsmc=FsmcGains(alpha=a, lambda_z=lam)))
               for a, lam in ((0.3, 7.0), (0.7, 3.0))]
    rng = np.random.default_rng(3)
    for _ in range(50):
        states = rng.normal(size=(2, 12)) * 0.1
        refs = rng.normal(size=(2, 4)) * 0.1
        u, _ = batch.step(states, refs)
        for i in range(2):
            assert np.allclose(u[i], singles[i].step(states[i], refs[i])[0], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('spec, fragment', [
    ({'fsmc': {'alpha': 1.2}}, 'controller.fsmc.alpha'),
    ({'fsmc': {'lambda_z': -1}}, 'controller.fsmc.lambda_z'),
    ({'fsmc': {'lamda_z': 1}}, 'lamda_z'),
    ({'pd': {'kp_x': float('nan')}}, 'controller.pd.kp_x'),
    ({'max_tilt': 2.0}, 'max_tilt'),
    ({'gains': {}}, 'gains'),
])
def test_bad_controller_config_names_the_key(spec, fragment):
    with pytest.raises(ConfigError, match=fragment.replace('.', r'\.')):
        ControllerConfig.from_dict(spec)


def test_pd_gains_reject_negative():
    with pytest.raises(ConfigError, match='kd_y'):
        PdGains(kd_y=-1.0)


@pytest.mark.parametrize('method, memory', [('oustaloup', 2000), ('grunwald_letnikov', None)])
def test_step_row_equals_step(method, memory):
    """The node's fast path gives step's numbers; with full-memory Grunwald-Letnikov the
    history is reallocated past 1024 samples, and the cached kernel arguments follow."""
    h = 0.001
    config = ControllerConfig(sample_time=h, fractional_method=method, gl_memory=memory)
    by_step, by_row = FsmcController(PARAMS, config), FsmcController(PARAMS, config)
    vehicle = Quadrotor(PARAMS, initial_state((0.0, 0.0, 0.0)))
    reference = np.array([0.5, -0.5, 1.0, 0.2])
    for k in range(1300):
        state = measured_state(vehicle.state)
        u, diag = by_step.step(state, reference)
        u_row, row = by_row.step_row(state, reference)
        assert np.array_equal(u, u_row) and np.array_equal(by_step.last_diagnostics[0], row, equal_nan=True)
        vehicle.advance(k * h, h, u)
    assert np.all(np.isfinite(vehicle.state)) and vehicle.state[2] > 0.3  # it flew


def test_first_sample_at_a_non_trivial_state_by_hand_from_the_papers_equations():
    """Every output of one controller sample, computed here from Eqs. 14-44 with plain
    arithmetic (no function of the controller), at a state that moves on every axis.

    The filters start where the vehicle is, moving as it moves (x_d = x, x_d' = x'; the
    attitude differentiator at (phi, theta) with their rates), so the errors and the
    surfaces are zero and every command comes from the reference accelerations
    x_d'' = w^2 (r - x) - 2 zeta w x' towards a reference off the pose."""
    h, alpha = 0.001, 0.4
    gains = FsmcGains(lambda_z=3.0, lambda_phi=2.0, lambda_theta=1.5, lambda_psi=4.0, rho_z=1.5, rho_phi=2.5,
                      rho_theta=0.7, rho_psi=1.2, k_z=2.0, k_phi=1.5, k_theta=3.0, k_psi=5.0, alpha=alpha)
    pd = PdGains(kp_x=30.0, kd_x=6.0, kp_y=20.0, kd_y=4.0)
    config = ControllerConfig(sample_time=h, fsmc=gains, pd=pd, fractional_method='grunwald_letnikov',
                              reference_bandwidth=(3.0, 2.0, 4.0, 5.0))
    state = np.array([0.3, -0.4, 2.0, 0.1, -0.05, 0.2, 0.05, -0.04, 0.08, 0.04, -0.03, 0.025])
    x, y, z, phi, theta, psi, vx, vy, vz, p, q, r = state
    offset = np.array([0.1, -0.15, 0.5, 0.1])
    u, diag = FsmcController(PARAMS, config).step(state, np.array([x, y, z, psi]) + offset)
    m, g = PARAMS.mass, PARAMS.gravity
    # the reference filters (Eqs. 14-15's x_d): zeta = 1
    x_dd, y_dd, z_dd, psi_dd = (wn ** 2 * d - 2.0 * wn * v for wn, d, v in
                                zip(config.reference_bandwidth, offset, (vx, vy, vz, r)))
    # z: e_z = e_z' = 0, so s_z = 0 (Eq. 16) and P_z = z_d'' (Eq. 33); u1 (Eq. 32)
    p_z = z_dd
    u1 = m / (math.cos(phi) * math.cos(theta)) * (p_z + g)
    # x-y PD (Eqs. 37-39) on zero errors: a = x_d'', turned into the heading frame
    theta_d = math.atan((math.cos(psi) * x_dd + math.sin(psi) * y_dd) / (p_z + g))
    phi_d = -math.atan((-math.sin(psi) * x_dd + math.cos(psi) * y_dd) / (p_z + g))
    # attitude (Eqs. 40-44), surfaces zero: u = I angle_d'', the differentiator's acceleration
    w, zeta = config.attitude_filter_bandwidth, config.attitude_filter_damping
    expected = [u1,
                PARAMS.inertia[0] * (w ** 2 * (phi_d - phi) - 2.0 * zeta * w * p),
                PARAMS.inertia[1] * (w ** 2 * (theta_d - theta) - 2.0 * zeta * w * q),
                PARAMS.inertia[2] * psi_dd]
    assert [diag[f's_{a}'] for a in ('z', 'phi', 'theta', 'psi')] == [0.0] * 4
    assert diag['e_phi'] == 0.0 and diag['e_x'] == 0.0 and diag['x_d'] == x
    assert not diag['saturated'].any(), u
    assert u == pytest.approx(np.array(expected), rel=1e-10, abs=1e-12)
    assert abs(u[0] - PARAMS.hover_thrust) > 1.0 and min(abs(u[1:])) > 0.01  # nothing trivial
    assert abs(theta_d) > 0.01 and abs(phi_d) > 0.01


def test_a_controller_started_in_flight_keeps_the_vehicle_on_its_path():
    """A controller that starts on a moving, tilted vehicle (a restarted controller node)
    flies it on with the references of an uninterrupted run: within 0.3 m of that run's
    path and tilted less than 0.8 rad over the next 2 s, for each vehicle of the paper
    formation started afresh at several instants of the assembly and the hold."""
    from fleet_bringup.scenario import load_scenario
    from fleet_bringup.sim.offline import simulate
    scenario = load_scenario('paper_formation', duration=6.0)
    record = simulate(scenario)
    h = scenario.controller.sample_time
    for name, vehicle in record.vehicles.items():
        for start in (10, 100, 186, 250, 400, 1000):
            controller = FsmcController(scenario.model, scenario.controller)
            flown = Quadrotor(scenario.model, vehicle.state[start].copy())
            tilt = deviation = 0.0
            for k in range(start, start + 1000):
                flown.advance(k * h, h, controller.step(flown.state, vehicle.reference[k])[0])
                tilt = max(tilt, abs(flown.state[3]), abs(flown.state[4]))
                deviation = max(deviation, float(np.linalg.norm(flown.state[:3] - vehicle.state[k + 1, :3])))
            assert deviation < 0.3 and tilt < 0.8, (name, start, deviation, tilt)


def test_altitude_surface_follows_its_analytic_reaching_law_as_h_shrinks():
    """With the vehicle level and the reference at rest, the law (Eqs. 32-33) makes
    s_z' = -k_z sgn(s_z) = -k_z s / (|s| + eps) exactly in continuous time, whatever
    lambda and alpha (the filter's D^alpha commutes with d/dt for e(0) = 0). Solved by
    hand: s - s0 + eps ln(s / s0) = -k_z t. The sampled loop converges to it."""
    gains = FsmcGains(lambda_z=0.1, rho_z=1.0, k_z=2.0, alpha=0.5)
    s0, k, eps = 0.5, gains.k_z, gains.eps

    def analytic(t: float) -> float:
        return brentq(lambda s: s - s0 + eps * math.log(s / s0) + k * t, 1e-300, s0)

    times = np.arange(0.05, 0.4, 0.05)
    exact = np.array([analytic(t) for t in times])
    errors = []
    for h in (0.001, 0.0005, 0.00025):
        controller = FsmcController(PARAMS, ControllerConfig(sample_time=h, fsmc=gains))
        start = initial_state((0.0, 0.0, 1.0))
        controller.step(start, np.array([0.0, 0.0, 1.0, 0.0]))  # its filters start at rest here
        start[8] = s0  # then a kick: e_z = 0, e_z' = s0
        vehicle = Quadrotor(PARAMS, start)
        record = []
        fly(controller, vehicle, lambda t: np.array([0.0, 0.0, 1.0, 0.0]), 0.4, h, record)
        s = np.array([d['s_z'] for _, d, _ in record])
        assert not any(d['saturated'].any() for _, d, _ in record)
        errors.append(np.max(np.abs(s[np.rint(times / h).astype(int)] - exact)))
    # first order in h (measured 4.5e-4, 2.3e-4, 1.1e-4)
    assert all(1.8 < coarse / fine < 2.2 for coarse, fine in zip(errors, errors[1:])), errors
    assert errors[2] < 2.5e-4
    assert exact[-1] < eps  # inside the boundary layer by the end
