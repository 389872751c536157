"""Continuous-time reference of a single-vehicle scenario, as Simulink + FOMCON runs it.

One ODE holds the plant (12 states), the Oustaloup filters of the eight D^alpha
channels, the reference filters and the attitude-reference filter; the control law is
the controller's own (``FsmcController.law``) evaluated on those states, so the sampled
and continuous runs differ only by sampling. Integrated with scipy's solve_ivp,
piecewise between the reference's discontinuities.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from fleet_bringup.scenario import Scenario
from fsmc_controller.fractional import ContinuousOustaloup
from fsmc_controller.fsmc import FsmcController
from fsmc_dynamics.model import initial_state, state_derivative


def simulate_continuous(scenario: Scenario, times: np.ndarray, rtol: float = 1e-8,
                        atol: float = 1e-10, max_step: float = 1e-3) -> np.ndarray:
    """Plant states (len(times), 12) of the leader, the fleet's only vehicle."""
    if scenario.followers:
        raise ValueError('the continuous reference covers single-vehicle scenarios')
    config = scenario.controller
    if scenario.mission is None:
        raise ValueError('the continuous reference follows a mission; this scenario has none')
    if config.fractional_method != 'oustaloup':
        raise ValueError('the continuous reference needs fractional_method: oustaloup')
    controller = FsmcController(scenario.model, config)
    fractional = ContinuousOustaloup(config.fsmc.alpha, 8, config.oustaloup_order, tuple(config.oustaloup_band))
    ref_filter, att_filter = controller.reference_filter, controller.attitude_filter
    leader = scenario.leader
    n_frac = fractional.state.size
    layout = np.cumsum([12, n_frac, 4, 4, 2, 2])

    def unpack(y: np.ndarray) -> np.ndarray:
        plant, frac, ref_value, ref_rate, att_value, att_rate = np.split(y, layout[:-1])
        fractional.state = frac.reshape(fractional.state.shape)
        ref_filter.value, ref_filter.rate = ref_value, ref_rate
        att_filter.value, att_filter.rate = att_value, att_rate
        return plant

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        plant = unpack(y)
        reference = scenario.mission.reference(t)
        u_raw, attitude_raw = controller.law(plant, reference, fractional)
        u = np.clip(u_raw, controller._u_low, controller._u_high)
        d_plant = state_derivative(scenario.model, plant, u, leader.perturbation(t))
        return np.concatenate([d_plant, fractional.derivative().reshape(-1),
                               ref_filter.rate, ref_filter.acceleration(reference),
                               att_filter.rate, att_filter.acceleration(attitude_raw)])

    start = initial_state(leader.initial_position, leader.initial_yaw)
    y0 = np.concatenate([start, np.zeros(n_frac), start[[0, 1, 2, 5]], np.zeros(4), np.zeros(2), np.zeros(2)])
    breaks = sorted({0.0, float(times[-1]), *[t for t in scenario.mission.step_times() if t < times[-1]],
                     *[s.start for s in scenario.mission.sines if s.start < times[-1]],
                     *[term.start for terms in leader.perturbation.terms.values() for term in terms
                       if term.start < times[-1]]})
    out = np.empty((times.size, 12))
    for t0, t1 in zip(breaks[:-1], breaks[1:]):
        last = t1 == breaks[-1]
        inside = (times >= t0) & ((times <= t1) if last else (times < t1))
        evaluate = np.append(times[inside], t1) if not last else times[inside]
        solution = solve_ivp(rhs, (t0, t1), y0, method='RK45', t_eval=evaluate, rtol=rtol,
                             atol=atol, max_step=max_step, first_step=1e-6)
        if not solution.success:
            raise RuntimeError(f'solve_ivp failed on [{t0}, {t1}]: {solution.message}')
        out[inside] = solution.y[:12, :int(inside.sum())].T
        y0 = solution.y[:, -1]
    return out
