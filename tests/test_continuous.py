"""The sampled controller converges to the continuous-time (solve_ivp) reference."""
import numpy as np

from fleet_bringup.scenario import load_scenario
from fleet_bringup.sim.continuous import simulate_continuous
from fleet_bringup.sim.offline import simulate

# The paper's timing up to 12 s: z step at 1 s, x = y = sin(0.086 pi t) from 10 s.
SHORT = {}


def test_sampled_run_converges_to_continuous_reference():
    duration = 12.0
    times = np.arange(0.0, duration, 0.01)
    reference = simulate_continuous(load_scenario('paper_single', duration, overrides=SHORT), times)
    errors = []
    for h in (0.001, 0.0005, 0.00025):
        scenario = load_scenario('paper_single', duration, overrides={**SHORT, 'sample_time': h, 'planner_period': h})
        record = simulate(scenario).leader
        index = np.rint(times / h).astype(int)
        errors.append(np.max(np.abs(record.state[index, :3] - reference[:, :3])))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 2e-3
    assert abs(reference[-1, 2] - 1.0) < 1e-3  # the reference itself tracks the z step
